# Drilling with a jig, the source's experiment (SPEC §1.4): hanging configuration, a collet that
# must enter the jig's bush although the lateral offset and the axis misalignment exceed the
# clearance (0.05 mm) -- insertion, drilling, extraction under force control. Nominal panel,
# no sensor noise or bias (the source gives no jig numbers: the grid is assumed).
#   diffcell evaluate --env diffcell/JigInsertion-v0 --controller classical --config configs/eval/jig_thesis.yaml
env:
  tool: hanging
  stiffness: [1.0e+5, 1.0e+5]   # N/m, panel, jig and local support (assumed; also the bush walls)
  delay_steps: 4                # 8 ms at 2 ms (SPEC §1.4)
  jig_thickness: 0.008          # m (assumed)
  bush_radius: 0.00605          # m: clearance 0.05 mm against the collet (assumed)
  collet_radius: 0.006          # m
  chamfer: 0.001                # m, 45 deg entry chamfer (assumed)
  insertion_force: 50.0         # N, TCP z set-point while inserting
  extraction_force: 50.0        # N, pulling the collet out
  dwell_s: 0.3                  # s on the panel before the feed starts
  feed_rate: 0.002              # m/s
  cutting_thrust: 30.0          # N
  panel_thickness: 0.004        # m
  max_steps: 5000
grid:
  force_setpoints: [100]        # N, drilling thrust
  offsets_mm: [0.2, 0.4, 0.6]   # lateral start offset from the bush axis (4-12 x the clearance)
  misalignments_deg: [0, 1, 2]  # initial collet axis vs bush axis (the clearance allows 0.36 deg)
  episodes: 1
tare_s: 0.5                     # s, the classical controller zeroes the F/T sensor in free space first
steps: 4000                     # 8 s at 2 ms (a cycle takes about 6.5 s)
seed: 0
float64: false
