# The thesis protocol (SPEC §2.2-2.3): five geometry families x case studies I and II x
# k2 in {100, 10}, k1 = 0.1, the source's GA settings; plus the optimiser comparison, the GD2+6
# two-stage vs single-stage comparison, and NSGA-II Pareto fronts with the weighted optima
# marked; and the extended GA (what MATLAB's ga offers and the thesis did not use) on every cell,
# whose best seed is the cell's reported optimum next to the best-known F of the whole sweep.
# `diffcell sweep configs/sweeps/thesis.yaml` (= `make run`) writes runs/sweep-thesis/;
# rerunning resumes. Keys: docs/optim.md. SI units, angles in rad.
name: thesis
geometries: [sg4, sg8, oa12, gd26u, msp6]   # GD2+6 as its fixed-bounds reparameterisation
cases: [I, II]
k1: [0.1]
k2: [100.0, 10.0]
methods: [ga]
seeds: [0]
model:
  evaluator: analytic      # analytic models (fast); mjx: forward simulation of the leg forces
  dt: 0.02                 # s; the source samples at 0.01 s. 0.02 s halves the CPU time and
                           # changes W1 by < 0.1 % (SG4 initial design, cases I and II)
  n_slices: 48             # Gosselin slices of the workspace integral
  leg_length_range: [0.45, 0.70]
  min_inverse_condition: 1.0e-3
  workspace_floor: base_plane  # V_W counted from the base frame's plane, as the thesis did
ga:                        # the source's (MATLAB ga) settings: the "thesis" protocol of the tables
  population: null         # 15 x number of variables
  generations: 50
  tolerance: 1.0e-6
  stall_generations: 2
  elite_fraction: 0.05
  crossover_fraction: 0.8
two_stage:                 # GD2+6 two-stage GA: outer over the sides (source settings),
  outer: {generations: 50, tolerance: 1.0e-6, stall_generations: 2}
  inner: {population: 24, generations: 15, stall_generations: 3}   # reduced for the CPU
comparison:                # SPEC §2.3: SG4, case I, k1 = 0.1, k2 = 100, same x0, 3000-evaluation cap
  enabled: true
  geometry: sg4
  case: I
  k1: 0.1
  k2: 100.0
  methods: [ga, sqp, multistart, global_search]
  max_evaluations: 3000
options:
  multistart: {n_points: 30}                                 # source: 30 start points
  global_search: {trial_points: 10000, stage_one_points: 20} # source: 10000 / 20
gd_comparison: {enabled: true, case: I, k1: 0.1, k2: 100.0}
extended:                  # the GA beyond the thesis's settings, on every cell of the grid
  enabled: true
  seeds: [0, 1]            # two, for the 2-core CPU's make run; more on a GPU:
                           # --set 'extended.seeds=[0, 1, 2, 3, 4]'
  ga: {stall_generations: 5, tolerance: 1.0e-3}  # stall: 5 generations without a 0.1 % gain
                           # (on top of `ga`); the polish then finishes the basin the GA found
  hybrid: {method: sqp, max_evaluations: 200, tolerance: 1.0e-9}  # MATLAB's HybridFcn: SLSQP
                           # from each run's best design, within bounds and constraints
pareto:
  enabled: true
  geometries: [sg4]
  cases: [I, II]
  population: 100
  generations: 50
reevaluate: true           # re-evaluate every optimum with the other evaluator (MJX) too
off_task: true
figures: true
float64: true
