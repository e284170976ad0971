# Brax PPO on diffcell/JigInsertion-v0 as a residual on the classical controller (the jig's
# force/moment scheme behind its free-space sensor tare, diffcell.control.jig.JigController), for one GPU.
#   diffcell train configs/train/jig_brax_ppo_residual.yaml
# The env is that of the SB3 residual (configs/train/jig_sb3_ppo.yaml, residual 0.05 of the pose
# correction bounds); the policy head, optimiser and fixed-episode scoring are those of
# drilling_brax_ppo_residual.yaml (the policy starts at the classical controller; docs/benchmarks.md).
name: jig_brax_ppo_residual
env: diffcell/JigInsertion-v0
env_kwargs:
  stiffness: [5.0e+4, 2.0e+5]
  friction: [0.3, 0.8]
  force_setpoint: [50.0, 200.0]
  misalignment_deg: [0.0, 2.0]   # deg (JigConfig default)
  sensor_noise: [0.5, 0.02]
  sensor_bias: [1.0, 0.05]
  max_steps: 5000                # 10 s: insertion, drilling, extraction
residual: 0.05
algorithm: brax_ppo
total_timesteps: 1000000000      # more than a few minutes' budget takes
num_envs: 2048
seed: 0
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
# fixed_episodes: the policy is scored on the classical reference's 256 episodes at every evaluation
evaluation: {every_steps: 20000000, episodes: 256, seed: 12345, fixed_episodes: true}
wall_time_s: 225
