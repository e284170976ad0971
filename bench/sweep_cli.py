"""What users wait for: ``diffcell sweep`` as new processes, empty cache then warm (issue 25).

For every code under test (``--code LABEL=PATH``: a folder whose ``diffcell`` package is imported,
e.g. a ``pip install --target`` of the package's wheel, or ``.`` for the installed one) and every
config variant (``default``: the config as it is; ``float32``: ``--set float64=false``;
``no_extended``: ``--set extended.enabled=false``, for codes that have the extended GA), runs

1. ``python -m diffcell.cli sweep CONFIG --out DIR --quiet`` with an empty persistent
   compilation cache (``DIFFCELL_CACHE_DIR``, a new folder), then
2. the same command into a new run directory with the cache the first run filled,

each in a fresh process started from a temporary folder outside the repository (so that a
source tree does not shadow the package under test). Reported per run: the process wall time,
its CPU seconds (user + sys of the child), the manifest's ``runs_time_s`` and the runs stored.
The codes run one after another per variant, in the order given, on the same machine in the same
call: list the baseline first and compare ratios, not lone times. Also compared: each record's
design variables and F against the first code's (same protocol, same seeds).

    python -u bench/sweep_cli.py --code base=/tmp/base --code head=/tmp/head --out results.json
    python -u bench/sweep_cli.py --code head=. --variants default      # the installed package
    git show 76266fb:configs/sweeps/thesis.yaml > /tmp/thesis_base.yaml   # a baseline's own config
    python -u bench/sweep_cli.py --code base=/tmp/base --config-for base=/tmp/thesis_base.yaml ...

``--extra-path`` is put after each code's folder on ``PYTHONPATH`` (the dependencies' folder on
a machine where they are not installed).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
VARIANTS = {"default": [], "float32": ["--set", "float64=false"],
            # the thesis sweep without issue 27's extended GA (its seeds and polishes)
            "no_extended": ["--set", "extended.enabled=false"]}


def log(msg: str) -> None:
    print(f"[sweep_cli {time.strftime('%H:%M:%S')}] {msg}", flush=True)


# model settings added after 76266fb, at the value that gives 76266fb's model: left out of the
# comparison key, so that a baseline's records match this code's
_LATER_DEFAULTS = {"workspace_floor": "shell_centres"}


def _records(out: Path) -> dict:
    """The stored records by what the run is (not by run id: the id's hash changes with the
    package version, so two codes' ids differ)."""
    recs = {}
    for p in sorted(out.glob("runs/*/result.json")):
        r = json.loads(p.read_text())
        model = {k: v for k, v in (r.get("model") or {}).items() if k not in _LATER_DEFAULTS or _LATER_DEFAULTS[k] != v}
        key = json.dumps([r["geometry"], r["case"], r["k1"], r["k2"], r["method"], r["seed"],
                          r.get("options"), model], sort_keys=True)
        recs[key] = {"F": r["F"], "variables": r["variables"], "evaluations": r["evaluations"]}
    return recs


def one_sweep(config: Path, code: str, extra_path: str, cache: Path, out: Path, sets: list[str],
              timeout: float) -> dict:
    """One ``diffcell sweep`` process; its wall and CPU seconds, manifest time, stored runs."""
    env = dict(os.environ, DIFFCELL_CACHE_DIR=str(cache), PYTHONUNBUFFERED="1")
    paths = [p for p in (None if code == "." else str(Path(code).resolve()), extra_path) if p]
    if paths:
        env["PYTHONPATH"] = os.pathsep.join(paths + [env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    cmd = [sys.executable, "-m", "diffcell.cli", "sweep", str(config), "--out", str(out), "--quiet", *sets]
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as cwd:
        proc = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    manifest = {}
    if (out / "manifest.json").exists():
        manifest = json.loads((out / "manifest.json").read_text())
    times = []
    for p in out.glob("runs/*/result.json"):
        r = json.loads(p.read_text())
        times.append((r.get("wall_time_s") or 0.0, r.get("method"), r.get("geometry"), r.get("case")))
    by_method: dict = {}
    for t, method, *_ in times:
        by_method[method] = round(by_method.get(method, 0.0) + t, 2)
    return {"wall_s": round(wall, 2), "cpu_s": round((cpu1.ru_utime - cpu0.ru_utime)
                                                     + (cpu1.ru_stime - cpu0.ru_stime), 1),
            "returncode": proc.returncode, "runs_time_s": manifest.get("runs_time_s"),
            "runs_stored": len(list(out.glob("runs/*/result.json"))),
            # each record's own wall_time_s (runs overlap in lanes: not additive to wall_s)
            "record_seconds_by_method": by_method,
            "slowest_records": [list(t) for t in sorted(times, key=lambda t: -t[0])[:6]],
            "stdout_tail": proc.stdout[-400:], "stderr_tail": proc.stderr[-1500:] if proc.returncode else "",
            "warp_notice_lines": sum("Failed to import" in line
                                     for line in (proc.stdout + proc.stderr).splitlines())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--code", action="append", required=True, metavar="LABEL=PATH",
                    help="code under test (repeatable; the first is the baseline)")
    ap.add_argument("--config", type=Path, default=REPO / "configs" / "sweeps" / "thesis.yaml")
    ap.add_argument("--config-for", action="append", default=[], metavar="LABEL=FILE",
                    help="a code's own config (a baseline that predates keys of --config: its "
                         "commit's configs/sweeps/thesis.yaml, from git show)")
    ap.add_argument("--variants", default="default,float32",
                    help="comma-separated: default, float32, no_extended")
    ap.add_argument("--extra-path", default="", help="appended to each code's PYTHONPATH")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per sweep process")
    ap.add_argument("--out", type=Path, required=True, help="JSON result (rewritten after each run)")
    args = ap.parse_args()
    codes = [c.split("=", 1) for c in args.code]
    if any(len(c) != 2 for c in codes):
        ap.error("--code takes LABEL=PATH")
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; choose from {sorted(VARIANTS)}")
    own = dict(c.split("=", 1) for c in args.config_for)
    configs = {label: Path(own.get(label, args.config)) for label, _ in codes}
    result = {"config": str(args.config), "configs": {k: str(v) for k, v in configs.items()}, "host": platform.node(), "cpus": os.cpu_count(),
              "python": sys.version.split()[0], "started": time.strftime("%Y-%m-%d %H:%M:%S"),
              "runs": []}
    work = Path(tempfile.mkdtemp(prefix="sweep_cli-"))
    reference: dict = {}
    for variant in variants:
        for label, code in codes:
            cache = work / f"cache-{label}-{variant}"
            for phase in ("cold", "warm"):
                out = work / f"{label}-{variant}-{phase}"
                log(f"{label} {variant} {phase} ...")
                row = {"code": label, "variant": variant, "cache": phase,
                       **one_sweep(configs[label], code, args.extra_path, cache, out, VARIANTS[variant],
                                   args.timeout)}
                recs = _records(out)
                ref = reference.setdefault(variant, recs)
                same = [k for k in recs if k in ref and recs[k]["variables"] == ref[k]["variables"]]
                row["records_same_design_as_first_code"] = f"{len(same)}/{len(recs)}"
                row["max_rel_F_diff_to_first_code"] = max(
                    (abs(recs[k]["F"] - ref[k]["F"]) / max(abs(ref[k]["F"]), 1e-12)
                     for k in recs if k in ref and recs[k]["F"] is not None and ref[k]["F"] is not None),
                    default=None)
                row["records_F"] = {k: {"F": v["F"], "evaluations": v["evaluations"]}
                                    for k, v in recs.items()}
                result["runs"].append(row)
                log(f"{label} {variant} {phase}: {row['wall_s']} s wall, {row['cpu_s']} CPU-s, "
                    f"rc {row['returncode']}, {row['runs_stored']} runs")
                args.out.parent.mkdir(parents=True, exist_ok=True)
                args.out.write_text(json.dumps(result, indent=1))
    base = codes[0][0]
    for row in result["runs"]:
        b = next(r for r in result["runs"] if r["code"] == base and r["variant"] == row["variant"]
                 and r["cache"] == row["cache"])
        row["ratio_to_first_code"] = round(row["wall_s"] / b["wall_s"], 3) if b["wall_s"] else None
    args.out.write_text(json.dumps(result, indent=1))
    for row in result["runs"]:
        log(f"{row['code']:>6} {row['variant']:>8} {row['cache']:>5}: {row['wall_s']:7.1f} s "
            f"(x{row['ratio_to_first_code']}), {row['cpu_s']} CPU-s, designs {row['records_same_design_as_first_code']}")


if __name__ == "__main__":
    main()
