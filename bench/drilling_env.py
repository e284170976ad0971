"""Drilling environment throughput: env steps per second, batched, against the single Gymnasium env.

Three measurements in one run, on the default JAX device and (``--cpu``) on the CPU as well:

* ``env``: the full environment step of ``diffcell/DrillingForce-v0`` (classical controller,
  CLIK, delay line, servo, contact, sensor model, observation, reward), ``vmap`` over the batch and
  ``lax.scan`` over ``--steps`` samples, one jit-compiled program;
* ``mjx``: plain MJX physics of the drilling cell (:mod:`diffcell.mjcf.cell`: the COMAU on its track
  pressing the capsule drill on the box panel, 2 ms implicitfast steps), batched over states;
* ``gym_single``: the Gymnasium single env (numpy in/out, one jitted step per call), the baseline.

    PYTHONPATH=. python bench/drilling_env.py --out bench/results/drilling_env_h100.json \\
        --batches 1,256,4096,16384,32768 --cpu
    PYTHONPATH=. python bench/drilling_env.py --quick          # CPU check, small sizes
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def _bench_env(device, batches, steps, repeats=2):
    from diffcell.control.drilling import ClassicalController
    from diffcell.envs.drilling import DrillingConfig, DrillingEnv

    cfg = DrillingConfig(misalignment_deg=(0.0, 15.0), force_setpoint=(50.0, 200.0), max_steps=10**9)
    env = DrillingEnv(cfg)
    ctrl = ClassicalController.for_env(cfg)
    rows = []
    for b in batches:
        def program(keys):
            s = jax.vmap(env.reset)(keys)
            c = ctrl.init((b,))

            def body(carry, _):
                s, c = carry
                a, c = ctrl(c, s.obs)
                s = jax.vmap(env.step)(s, a)
                return (s, c), None

            (s, c), _ = jax.lax.scan(body, (s, c), None, length=steps)
            return s.metrics["thrust_N"]

        with jax.default_device(device):
            keys = jax.random.split(jax.random.PRNGKey(0), b)
            f = jax.jit(program)
            t0 = time.perf_counter()
            jax.block_until_ready(f(keys))
            compile_s = time.perf_counter() - t0
            best = float("inf")
            for r in range(repeats):
                t0 = time.perf_counter()
                out = jax.block_until_ready(f(jax.random.split(jax.random.PRNGKey(r + 1), b)))
                best = min(best, time.perf_counter() - t0)
        # The timed call includes one batched reset (30 CLIK iterations), negligible against the steps.
        rows.append({"kind": "env", "batch": b, "steps": steps, "seconds": best, "compile_s": compile_s,
                     "steps_per_s": b * steps / best, "finite": bool(np.all(np.isfinite(np.asarray(out))))})
        print(f"  env   batch {b:>6}: {rows[-1]['steps_per_s']:.3e} env steps/s", flush=True)
    return rows


def _bench_mjx(device, batches, steps, repeats=2):
    import mujoco
    from mujoco import mjx

    from diffcell.envs.drilling import HOLE, HOME_Q
    from diffcell.mjcf.cell import CellScene, cell_model

    q = np.asarray(HOME_Q["pointing"])
    hole = np.asarray(HOLE["pointing"])
    # Panel face 0.5 mm before the tip: one pressing contact from the first step.
    m = cell_model(CellScene(panel_point=tuple(hole - 5e-4 * np.array([0.0, 1.0, 0.0]))))
    d = mujoco.MjData(m)
    d.qpos[:7] = q
    d.ctrl[:7] = q
    rows = []
    with jax.default_device(device):
        mx = mjx.put_model(m)
        dx0 = mjx.put_data(m, d)
        for b in batches:
            def program(noise):
                dx = jax.vmap(lambda e: dx0.replace(qpos=dx0.qpos.at[:7].add(e), ctrl=dx0.ctrl.at[:7].add(e)))(noise)

                def body(dx, _):
                    return jax.vmap(mjx.step, in_axes=(None, 0))(mx, dx), None

                dx, _ = jax.lax.scan(body, dx, None, length=steps)
                return dx.sensordata

            f = jax.jit(program)
            noise = jnp.asarray(np.random.default_rng(0).normal(0, 1e-4, (b, 7)), dx0.qpos.dtype)
            t0 = time.perf_counter()
            jax.block_until_ready(f(noise))
            compile_s = time.perf_counter() - t0
            best = float("inf")
            for _ in range(repeats):
                t0 = time.perf_counter()
                out = jax.block_until_ready(f(noise))
                best = min(best, time.perf_counter() - t0)
            rows.append({"kind": "mjx", "batch": b, "steps": steps, "seconds": best, "compile_s": compile_s,
                         "steps_per_s": b * steps / best, "finite": bool(np.all(np.isfinite(np.asarray(out))))})
            print(f"  mjx   batch {b:>6}: {rows[-1]['steps_per_s']:.3e} physics steps/s", flush=True)
    return rows


def _bench_gym(steps):
    import gymnasium as gym

    import diffcell.envs  # noqa: F401

    env = gym.make("diffcell/DrillingForce-v0", max_steps=10**9)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.01, 0.01, (steps, 6)).astype(np.float32)
    env.step(actions[0])  # compile
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    dt = time.perf_counter() - t0
    print(f"  gymnasium single env: {steps / dt:.1f} steps/s", flush=True)
    return {"kind": "gym_single", "batch": 1, "steps": steps, "seconds": dt, "steps_per_s": steps / dt}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="1,256,4096,16384,32768")
    ap.add_argument("--mjx-batches", default=None, help="default: --batches")
    ap.add_argument("--steps", type=int, default=500, help="samples (2 ms) per timed call")
    ap.add_argument("--gym-steps", type=int, default=2000)
    ap.add_argument("--cpu", action="store_true", help="also measure on the CPU")
    ap.add_argument("--cpu-batches", default="1,64,1024")
    ap.add_argument("--cpu-mjx-batches", default="1,16", help="MJX on the CPU is slow: small sizes")
    ap.add_argument("--no-mjx", action="store_true")
    ap.add_argument("--quick", action="store_true", help="small CPU check (overrides sizes)")
    ap.add_argument("--out", default=None, help="JSON output (default bench/results/drilling_env_<device>.json)")
    args = ap.parse_args()
    if args.quick:
        args.batches, args.mjx_batches, args.steps, args.gym_steps = "1,16,128", "1,16", 50, 200
        args.cpu = False
    dev = jax.devices()[0]
    batches = [int(x) for x in args.batches.split(",")]
    mjx_batches = [int(x) for x in (args.mjx_batches or args.batches).split(",")]
    report = {"device": f"{dev.platform}:{dev.device_kind}", "x64": bool(jax.config.read("jax_enable_x64")),
              "dt_s": 0.002, "steps": args.steps, "quick": args.quick, "rows": []}
    print("device", report["device"], flush=True)
    report["rows"] += _bench_env(dev, batches, args.steps)
    if not args.no_mjx:
        report["rows"] += _bench_mjx(dev, mjx_batches, args.steps)
    gym_row = _bench_gym(args.gym_steps)
    report["rows"].append(gym_row)
    if args.cpu and dev.platform != "cpu":
        cpu = jax.devices("cpu")[0]
        cb = [int(x) for x in args.cpu_batches.split(",")]
        print("cpu", flush=True)
        report["rows"] += [dict(r, device="cpu") for r in _bench_env(cpu, cb, args.steps)]
        if not args.no_mjx:
            cm = [int(x) for x in args.cpu_mjx_batches.split(",")]
            report["rows"] += [dict(r, device="cpu") for r in _bench_mjx(cpu, cm, min(args.steps, 100))]
    for r in report["rows"]:
        r["vs_gym_single"] = r["steps_per_s"] / gym_row["steps_per_s"]
    out = Path(args.out or f"bench/results/drilling_env_{'quick_' if args.quick else ''}{dev.platform}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print("wrote", out)


if __name__ == "__main__":
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    main()
