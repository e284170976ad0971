"""Where the SciPy baselines' evaluations are cheapest: per-call cost of each local-solve program
on each device, and MultiStart's wall time in each ``local_solves`` mode (issue 25).

The thesis comparison's problem (SG4, case I, k1 = 0.1, k2 = 100, dt = 0.02 s, 48 slices).
For every device JAX sees (the accelerator and the host's CPU):

* ``lockstep``: :func:`~diffcell.optim.baselines.lockstep_program` (value, gradient,
  constraints, Jacobian of 32 rows), one call with the answer fetched;
* ``value_and_grad`` / ``constraints`` / ``constraints_jac``: the sequential programs of one design;

then MultiStart (``--points`` starts, the source's 30) in each mode, its wall time after
compilation (one warm-up solve first), its evaluations and, for lockstep, its calls. The time
outside the program calls is the host's (SLSQP, threads).

    python -u bench/local_solve_costs.py --out local_solve_costs.json [--float32] [--repeats 30]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def _per_call(fn, arg, repeats: int) -> float:
    import jax

    jax.device_get(fn(arg))  # compiled and warm
    t = time.perf_counter()
    for _ in range(repeats):
        jax.device_get(fn(arg))
    return (time.perf_counter() - t) / repeats


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--float32", action="store_true", help="float32 (default float64, as the thesis config)")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--points", type=int, default=30, help="MultiStart's start points")
    ap.add_argument("--dt", type=float, default=0.02)
    ap.add_argument("--modes", default="lockstep,host_threads,sequential")
    args = ap.parse_args(argv)

    sys.path.insert(0, str(REPO))
    from bench._checkout import map_root_packages

    map_root_packages()
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", not args.float32)
    from diffcell.hexapod.problem import hexapod_problem
    from diffcell.optim import baselines as B

    problem = hexapod_problem("sg4", "I", 0.1, 100.0, dt=args.dt, n_slices=48)
    x0 = np.asarray(problem.x0, dtype=np.float64)
    X = np.repeat(x0[None], B.LOCKSTEP_ROWS, axis=0)
    devices = [jax.devices()[0]] + ([jax.local_devices(backend="cpu")[0]]
                                    if jax.default_backend() != "cpu" else [])
    calls = []
    for device in devices:
        with jax.default_device(device):
            B.lockstep_program.cache_clear()
            B._local_functions.cache_clear()
            prog = B.lockstep_program(problem)
            fns = B.local_functions(problem)
            for name, fn, arg in (("lockstep", prog, X), ("value_and_grad", fns.value_and_grad, x0),
                                  ("constraints", fns.constraints, x0),
                                  ("constraints_jac", fns.constraints_jac, x0)):
                ms = 1e3 * _per_call(fn, arg, args.repeats)
                calls.append({"device": str(device), "program": name, "ms_per_call": round(ms, 3)})
                print(json.dumps(calls[-1]), flush=True)
    B.lockstep_program.cache_clear()
    B._local_functions.cache_clear()

    inside = {"s": 0.0, "calls": 0}
    run = B._Lockstep._run

    def timed_run(self):
        t = time.perf_counter()
        run(self)
        inside["s"] += time.perf_counter() - t
        inside["calls"] += 1

    B._Lockstep._run = timed_run
    multistart = []
    for mode in args.modes.split(","):
        B.multistart_sqp(problem, key=1, n_points=2, local_solves=mode)  # compiles this mode's programs
        inside.update(s=0.0, calls=0)
        t = time.perf_counter()
        r = B.multistart_sqp(problem, key=0, n_points=args.points, local_solves=mode)
        wall = time.perf_counter() - t
        row = {"mode": mode, "wall_s": round(wall, 3), "evaluations": r.evaluations, "F": r.f,
               "lockstep_calls": inside["calls"], "inside_lockstep_calls_s": round(inside["s"], 3)}
        multistart.append(row)
        print(json.dumps(row), flush=True)
    result = {"benchmark": "local_solve_costs", "device": str(jax.devices()[0]),
              "device_kind": jax.devices()[0].device_kind, "host": platform.node(),
              "jax": jax.__version__, "float64": not args.float32, "dt": args.dt,
              "command": "python -u bench/local_solve_costs.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "calls": calls, "multistart": multistart}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
