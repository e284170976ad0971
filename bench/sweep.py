"""Whole thesis sweep: wall time, time after compilation, compile time (issue 4; BENCHMARKS.md).

Runs ``diffcell sweep`` twice into fresh run directories with the same, initially empty,
persistent compilation cache (JAX's, which the CLI turns on by default):

1. cold: every program is compiled (and stored in the cache);
2. warm: the programs come from the cache.

Reported per run: the process wall time, the time spent in the sweep's runs (manifest
``runs_time_s``: optimisers, re-evaluations), the compiled programs' own run time summed over
the runs (``batch_wall_time_s`` of each batch, i.e. the time after compilation), and the compile
time the GA batches reported. ``cold - warm`` wall time estimates the compilation the cache
saves. Figures are off by default (matplotlib on the host is not what is measured; ``--figures``
turns them on).

    python bench/sweep.py                 # configs/sweeps/thesis.yaml (GPU)
    python bench/sweep.py --quick         # configs/sweeps/smoke.yaml (CPU check)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def _sweep(config: Path, out: Path, cache: Path, overrides: list[str]) -> dict:
    env = dict(os.environ, DIFFCELL_CACHE_DIR=str(cache))
    cmd = [sys.executable, "-m", "diffcell.cli", "sweep", str(config), "--out", str(out), "--quiet"]
    for o in overrides:
        cmd += ["--set", o]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=REPO)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"sweep failed ({r.returncode}):\n{r.stderr[-4000:]}")
    manifest = json.loads((out / "manifest.json").read_text())
    batches, compiles, evaluations, runs = {}, {}, 0, 0
    for p in sorted(out.glob("runs/*/result.json")):
        rec = json.loads(p.read_text())
        runs += 1
        evaluations += rec["evaluations"]
        # runs of one batch share one program run: count each batch once
        key = (rec["geometry"], rec["case"], rec["method"], json.dumps(rec["options"], sort_keys=True),
               rec["batch_wall_time_s"])
        batches[key] = rec["batch_wall_time_s"]
        compiles[key] = rec["compile_time_s"]
    return {"wall_s": wall, "runs_time_s": manifest["runs_time_s"], "total_time_s": manifest["total_time_s"],
            "programs_run_s": sum(batches.values()), "optimiser_compile_s": sum(compiles.values()),
            "runs": runs, "batches": len(batches), "evaluations": evaluations,
            "devices": manifest.get("devices")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="the smoke sweep (CPU check)")
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--float32", action="store_true", help="--set float64=false (GPU speed)")
    ap.add_argument("--figures", action="store_true", help="keep the figures on")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", type=Path, default=None, help="JSON output (default bench/results/sweep_<device>.json)")
    args = ap.parse_args(argv)
    config = args.config or REPO / "configs" / "sweeps" / ("smoke.yaml" if args.quick else "thesis.yaml")
    overrides = list(args.overrides)
    if args.float32:
        overrides.append("float64=false")
    if not args.figures:
        overrides.append("figures=false")
    with tempfile.TemporaryDirectory(prefix="diffcell-bench-sweep-") as tmp:
        tmp = Path(tmp)
        cold = _sweep(config, tmp / "cold", tmp / "cache", overrides)
        warm = _sweep(config, tmp / "warm", tmp / "cache", overrides)
    import jax

    res = {"benchmark": "sweep", "config": str(config.relative_to(REPO)) if config.is_relative_to(REPO) else str(config),
           "overrides": overrides, "quick": args.quick, "device": str(jax.devices()[0].device_kind),
           "platform": jax.devices()[0].platform, "host": platform.node(), "cpus": os.cpu_count(),
           "jax": jax.__version__, "cold_cache": cold, "warm_cache": warm,
           "compile_estimate_s": cold["wall_s"] - warm["wall_s"]}
    res["goals"] = {"after_compilation_under_10_s": warm["programs_run_s"] < 10.0,
                    "compilation_under_60_s": res["compile_estimate_s"] < 60.0}
    out = args.out or Path(__file__).parent / "results" / (
        f"sweep_{res['platform']}{'_quick' if args.quick else ''}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
