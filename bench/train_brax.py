"""Brax PPO on the GPU against SB3 PPO on the CPU, same env definitions (BENCHMARKS.md).

For each training config (default: ``configs/train/{drilling,thermal}_brax_ppo.yaml`` -- the
policy alone -- and their ``*_residual.yaml`` variants; ``--with-jig`` adds ``jig_brax_ppo.yaml``)
it trains Brax PPO within a fixed wall budget (``--budget-s`` each, compiles included;
``--total-budget-s`` bounds the whole run), records environment steps per second, the evaluation score against wall time and the time
to reach the classical controller's score on the same evaluation episodes, and writes to
``--out``:

* ``train_brax.json`` -- one row per env, rewritten after every evaluation (a timeout loses
  nothing);
* ``<config name>.msgpack`` -- the trained policy (``diffcell evaluate --controller FILE``).

``--sb3`` measures SB3 PPO steps/s instead (CPU; the same env settings, no residual, the
``sb3_ppo`` smoke network sizes scaled up to 64 x 64) into ``sb3_ppo_cpu.json``.

    python -u bench/train_brax.py --out /tmp/out                      # one H100, ~7.5 min
    python -u bench/train_brax.py --out /tmp/out --quick              # CPU check, smoke configs
    python -u bench/train_brax.py --out /tmp/out --budget-s 210 --total-budget-s 450 \
        --configs drilling_brax_ppo_residual,thermal_brax_ppo_residual  # residuals only, one H100, ~8 min

The residual configs score the policy on the classical reference's fixed episodes at every
evaluation (``evaluation.fixed_episodes``); ``wall_s_to_classical_score`` is then the first such
evaluation after step 0 at or above the classical score (the policy starts at the classical
controller), ``best_evaluation`` the best one (its policy: ``<config>_best.msgpack``).
    python -u bench/train_brax.py --out bench/results --sb3 --steps 20000   # SB3 on the CPU
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def _map_root_packages() -> None:
    """A source checkout on PYTHONPATH, not installed: map the repository's envs/ and training/
    folders to diffcell.envs and diffcell.training as pyproject.toml's package-dir does."""
    import importlib.util

    for name, folder in (("diffcell.envs", "envs"), ("diffcell.training", "training")):
        try:
            importlib.import_module(name)
            continue
        except ModuleNotFoundError:
            pass
        spec = importlib.util.spec_from_file_location(name, REPO / folder / "__init__.py",
                                                      submodule_search_locations=[str(REPO / folder)])
        sys.modules[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules[name])


import importlib  # noqa: E402

_map_root_packages()


def _write(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=float) + "\n")
    tmp.replace(path)


def _device() -> str:
    import jax

    d = jax.devices()[0]
    return f"{d.platform}:{d.device_kind}"


def run_brax(args) -> None:
    from diffcell.config import load_config
    from diffcell.training.brax_ppo import train_brax
    from diffcell.training.config import TrainConfig

    names = (["drilling_brax_ppo", "drilling_brax_ppo_residual", "thermal_brax_ppo", "thermal_brax_ppo_residual"]
             + (["jig_brax_ppo"] if args.with_jig else []))
    if args.configs:
        names = args.configs.split(",")
    folder = REPO / "configs" / "train" / ("smoke" if args.quick else "")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {"device": _device(), "command": " ".join(sys.argv), "budget_s": args.budget_s, "rows": []}
    t_all = time.perf_counter()
    for name in names:
        left = args.total_budget_s - (time.perf_counter() - t_all)
        if left < 30:
            print(f"total budget spent: skipping {name}", flush=True)
            break
        overrides = [f"wall_time_s={min(args.budget_s, left - 15)}"]
        if args.every_steps:
            overrides.append(f"evaluation.every_steps={args.every_steps}")
        if args.quick:  # the smoke configs skip evaluations; the check runs every part of the GPU path
            overrides += ["evaluation.episodes=2", "hyperparameters.run_evals=true"]
        cfg = load_config(folder / f"{name}.yaml", TrainConfig, overrides)
        row = {"config": name, "env": cfg.env, "residual": cfg.residual, "num_envs": cfg.num_envs,
               "status": "running", "curve": []}
        result["rows"].append(row)
        _write(out / "train_brax.json", result)
        run_dir = Path(tempfile.mkdtemp(prefix=f"{name}-"))
        t0 = time.perf_counter()

        def echo(line, row=row, run_dir=run_dir, t0=t0):
            print(f"[{name} {time.perf_counter() - t0:6.1f} s] {line}", flush=True)
            evals = run_dir / "evaluations.jsonl"
            if evals.is_file():
                row["curve"] = [json.loads(x) for x in evals.read_text().splitlines() if x.strip()]
                _write(out / "train_brax.json", result)

        try:
            summary = train_brax(cfg, run_dir, echo=echo)
        except Exception as exc:  # keep the other envs' numbers
            row.update(status=f"failed: {type(exc).__name__}: {exc}")
            _write(out / "train_brax.json", result)
            print(row["status"], flush=True)
            continue
        classical = summary["classical"]["return_mean"] if summary["classical"] else float("nan")
        curve = summary["evaluations"]
        # Time to the classical score: on the classical reference's own episodes where the config
        # scores them at every evaluation (evaluation.fixed_episodes), after training started (a
        # residual policy starts at the classical controller); else brax's evaluations (new
        # random episodes each time: noisy).
        same = [h for h in curve if h.get("evaluator") == "diffcell"]
        scored = [h for h in (same or curve) if h["return_mean"] is not None and np.isfinite(h["return_mean"])]
        reached = [h for h in scored if h["step"] > 0 and h["return_mean"] >= classical]
        best = max(scored, key=lambda h: h["return_mean"]) if scored else None
        row.update(score_episodes="fixed (the classical reference's)" if same else "brax's (new each evaluation)",
                   best_evaluation=best)
        row.update(status="done", steps=summary["steps"], wall_s=summary["wall_s"],
                   steps_per_s=summary["steps_per_s_this_session"], training_sps_brax=summary["training_sps_brax"],
                   first_eval_wall_s=summary["first_eval_wall_s"], classical=summary["classical"],
                   final_evaluation=summary["final_evaluation"], curve=curve,
                   wall_s_to_classical_score=reached[0]["wall_s"] if reached else None,
                   steps_to_classical_score=reached[0]["step"] if reached else None,
                   stopped_by_wall_time=summary["stopped_by_wall_time"])
        shutil.copy(summary["policy"], out / f"{name}.msgpack")
        if summary.get("best_policy"):  # the best on the fixed episodes (evaluation.fixed_episodes)
            shutil.copy(summary["best_policy"], out / f"{name}_best.msgpack")
        _write(out / "train_brax.json", result)
        shutil.rmtree(run_dir, ignore_errors=True)
        final = row["final_evaluation"]["return_mean"] if row["final_evaluation"] else float("nan")
        print(f"{name}: {row['steps']} steps in {row['wall_s']:.1f} s ({row['steps_per_s']:.0f} steps/s), final "
              f"return {final:.3f} vs classical {classical:.3f}", flush=True)
    result["total_s"] = time.perf_counter() - t_all
    _write(out / "train_brax.json", result)


def run_sb3(args) -> None:
    """SB3 PPO steps/s on the CPU: learn() time of ``--steps`` after a warm-up update."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from diffcell.config import load_config
    from diffcell.training.config import TrainConfig
    from diffcell.training.envs import JaxVecEnv, make_task

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = (args.configs or "drilling_brax_ppo,thermal_brax_ppo").split(",")
    result = {"device": "cpu (torch) + " + _device() + " (env)", "command": " ".join(sys.argv), "rows": []}
    for name in names:
        cfg = load_config(REPO / "configs" / "train" / f"{name}.yaml", TrainConfig)
        task = make_task(cfg.env, cfg.env_kwargs, cfg.residual)
        for num_envs in (int(n) for n in args.sb3_envs.split(",")):
            venv = VecMonitor(JaxVecEnv(task, num_envs, seed=0))
            n_steps = max(64, 2048 // num_envs)
            model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=64, n_epochs=10, seed=0, device="cpu",
                        policy_kwargs={"net_arch": [64, 64]}, verbose=0)
            t0 = time.perf_counter()
            model.learn(n_steps * num_envs)  # warm-up: compiles the env step
            warm = time.perf_counter() - t0
            t0 = time.perf_counter()
            model.learn(args.steps, reset_num_timesteps=False)
            dt = time.perf_counter() - t0
            row = {"config": name, "env": cfg.env, "num_envs": num_envs, "steps": args.steps, "seconds": dt,
                   "steps_per_s": args.steps / dt, "warmup_s": warm, "n_steps": n_steps, "n_epochs": 10}
            result["rows"].append(row)
            _write(out / "sb3_ppo_cpu.json", result)
            print(json.dumps(row), flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output folder (a few small files)")
    p.add_argument("--budget-s", type=float, default=95.0, help="wall budget per config, compiles included")
    p.add_argument("--total-budget-s", type=float, default=400.0, help="wall budget of the whole run (the last config may overrun it by its final evaluation)")
    p.add_argument("--every-steps", type=int, default=None, help="override evaluation.every_steps")
    p.add_argument("--configs", default=None, help="comma-separated config names under configs/train/")
    p.add_argument("--with-jig", action="store_true", help="also JigInsertion-v0")
    p.add_argument("--quick", action="store_true", help="CPU check: the smoke configs")
    p.add_argument("--sb3", action="store_true", help="measure SB3 PPO steps/s on the CPU instead")
    p.add_argument("--steps", type=int, default=20000, help="--sb3: timed steps")
    p.add_argument("--sb3-envs", default="1,16", help="--sb3: numbers of parallel envs")
    args = p.parse_args()
    run_sb3(args) if args.sb3 else run_brax(args)


if __name__ == "__main__":
    main()
