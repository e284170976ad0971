# Evaluate one hexapod design along a case study (SPEC §2.2). SI units, angles in rad.
geometry: sg4
params: null          # null: the family's x0 (here the SPEC's initial design);
                      # or e.g. {th_b: 0.5236, th: 0.3491, rho_b: 0.17, rho: 0.065}
case: II              # I, II, traj2 or robust
k1: 0.1
k2: 100.0
dt: 0.01              # s
leg_length_range: [0.45, 0.70]   # m
payload: {mass: 50.0, size: [0.25, 0.25, 0.185], com: [0.0, 0.0, 0.10]}
workspace: {n_slices: 48, grid_resolution: 48}
float64: true
