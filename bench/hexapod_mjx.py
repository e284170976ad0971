"""MJX hexapod forward simulation throughput: physics steps per second batched over designs.

Each design is the closed-chain MJX model of diffcell.mjcf.hexapod (six U-P-S legs closed by
site ``connect`` equalities, prescribed leg motion, 1 ms implicitfast steps) following the first
0.2 s of case I (plus the 0.3 s settle). Baseline in the same run: batch 1.

    python bench/hexapod_mjx.py --out bench_mjx.json [--batches 1,256,4096,16384]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.hexapod.cases import case_study
from diffcell.hexapod.geometry import geometry
from diffcell.mjcf.hexapod import batched_models, simulate_leg_forces


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="1,256,4096,16384")
    ap.add_argument("--duration", type=float, default=0.2, help="trajectory seconds simulated")
    ap.add_argument("--out", default="bench_mjx.json")
    args = ap.parse_args()
    g = geometry("sg4")
    case = case_study("I")
    n = int(round(args.duration / 0.01)) + 1
    poses = jnp.asarray(case.pose[:n])
    rng = np.random.default_rng(0)
    dev = jax.devices()[0]
    report = {"device": f"{dev.platform}:{dev.device_kind}", "x64": bool(jax.config.read("jax_enable_x64")),
              "duration_s": args.duration, "settle_s": 0.3, "timestep_s": 1e-3, "rows": []}
    print("device", report["device"], flush=True)
    for b in [int(x) for x in args.batches.split(",")]:
        # Designs near x0 (the SPEC's initial design), within the bounds.
        P = np.clip(g.x0 + rng.normal(0, 0.02, (b, g.dim)) * (g.upper - g.lower), g.lower, g.upper)
        models = batched_models("sg4", jnp.asarray(P))
        run = lambda: simulate_leg_forces(models, poses, 0.01).leg_force
        jax.block_until_ready(run())  # compile
        t = time.perf_counter()
        forces = jax.block_until_ready(run())
        dt = time.perf_counter() - t
        steps = int(round((args.duration + 0.3) / 1e-3))
        rate = b * steps / dt
        finite = bool(np.all(np.isfinite(np.asarray(forces))))
        report["rows"].append({"batch": b, "seconds": dt, "physics_steps": steps,
                               "steps_per_s": rate, "finite": finite})
        print(f"  batch {b:>6}: {rate:14.1f} physics steps/s ({dt:.3f} s, finite={finite})", flush=True)
    base = report["rows"][0]["steps_per_s"]
    for r in report["rows"]:
        r["speedup_vs_batch1"] = r["steps_per_s"] / base
    with open(args.out, "w") as fh:
        json.dump(report, fh, indent=2)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
