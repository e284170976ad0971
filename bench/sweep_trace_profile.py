"""Where a sweep's process spends its JAX time: tracing, lowering, compiling, cache reads.

Runs ``diffcell sweep CONFIG`` in this process (the CLI's own code path) with JAX's monitoring
listeners on, and reports, per event (``jaxpr_trace``, ``jaxpr_to_mlir_module``,
``backend_compile``, persistent-cache retrieval) and per function name, the seconds summed over
the run and the number of times. Lanes run in threads, so the sums overlap in wall time: read
them as "work the run did", next to the process's wall time.

    python -u bench/sweep_trace_profile.py configs/sweeps/thesis.yaml --out profile.json \
        [--cache DIR] [--set KEY=VALUE ...]

Run it twice with the same ``--cache`` for a warm-cache profile.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

t_start = time.perf_counter()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--out", required=True, help="JSON report")
    ap.add_argument("--cache", default=None, help="persistent compilation cache folder")
    ap.add_argument("--run-dir", default=None, help="sweep output folder (default: a new temp folder)")
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args()

    import jax.monitoring as monitoring

    lock = threading.Lock()
    totals: dict = collections.defaultdict(lambda: [0.0, 0])

    def on_duration(event: str, duration: float, **kw) -> None:
        name = kw.get("fun_name", "")
        with lock:
            for key in ((event, ""), (event, name)):
                totals[key][0] += duration
                totals[key][1] += 1

    monitoring.register_event_duration_secs_listener(on_duration)

    run_dir = args.run_dir or tempfile.mkdtemp(prefix="sweep-profile-")
    argv = ["sweep", args.config, "--out", run_dir, "--quiet"]
    for s in args.sets:
        argv += ["--set", s]
    if args.cache:
        import os
        os.environ["DIFFCELL_CACHE_DIR"] = args.cache  # read by the CLI shell, as a user sets it
    t_import = time.perf_counter()
    from diffcell.cli import app
    import_s = time.perf_counter() - t_import
    t0 = time.perf_counter()
    code = 0
    try:
        app(argv, standalone_mode=False)
    except SystemExit as exc:
        code = int(exc.code or 0)
    sweep_s = time.perf_counter() - t0

    events = {}
    for (event, name), (secs, n) in totals.items():
        if name == "":
            events[event] = {"seconds": round(secs, 3), "count": n}
    per_function = sorted(((secs, n, event, name) for (event, name), (secs, n) in totals.items()
                           if name), reverse=True)[:args.top]
    report = {
        "config": args.config, "sets": args.sets, "cache": args.cache, "returncode": code,
        "import_cli_s": round(import_s, 3), "sweep_s": round(sweep_s, 3),
        "process_s": round(time.perf_counter() - t_start, 3), "events": events,
        "top": [{"event": e.rsplit("/", 1)[-1], "function": f, "seconds": round(s, 3), "count": n}
                for s, n, e, f in per_function],
    }
    Path(args.out).write_text(json.dumps(report, indent=1))
    print(json.dumps({k: report[k] for k in ("import_cli_s", "sweep_s", "process_s", "events")},
                     indent=1))
    for row in report["top"]:
        print(f"{row['seconds']:8.3f} s {row['count']:5d}x  {row['event']:40s} {row['function']}")
    sys.exit(code)


if __name__ == "__main__":
    main()
