"""diffcell/ThermalMonitoring-v0 throughput: env steps per second, batched JAX core (feature
observations, and full 382 x 288 PI450 thermal images rendered and processed per step) against
the single Gymnasium env in the same run.

The batched rows run ``steps`` env steps of ``jax.vmap(core.step)`` inside one ``lax.scan``
(random actions drawn in the scan), float32, after a compile-and-warm-up call; the Gymnasium row
steps ``ThermalMonitoringEnv`` (numpy in and out, one jitted step per call). Also timed: the
classical controller in closed loop (observation -> action -> step), batched.

    python bench/thermal_env.py                      # GPU: batches up to 1e5 (features), 2048 (images)
    python bench/thermal_env.py --quick              # CPU smoke run, small batches
    python bench/thermal_env.py --out bench/results/thermal_env_h100.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

try:
    from diffcell.envs.thermal import ThermalMonitoring, ThermalMonitoringEnv, ThermalParams
except ModuleNotFoundError:
    # A source checkout on PYTHONPATH, not installed: map the repository's envs/ folder to
    # diffcell.envs as pyproject.toml's package-dir does.
    import importlib.util
    import sys

    _envs = Path(__file__).resolve().parent.parent / "envs"
    _spec = importlib.util.spec_from_file_location("diffcell.envs", _envs / "__init__.py",
                                                   submodule_search_locations=[str(_envs)])
    sys.modules["diffcell.envs"] = importlib.util.module_from_spec(_spec)
    _spec.loader.exec_module(sys.modules["diffcell.envs"])
    from diffcell.envs.thermal import ThermalMonitoring, ThermalMonitoringEnv, ThermalParams


def _batched_rate(core: ThermalMonitoring, batch: int, steps: int, policy=None):
    """Env steps per second of the vmapped core over ``batch`` envs for ``steps`` steps."""
    states = jax.jit(jax.vmap(core.reset))(jax.random.split(jax.random.PRNGKey(0), batch))

    def body(carry, _):
        s, key = carry
        key, k = jax.random.split(key)
        if policy is None:
            a = jax.random.uniform(k, (batch, core.action_size), minval=-1.0, maxval=1.0)
        else:
            a = jax.vmap(policy)(s.obs)
        s = jax.vmap(core.step)(s, a)
        return (s, key), s.reward.mean()

    run = jax.jit(lambda s, key: jax.lax.scan(body, (s, key), None, length=steps))
    (s1, _), r = jax.block_until_ready(run(states, jax.random.PRNGKey(1)))  # compile + warm up
    t = time.perf_counter()
    (s2, _), r = jax.block_until_ready(run(s1, jax.random.PRNGKey(2)))
    dt = time.perf_counter() - t
    finite = bool(np.all(np.isfinite(np.asarray(s2.obs))) and np.all(np.isfinite(np.asarray(r))))
    return batch * steps / dt, dt, finite


def _gym_rate(steps: int, **kw):
    env = ThermalMonitoringEnv(**kw)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(5):  # compile
        env.step(rng.uniform(-1, 1, 7).astype(np.float32))
    env.reset(seed=1)
    t = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 7).astype(np.float32))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small batches (a CPU smoke run)")
    ap.add_argument("--feature-batches", default=None, help="comma-separated batch sizes, feature observations")
    ap.add_argument("--image-batches", default=None, help="comma-separated batch sizes, rendered PI450 images")
    ap.add_argument("--steps", type=int, default=None, help="env steps per timed scan")
    ap.add_argument("--out", default=None, help="JSON output (default bench/results/thermal_env_<device>.json)")
    args = ap.parse_args()
    fb = args.feature_batches or ("16,256" if args.quick else "1,1024,16384,100000")
    # an image env holds ~0.1 M pixels and their per-pixel intermediates (~20 MB in float32)
    ib = args.image_batches or ("4" if args.quick else "1,128,512,2048")
    steps = args.steps or (20 if args.quick else 100)
    gym_steps = 100 if args.quick else 2000
    dev = jax.devices()[0]
    name = f"{dev.platform}:{dev.device_kind}"
    report = {"device": name, "x64": bool(jax.config.read("jax_enable_x64")), "steps_per_scan": steps,
              "dt_s": 0.01, "rows": []}
    print("device", name, flush=True)

    def row(kind, batch, rate, dt=None, finite=True):
        report["rows"].append({"kind": kind, "batch": batch, "env_steps_per_s": rate, "seconds": dt, "finite": finite})
        print(f"  {kind:<28} batch {batch:>7}: {rate:14.1f} env steps/s", flush=True)

    row("gym_single_features", 1, _gym_rate(gym_steps, scenario="random"))
    row("gym_single_image_pi450", 1, _gym_rate(max(gym_steps // 10, 20), scenario="random", camera="pi450",
                                               render_image=True))
    feat = ThermalMonitoring(ThermalParams(scenario="random"))
    for b in [int(x) for x in fb.split(",")]:
        row("batched_features", b, *_batched_rate(feat, b, steps))
    img = ThermalMonitoring(ThermalParams(scenario="random", camera="pi450", render_image=True))
    for b in [int(x) for x in ib.split(",")]:
        row("batched_image_pi450", b, *_batched_rate(img, b, max(steps // 5, 4)))
    ctrl = feat.controller()
    for b in [int(x) for x in fb.split(",")][-2:]:
        row("batched_classical_closed_loop", b, *_batched_rate(feat, b, steps, policy=ctrl))
    out = Path(args.out or f"bench/results/thermal_env_{'quick_' if args.quick else ''}{dev.platform}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print("wrote", out)


if __name__ == "__main__":
    main()
