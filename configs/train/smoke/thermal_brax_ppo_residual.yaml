# Smoke variant of configs/train/thermal_brax_ppo_residual.yaml (tests, a few hundred steps, tiny networks).
#   diffcell train configs/train/smoke/thermal_brax_ppo_residual.yaml
name: thermal_brax_ppo_residual_smoke
env: diffcell/ThermalMonitoring-v0
env_kwargs: {scenario: random, init_noise: 0.01, max_lost_time: 2.0, episode_time: 0.5, w_collision: 5000.0}
residual: 0.2
algorithm: brax_ppo
total_timesteps: 320
num_envs: 4
seed: 0
network: {policy_hidden: [8], value_hidden: [8], distribution: normal, init_noise_std: 0.3, mean_init_scale: 0.0}
hyperparameters: {unroll_length: 5, batch_size: 8, num_minibatches: 2, num_updates_per_batch: 1, learning_rate: 0.0001,
  entropy_cost: 0.0, clipping_epsilon: 0.2, max_grad_norm: 1.0, discounting: 0.99, gae_lambda: 0.95, reward_scaling: 0.1, normalize_observations: false, num_resets_per_eval: 0,
  run_evals: false}
evaluation: {every_steps: 128, episodes: 0, seed: 1, fixed_episodes: true}
checkpoint_every_steps: 128
