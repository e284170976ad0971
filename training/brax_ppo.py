"""Brax PPO (``brax.training.agents.ppo.train``) on the JAX-native batched envs.

The env is the same :class:`diffcell.training.envs.Task` SB3 trains on, behind brax's ``Env``
interface (:func:`diffcell.training.envs.brax_env`); brax's own training wrapper adds the
``vmap``, the episode limit (``Task.max_steps``) and its auto-reset (to each env's first state;
``num_resets_per_eval`` in ``hyperparameters`` draws fresh episodes between evaluations).

Run directory: ``checkpoints/latest.msgpack`` (normaliser, policy and value parameters and the
step count, written at every evaluation), ``tb/``, ``evaluations.jsonl`` (brax's evaluator:
``eval/episode_reward`` and ``eval/episode_success`` against wall time) and the policy file
``<policy name>.msgpack``. With ``evaluation.fixed_episodes`` every evaluation also scores the
policy on the classical reference's fixed episodes (``evaluator: "diffcell"`` rows of
``evaluations.jsonl``; brax's own evaluator draws new episodes each time) and the best of those
is kept as ``<policy name>_best.msgpack``. ``resume=True`` restarts from the checkpoint's parameters, observation
normaliser and optimiser state (Adam's moments and step count, :class:`_OptimizerState`) for the
remaining steps; the environments and brax's sampling start a fresh key stream (``seed +
steps done``: brax derives both from ``seed`` inside ``train``), so a resumed run is not
bit-identical to an uninterrupted one. ``wall_time_s`` stops training at the first evaluation
past the budget, keeping the parameters of that evaluation.
"""

from __future__ import annotations

import functools
import json
import math
import sys
import time
from pathlib import Path
from typing import Callable

import jax
import numpy as np

from diffcell.training.config import TrainConfig
from diffcell.training.envs import brax_env, make_task
from diffcell.training.runlog import Evaluator, TrainLog

__all__ = ["train_brax", "network_meta"]


def jax_compat() -> None:
    """brax 0.14.2 calls ``jax.device_put_replicated``, removed from JAX's public API in 0.10.
    Install it again when missing, as a copy per device made by a ``pmap`` over brax's axis name
    (``'i'``): its arrays then carry the sharding of brax's own ``pmap`` outputs, so brax's
    training epoch compiles once (JAX's internal ``device_put_replicated`` names its mesh axis
    differently, and the epoch compiled a second time on its second call: 15 s of the CPU smoke
    run, the same again on the GPU)."""
    try:
        jax.device_put_replicated  # noqa: B018
        return
    except AttributeError:
        pass
    import jax.numpy as jnp

    def fn(x, devices):
        stacked = jax.tree_util.tree_map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)
        return jax.pmap(lambda t: t, axis_name=_PMAP_AXIS, devices=list(devices))(stacked)

    jax.device_put_replicated = fn


_PMAP_AXIS = "i"  # brax.training.agents.ppo.train._PMAP_AXIS_NAME


class _OptimizerState:
    """Save and restore the optimiser state around brax 0.14.2's ``ppo.train``, which has no
    argument for it (``restore_params`` / ``restore_checkpoint_path`` replace the parameters and
    the normaliser of a freshly initialised ``TrainingState``) and passes no ``TrainingState`` to
    its callbacks.

    * restore: while active, the *first* ``TrainingState`` that ``train`` builds (its
      initialisation; later ones are traced inside the update step) gets the saved optimiser
      state, checked against the fresh one's structure and shapes;
    * save: :meth:`capture`, called from ``policy_params_fn``, reads ``train``'s local
      ``training_state`` from the caller's frame (CPython) and returns its optimiser state (first
      device's copy) as a state dict; ``None`` where that is not available.
    """

    def __init__(self, module, saved: dict | None):
        self.module, self.saved, self.restored, self._first = module, saved, False, True

    def __enter__(self):
        self._orig = self.module.TrainingState
        orig = self._orig

        def factory(*args, **kwargs):
            state = orig(*args, **kwargs)
            if self._first:
                self._first = False
                if self.saved is not None:
                    state = state.replace(optimizer_state=self._restore(state.optimizer_state))
                    self.restored = True
            return state

        self.module.TrainingState = factory
        return self

    def __exit__(self, *exc):
        self.module.TrainingState = self._orig
        return False

    def _restore(self, template):
        from flax import serialization

        fresh = jax.tree_util.tree_leaves(template)
        state = serialization.from_state_dict(template, self.saved)
        got = jax.tree_util.tree_leaves(state)
        if len(got) != len(fresh) or any(np.shape(a) != np.shape(b) for a, b in zip(got, fresh)):
            raise ValueError("the checkpoint's optimiser state does not fit this network (sizes changed?)")
        return jax.tree_util.tree_map(lambda a, b: jax.numpy.asarray(a, dtype=np.asarray(b).dtype), state, template)

    @staticmethod
    def capture() -> dict | None:
        from flax import serialization

        frame = sys._getframe(2)  # capture() <- policy_params_fn <- ppo.train
        ts = frame.f_locals.get("training_state") if frame is not None else None
        if ts is None or not hasattr(ts, "optimizer_state"):
            return None
        return serialization.to_state_dict(jax.device_get(jax.tree_util.tree_map(lambda x: x[0], ts.optimizer_state)))


class _Budget(Exception):
    """Raised from brax's progress callback when the wall-time budget is spent."""


def network_meta(cfg: TrainConfig) -> dict:
    """The network config a policy file records (rebuilt by :func:`diffcell.training.policies.brax_networks`)."""
    meta = {"policy_hidden_layer_sizes": list(cfg.network.policy_hidden),
            "value_hidden_layer_sizes": list(cfg.network.value_hidden),
            "activation": cfg.network.activation or "swish",
            "normalize_observations": bool(cfg.hyperparameters.get("normalize_observations", True))}
    if cfg.network.distribution is not None:
        meta.update(distribution=cfg.network.distribution, init_noise_std=cfg.network.init_noise_std,
                    mean_init_scale=cfg.network.mean_init_scale)
    return meta


def _to_float(v):
    try:
        return float(np.asarray(v))
    except (TypeError, ValueError):
        return None


def train_brax(cfg: TrainConfig, run_dir: Path, resume: bool = False,
               progress: Callable[[str, int, int], None] | None = None,
               echo: Callable[[str], None] | None = None) -> dict:
    """Train (or continue) one Brax PPO run; returns the summary. Runs in float32 whatever
    ``jax_enable_x64`` says (brax's wrappers mix default-dtype counters into float32 carries)."""
    import contextlib

    ctx = jax.enable_x64(False) if hasattr(jax, "enable_x64") else contextlib.nullcontext()
    with ctx:
        return _train_brax(cfg, run_dir, resume, progress, echo)


def _train_brax(cfg, run_dir, resume, progress, echo) -> dict:
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo
    from flax import serialization

    from diffcell.training.policies import (brax_network_kwargs, brax_networks, brax_templates, read_brax_blob,
                                            save_brax)

    jax_compat()
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    task = make_task(cfg.env, cfg.env_kwargs, cfg.residual)
    env = brax_env(task)
    net = network_meta(cfg)
    meta = {"env_id": cfg.env, "env_kwargs": cfg.env_kwargs, "residual_scale": cfg.residual, "algorithm": cfg.algorithm,
            "obs_size": task.obs_size, "action_size": task.action_size, "seed": cfg.seed, "config_name": cfg.name,
            "network": net}
    ckpt = run_dir / "checkpoints" / "latest.msgpack"
    log = TrainLog(run_dir, echo)
    done_steps, restore, saved_opt = 0, None, None
    if resume:
        if not ckpt.is_file():
            raise FileNotFoundError(f"{run_dir}: no checkpoint to resume from (checkpoints/latest.msgpack)")
        blob = read_brax_blob(ckpt)
        _, norm_t, pol_t, val_t = brax_templates(blob["meta"])
        restore = (serialization.from_state_dict(norm_t, blob["normalizer"]),
                   serialization.from_state_dict(pol_t, blob["policy"]),
                   serialization.from_state_dict(val_t, blob["value"]))
        done_steps = int(blob["meta"]["steps"])
        saved_opt = blob.get("optimizer")
        if saved_opt is None:
            echo and echo("the checkpoint has no optimiser state (an older run): the optimiser starts afresh")
        log.wall_offset = float(blob["meta"].get("wall_s", 0.0))
        echo and echo(f"resuming from step {done_steps} ({ckpt})")
    remaining = cfg.total_timesteps - done_steps
    hyper = dict(cfg.hyperparameters)
    hyper.setdefault("normalize_observations", True)
    factory = functools.partial(ppo_networks.make_ppo_networks, **brax_network_kwargs(net))
    num_evals = max(2, math.ceil(remaining / cfg.evaluation.every_steps) + 1)
    latest: dict = {}
    history: list[dict] = []

    def save_checkpoint(step, params):
        from diffcell.runs import atomic_write_bytes

        blob = {"meta": json.dumps({**meta, "kind": "brax_ppo", "steps": int(step), "wall_s": log.wall()}),
                "normalizer": serialization.to_state_dict(jax.device_get(params[0])),
                "policy": serialization.to_state_dict(jax.device_get(params[1])),
                "value": serialization.to_state_dict(jax.device_get(params[2]))}
        if latest.get("optimizer") is not None:
            blob["optimizer"] = latest["optimizer"]
        atomic_write_bytes(ckpt, serialization.msgpack_serialize(blob))

    fixed: dict = {}  # the deterministic actor, built once (one compiled evaluation program)
    best: dict = {}

    def policy_params_fn(step, make_policy, params):
        step = done_steps + int(step)
        latest.update(step=step, params=params, optimizer=_OptimizerState.capture())
        save_checkpoint(step, params)
        if fixed:
            res = evaluator(fixed["apply"], (params[0], params[1]))
            fixed["last"] = (step, res)
            history.append(log.evaluation(step, res, evaluator="diffcell"))
            if res["return_mean"] > best.get("return_mean", -np.inf):  # the best policy on the fixed episodes
                best.update(res, step=step)
                save_brax(params, run_dir / f"{cfg.stem}_best.msgpack", {**meta, "steps": step})

    t_start = time.perf_counter()
    first_eval: dict = {}
    rates: list[float] = []  # brax's training steps/s after each epoch

    def progress_fn(step, metrics):
        step = done_steps + int(step)
        if not first_eval:
            first_eval["wall_s"] = time.perf_counter() - t_start
        sps = _to_float(metrics.get("training/sps"))
        if sps:
            rates.append(sps)
        if "eval/episode_reward" in metrics:  # brax's evaluator ran (hyperparameters.run_evals, default true)
            res = {"return_mean": _to_float(metrics.get("eval/episode_reward")),
                   "return_std": _to_float(metrics.get("eval/episode_reward_std")),
                   "success_rate": _to_float(metrics.get("eval/episode_success")),
                   "length_mean": _to_float(metrics.get("eval/avg_episode_length"))}
            history.append(log.evaluation(step, {k: (v if v is not None else float("nan")) for k, v in res.items()},
                                          training_sps=sps))
        # run_evals false (the fixed-episode configs: brax's own 256-episode rollout at every
        # evaluation would double the evaluation time and score new episodes): training metrics only
        log.scalars(step, {k: _to_float(v) for k, v in metrics.items() if _to_float(v) is not None})
        progress and progress("train", min(step, cfg.total_timesteps), cfg.total_timesteps)
        # Not at brax's initial evaluation: it comes before the first policy_params_fn (no
        # parameters to save yet), so the run always trains at least one evaluation interval.
        if (cfg.wall_time_s is not None and log.wall() >= cfg.wall_time_s and done_steps < step < cfg.total_timesteps
                and "params" in latest):
            echo and echo(f"wall-time budget {cfg.wall_time_s:g} s reached at step {step}: stopping")
            raise _Budget

    from diffcell.training.sb3 import _classical_reference

    evaluator = Evaluator(task, max(cfg.evaluation.episodes, 1), cfg.evaluation.seed)
    if cfg.evaluation.fixed_episodes and cfg.evaluation.episodes > 0:
        # One compiled evaluation program for the classical reference, every evaluation and the
        # final one: the deterministic actor with zeroed policy parameters acts 0 (both heads:
        # tanh(0), a zero mean), i.e. exactly the classical controller of the residual task.
        infer = ppo_networks.make_inference_fn(brax_networks(meta))
        key = jax.random.PRNGKey(0)
        fixed["apply"] = lambda p, obs: infer(p, deterministic=True)(obs, key)[0]
    if fixed and cfg.residual is not None and cfg.evaluation.classical_reference:
        _, norm_t, pol_t, _ = brax_templates(meta)
        classical = evaluator(fixed["apply"], (norm_t, jax.tree_util.tree_map(jax.numpy.zeros_like, pol_t)))
        log.scalars(0, classical, "classical/")
        echo and echo(f"classical controller on the evaluation episodes: return {classical['return_mean']:.3f}, "
                      f"success {classical['success_rate']:.2f}")
    else:
        classical = _classical_reference(cfg, evaluator, log, echo)
    t_learn = time.perf_counter()
    stopped = False
    hook = _OptimizerState(ppo, saved_opt)
    if remaining > 0:
        try:
            with hook:
                _, params, _ = ppo.train(
                environment=env, num_timesteps=remaining, num_envs=cfg.num_envs, episode_length=task.max_steps,
                    seed=cfg.seed + done_steps, network_factory=factory, progress_fn=progress_fn,
                    policy_params_fn=policy_params_fn, num_evals=num_evals,
                    num_eval_envs=max(cfg.evaluation.episodes, 1), deterministic_eval=True, restore_params=restore,
                    **hyper)
            steps = done_steps + remaining
            latest.update(step=max(steps, latest.get("step", 0)), params=params)
            save_checkpoint(latest["step"], params)
        except _Budget:
            stopped = True
    elif restore is not None:
        latest.update(step=done_steps, params=restore)
    learn_s = time.perf_counter() - t_learn
    params = latest["params"]
    policy_path = save_brax(params, run_dir / f"{cfg.stem}.msgpack", {**meta, "steps": int(latest["step"])})
    from diffcell.training.policies import load_policy

    pol = load_policy(str(policy_path))
    final = None
    if fixed.get("last") and fixed["last"][0] == latest["step"]:
        final = fixed["last"][1]  # these parameters were scored on the same episodes already
    elif cfg.evaluation.episodes > 0:
        final = evaluator(pol.apply, pol.params)
        log.evaluation(latest["step"], final, evaluator="diffcell")
    log.close()
    return {"algorithm": cfg.algorithm, "env": cfg.env, "steps": int(latest["step"]), "wall_s": log.wall(),
            "learn_s_this_session": learn_s, "first_eval_wall_s": first_eval.get("wall_s"),
            "steps_per_s_this_session": (latest["step"] - done_steps) / max(learn_s, 1e-9),
            "training_sps_brax": rates[-1] if rates else None, "stopped_by_wall_time": stopped,
            "optimizer_restored": hook.restored,
            "final_evaluation": final, "best_evaluation": dict(best) or None,
            "best_policy": str(run_dir / f"{cfg.stem}_best.msgpack") if best else None,
            "classical": classical, "policy": str(policy_path), "evaluations": history}
