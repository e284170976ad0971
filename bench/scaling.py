"""Multi-device scaling (issue 8): the thesis sweep and the batched drilling env over 1, 2, 4, 8
devices of one host, each against one device measured in the same run.

Rows, for each device count n (powers of two up to the local device count, or ``--devices``):

* ``sweep``: the whole sweep (default ``configs/sweeps/thesis.yaml``, figures off) with its
  batched GA runs sharded over n devices (``diffcell.jobs.sweep_runs.run_sweep(n_devices=n)``); the first
  pass at each n compiles, a second pass in a fresh run directory is timed (compile excluded).
* ``drilling_env``: full ``DrillingForce-v0`` env steps per second (classical controller in the
  loop) with the env batch sharded over n devices (``diffcell.parallel.shard_batch``): strong
  scaling (fixed global batch) and weak scaling (fixed batch per device).
* ``brax_ppo`` (``--ppo``): Brax PPO environment steps per second on ``DrillingForce-v0`` with
  ``max_devices_per_host=n`` (Brax's own pmap data parallelism).

Speed-up and efficiency are against the n = 1 row of the same run. Results go to ``--out``
(JSON, rewritten after every row, so a timeout loses nothing).

    python bench/scaling.py --out bench/results/scaling_h100x4.json          # GPUs
    XLA_FLAGS=--xla_force_host_platform_device_count=4 JAX_PLATFORMS=cpu \\
        python bench/scaling.py --quick                                        # CPU check
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

REPO = Path(__file__).resolve().parent.parent


def _write(res, out):
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")


def _sweep_rows(config: Path, counts, overrides):
    from diffcell.config import SweepConfig, load_config
    from diffcell.jobs.sweep import sweep_specs
    from diffcell.jobs.sweep_runs import SweepExecution, run_sweep

    cfg = load_config(config, SweepConfig, list(overrides))
    specs = sweep_specs(cfg)
    for n in counts:
        t0 = time.perf_counter()
        for _ in run_sweep(specs, execution=SweepExecution(n_devices=n)):
            pass
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in run_sweep(specs, execution=SweepExecution(n_devices=n)):
            pass
        yield {"kind": "sweep", "devices": n, "runs": len(specs), "first_pass_s": first,
               "seconds": time.perf_counter() - t0}


def _env_rows(counts, batch_per_device, global_batch, steps):
    from diffcell.control.drilling import ClassicalController
    from diffcell.envs.drilling import DrillingConfig, DrillingEnv, closed_loop
    from diffcell.parallel import batch_mesh, shard_batch

    cfg = DrillingConfig(misalignment_deg=(0.0, 15.0), force_setpoint=(50.0, 200.0), max_steps=10**9)
    env = DrillingEnv(cfg)
    ctrl = ClassicalController.for_env(cfg)

    def rollout(keys):
        return closed_loop(env, ctrl, keys, steps).obs.sum()

    run = jax.jit(rollout)
    for mode in ("strong", "weak"):
        for n in counts:
            b = global_batch if mode == "strong" else batch_per_device * n
            b = -(-b // n) * n
            keys = shard_batch(jax.random.split(jax.random.PRNGKey(0), b), batch_mesh(n))
            jax.block_until_ready(run(keys))  # compile + warm-up
            best = np.inf
            for _ in range(2):
                t = time.perf_counter()
                jax.block_until_ready(run(keys))
                best = min(best, time.perf_counter() - t)
            yield {"kind": "drilling_env", "scaling": mode, "devices": n, "batch": b, "steps": steps,
                   "seconds": best, "env_steps_per_s": b * steps / best}


def _ppo_rows(counts, envs_per_device, timesteps, quick):
    """Brax PPO steps/s with ``max_devices_per_host=n`` (Brax pmaps its rollouts and updates over
    the devices), weak scaling: ``envs_per_device * n`` envs, ``timesteps * n`` steps."""
    import tempfile

    from diffcell.config import load_config
    from diffcell.training.brax_ppo import train_brax
    from diffcell.training.config import TrainConfig

    path = REPO / "configs" / "train" / ("smoke/drilling_brax_ppo.yaml" if quick else "drilling_brax_ppo.yaml")
    base = load_config(path, TrainConfig)
    for n in counts:
        cfg = base.model_copy(update={
            "num_envs": envs_per_device * n, "total_timesteps": timesteps * n, "wall_time_s": None,
            # Brax needs batch_size * num_minibatches to be a multiple of num_envs: scale both
            "hyperparameters": {**base.hyperparameters, "max_devices_per_host": n,
                                "batch_size": base.hyperparameters.get("batch_size", 256) * n}})
        with tempfile.TemporaryDirectory(prefix="diffcell-scaling-ppo-") as tmp:
            summary = train_brax(cfg, Path(tmp))
        yield {"kind": "brax_ppo", "scaling": "weak", "devices": n, "num_envs": cfg.num_envs,
               "steps": summary["steps"], "seconds": summary["learn_s_this_session"],
               "env_steps_per_s": summary["steps_per_s_this_session"],
               "training_sps_brax": summary["training_sps_brax"]}


def _ratios(rows):
    base = {}
    for r in rows:
        key = (r["kind"], r.get("scaling"))
        if r["devices"] == 1:
            base[key] = r
        b = base.get(key)
        if b is None:
            continue
        if r["kind"] == "sweep":
            r["speedup"] = b["seconds"] / r["seconds"]
        else:
            rate = "env_steps_per_s"
            r["speedup"] = r[rate] / b[rate]
        # strong scaling: speed-up / n; weak scaling (n times the work): rate ratio / n as well
        r["efficiency"] = r["speedup"] / r["devices"]
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--devices", default=None, help="comma-separated device counts (default 1,2,4,8 up to local)")
    ap.add_argument("--quick", action="store_true", help="smoke sweep, small env batches (CPU check)")
    ap.add_argument("--no-sweep", action="store_true")
    ap.add_argument("--no-env", action="store_true")
    ap.add_argument("--ppo", action="store_true", help="also Brax PPO steps/s per device count")
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)

    local = len(jax.local_devices())
    counts = ([int(c) for c in args.devices.split(",")] if args.devices
              else [n for n in (1, 2, 4, 8) if n <= local])
    if counts[0] != 1:
        counts = [1] + counts
    config = args.config or REPO / "configs" / "sweeps" / ("smoke.yaml" if args.quick else "thesis.yaml")
    env_sizes = (256, 1024, 20) if args.quick else (16384, 65536, 500)
    res = {"benchmark": "scaling", "device": str(jax.devices()[0].device_kind),
           "platform": jax.devices()[0].platform, "local_devices": local, "jax": jax.__version__,
           "counts": counts, "rows": []}
    out = args.out or REPO / "bench" / "results" / f"scaling_{res['platform']}{'_quick' if args.quick else ''}.json"
    gens = []
    if not args.no_sweep:
        gens.append(_sweep_rows(config, counts, ["figures=false"]))
    if not args.no_env:
        gens.append(_env_rows(counts, *env_sizes))
    if args.ppo:
        gens.append(_ppo_rows(counts, 2048 if not args.quick else 16, 20_000_000 if not args.quick else 2_000,
                              args.quick))
    for gen in gens:
        for row in gen:
            res["rows"].append(row)
            _ratios(res["rows"])
            _write(res, out)
            print(json.dumps(row), flush=True)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
