# Brax PPO on diffcell/DrillingForce-v0 as a residual on the classical controller, for one GPU.
#   diffcell train configs/train/drilling_brax_ppo_residual.yaml
# The env and reward are those of the shipped SB3 policy (configs/train/drilling_sb3_ppo.yaml):
# tangential force and moments weigh 10x and 2x, the misalignment 0.1x, the command delay is drawn
# per episode (6-12 ms, as the randomised evaluation set) and the residual is 0.02 of the bounds.
# With the env's default weights and residual 0.05 the best Brax policy reached the classical
# return by settling the normal force sooner at 3x the tangential force (docs/benchmarks.md).
# The default failure penalty (10) already exceeds a whole classical episode's cost (~5 here).
name: drilling_brax_ppo_residual
env: diffcell/DrillingForce-v0
env_kwargs:
  stiffness: [5.0e+4, 2.0e+5]
  friction: [0.3, 0.8]
  force_setpoint: [50.0, 200.0]
  misalignment_deg: [0.0, 15.0]
  sensor_noise: [0.5, 0.02]
  sensor_bias: [1.0, 0.05]
  max_steps: 2000
  delay_steps: [3, 6]            # samples of 2 ms: 6-12 ms
  w_tangential: 10.0
  w_angle: 0.1
  w_moment: 2.0
residual: 0.02
algorithm: brax_ppo
total_timesteps: 1000000000     # more than a 4 min budget takes (4.4e6 steps/s on an H100)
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
  discounting: 0.999
  gae_lambda: 0.98
  reward_scaling: 1.0
  normalize_observations: false
  num_resets_per_eval: 1          # fresh randomised episodes after every evaluation
  run_evals: false                # brax's own evaluator (new episodes each time) would double the evaluation time
# fixed_episodes: the policy is scored on the classical reference's 256 episodes at every
# evaluation (brax's own evaluator, off above, draws new ones each time)
evaluation: {every_steps: 20000000, episodes: 256, seed: 12345, fixed_episodes: true}
wall_time_s: 225
