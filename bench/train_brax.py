"""Brax PPO on the GPU against SB3 PPO on the CPU, same env definitions (BENCHMARKS.md).

For each training config (default: ``configs/train/{drilling,thermal}_brax_ppo.yaml`` -- the
policy alone -- and their ``*_residual.yaml`` variants; ``--with-jig`` adds ``jig_brax_ppo.yaml``)
it trains Brax PPO within a fixed wall budget (``--budget-s`` each, compiles included;
``--total-budget-s`` bounds the whole run), records environment steps per second, the evaluation score against wall time and the time
to reach the classical controller's score on the same evaluation episodes, and writes to
``--out``:

* ``train_brax.json`` -- one row per env, rewritten after every evaluation (a timeout loses
  nothing);
* ``<config name>.msgpack`` -- the trained policy (``diffcell evaluate --controller FILE``);
* after each config (unless ``--no-eval``): its best policy (``<config>_best.msgpack``, else the
  final one) and the classical controller on the env's randomised evaluation set
  (``configs/eval/<env>_randomised.yaml``: the same seeded episodes as ``diffcell evaluate``,
  through the same evaluation job, batched in JAX), the SPEC metrics' means with 95 % intervals
  and the paired differences (learned - classical, same episodes) in the row's
  ``randomised_eval``; per-episode records in ``<config>_randomised.json`` and the comparison
  figure ``<config>_randomised.png``.

``--sb3`` measures SB3 PPO steps/s instead (CPU; the same env settings, no residual, the
``sb3_ppo`` smoke network sizes scaled up to 64 x 64) into ``sb3_ppo_cpu.json``.

    python -u bench/train_brax.py --out /tmp/out                      # one H100, ~7.5 min
    python -u bench/train_brax.py --out /tmp/out --quick              # CPU check, smoke configs
    python -u bench/train_brax.py --out /tmp/out --budget-s 210 --total-budget-s 450 \
        --configs drilling_brax_ppo_residual,thermal_brax_ppo_residual  # residuals only, one H100, ~8 min
    python -u bench/train_brax.py --out /tmp/out --total-budget-s 470 \
        --configs thermal_brax_ppo_residual,jig_brax_ppo_residual,drilling_brax_ppo_residual \
        --budgets thermal_brax_ppo_residual=170,jig_brax_ppo_residual=110,drilling_brax_ppo_residual=100
        # the three residuals, trained and evaluated on the randomised sets: one H100, ~8.5 min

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


EVAL_SETS = {"diffcell/DrillingForce-v0": "drilling_randomised.yaml",
             "diffcell/ThermalMonitoring-v0": "thermal_randomised.yaml",
             "diffcell/JigInsertion-v0": "jig_randomised.yaml"}
# --quick: a few short episodes of the same sets (the CPU check runs every part of the GPU path)
QUICK_EVAL = {"diffcell/DrillingForce-v0": ["grid.episodes=1", "grid.misalignments_deg=[0,10]", "steps=200"],
              "diffcell/ThermalMonitoring-v0": ["random_episodes=3", "episode_time=0.5"],
              "diffcell/JigInsertion-v0": ["grid.episodes=1", "grid.offsets_mm=[0.4]", "grid.misalignments_deg=[1]",
                                           "steps=200"]}


def paired_differences(records: list[dict], learned: str, classical: str = "classical") -> dict:
    """Per numeric metric: the mean per-episode difference learned - classical over the episodes
    where both are defined, with its 95 % Student-t interval (the same seeded episodes, in the
    same order for both controllers)."""
    from scipy import stats

    from diffcell.training.evaluate import _DESCRIPTORS

    a = [r for r in records if r["controller"] == classical]
    b = [r for r in records if r["controller"] == learned]
    if len(a) != len(b):
        raise ValueError(f"paired differences: {len(a)} classical against {len(b)} learned episodes")
    out = {}
    for k in (k for k in a[0] if k not in _DESCRIPTORS) if a else ():
        d = [float(y[k]) - float(x[k]) for x, y in zip(a, b)
             if isinstance(x.get(k), (int, float)) and isinstance(y.get(k), (int, float))
             and np.isfinite(float(x[k])) and np.isfinite(float(y[k]))]
        if not d:
            continue
        d = np.asarray(d)
        mean = float(d.mean())
        if d.size > 1 and d.std() > 0:
            lo, hi = stats.t.interval(0.95, d.size - 1, loc=mean, scale=stats.sem(d))
        else:
            lo = hi = mean
        out[k] = {"mean": mean, "ci95": [float(lo), float(hi)], "n": int(d.size)}
    return out


def evaluate_randomised(env_id: str, policy: Path, out: Path, stem: str, quick: bool) -> dict:
    """The classical controller and ``policy`` on the env's randomised evaluation set, through the
    env's evaluation job (``diffcell evaluate --controller classical,FILE --config ...``): the
    statistics of every metric per controller and the paired differences. Writes the per-episode
    records (``<stem>_randomised.json``) and the comparison figure (``<stem>_randomised.png``)."""
    import jax

    from diffcell.config import load_config
    from diffcell.jobs.evaluate import resolve
    from diffcell.training.evaluate import evaluate_controllers

    run_evaluation, model, _ = resolve(env_id)
    path = REPO / "configs" / "eval" / EVAL_SETS[env_id]
    overrides = QUICK_EVAL[env_id] if quick else []
    cfg = load_config(path, model, overrides)
    x64 = bool(jax.config.read("jax_enable_x64"))
    jax.config.update("jax_enable_x64", bool(getattr(cfg, "float64", False)))  # as diffcell evaluate does
    t0 = time.perf_counter()
    try:
        result = evaluate_controllers(run_evaluation, cfg, ["classical", str(policy)], env_id)
    finally:
        jax.config.update("jax_enable_x64", x64)
    wall = time.perf_counter() - t0
    import matplotlib.pyplot as plt

    figures = result.pop("figures")
    figures["comparison.png"].savefig(out / f"{stem}_randomised.png", dpi=90)
    for fig in figures.values():
        plt.close(fig)
    records = result["records"]
    _write(out / f"{stem}_randomised.json", {"env": env_id, "config": str(path.relative_to(REPO)),
                                             "overrides": overrides, "records": records})
    stats = {("classical" if name == "classical" else "learned"): v["statistics"]
             for name, v in result["summary"].items()}
    return {"config": str(path.relative_to(REPO)), "overrides": overrides, "policy": policy.name,
            "episodes": sum(r["controller"] == "classical" for r in records), "wall_s": wall,
            "statistics": stats, "paired_learned_minus_classical": paired_differences(records, str(policy))}


def _budget(args, name: str) -> float:
    """The wall budget of one config: ``--budgets NAME=S,...`` where named, else ``--budget-s``."""
    for item in (args.budgets or "").split(","):
        if item.strip():
            key, _, value = item.partition("=")
            if key.strip() == name:
                return float(value)
    return args.budget_s


def run_brax(args) -> None:
    from diffcell.config import load_config
    from diffcell.training.brax_ppo import train_brax
    from diffcell.training.config import TrainConfig

    names = (["drilling_brax_ppo", "drilling_brax_ppo_residual", "thermal_brax_ppo", "thermal_brax_ppo_residual"]
             + (["jig_brax_ppo", "jig_brax_ppo_residual"] if args.with_jig else []))
    if args.configs:
        names = args.configs.split(",")
    folder0 = REPO / "configs" / "train" / ("smoke" if args.quick else "")
    missing = [n for n in names if not (folder0 / f"{n}.yaml").is_file()]
    unknown = [item.partition("=")[0].strip() for item in (args.budgets or "").split(",") if item.strip()]
    unknown = [n for n in unknown if n not in names]
    if missing or unknown:  # fail before any (long) training runs
        sys.exit(f"error: no config {missing} under {folder0}" if missing else
                 f"error: --budgets names {unknown}, not in the configs run ({names})")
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
        overrides = [f"wall_time_s={min(_budget(args, name), left - 15)}"]
        if args.every_steps:
            overrides.append(f"evaluation.every_steps={args.every_steps}")
        if args.quick:  # the smoke configs skip evaluations; the check runs every part of the GPU path
            overrides += ["evaluation.episodes=2", "hyperparameters.run_evals=true"]
        cfg = load_config(folder / f"{name}.yaml", TrainConfig, overrides)
        row = {"config": name, "env": cfg.env, "residual": cfg.residual, "num_envs": cfg.num_envs,
               "budget_s": cfg.wall_time_s, "status": "running", "curve": []}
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
        policy = out / f"{name}.msgpack"
        if summary.get("best_policy"):  # the best on the fixed episodes (evaluation.fixed_episodes)
            policy = out / f"{name}_best.msgpack"
            shutil.copy(summary["best_policy"], policy)
        _write(out / "train_brax.json", result)
        shutil.rmtree(run_dir, ignore_errors=True)
        final = row["final_evaluation"]["return_mean"] if row["final_evaluation"] else float("nan")
        print(f"{name}: {row['steps']} steps in {row['wall_s']:.1f} s ({row['steps_per_s']:.0f} steps/s), final "
              f"return {final:.3f} vs classical {classical:.3f}", flush=True)
        if not args.no_eval:
            row["randomised_eval"] = {"status": "running", "policy": policy.name}
            _write(out / "train_brax.json", result)
            try:
                row["randomised_eval"] = evaluate_randomised(cfg.env, policy, out, name, args.quick)
            except Exception as exc:  # keep the training numbers and the other envs'
                row["randomised_eval"] = {"status": f"failed: {type(exc).__name__}: {exc}", "policy": policy.name}
            _write(out / "train_brax.json", result)
            ev = row["randomised_eval"]
            if "statistics" in ev:
                print(f"{name}: {policy.name} and classical on {ev['config']} ({ev['episodes']} episodes) in "
                      f"{ev['wall_s']:.1f} s", flush=True)
                for metric, c in ev["statistics"]["classical"].items():
                    lrn, d = ev["statistics"]["learned"].get(metric), ev["paired_learned_minus_classical"].get(metric)
                    key = "rate" if "rate" in c else "mean"
                    print(f"    {metric:>28s}: classical {c[key]:10.4g} {_ci(c)}  learned "
                          f"{(lrn or {}).get(key, float('nan')):10.4g} {_ci(lrn)}"
                          + (f"  paired {d['mean']:+.4g} {_ci(d)}" if d else ""), flush=True)
            else:
                print(f"{name}: randomised evaluation {ev['status']}", flush=True)
    result["total_s"] = time.perf_counter() - t_all
    _write(out / "train_brax.json", result)


def _ci(s: dict | None) -> str:
    return f"[{s['ci95'][0]:.4g}, {s['ci95'][1]:.4g}]" if s and "ci95" in s else ""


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
    p.add_argument("--budgets", default=None, help="per-config wall budgets NAME=S,... (others: --budget-s)")
    p.add_argument("--no-eval", action="store_true", help="skip the randomised evaluation set after each config")
    p.add_argument("--total-budget-s", type=float, default=400.0, help="wall budget of the whole run (the last config may overrun it by its final evaluation)")
    p.add_argument("--every-steps", type=int, default=None, help="override evaluation.every_steps")
    p.add_argument("--configs", default=None, help="comma-separated config names under configs/train/")
    p.add_argument("--with-jig", action="store_true", help="also JigInsertion-v0 (from scratch and residual)")
    p.add_argument("--quick", action="store_true", help="CPU check: the smoke configs")
    p.add_argument("--sb3", action="store_true", help="measure SB3 PPO steps/s on the CPU instead")
    p.add_argument("--steps", type=int, default=20000, help="--sb3: timed steps")
    p.add_argument("--sb3-envs", default="1,16", help="--sb3: numbers of parallel envs")
    args = p.parse_args()
    run_sb3(args) if args.sb3 else run_brax(args)


if __name__ == "__main__":
    main()
