# Randomised jig-drilling scenarios (>= 100 episodes) on the training distribution of
# configs/train/jig_sb3_ppo.yaml (pointing tool): panel stiffness 0.5-2x the design value,
# F/T noise and bias, thrust set-points x lateral offsets x misalignments x 4 episodes.
# Every controller runs the same seeded episodes:
#   diffcell evaluate --env diffcell/JigInsertion-v0 --controller classical,classical_untared,policy:jig_sb3_ppo \
#       --config configs/eval/jig_randomised.yaml
env:
  tool: pointing
  stiffness: [5.0e+4, 2.0e+5]   # N/m, drawn per episode (design value 1e5)
  friction: [0.3, 0.8]          # (the bush is frictionless; kept equal to the training config)
  sensor_noise: [0.5, 0.02]     # N, N·m (std per sample)
  sensor_bias: [1.0, 0.05]      # N, N·m (max |bias| per axis, drawn per episode)
  delay_steps: 4
  max_steps: 5000
grid:
  force_setpoints: [50, 100, 200]
  offsets_mm: [0.2, 0.4, 0.6]
  misalignments_deg: [0, 1, 2]
  episodes: 4                   # 3 x 3 x 3 x 4 = 108 episodes
tare_s: 0.5
steps: 4000
seed: 2024
float64: false
