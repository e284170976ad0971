"""GlobalSearch's rounds of lockstep calls with and without speculation, counted on a CPU (issue 4).

On a GPU each lockstep call (value, gradient, constraints and Jacobian of up to 32 designs) is
latency-bound (~2.5 ms on an H200, ``bench/gpu_command_buffers.py``), so GlobalSearch's time
after compilation is about its number of lockstep calls. This counts them for the thesis
comparison's GlobalSearch (SG4, case I, k1 = 0.1, k2 = 100, 10 000 trial points, float32 as on a
GPU) without a GPU: the speculative algorithm runs as in lockstep mode, but each round's solves
run one after another with the CPU's sequential programs, and a round is counted as the largest
number of evaluations among its solves (each evaluation is one request; a lockstep round makes
as many calls as its longest solve). One solve at a time would make one call per evaluation.

    python -u bench/global_search_rounds.py          # ~2-4 min on the 2-core CPU
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trial-points", type=int, default=10000)
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "global_search_rounds_cpu.json")
    args = ap.parse_args(argv)

    from bench._checkout import map_root_packages

    map_root_packages()
    import jax

    jax.config.update("jax_enable_x64", False)  # float32, as the sweep on a GPU
    from diffcell.optim import baselines as B
    from diffcell.hexapod.problem import hexapod_problem

    problem = hexapod_problem("sg4", "I", 0.1, 100.0, dt=0.02, n_slices=48)
    rounds: list[list[int]] = []

    def one_after_another(problem, starts, caps, solve_args):  # stands in for _lockstep_solves
        fns = B.local_functions(problem)
        outs = [B._sqp_solve(problem, fns, s, c, *solve_args) for s, c in zip(starts, caps)]
        rounds.append([o["evaluations"] for o in outs])
        return outs

    B._lockstep_solves = one_after_another
    t = time.perf_counter()
    r = B.global_search(problem, key=0, trial_points=args.trial_points, stage_one_points=20,
                        local_solves="lockstep")
    result = {
        "benchmark": "global_search_rounds", "device": "cpu (counts only)", "jax": jax.__version__,
        "command": "python -u bench/global_search_rounds.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "F": r.f, "evaluations": r.evaluations, "n_local_solves": r.extra["n_local_solves"],
        "solve_rounds": r.extra["solve_rounds"],
        "speculative_evaluations": r.extra["speculative_evaluations"],
        "unused_speculative_solves": r.extra["unused_speculative_solves"],
        "round_sizes": [len(x) for x in rounds], "round_max_evaluations": [max(x) for x in rounds],
        "lockstep_calls_speculative": sum(max(x) for x in rounds),
        "lockstep_calls_one_at_a_time": r.extra["local_evaluations"],
        "wall_s": time.perf_counter() - t,
    }
    result["call_ratio"] = result["lockstep_calls_one_at_a_time"] / result["lockstep_calls_speculative"]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
