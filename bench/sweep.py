"""Whole thesis sweep: wall time, time after compilation, compile time (issue 4; BENCHMARKS.md).

Runs ``diffcell sweep`` twice into fresh run directories with the same, initially empty,
persistent compilation cache (JAX's, which the CLI turns on by default):

1. cold: every program is compiled (and stored in the cache);
2. warm: the programs come from the cache.

Reported per run: the process wall time, the time spent in the sweep's runs (manifest
``runs_time_s``: optimisers, re-evaluations), the compiled programs' own run time summed over
the runs (``batch_wall_time_s`` of each batch, i.e. the time after compilation), and the compile
time the GA batches reported (in the ``"engine"`` layout, the default, the GA and NSGA-II runs
advance together and their compilation is inside the engine's time: their reported compile time
is 0). ``cold - warm`` wall time estimates the compilation the cache
saves. Figures are off by default (matplotlib on the host is not what is measured; ``--figures``
turns them on).

    python -u bench/sweep.py                 # configs/sweeps/thesis.yaml (GPU)
    python -u bench/sweep.py --quick         # configs/sweeps/smoke.yaml (CPU check)
    python -u bench/sweep.py --log-compiles  # also: XLA compile count, seconds, slowest programs
    python -u bench/sweep.py --workers 1     # groups one after another (the sweep's default: min(cores, 4) lanes)

Progress (runs stored so far, elapsed time) goes to stdout every ``--progress-every`` seconds,
flushed; the JSON result is rewritten after each of the two sweeps. ``--max-seconds`` bounds the
whole script: a sweep still running when the budget is spent is killed and reported with
``timed_out: true`` and the runs it had stored (the warm run is skipped when the cold one used
the budget up).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
T_START = time.perf_counter()


def log(msg: str) -> None:
    print(f"[bench/sweep {time.perf_counter() - T_START:7.1f} s] {msg}", flush=True)


def _stored(out: Path) -> int:
    return len(list(out.glob("runs/*/result.json")))


_COMPILE_LINE = re.compile(r"Finished XLA compilation of (\S+) in ([0-9.eE+-]+) sec")


def compile_summary(stderr_text: str, top: int = 12) -> dict:
    """XLA compilations logged by a ``JAX_LOG_COMPILES=1`` process: count, seconds, the
    slowest programs (name, seconds) in the order they were compiled."""
    found = [(m.group(1), float(m.group(2))) for m in _COMPILE_LINE.finditer(stderr_text)]
    slow = sorted(range(len(found)), key=lambda i: -found[i][1])[:top]
    return {"xla_compiles": len(found), "xla_compile_s": sum(t for _, t in found),
            "xla_compiles_over_1s": sum(1 for _, t in found if t > 1.0),
            "xla_compile_s_under_1s": sum(t for _, t in found if t <= 1.0),
            "slowest": [{"program": found[i][0], "s": round(found[i][1], 3)} for i in sorted(slow)]}


def _sweep(label: str, config: Path, out: Path, cache: Path, overrides: list[str], budget: float,
           progress_every: float, log_compiles: bool = False, workers: int | None = None,
           profile: bool = False) -> dict:
    env = dict(os.environ, DIFFCELL_CACHE_DIR=str(cache))
    if workers is not None:
        overrides = [*overrides, f"execution.workers={workers}"]
    if log_compiles:
        env["JAX_LOG_COMPILES"] = "1"
    # The sweep runs in a child process, ``diffcell sweep`` through this script's ``--cli-child``
    # (the CLI unchanged; it also works from a source checkout that is not installed), or its
    # ``--profile-child`` with --profile.
    profile_path = out.parent / f"{label}.profile.json"
    child = ["--profile-child", str(profile_path)] if profile else ["--cli-child", "-"]
    cmd = [sys.executable, str(Path(__file__).resolve()), *child, "--", "sweep", str(config),
           "--out", str(out), "--quiet"]
    for o in overrides:
        cmd += ["--set", o]
    log(f"{label}: {' '.join(cmd[2:])}")
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with open(out.parent / f"{label}.stderr", "w") as err:
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=err, cwd=REPO,
                                start_new_session=True)
        timed_out, last = False, time.perf_counter()
        while proc.poll() is None:
            time.sleep(0.5)
            now = time.perf_counter()
            if now - t0 > budget:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                timed_out = True
                break
            if now - last >= progress_every:
                log(f"{label}: {_stored(out)} runs stored, {now - t0:.0f} s")
                last = now
    wall = time.perf_counter() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    if timed_out:
        log(f"{label}: budget spent after {wall:.0f} s, killed with {_stored(out)} runs stored")
        compiles = compile_summary((out.parent / f"{label}.stderr").read_text()) if log_compiles else None
        return {"wall_s": wall, "cpu_s": cpu, "timed_out": True, "runs_stored": _stored(out),
                "compiles": compiles}
    if proc.returncode != 0:
        tail = (out.parent / f"{label}.stderr").read_text()[-4000:]
        raise SystemExit(f"sweep failed ({proc.returncode}):\n{tail}")
    log(f"{label}: done in {wall:.1f} s ({_stored(out)} runs)")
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
    xla = compile_summary((out.parent / f"{label}.stderr").read_text()) if log_compiles else None
    return {"wall_s": wall, "cpu_s": cpu, "timed_out": False, "compiles": xla,
            "runs_time_s": manifest["runs_time_s"], "total_time_s": manifest["total_time_s"],
            "programs_run_s": sum(batches.values()), "optimiser_compile_s": sum(compiles.values()),
            "runs": runs, "batches": len(batches), "evaluations": evaluations,
            "devices": manifest.get("devices")}


# --------------------------------------------------------------------------- CPU profile (child)
#
# ``--profile`` runs each sweep as ``python bench/sweep.py --profile-child OUT.json -- <diffcell
# args>``: this process installs the hooks below, then runs ``diffcell.cli.app`` exactly as the
# ``diffcell`` command does (the sweep modules are imported only after the CLI sets float64). With
# ``--workers 1`` (the profile's default) one thing compiles or runs at a time, so the process
# CPU time spent inside each JAX event is that event's own cost, however loaded the machine is.
# (XLA compiles in a pool thread, so ``thread_time`` of the caller sees none of it.)


def _profile_child(out_path: str, cli_args: list[str]) -> None:
    import atexit
    import threading

    import jax  # noqa: F401  (jax only: diffcell comes in through the CLI)
    from jax._src import dispatch

    events: list[dict] = []
    phases: dict[str, dict] = {}
    local = threading.local()
    t_start, c_start = time.perf_counter(), time.process_time()
    cls = dispatch.LogElapsedTimeContextManager

    def enter(self):  # the class has __slots__: the start times go on a per-thread stack
        stack = local.__dict__.setdefault("stack", [])
        stack.append((time.perf_counter(), time.process_time(), len(stack)))
        return cls._orig_enter(self)

    def exit_(self, *exc):
        r = cls._orig_exit(self, *exc)
        w0, c0, depth = local.stack.pop()
        kind = {dispatch.JAXPR_TRACE_EVENT: "trace", dispatch.JAXPR_TO_MLIR_MODULE_EVENT: "lower",
                dispatch.BACKEND_COMPILE_EVENT: "compile"}.get(self.event, str(self.event))
        events.append({"kind": kind, "name": self.fun_name, "wall_s": time.perf_counter() - w0,
                       "cpu_s": time.process_time() - c0, "depth": depth,
                       "phase": getattr(local, "phase", "other"), "t": w0 - t_start})
        return r

    cls._orig_enter, cls._orig_exit = cls.__enter__, cls.__exit__
    cls.__enter__, cls.__exit__ = enter, exit_
    hits = [0]
    jax.monitoring.register_event_listener(
        lambda name, **kw: hits.__setitem__(0, hits[0] + (name == "/jax/compilation_cache/cache_hits")))

    def phase_of(label_fn, fn):
        def wrapped(*a, **kw):
            outer = getattr(local, "phase", None)
            label = label_fn(*a, **kw) if outer is None else outer
            local.phase = label
            w0, c0 = time.perf_counter(), time.process_time()
            try:
                return fn(*a, **kw)
            finally:
                p = phases.setdefault(label, {"wall_s": 0.0, "cpu_s": 0.0, "calls": 0})
                if outer is None:
                    p["wall_s"] += time.perf_counter() - w0
                    p["cpu_s"] += time.process_time() - c0
                    p["calls"] += 1
                local.phase = outer
        return wrapped

    def install_phases():
        import diffcell.jobs.sweep as job
        import diffcell.jobs.sweep_runs as osw

        osw._optimise_group = phase_of(lambda g, *a: f"optimise {g[0].method} {g[0].geometry}"
                                       + (f" x{len(g)}" if len(g) > 1 else ""), osw._optimise_group)
        osw._metrics = phase_of(lambda g, X, ev=None: f"reevaluate {ev or 'own'}", osw._metrics)
        osw.record_fields = phase_of(lambda *a: "record_fields", osw.record_fields)
        job.figure_data = phase_of(lambda *a: "figure data", job.figure_data)
        job.cross_case_rows = phase_of(lambda *a: "off-task tables", job.cross_case_rows)
        job.robustness_rows = phase_of(lambda *a: "off-task tables", job.robustness_rows)

    # The phase wrappers go on only once the CLI has set up JAX (float64, cache): importing
    # diffcell.jobs.sweep_runs / diffcell.jobs.sweep earlier would build their module-level arrays
    # before x64 is on, and the profiled sweep would then differ from ``diffcell sweep``'s (the
    # previous session's profiling pitfall, docs/optim.md). diffcell.cli itself is imported
    # here exactly as the ``diffcell`` entry point imports it.
    from _checkout import map_root_packages

    map_root_packages()
    import diffcell.cli as cli

    setup = cli._setup_jax

    def setup_then_install(float64, **options):  # options: e.g. gpu_autotune (diffcell.cli)
        setup(float64, **options)
        install_phases()

    cli._setup_jax = setup_then_install

    def dump():
        summary: dict = {}
        for e in events:
            if e["depth"] == 0 or e["kind"] == "compile":
                s = summary.setdefault(e["kind"], {"count": 0, "wall_s": 0.0, "cpu_s": 0.0})
                s["count"] += 1
                s["wall_s"] += e["wall_s"]
                s["cpu_s"] += e["cpu_s"]
        by_phase: dict = {}
        for e in events:
            if e["depth"] == 0 or e["kind"] == "compile":
                s = by_phase.setdefault(e["phase"], {}).setdefault(e["kind"], {"count": 0, "cpu_s": 0.0})
                s["count"] += 1
                s["cpu_s"] += e["cpu_s"]
        Path(out_path).write_text(json.dumps({
            "wall_s": time.perf_counter() - t_start, "cpu_s": time.process_time() - c_start,
            "persistent_cache_hits": hits[0], "events": summary, "phases": phases,
            "phase_events": by_phase, "all_events": events}, indent=1) + "\n")

    atexit.register(dump)
    try:
        cli.app(cli_args, standalone_mode=False)
    finally:
        dump()


def profile_summary(path: Path, top: int = 15) -> dict:
    """The child's profile, condensed: totals per event kind (CPU-s), per phase, the costliest
    compiles (name, phase, CPU-s) and programs compiled more than once under one name."""
    prof = json.loads(path.read_text())
    compiles = [e for e in prof["all_events"] if e["kind"] == "compile"]
    slow = sorted(compiles, key=lambda e: -e["cpu_s"])[:top]
    names: dict = {}
    for e in compiles:
        n = names.setdefault(e["name"], [0, 0.0])
        n[0] += 1
        n[1] += e["cpu_s"]
    return {"wall_s": prof["wall_s"], "cpu_s": prof["cpu_s"],
            "persistent_cache_hits": prof["persistent_cache_hits"], "events": prof["events"],
            "phases": prof["phases"], "phase_events": prof["phase_events"],
            "slowest_compiles": [{"name": e["name"], "phase": e["phase"], "cpu_s": round(e["cpu_s"], 2)}
                                 for e in slow],
            "compiled_names": {k: {"count": v[0], "cpu_s": round(v[1], 2)}
                               for k, v in sorted(names.items(), key=lambda kv: -kv[1][1])}}


def _keep_profile(res: dict, path: Path, out: Path, label: str) -> None:
    """Put a sweep's profile summary into its result and keep the full event list next to the
    JSON output (``<out stem>.<label>.profile.json``); no-op without ``--profile``."""
    if not path.exists():
        return
    res["profile"] = profile_summary(path)
    dest = out.with_name(f"{out.stem}.{label}.profile.json")
    dest.write_text(path.read_text())
    res["profile_events"] = str(dest)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="the smoke sweep (CPU check)")
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--float32", action="store_true", help="--set float64=false (GPU speed)")
    ap.add_argument("--figures", action="store_true", help="keep the figures on")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", type=Path, default=None, help="JSON output (default bench/results/sweep_<device>.json)")
    ap.add_argument("--max-seconds", type=float, default=1800.0, help="budget for both sweeps")
    ap.add_argument("--progress-every", type=float, default=15.0, help="seconds between progress lines")
    ap.add_argument("--cold-only", action="store_true", help="skip the warm-cache run")
    ap.add_argument("--log-compiles", action="store_true",
                    help="JAX_LOG_COMPILES=1 in the sweeps; the JSON gets each sweep's XLA compile "
                         "count, seconds and slowest programs")
    ap.add_argument("--workers", type=int, default=None,
                    help="batch groups run concurrently (execution.workers; default: the "
                         "sweep's, min(cores, 4); 1: one after another)")
    ap.add_argument("--profile", action="store_true",
                    help="run each sweep in a profiling child (every JAX trace / lower / compile "
                         "event with its CPU seconds, per sweep phase); the JSON gets the summary "
                         "(profile_summary), the full event list goes next to it. Implies "
                         "--workers 1 unless --workers is given (one event at a time: CPU time "
                         "per event is then that event's own)")
    ap.add_argument("--keep-runs", type=Path, default=None, metavar="DIR",
                    help="write the two sweeps' run directories (cold/, warm/: result.json of every "
                         "run, tables, stderr) under DIR and keep them (default: a temporary "
                         "directory, removed at the end)")
    ap.add_argument("--cache", type=Path, default=None,
                    help="persistent compilation cache directory (default: a fresh temporary one; "
                         "give one to measure a warm run in a later invocation)")
    args = ap.parse_args(argv)
    if args.profile and args.workers is None:
        args.workers = 1
    config = args.config or REPO / "configs" / "sweeps" / ("smoke.yaml" if args.quick else "thesis.yaml")
    overrides = list(args.overrides)
    if args.float32:
        overrides.append("float64=false")
    if not args.figures:
        overrides.append("figures=false")
    # The device, asked in a child process: JAX in this process would hold GPU memory the
    # sweeps need (it preallocates most of it).
    probe = subprocess.run([sys.executable, "-c", "import jax, json; d = jax.devices()[0]; "
                            "print(json.dumps([d.device_kind, d.platform, jax.__version__]))"],
                           capture_output=True, text=True, cwd=REPO)
    kind, plat, jax_version = json.loads(probe.stdout.strip().splitlines()[-1])
    log(f"device {kind} ({plat}), jax {jax_version}")
    res = {"benchmark": "sweep", "complete": False,
           "config": str(config.relative_to(REPO)) if config.is_relative_to(REPO) else str(config),
           "overrides": overrides, "quick": args.quick, "device": str(kind),
           "platform": plat, "host": platform.node(), "cpus": os.cpu_count(),
           "jax": jax_version, "load_average_start": os.getloadavg(), "workers": args.workers,
           "command": " ".join(["python -u bench/sweep.py", *(argv if argv is not None else sys.argv[1:])])}
    out = args.out or Path(__file__).parent / "results" / (
        f"sweep_{res['platform']}{'_quick' if args.quick else ''}.json")
    out.parent.mkdir(parents=True, exist_ok=True)

    def save():
        out.write_text(json.dumps(res, indent=2) + "\n")

    save()
    left = lambda: args.max_seconds - (time.perf_counter() - T_START)  # noqa: E731
    with tempfile.TemporaryDirectory(prefix="diffcell-bench-sweep-") as tmp:
        tmp = Path(tmp)
        if args.keep_runs is not None:
            tmp = args.keep_runs.resolve()
            tmp.mkdir(parents=True, exist_ok=True)
            for label in ("cold", "warm"):
                if (tmp / label).exists():
                    raise SystemExit(f"--keep-runs: {tmp / label} exists (the sweeps need fresh run directories)")
            res["runs_kept_in"] = str(tmp)
        cache = args.cache or tmp / "cache"
        res["cache"] = str(cache)
        res["cold_cache"] = cold = _sweep("cold", config, tmp / "cold", cache, overrides, left(),
                                          args.progress_every, args.log_compiles, args.workers,
                                          args.profile)
        _keep_profile(cold, tmp / "cold.profile.json", out, "cold")
        save()
        if not cold["timed_out"] and not args.cold_only and left() > 10:
            res["warm_cache"] = warm = _sweep("warm", config, tmp / "warm", cache, overrides,
                                              left(), args.progress_every, args.log_compiles,
                                              args.workers, args.profile)
            _keep_profile(warm, tmp / "warm.profile.json", out, "warm")
            if not warm["timed_out"]:
                res["compile_estimate_s"] = cold["wall_s"] - warm["wall_s"]
                res["goals"] = {"after_compilation_under_10_s": warm["programs_run_s"] < 10.0,
                                "compilation_under_60_s": res["compile_estimate_s"] < 60.0}
            if res["platform"] == "cpu" and not cold["timed_out"]:
                res["goals_cpu"] = {"cold_cache_under_3_min": cold["wall_s"] < 180.0}
    res["load_average_end"] = os.getloadavg()
    res["complete"] = True
    save()
    print(json.dumps(res, indent=2), flush=True)
    log(f"wrote {out}")


def _cli_child(cli_args: list[str]) -> None:
    """``diffcell CLI_ARGS`` in this process, as the ``diffcell`` entry point runs it."""
    from _checkout import map_root_packages

    map_root_packages()
    import diffcell.cli as cli

    cli.app(cli_args)


if __name__ == "__main__":
    # bench/sweep.py --cli-child - -- ARGS  /  bench/sweep.py --profile-child OUT -- ARGS
    if len(sys.argv) > 3 and sys.argv[1] == "--profile-child":
        _profile_child(sys.argv[2], sys.argv[4:])
    elif len(sys.argv) > 3 and sys.argv[1] == "--cli-child":
        _cli_child(sys.argv[4:])
    else:
        main()
