"""The thesis sweep after compilation, in one process, with a per-part breakdown (issue 4).

``bench/sweep.py`` times whole ``diffcell sweep`` processes (cold and warm persistent cache); a
warm process still traces every program again. This script measures what the goal "under 10 s
after compilation" names: the sweep's work (optimisers, re-evaluations with both evaluators, the
off-task tables; figures and file writes aside) run a second time in the same process, where
every program is compiled and traced already.

1. ``first``: :func:`diffcell.jobs.sweep_runs.run_sweep` over every spec of the config, lanes on
   (the CLI's default), then the off-task tables: everything is traced and compiled.
2. ``serial``: the same again with one lane, each group's optimisation and re-evaluation timed
   (``parts``): where the time after compilation goes.
3. ``lanes``: the same again with the CLI's lanes: the sweep after compilation.

``--no-serial`` skips pass 2 (a shorter run when device time is short).

The records of the three passes are compared (``x``, ``F`` and evaluation counts equal: the
sweep is deterministic whatever its order). Run from the repository root::

    python -u bench/sweep_after_compile.py --float32              # GPU
    python -u bench/sweep_after_compile.py --quick                # smoke sweep (CPU check)

``--set KEY=VALUE`` overrides config keys as ``diffcell sweep --set`` does.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
T0 = time.perf_counter()


def log(msg: str) -> None:
    print(f"[bench/sweep_after_compile {time.perf_counter() - T0:7.1f} s] {msg}", flush=True)


class _JaxEvents:
    """JAX's trace / lowering / XLA-compile durations during a pass (``jax.monitoring``): per
    kind the count, the summed seconds (threads and nested traces counted twice), the seconds in
    which at least one was going on (the union of the intervals) and when the last one ended,
    from the pass's start. Tracing holds the GIL, so its union is a floor on the pass."""

    KINDS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
             "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
             "/jax/core/compile/backend_compile_duration": "compile"}

    def __init__(self):
        import jax

        self.t0, self.on, self.intervals = time.perf_counter(), True, []

        def listen(name, duration, **_):
            if self.on and name in self.KINDS:
                end = time.perf_counter() - self.t0
                self.intervals.append((self.KINDS[name], end - duration, end))

        jax.monitoring.register_event_duration_secs_listener(listen)

    def stop(self) -> None:
        self.on = False

    def summary(self) -> dict:
        out = {}
        for kind in self.KINDS.values():
            spans = sorted((a, b) for k, a, b in self.intervals if k == kind)
            busy, reach = 0.0, float("-inf")
            for a, b in spans:  # union of the intervals
                if b > reach:
                    busy += b - max(a, reach)
                    reach = b
            out[kind] = {"count": len(spans), "summed_s": sum(b - a for a, b in spans),
                         "busy_s": busy, "last_end_s": max((b for _, b in spans), default=0.0)}
        return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="configs/sweeps/smoke.yaml")
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--float32", action="store_true", help="--set float64=false (GPU speed)")
    ap.add_argument("--no-serial", action="store_true",
                    help="skip the serial pass (its per-part times): first pass and lanes only")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", type=Path, default=None,
                    help="JSON output (default bench/results/sweep_after_compile_<platform>.json)")
    args = ap.parse_args(argv)

    from bench._checkout import map_root_packages

    map_root_packages()
    from diffcell.cli import _setup_jax
    from diffcell.config import SweepConfig, load_config

    config = args.config or REPO / "configs" / "sweeps" / ("smoke.yaml" if args.quick else "thesis.yaml")
    overrides = list(args.overrides) + (["float64=false"] if args.float32 else []) + ["figures=false"]
    cfg = load_config(config, SweepConfig, overrides)
    _setup_jax(cfg.float64, gpu_autotune=False)  # as `diffcell sweep`: before anything builds arrays
    import jax

    import diffcell.jobs.sweep_runs as sweep
    from diffcell.jobs import sweep as job

    specs = job.sweep_specs(cfg)
    model = cfg.model.options()
    dev = jax.devices()[0]
    result = {"benchmark": "sweep_after_compile", "config": str(config.relative_to(REPO)),
              "overrides": overrides, "device": getattr(dev, "device_kind", str(dev)),
              "platform": dev.platform, "jax": jax.__version__, "host": platform.node(),
              "cpus": os.cpu_count(), "runs": len(specs), "workers": sweep.default_workers(),
              "environment": {k: v for k, v in os.environ.items()
                              if k.startswith("DIFFCELL_") or k == "XLA_FLAGS"},
              "command": "python -u bench/sweep_after_compile.py "
                         + " ".join(sys.argv[1:] if argv is None else argv)}
    out = args.out or REPO / "bench" / "results" / f"sweep_after_compile_{dev.platform}.json"

    parts: dict = defaultdict(float)
    timing = {"on": False}
    optimise, metrics = sweep._optimise_group, sweep._metrics

    def timed_optimise(group, n_dev, batch):
        t = time.perf_counter()
        raws = optimise(group, n_dev, batch)
        if timing["on"]:
            parts[f"optimise {group[0].method} {group[0].geometry} x{len(group)}"] += time.perf_counter() - t
        return raws

    def timed_metrics(group, X, evaluator=None):
        t = time.perf_counter()
        res = metrics(group, X, evaluator)
        if timing["on"]:
            parts[f"re-evaluate {evaluator or 'own'}"] += time.perf_counter() - t
        return res

    complete = sweep._complete_other_evaluator

    def timed_complete(pending):
        t = time.perf_counter()
        res = complete(pending)
        if timing["on"]:
            parts[f"re-evaluate other, deferred ({len(pending)} designs)"] += time.perf_counter() - t
        return res

    sweep._optimise_group, sweep._metrics = timed_optimise, timed_metrics
    sweep._complete_other_evaluator = timed_complete

    def one_pass(label: str, workers: int | None) -> tuple[dict, float]:
        t = time.perf_counter()
        execution = dataclasses.replace(cfg.execution.sweep_execution(), workers=workers)
        records = {s.id: rec for s, rec in sweep.run_sweep(specs, reevaluate_other=cfg.reevaluate,
                                                          execution=execution)}  # the last of a run wins
        t_runs = time.perf_counter() - t
        if cfg.off_task:
            grid = job.studies(cfg, records).get("grid", [])
            t1 = time.perf_counter()
            job.cross_case_rows(grid, model)
            job.robustness_rows(grid, model)
            if timing["on"]:
                parts["off-task tables"] += time.perf_counter() - t1
        wall = time.perf_counter() - t
        log(f"{label}: {wall:.2f} s ({t_runs:.2f} s in the runs)")
        result[label] = {"wall_s": wall, "runs_s": t_runs}
        return records, wall

    events = _JaxEvents()
    first, _ = one_pass("first", None)
    result["first"]["jax_events"] = events.summary()
    events.stop()
    for kind, e in result["first"]["jax_events"].items():
        log(f"  first pass {kind:8s} {e['count']:4d} events, {e['summed_s']:7.1f} s summed, "
            f"{e['busy_s']:6.1f} s with one or more going on, the last ending at {e['last_end_s']:.1f} s")
    if args.no_serial:
        serial = first
    else:
        timing["on"] = True
        serial, _ = one_pass("serial", 1)
        timing["on"] = False
        result["serial"]["parts"] = dict(sorted(parts.items(), key=lambda kv: -kv[1]))
    lanes, _ = one_pass("lanes", None)

    def same(a: dict, b: dict) -> bool:
        return all(a[i]["x" if "x" in a[i] else "variables"] == b[i]["x" if "x" in b[i] else "variables"]
                   and a[i]["F"] == b[i]["F"] and a[i]["evaluations"] == b[i]["evaluations"] for i in a)

    result["records_identical"] = {"lanes_vs_first": same(first, lanes),
                                   **({} if args.no_serial else {"serial_vs_first": same(first, serial)})}
    result["baselines"] = {  # the SciPy baselines' counts (GlobalSearch: its speculation)
        r["method"]: {"F": r["F"], "evaluations": r["evaluations"],
                      **{k: v for k, v in r.get("extra", {}).items()
                         if k in ("local_solves", "n_local_solves", "solve_rounds",
                                  "speculative_evaluations", "constraint_evaluations")}}
        for r in lanes.values() if r.get("method") in sweep.BASELINES}
    # every run's optimum and counts, to compare processes (e.g. two GPU processes: the same?)
    result["records"] = {i: {"x": r["x" if "x" in r else "variables"], "F": r["F"],
                             "evaluations": r["evaluations"]} for i, r in sorted(lanes.items())}
    result["after_compilation_s"] = result["lanes"]["wall_s"]
    result["compilation_s"] = result["first"]["wall_s"] - result["lanes"]["wall_s"]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    for name, s in result.get("serial", {}).get("parts", {}).items():
        log(f"  {name:42s} {s:8.3f} s")
    log(f"wrote {out}: after compilation {result['after_compilation_s']:.2f} s (lanes), "
        f"first pass {result['first']['wall_s']:.1f} s, identical {result['records_identical']}")


if __name__ == "__main__":
    main()
