# Brax PPO on diffcell/ThermalMonitoring-v0 as a residual on the classical law, for one GPU.
#   diffcell train configs/train/thermal_brax_ppo_residual.yaml
name: thermal_brax_ppo_residual
env: diffcell/ThermalMonitoring-v0
env_kwargs:
  scenario: random
  init_noise: 0.01
  max_lost_time: 100.0           # s: no termination for a lost view (ending early must not pay)
  w_collision: 5000.0             # > the cost of a whole 20 s episode (~2.5 per step)
residual: 0.2
algorithm: brax_ppo
total_timesteps: 200000000
num_envs: 2048
seed: 0
# The policy head starts at the classical controller: a Gaussian (no tanh) with its mean layer
# initialised at zero and a small, state-independent std (brax's default tanh-Gaussian head has
# std ~0.7 out of a random last layer: exploration noise of 0.7 x the residual range at every
# sample). Observations are not normalised: the task's fixed scaling already makes them O(1),
# and brax's running normaliser, updated before each SGD step, rescaled near-constant inputs
# (std 0.003-0.01) 100-300x and changed the policy's actions with no gradient step
# (docs/training.md, "Brax residual PPO").
network: {policy_hidden: [64, 64, 64], value_hidden: [128, 128, 128], distribution: normal, init_noise_std: 0.3,
  mean_init_scale: 0.0}
hyperparameters:
  unroll_length: 20
  batch_size: 1024
  num_minibatches: 16
  num_updates_per_batch: 4
  learning_rate: 1.0e-4
  entropy_cost: 0.0                # a Gaussian's entropy bonus only widens the noise
  clipping_epsilon: 0.2
  max_grad_norm: 1.0
  discounting: 0.99
  gae_lambda: 0.95
  reward_scaling: 0.1
  normalize_observations: false
  num_resets_per_eval: 1
  run_evals: false                # brax's own evaluator (new episodes each time) would double the evaluation time
# fixed_episodes: the policy is scored on the classical reference's 256 episodes at every
# evaluation (brax's own evaluator, off above, draws new ones each time)
evaluation: {every_steps: 10000000, episodes: 256, seed: 12345, fixed_episodes: true}
wall_time_s: 225
