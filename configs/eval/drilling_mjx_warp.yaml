# The source's drilling scenario grid (SPEC §1.4) on the MJX physics run by MJX-Warp (docs/drilling.md;
# needs warp-lang: pip install "diffcell[warp]"): one hole, no jig.
# diffcell evaluate --env diffcell/DrillingForce-v0 --controller classical --config configs/eval/drilling_mjx_warp.yaml
env:
  tool: pointing
  stiffness: [1.0e+5, 1.0e+5]   # N/m, panel + local support (assumed)
  tangential_ratio: 0.5         # K_t / K (assumed)
  friction: [0.5, 0.5]          # pressure foot on the skin (assumed)
  foot_radius: 0.03             # m, pressure foot (assumed)
  delay_steps: 4                # 8 ms at 2 ms (SPEC §1.4)
  cut_start_s: 1.0              # spindle feed starts (assumed)
  feed_rate: 0.002              # m/s, drill feed inside the end-effector (assumed)
  cutting_thrust: 30.0          # N, cutting thrust on the robot while drilling (assumed)
  panel_thickness: 0.004        # m (assumed)
  max_steps: 2000
  physics: mjx                  # the MJX scene (diffcell.mjcf.cell) instead of the reduced plant
  mjx_impl: warp                # MJX-Warp: MuJoCo Warp kernels behind mjx.step (NVIDIA GPUs; also the CPU)
grid:
  force_setpoints: [50, 100, 200]      # N
  misalignments_deg: [0, 5, 10, 15]
  episodes: 1
metrics:
  normal_band: 0.05             # normal force settled within 5 % of f_d
  tangential_band_N: 2.0        # tangential force settled below 2 N
steps: 2000                     # 4 s at 2 ms
seed: 0
float64: false
