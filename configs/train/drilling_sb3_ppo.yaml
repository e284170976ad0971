# SB3 PPO on diffcell/DrillingForce-v0, residual on top of the classical force/moment controller,
# trained on the randomised scenarios of configs/eval/drilling_randomised.yaml (CPU, ~10 min).
#   diffcell train configs/train/drilling_sb3_ppo.yaml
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
residual: 0.05                  # pose correction = (classical + 0.05 a) x bounds
algorithm: sb3_ppo
total_timesteps: 2000000
num_envs: 16
seed: 0
network: {policy_hidden: [64, 64], value_hidden: [64, 64], log_std_init: -1.0}
hyperparameters:
  n_steps: 256                  # x 16 envs = 4096 samples per update
  batch_size: 512
  n_epochs: 5
  learning_rate: 3.0e-4
  gamma: 0.999                  # the success bonus comes ~1500 steps after the start
  gae_lambda: 0.98
  ent_coef: 0.0
evaluation: {every_steps: 65536, episodes: 32, seed: 12345}
checkpoint_every_steps: 65536
wall_time_s: 540
