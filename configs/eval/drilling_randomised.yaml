# Randomised drilling scenarios (>= 100 episodes) where a fixed compensator degrades: panel
# stiffness 0.5-2x the design value, friction, sensor noise and bias, the command delay drawn per
# episode from 6-12 ms (the compensators were designed for 8 ms), the source's set-points x misalignments.
# Every controller runs the same seeded episodes:
#   diffcell evaluate --env diffcell/DrillingForce-v0 --controller classical,policy:drilling_sb3_ppo \
#       --config configs/eval/drilling_randomised.yaml
env:
  tool: pointing
  stiffness: [5.0e+4, 2.0e+5]   # N/m, drawn per episode (design value 1e5)
  tangential_ratio: 0.5
  friction: [0.3, 0.8]
  foot_radius: 0.03
  sensor_noise: [0.5, 0.02]     # N, N·m (std per sample)
  sensor_bias: [1.0, 0.05]      # N, N·m (max |bias| per axis, drawn per episode)
  delay_steps: [3, 6]           # samples of 2 ms, drawn per episode: 6-12 ms (design: 8 ms)
  cut_start_s: 1.0
  feed_rate: 0.002
  cutting_thrust: 30.0
  panel_thickness: 0.004
  max_steps: 2000
grid:
  force_setpoints: [50, 100, 200]      # N
  misalignments_deg: [0, 5, 10, 15]
  episodes: 9                   # per grid point: 3 x 4 x 9 = 108 episodes
metrics:
  normal_band: 0.05
  tangential_band_N: 2.0
steps: 2000
seed: 2024
float64: false
