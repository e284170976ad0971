"""``diffcell train CONFIG``: the training config (strict pydantic, as every diffcell config).

One file fixes a run: environment id and settings, residual scale, algorithm, steps, number of
parallel environments, seed, network, algorithm hyper-parameters (checked against the
algorithm's own signature, so a typo is an error naming the valid keys), evaluation and
checkpoint cadence, and an optional wall-time budget.
"""

from __future__ import annotations

import inspect
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from diffcell.config import Seed, StrictModel, checked_parameter

__all__ = ["TrainConfig", "NetworkSection", "EvaluationSection", "ALGORITHMS"]

ALGORITHMS = ("sb3_ppo", "sb3_sac", "brax_ppo")
EnvId = Literal["diffcell/DrillingForce-v0", "diffcell/JigInsertion-v0", "diffcell/ThermalMonitoring-v0"]
PositiveInt = Annotated[int, Field(gt=0)]

# Arguments the driver sets itself (not hyper-parameters).
_RESERVED = {
    "sb3": {"self", "policy", "env", "seed", "verbose", "tensorboard_log", "policy_kwargs", "device", "_init_setup_model",
            "stats_window_size", "supported_action_spaces"},
    "brax_ppo": {"environment", "num_timesteps", "num_envs", "episode_length", "seed", "network_factory",
                 "progress_fn", "policy_params_fn", "num_evals", "num_eval_envs", "eval_env", "deterministic_eval",
                 "save_checkpoint_path", "restore_checkpoint_path", "restore_params", "wrap_env_fn",
                 "randomization_fn", "vision", "augment_pixels", "wrap_env", "max_devices_per_host"},
}


class NetworkSection(StrictModel):
    """Actor (and critic) hidden layers. SB3: ``net_arch`` for both (PPO ``tanh``, SAC ``relu``
    are SB3's defaults); Brax: policy and value networks (``swish`` is brax's default)."""

    policy_hidden: list[PositiveInt] = Field(default_factory=lambda: [64, 64], min_length=1)
    value_hidden: list[PositiveInt] = Field(default_factory=lambda: [64, 64], min_length=1)
    activation: Literal["tanh", "relu", "elu", "silu", "swish"] | None = Field(
        None, description="null: the algorithm's default (PPO tanh, SAC relu, Brax swish)")
    log_std_init: float | None = Field(None, description="SB3: initial log std of the Gaussian policy")
    # Brax policy head (brax's make_ppo_networks). Its default, a tanh-squashed Gaussian whose
    # mean and std both come out of a randomly initialised last layer, starts a residual policy
    # with a mean of order 1 (the whole residual range) and std ~0.7: the deterministic return
    # falls below the classical controller's with the first evaluation. ``distribution: normal``
    # with ``mean_init_scale`` ~0 and a small ``init_noise_std`` starts it at the classical
    # controller with a small exploration noise (docs/training.md).
    distribution: Literal["tanh_normal", "normal"] | None = Field(
        None, description="Brax: action distribution (null: brax's default tanh_normal)")
    init_noise_std: Annotated[float, Field(gt=0)] | None = Field(
        None, description="Brax, distribution normal: initial std of the Gaussian (state-independent)")
    mean_init_scale: Annotated[float, Field(ge=0)] | None = Field(
        None, description="Brax, distribution normal: variance scale of the mean layer's initial kernel "
        "(lecun-uniform x scale; 0: zeros, the policy starts at mean 0)")

    @model_validator(mode="after")
    def _brax_head(self):
        if self.distribution != "normal" and (self.init_noise_std is not None or self.mean_init_scale is not None):
            raise ValueError("network: init_noise_std and mean_init_scale apply to distribution: normal only")
        return self


class EvaluationSection(StrictModel):
    """Periodic deterministic evaluation on a fixed, seeded set of episodes."""

    every_steps: PositiveInt = Field(20000, description="environment steps between evaluations")
    episodes: Annotated[int, Field(ge=0)] = Field(16, description="0: no diffcell evaluation (Brax still runs "
                                                  "its own unless hyperparameters.run_evals is false)")
    seed: Seed = Field(12345, description="seed of the evaluation episodes (the same set every time)")
    classical_reference: bool = Field(True, description="also score the classical controller on the same episodes")
    fixed_episodes: bool = Field(False, description="Brax: also score the policy on these fixed, seeded episodes "
                                 "(the classical reference's) at every brax evaluation; brax's own evaluator draws "
                                 "new episodes each time, too noisy to compare with the classical score")


# The ranges in which the learners' hyperparameters mean something (their types come from
# the learners' own signatures): a discount or GAE lambda outside [0, 1], a step size <= 0 or a
# count below 1 trains to NaNs or fails deep inside.
_HYPERPARAMETER_BOUNDS = {
    **{n: (0.0, 1.0) for n in ("gamma", "gae_lambda", "discounting", "tau", "reward_scaling_clip")},
    **{n: (1e-12, None) for n in ("learning_rate", "clip_range", "clipping_epsilon")},
    **{n: (0.0, None) for n in ("vf_coef", "max_grad_norm", "entropy_cost", "reward_scaling")},
    **{n: (1, None) for n in ("n_steps", "batch_size", "n_epochs", "buffer_size", "train_freq",
                              "gradient_steps", "num_minibatches", "unroll_length",
                              "num_updates_per_batch", "episode_length", "num_evals")},
}


class TrainConfig(StrictModel):
    """``diffcell train``: one learner on one registered environment."""

    name: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")] = "train"
    env: EnvId
    env_kwargs: dict[str, Any] = Field(default_factory=dict, description="settings of the env (gymnasium.make kwargs)")
    residual: Annotated[float, Field(gt=0, le=1)] | None = Field(
        None, description="residual scale on top of the classical controller; null: the policy acts alone")
    algorithm: Literal["sb3_ppo", "sb3_sac", "brax_ppo"]
    total_timesteps: PositiveInt
    num_envs: PositiveInt = 8
    seed: Seed = 0
    network: NetworkSection = NetworkSection()
    hyperparameters: dict[str, Any] = Field(default_factory=dict,
                                            description="keyword arguments of SB3 PPO/SAC or brax ppo.train")
    evaluation: EvaluationSection = EvaluationSection()
    checkpoint_every_steps: PositiveInt = Field(50000, description="SB3: steps between checkpoints (Brax: every evaluation)")
    wall_time_s: Annotated[float, Field(gt=0)] | None = Field(None, description="stop (and save) after this wall time")
    policy_name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")] | None = Field(
        None, description="file stem of the trained policy (default: the config name)")
    float64: bool = False

    @model_validator(mode="after")
    def _hyperparameters(self):
        if self.algorithm == "brax_ppo":
            from brax.training.agents.ppo import train as ppo

            params = inspect.signature(ppo.train).parameters
            reserved = _RESERVED["brax_ppo"]
        else:
            from stable_baselines3 import PPO, SAC

            params = inspect.signature((PPO if self.algorithm == "sb3_ppo" else SAC).__init__).parameters
            reserved = _RESERVED["sb3"]
        valid = sorted(n for n in params if n not in reserved)
        taken = sorted(set(self.hyperparameters) & reserved)
        if taken:
            raise ValueError(f"hyperparameters: {taken} are set by diffcell train (use the config's own keys: "
                             "seed, num_envs, total_timesteps, network, evaluation)")
        unknown = sorted(set(self.hyperparameters) - set(valid))
        if unknown:
            raise ValueError(f"hyperparameters: unknown key(s) {unknown} for {self.algorithm}; valid: {valid}")
        for name, value in list(self.hyperparameters.items()):
            self.hyperparameters[name] = checked_parameter(
                f"hyperparameters.{name}", params[name], value, bounds=_HYPERPARAMETER_BOUNDS.get(name))
        if self.algorithm == "brax_ppo":
            h = self.hyperparameters
            batch, minibatches = h.get("batch_size", 32), h.get("num_minibatches", 16)
            if (batch * minibatches) % self.num_envs:
                raise ValueError(f"brax_ppo: batch_size x num_minibatches ({batch} x {minibatches}) must be a "
                                 f"multiple of num_envs ({self.num_envs})")
        if self.algorithm == "sb3_ppo":
            n_steps, batch = self.hyperparameters.get("n_steps", 2048), self.hyperparameters.get("batch_size", 64)
            if (n_steps * self.num_envs) % batch:
                raise ValueError(f"sb3_ppo: n_steps x num_envs ({n_steps} x {self.num_envs}) must be a multiple "
                                 f"of batch_size ({batch})")
        return self

    @property
    def stem(self) -> str:
        return self.policy_name or self.name
