# One design problem (SPEC §2.2): `diffcell optimize configs/optimize/sg4_case_I.yaml`.
# Same model/ga/options keys as the sweeps (docs/optim.md). SI units, angles in rad.
geometry: sg4          # sg4, sg8, oa12, gd26 (method two_stage_ga), gd26u, msp6
case: I                # I, II, traj2, robust
k1: 0.1
k2: 100.0
method: ga             # ga, two_stage_ga, nsga2, sqp, multistart, global_search, adam, lbfgs, cma_es, de, pso
seed: 0
model: {evaluator: analytic, dt: 0.01, n_slices: 48}
ga: {generations: 50, tolerance: 1.0e-6, stall_generations: 2}
options: {}            # per method, e.g. {sqp: {max_evaluations: 3000}}
reevaluate: true       # also evaluate the optimum with the MJX forward simulation
figures: true
float64: true
