# SB3 PPO on diffcell/DrillingForce-v0, residual on top of the classical force/moment controller,
# trained on the randomised scenarios of configs/eval/drilling_randomised.yaml (CPU, ~10 min).
#   diffcell train configs/train/drilling_sb3_ppo.yaml
# policies/drilling_sb3_ppo.zip is this run's <name>_best.zip (the best training evaluation, step
# 655 360 of 1.98 M in the 540 s budget on the shared CPU).
# The reward weights move the trade-off away from speed: with the env's defaults (w_angle 1 per
# 2 deg, w_tangential 1 per 10 N) a residual of 0.05 learned to align 2.4x sooner at the price of
# 1.7x the tangential force and 30x the skating (docs/benchmarks.md); here tangential force and
# moment weigh 10x and 2x, the misalignment 0.1x, and the residual is 0.02 of the bounds (0.05
# with these weights fell below the classical score within the run).
name: drilling_sb3_ppo
env: diffcell/DrillingForce-v0
env_kwargs:                     # DrillingConfig fields (SI); [low, high] drawn per episode
  stiffness: [5.0e+4, 2.0e+5]   # N/m: nominal 1e5, the compensators' design value
  friction: [0.3, 0.8]
  force_setpoint: [50.0, 200.0] # N
  misalignment_deg: [0.0, 15.0]
  sensor_noise: [0.5, 0.02]     # N, N·m (std)
  sensor_bias: [1.0, 0.05]      # N, N·m (max |bias| per axis)
  max_steps: 2000               # 4 s at 2 ms
  delay_steps: [3, 6]           # samples of 2 ms: 6-12 ms, as the randomised evaluation set
  w_tangential: 10.0
  w_angle: 0.1
  w_moment: 2.0
residual: 0.02                  # pose correction = (classical + 0.02 a) x bounds
algorithm: sb3_ppo
total_timesteps: 2000000
num_envs: 16
seed: 0
network: {policy_hidden: [64, 64], value_hidden: [64, 64], log_std_init: -1.0}
hyperparameters:
  n_steps: 256                  # x 16 envs = 4096 samples per update
  batch_size: 512
  n_epochs: 5
  learning_rate: 1.0e-4
  clip_range: 0.1
  gamma: 0.999                  # the success bonus comes ~1500 steps after the start
  gae_lambda: 0.98
  ent_coef: 0.0
evaluation: {every_steps: 65536, episodes: 32, seed: 12345}
checkpoint_every_steps: 65536
wall_time_s: 540
