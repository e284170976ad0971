"""The 6x6 leg-force solve differentiated implicitly vs through its unrolled steps (issue 4).

``diffcell.hexapod.newton_euler.solve_householder`` (the default, unrolled path) is wrapped in
``lax.custom_linear_solve``: JAX differentiates ``x = M^-1 b`` implicitly instead of through
every scalar step of the Householder factorisation. This script compiles the same programs
with both in one process -- the SG4 cost at the thesis sampling (case I, dt = 0.02 s, 48
slices): a batched value (a GA generation), a value and gradient (SLSQP's), a vmapped value
and gradient (the lockstep program's shape) and a forward-mode Jacobian -- and reports each
program's median compile CPU-seconds (``--compile-repeats`` compiles, alternating between the
two) and its median run time (the two variants' calls interleaved, so that a drifting machine
affects both alike), plus the largest relative difference of the outputs. Run from the
repository root::

    python -u bench/implicit_solve.py                    # float64 (the CPU sweep's precision)
    python -u bench/implicit_solve.py --float32          # the GPU sweep's precision
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--float32", action="store_true")
    ap.add_argument("--repeats", type=int, default=30, help="interleaved calls per program and variant")
    ap.add_argument("--compile-repeats", type=int, default=3,
                    help="compiles per program and variant, alternating (the median is reported)")
    ap.add_argument("--out", type=Path, default=None,
                    help="JSON output (default bench/results/implicit_solve_<platform>.json)")
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    import jax.numpy as jnp
    import numpy as np

    import diffcell.hexapod.newton_euler as ne
    from diffcell.hexapod.cases import case_study, compress_case
    from diffcell.hexapod.design import evaluate
    from diffcell.hexapod.geometry import geometry

    g = geometry("sg4")
    case = compress_case(case_study("I", dt=0.02))
    X = jnp.asarray(np.random.default_rng(0).uniform(g.lower, g.upper, (60, g.dim)))

    def make_programs():  # new functions per variant: jit's trace cache is keyed on them
        def cost(p):
            return evaluate(g, p, case, k1=0.1, k2=100.0, n_slices=48).F

        return {
            "value_batch60": (jax.vmap(cost), X),
            "value_and_grad": (jax.value_and_grad(cost), X[0]),
            "value_and_grad_vmap32": (jax.vmap(jax.value_and_grad(cost)), X[:32]),
            "jacfwd": (jax.jacfwd(cost), X[0]),
        }

    programs = make_programs()
    variants = {"unrolled_autodiff": ne._solve_householder_unrolled,
                "implicit": ne._solve_householder_implicit}
    implicit = ne._solve_householder_implicit
    compiled, rows = {}, []
    try:  # compiles alternate between the variants too: the machine's speed drifts
        for _ in range(args.compile_repeats):
            for variant, solve in variants.items():
                ne._solve_householder_implicit = solve  # what solve_householder(unroll=True) calls
                jax.clear_caches()
                for name, (fn, arg) in make_programs().items():
                    t = time.process_time()
                    compiled[variant, name] = jax.jit(fn).lower(arg).compile()
                    rows.append({"variant": variant, "program": name, "compile_cpu_s": time.process_time() - t})
                    print(f"compiled {variant:18s} {name:22s} {rows[-1]['compile_cpu_s']:6.1f} CPU-s", flush=True)
    finally:
        ne._solve_householder_implicit = implicit
    result = {"benchmark": "implicit_solve", "device": str(jax.devices()[0]),
              "platform": jax.devices()[0].platform, "host": platform.node(), "cpus": os.cpu_count(),
              "jax": jax.__version__, "dtype": "float32" if args.float32 else "float64",
              "command": "python -u bench/" + " ".join([Path(__file__).name] + list(argv or sys.argv[1:])),
              "programs": {}}
    for name, (_, arg) in programs.items():
        times = {v: [] for v in variants}
        for _ in range(args.repeats):
            for v in variants:
                t = time.perf_counter()
                jax.block_until_ready(compiled[v, name](arg))
                times[v].append(time.perf_counter() - t)
        outs = [jax.tree_util.tree_leaves(compiled[v, name](arg)) for v in variants]
        diff = max(float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))
                                / (np.abs(np.asarray(a, float)) + 1e-300))) for a, b in zip(*outs))
        each = {v: [r["compile_cpu_s"] for r in rows if r["program"] == name and r["variant"] == v]
                for v in variants}
        comp = {v: float(np.median(c)) for v, c in each.items()}
        entry = {v: {"compile_cpu_s": round(comp[v], 2), "compile_cpu_s_each": [round(c, 2) for c in each[v]],
                     "run_median_ms": round(1e3 * float(np.median(times[v])), 3)} for v in variants}
        entry["compile_ratio"] = round(comp["implicit"] / comp["unrolled_autodiff"], 3)
        entry["run_ratio"] = round(float(np.median(times["implicit"]) / np.median(times["unrolled_autodiff"])), 3)
        entry["max_relative_difference"] = diff
        result["programs"][name] = entry
        print(f"{name:22s} compile {comp['unrolled_autodiff']:5.1f} -> {comp['implicit']:5.1f} CPU-s, run "
              f"{entry['unrolled_autodiff']['run_median_ms']:8.2f} -> {entry['implicit']['run_median_ms']:8.2f} ms, "
              f"max rel diff {diff:.1e}", flush=True)
    out = args.out or REPO / "bench" / "results" / f"implicit_solve_{result['platform']}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
