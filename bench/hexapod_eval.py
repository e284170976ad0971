"""Hexapod design evaluation throughput (issue: hexapod families; BENCHMARKS.md).

Measures designs evaluated per second by the analytic evaluator (case II: inverse dynamics with
leg bodies along 801 samples + Gosselin slice-method workspace + feasibility), for batch sizes
1 ... 65536, against the serial baseline measured in the same run: the same jitted one-design
evaluator called in a Python loop. Optionally the MJX forward-simulation evaluator (physics
steps per second, batched over designs).

    python bench/hexapod_eval.py --out bench_hexapod.json            # full (GPU)
    python bench/hexapod_eval.py --quick --out bench_hexapod.json    # small sizes (CPU)

Precision follows JAX's default (float32 unless JAX_ENABLE_X64=1).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.hexapod.cases import case_study
from diffcell.hexapod.design import evaluate
from diffcell.hexapod.geometry import geometry


def _time(fn, *args, repeats=3):
    jax.block_until_ready(fn(*args))  # compile + warm-up
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def analytic(batches, family, method, serial_count, n_slices, time_chunk=16):
    g = geometry(family)
    case = jax.tree_util.tree_map(lambda x: x.astype(jnp.float32) if x.dtype == jnp.float64 else x,
                                  case_study("II"))
    rng = np.random.default_rng(0)
    ev = lambda p: evaluate(g, p, case, n_slices=n_slices, method=method, time_chunk=time_chunk).F
    one = jax.jit(ev)
    batched = jax.jit(jax.vmap(ev))
    P = jnp.asarray(rng.uniform(g.lower, g.upper, (max(batches), g.dim)), jnp.float32)
    # Serial baseline: one design per call, a Python loop (what a naive user writes).
    jax.block_until_ready(one(P[0]))
    t = time.perf_counter()
    for i in range(serial_count):
        jax.block_until_ready(one(P[i]))
    serial_rate = serial_count / (time.perf_counter() - t)
    rows = []
    for b in batches:
        dt = _time(batched, P[:b])
        rows.append({"batch": b, "seconds": dt, "designs_per_s": b / dt,
                     "speedup_vs_serial": (b / dt) / serial_rate})
        print(f"  {family} {method} chunk {time_chunk} batch {b:>6}: {b / dt:12.1f} designs/s "
              f"({(b / dt) / serial_rate:8.1f}x serial)", flush=True)
    return {"family": family, "method": method, "time_chunk": time_chunk, "case": "II",
            "samples": int(case.t.shape[0]),
            "n_slices": n_slices, "serial_designs_per_s": serial_rate, "batches": rows}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes for a CPU check")
    ap.add_argument("--out", default="bench_hexapod.json")
    ap.add_argument("--family", default="sg4")
    ap.add_argument("--methods", default="kane,lagrange",
                    help="inverse-dynamics routes; the first runs every batch size, others 1 and the largest")
    ap.add_argument("--max-batch", type=int, default=None)
    ap.add_argument("--time-chunks", default="16", help="comma-separated time_chunk values to compare")
    args = ap.parse_args()
    batches = [1, 16, 256] if args.quick else [1, 16, 256, 4096, 16384, 65536]
    if args.max_batch:
        batches = [b for b in batches if b <= args.max_batch]
    serial = 5 if args.quick else 20
    dev = jax.devices()[0]
    report = {"device": f"{dev.platform}:{dev.device_kind}", "jax": jax.__version__,
              "host": platform.node(), "x64": bool(jax.config.read("jax_enable_x64")), "analytic": []}
    print(f"device {report['device']}", flush=True)
    methods = args.methods.split(",")
    chunks = [int(c) for c in args.time_chunks.split(",")]
    for i, method in enumerate(methods):
        for j, chunk in enumerate(chunks):
            sizes = batches if (i == 0 and j == 0) else sorted({batches[0], batches[-1]})
            report["analytic"].append(analytic(sizes, args.family, method, serial, 48, chunk))
    # Where the time goes at the largest batch: the workspace alone.
    from diffcell.hexapod.workspace import workspace_volume

    g = geometry(args.family)
    P = jnp.asarray(np.random.default_rng(1).uniform(g.lower, g.upper, (batches[-1], g.dim)), jnp.float32)
    vol = jax.jit(jax.vmap(lambda p: workspace_volume(*g.build(p), 0.45, 0.70, n_slices=48)))
    dt = _time(vol, P)
    report["workspace_only"] = {"batch": batches[-1], "seconds": dt, "designs_per_s": batches[-1] / dt}
    print(f"  workspace only, batch {batches[-1]}: {batches[-1] / dt:.1f} designs/s", flush=True)
    with open(args.out, "w") as fh:
        json.dump(report, fh, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
