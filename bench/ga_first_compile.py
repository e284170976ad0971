"""What a research-code user waits for on a new problem: the first GA (issue 25, point 5).

In a NEW process (no persistent compilation cache: ``jax_enable_compilation_cache`` off), for a
10-variable problem written as a user would (constrained Rastrigin, ``Problem.from_single``):

1. ``run(GA(settings), problem, key)``: the first call, tracing + compilation + the run;
2. the same call again: the run alone (the baseline of the first call's cost);
3. a NEW ``Problem.from_single`` of the same functions and a changed budget
   (``max_evaluations``) and stall window: must reuse the compiled program (no compilation);
4. early stopping off (``stall_generations=None``): likewise.

Reported: each call's wall time, the XLA compilations it triggered and their seconds (JAX's
``jax_log_compiles`` lines), and ``first_call_minus_run_s`` (what compiling cost). Goal (issue
25): the first GA on a new 10-variable problem compiles in <= 3 s on the 2-core CPU.

    python -u bench/ga_first_compile.py --out bench/results/ga_first_compile_cpu.json
    PYTHONPATH=/tmp/base python -u bench/ga_first_compile.py   # a baseline build (its ga())
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import re
import time
from pathlib import Path

_COMPILE = re.compile(r"Finished XLA compilation of (\S+) in ([0-9.eE+-]+) sec")


class _Compiles(logging.Handler):
    def __init__(self):
        super().__init__()
        self.events: list[tuple[str, float]] = []

    def emit(self, record):
        m = _COMPILE.search(record.getMessage())
        if m:
            self.events.append((m.group(1), float(m.group(2))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dim", type=int, default=10)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    t_process = time.perf_counter()

    import jax

    jax.config.update("jax_enable_compilation_cache", False)
    jax.config.update("jax_log_compiles", True)
    handler = _Compiles()
    logging.getLogger("jax").addHandler(handler)
    logging.getLogger("jax").setLevel(logging.WARNING)
    import jax.numpy as jnp

    from diffcell.optim import GASettings, Problem

    try:  # the strategy runner; a baseline build without it runs diffcell.optim.ga
        from diffcell.optim import GA, run

        def optimise(settings, p, key):
            return run(GA(settings), p, key)
    except ImportError:
        from diffcell.optim import ga

        def optimise(settings, p, key):
            return ga(p, key, settings=settings)

    t_import = time.perf_counter() - t_process
    k = int(args.dim)

    def rastrigin(x):  # one design (k,) -> ()
        return 10.0 * k + jnp.sum(x * x - 10.0 * jnp.cos(2 * jnp.pi * x))

    def ring(x):  # one design -> (1,): stay inside the ball of radius 4
        return jnp.array([jnp.sum(x * x) - 16.0])

    def problem():
        return Problem.from_single(rastrigin, -5.12 * jnp.ones(k), 5.12 * jnp.ones(k),
                                   constraints_one=ring)

    rows = []

    def timed(label, settings, p, key):
        n0 = len(handler.events)
        t0 = time.perf_counter()
        try:
            res = optimise(settings(), p, key)
        except Exception as exc:  # noqa: BLE001  (a baseline without the feature)
            rows.append({"call": label, "error": f"{type(exc).__name__}: {exc}"})
            print(f"{label}: {type(exc).__name__}: {exc}", flush=True)
            return
        wall = time.perf_counter() - t0
        new = handler.events[n0:]
        rows.append({"call": label, "wall_s": round(wall, 3), "compiles": len(new),
                     "compile_s": round(sum(s for _, s in new), 3),
                     "programs": sorted({n for n, _ in new}), "f": float(res.f),
                     "evaluations": int(res.evaluations)})
        print(f"{label}: {wall:.3f} s, {len(new)} compiles ({sum(s for _, s in new):.2f} s), "
              f"f = {float(res.f):.4g}, {int(res.evaluations)} evaluations", flush=True)

    timed("first call", lambda: GASettings(generations=50), problem(), jax.random.PRNGKey(0))
    timed("same call again", lambda: GASettings(generations=50), problem(), jax.random.PRNGKey(0))
    timed("new Problem, budget 2000, stall 5",
          lambda: GASettings(generations=50, max_evaluations=2000, stall_generations=5),
          problem(), jax.random.PRNGKey(1))
    timed("early stopping off", lambda: GASettings(generations=50, stall_generations=None),
          problem(), jax.random.PRNGKey(2))
    result = {"device": f"{jax.devices()[0].device_kind} ({jax.default_backend()})",
              "cpus": os.cpu_count(), "host": platform.node(), "jax": jax.__version__,
              "dim": k, "import_s": round(t_import, 2), "calls": rows,
              "first_call_minus_run_s": (round(rows[0]["wall_s"] - rows[1]["wall_s"], 3)
                                         if "wall_s" in rows[0] and "wall_s" in rows[1] else None),
              "goal_s": 3.0, "process_s": round(time.perf_counter() - t_process, 2)}
    print(json.dumps({k: v for k, v in result.items() if k != "calls"}), flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
