"""SG4 case I GA with the thesis settings (issue 4; BENCHMARKS.md).

Two versions of the SAME GA (diffcell.optim.ga_run: population 15 x 4 = 60, 50 generations,
stall 2 generations / 1e-6, elitism 3, crossover fraction 0.8), measured in one run:

* vectorised: the whole GA, all generations, is one compiled program (``lax.while_loop``) with
  one batched evaluation of the hexapod model per generation;
* Python loop: the same compiled GA, but each generation's batch is evaluated on the host by a
  Python loop over the designs calling a jitted single-design evaluation (through
  ``jax.pure_callback``), what a straightforward port of MATLAB's ga with a per-design model
  does.

Both are timed after compilation (best of ``--repeats``); both start from the same key, so they
run the same generations (their evaluation counts are reported; the speed-up per evaluation is
reported too in case they differ).

    python bench/optim_ga.py                       # thesis settings (GPU)
    python bench/optim_ga.py --quick               # small sizes (CPU check)

Precision follows JAX's default (float32 unless JAX_ENABLE_X64=1).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.optim import GASettings, ga_run
from diffcell.optim.ga import TERMINATION_CODES
from diffcell.optim.hexapod import hexapod_model


def _best_time(fn, repeats):
    out = jax.block_until_ready(fn())  # warm-up (and compile, for jitted functions)
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t)
    return best, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="coarse sampling, 5 generations (CPU)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--loop-repeats", type=int, default=1, help="repeats of the slow Python-loop version")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="JSON output (default bench/results/optim_ga_<device>.json)")
    args = ap.parse_args(argv)

    dt, n_slices, generations = (0.1, 16, 5) if args.quick else (0.01, 48, 50)
    model = hexapod_model("sg4", "I", dt=dt, n_slices=n_slices)
    g = model.geometry
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    settings = GASettings(generations=generations, tolerance=1e-6, stall_generations=2).resolve(g.dim)
    lower, upper, x0 = (jnp.asarray(a, dtype) for a in (g.lower, g.upper, g.x0))
    key = jax.random.PRNGKey(args.seed)
    k1, k2 = jnp.asarray(0.1, dtype), jnp.asarray(100.0, dtype)

    def batched(x):
        out = model.evaluate(x, k1, k2)
        return out["F"], out["constraints"]

    one = jax.jit(lambda x: batched(x[None]))  # a jitted single-design evaluation

    def looped(x):
        def host(xs):
            xs = np.asarray(xs)
            rows = [one(jnp.asarray(r)) for r in xs]  # one launch per design
            return (np.stack([np.asarray(f)[0] for f, _ in rows]).astype(xs.dtype),
                    np.stack([np.asarray(c)[0] for _, c in rows]).astype(xs.dtype))

        shapes = jax.eval_shape(batched, x)
        return jax.pure_callback(host, shapes, x)

    def program(evaluate):
        run = jax.jit(lambda key: ga_run(None, lower, upper, key, x0, settings, cost_and_constraints=evaluate))
        t0 = time.perf_counter()
        exe = run.lower(key).compile()
        return exe, time.perf_counter() - t0

    vec, t_compile_vec = program(batched)
    t_vec, out_vec = _best_time(lambda: vec(key), args.repeats)
    loop, t_compile_loop = program(looped)
    jax.block_until_ready(one(x0))  # compile the single-design evaluation before timing
    t_loop, out_loop = _best_time(lambda: loop(key), args.loop_repeats)

    def summary(out, t):
        ev = int(out.evaluations)
        return {"seconds": t, "evaluations": ev, "generations": int(out.generations),
                "termination": TERMINATION_CODES[int(out.termination)], "best_f": float(out.best_f),
                "evaluations_per_s": ev / t}

    res = {
        "benchmark": "optim_ga", "quick": args.quick,
        "device": str(jax.devices()[0].device_kind), "platform": jax.devices()[0].platform,
        "host": platform.node(), "jax": jax.__version__, "dtype": str(jnp.dtype(dtype)),
        "problem": {"geometry": "sg4", "case": "I", "k1": 0.1, "k2": 100.0, "dt": dt, "n_slices": n_slices},
        "settings": {"population": settings.population, "generations": settings.generations,
                     "tolerance": settings.tolerance, "stall_generations": settings.stall_generations},
        "vectorised": {**summary(out_vec, t_vec), "compile_s": t_compile_vec},
        "python_loop": {**summary(out_loop, t_loop), "compile_s": t_compile_loop},
    }
    res["speedup"] = t_loop / t_vec
    res["speedup_per_evaluation"] = (res["python_loop"]["seconds"] / res["python_loop"]["evaluations"]) / (
        res["vectorised"]["seconds"] / res["vectorised"]["evaluations"])
    res["goals"] = {"vectorised_under_0.1_s": t_vec < 0.1, "speedup_at_least_1000x": res["speedup"] >= 1000}
    out = args.out or Path(__file__).parent / "results" / (
        f"optim_ga_{res['platform']}{'_quick' if args.quick else ''}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
