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


def analytic(batches, family, method, serial_count, n_slices, time_chunk=0, slice_batch=0):
    g = geometry(family)
    case = jax.tree_util.tree_map(lambda x: x.astype(jnp.float32) if x.dtype == jnp.float64 else x,
                                  case_study("II"))
    rng = np.random.default_rng(0)
    ev = lambda p: evaluate(g, p, case, n_slices=n_slices, method=method, time_chunk=time_chunk,
                            slice_batch=slice_batch).F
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
        print(f"  {family} {method} chunk {time_chunk} slices/step {slice_batch} batch {b:>6}: {b / dt:12.1f} designs/s "
              f"({(b / dt) / serial_rate:8.1f}x serial)", flush=True)
    return {"family": family, "method": method, "time_chunk": time_chunk, "slice_batch": slice_batch,
            "case": "II",
            "samples": int(case.t.shape[0]),
            "n_slices": n_slices, "serial_designs_per_s": serial_rate, "batches": rows}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes for a CPU check")
    ap.add_argument("--out", default="bench_hexapod.json")
    ap.add_argument("--family", default="sg4")
    ap.add_argument("--methods", default="newton_euler,kane",
                    help="inverse-dynamics routes; the first runs every batch size, the others "
                         "batch 1 and the largest (kane and lagrange at time_chunk 64: all samples "
                         "at once do not fit in memory)")
    ap.add_argument("--max-batch", type=int, default=None)
    ap.add_argument("--time-chunks", default="0,64",
                    help="comma-separated time_chunk values for the first method (0: all at once)")
    ap.add_argument("--slice-batches", default="0,8",
                    help="comma-separated workspace slice_batch values for the first method")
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
    slice_batches = [int(c) for c in args.slice_batches.split(",")]
    ends = sorted({batches[0], batches[-1]})
    tops = sorted(set(batches[-2:]))
    runs = [(methods[0], chunks[0], slice_batches[0], batches)]
    runs += [(methods[0], c, slice_batches[0], ends) for c in chunks[1:]]
    runs += [(methods[0], chunks[0], sb, tops) for sb in slice_batches[1:]]
    runs += [(m, 64, 0, ends) for m in methods[1:]]
    save = lambda: json.dump(report, open(args.out, "w"), indent=2)  # after every row: a
    # timed-out run keeps what it measured
    for method, chunk, sb, sizes in runs:
        report["analytic"].append(analytic(sizes, args.family, method, serial, 48, chunk, sb))
        save()
    # Where the time goes at the largest batch (default method): each part alone. jit drops
    # what an output does not depend on, so ``.W1`` times the inverse dynamics (and leg lengths).
    from diffcell.hexapod.newton_euler import inverse_condition_numbers
    from diffcell.hexapod.workspace import workspace_volume

    g = geometry(args.family)
    case = jax.tree_util.tree_map(lambda x: x.astype(jnp.float32) if x.dtype == jnp.float64 else x,
                                  case_study("II"))
    P = jnp.asarray(np.random.default_rng(1).uniform(g.lower, g.upper, (batches[-1], g.dim)), jnp.float32)
    parts = {
        "inverse_dynamics": lambda p: evaluate(g, p, case, n_slices=48, time_chunk=chunks[0]).W1,
        **{f"workspace_slice_batch_{sb}": (lambda sb: lambda p: workspace_volume(
            *g.build(p), 0.45, 0.70, n_slices=48, slice_batch=sb))(sb) for sb in slice_batches},
        "conditioning": lambda p: jnp.min(inverse_condition_numbers(*g.build(p), case.pose[::10])),
        "gradient_of_F": lambda p: jax.grad(lambda q: evaluate(g, q, case, n_slices=48,
                                                               time_chunk=chunks[0]).F)(p),
    }
    report["parts"] = {}
    for name, fn in parts.items():
        b = min(batches[-1], 4096) if name == "gradient_of_F" else batches[-1]  # memory of the tape
        dt = _time(jax.jit(jax.vmap(fn)), P[:b])
        report["parts"][name] = {"batch": b, "seconds": dt, "designs_per_s": b / dt}
        print(f"  {name} alone, batch {b}: {b / dt:.1f} designs/s", flush=True)
        save()
    save()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
