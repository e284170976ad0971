# Smoke variant of configs/train/drilling_brax_ppo_residual.yaml (tests, a few hundred steps, tiny networks).
#   diffcell train configs/train/smoke/drilling_brax_ppo_residual.yaml
name: drilling_brax_ppo_residual_smoke
env: diffcell/DrillingForce-v0
env_kwargs:
  stiffness: [50000.0, 200000.0]
  friction: [0.3, 0.8]
  force_setpoint: [50.0, 200.0]
  misalignment_deg: [0.0, 15.0]
  sensor_noise: [0.5, 0.02]
  sensor_bias: [1.0, 0.05]
  max_steps: 60
  delay_steps: [3, 6]
  w_tangential: 10.0
  w_angle: 0.1
  w_moment: 2.0
residual: 0.02
algorithm: brax_ppo
total_timesteps: 320
num_envs: 4
seed: 0
network: {policy_hidden: [8], value_hidden: [8], distribution: normal, init_noise_std: 0.3, mean_init_scale: 0.0}
hyperparameters: {unroll_length: 5, batch_size: 8, num_minibatches: 2, num_updates_per_batch: 1, learning_rate: 0.0001,
  entropy_cost: 0.0, clipping_epsilon: 0.2, max_grad_norm: 1.0, discounting: 0.999, gae_lambda: 0.98, reward_scaling: 1.0, normalize_observations: false,
  num_resets_per_eval: 0, run_evals: false}
evaluation: {every_steps: 128, episodes: 0, seed: 1, fixed_episodes: true}
checkpoint_every_steps: 128
