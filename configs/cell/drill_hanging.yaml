# Drilling-configuration optimisation, hanging tool (SPEC §1.3). SI units, robot base frame.
robot:
  tool: hanging
  track_range: [0.0, 3.0]        # m
panel:                           # vertical 1000 x 1000 x 10 mm panel
  center: [0.0, 1.201, 1.1699]   # m
  normal: [0.0, 1.0, 0.0]        # drilling direction, into the panel
  width: 1.0
  height: 1.0
  thickness: 0.010
points:                          # holes to drill (m)
  - [0.400, 1.200, 1.100]
clik:
  starts: 10                     # pseudo-random initial configurations (source: 10)
  iterations: 100                # CLIK iterations (source: 100)
  k1: 0.5
  k2: 0.3
  tolerance: 1.0e-3              # projected null-space step (source: ||q0'|| < 1e-3)
  task_tolerance: 1.0e-4
  max_step: 0.2
  damping: 1.0e-2
  spread: 0.5
weights: {k3: 1.0, k4: 1.0, k5: 1.0}   # assumed: the source gives no values
capability_map:
  enabled: true
  columns: 9
  rows: 7
  edge_margin: 0.04              # m; > 3 hole diameters (SPEC §1.6)
  batch: 16
seed: 0
float64: true
