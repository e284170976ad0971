"""SG4 case I GA with the thesis settings (issue 4; BENCHMARKS.md).

Two versions of the SAME GA (diffcell.optim.ga_run: population 15 x 4 = 60, 50 generations,
stall 2 generations / 1e-6, elitism 3, crossover fraction 0.8), measured in one run:

* vectorised: the whole GA, all generations, is one compiled program (``lax.while_loop``) with
  one batched evaluation of the hexapod model per generation;
* Python loop: the same compiled GA, but each generation's batch is evaluated on the host by a
  Python loop over the designs calling a jitted single-design evaluation (through
  ``jax.pure_callback``), what a straightforward port of MATLAB's ga with a per-design model
  does.

The vectorised GA is timed after compilation (best of ``--repeats``). The Python-loop GA is
slow by design, so by default it is timed over a FIXED number of generations
(``--loop-generations``, stall test off, one run after a warm-up run of one generation) and
reported as seconds per evaluation; the speed-up is the ratio of the per-evaluation times, and
``python_loop.full_run_seconds_extrapolated`` is that rate times the vectorised run's
evaluation count (an extrapolation, marked as such in the JSON). ``--loop-generations 0`` runs
the loop version with the full thesis settings instead (same key, same generations as the
vectorised run).

Progress goes to stdout (flushed); the JSON result is rewritten after every phase, so a
timeout loses only the phase in flight. ``--max-seconds`` bounds the whole script: phases that
would start after the budget is spent are skipped (and listed in the JSON).

    python -u bench/optim_ga.py                    # thesis settings (GPU)
    python -u bench/optim_ga.py --quick            # small sizes (CPU check)
    python -u bench/optim_ga.py --sweep            # + the thesis sweep's batched grid GAs vs the loop

Precision follows JAX's default (float32 unless JAX_ENABLE_X64=1).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

T_START = time.perf_counter()



def thesis_settings(**fields):
    """The source's GA settings (``GASettings.thesis``; in builds before it, the defaults)."""
    from diffcell.optim import GASettings

    return getattr(GASettings, "thesis", GASettings)(**fields)

def log(msg: str) -> None:
    print(f"[optim_ga {time.perf_counter() - T_START:7.1f} s] {msg}", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="coarse sampling, 5 generations (CPU)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs of the vectorised GA")
    ap.add_argument("--loop-generations", type=int, default=5,
                    help="generations of the Python-loop GA to time (0: the full run)")
    ap.add_argument("--dt", type=float, default=None, help="case sampling, s (default 0.01, the source's)")
    ap.add_argument("--max-seconds", type=float, default=300.0, help="budget for the whole script")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="JSON output (default bench/results/optim_ga_<device>.json)")
    ap.add_argument("--sweep", action="store_true",
                    help="also the thesis sweep's grid GAs (5 families x cases I, II x k2 100, 10; one "
                         "program per family, its 4 runs vmapped, as diffcell sweep runs them) against the "
                         "same GAs with a Python loop of single-design evaluations")
    ap.add_argument("--only-sweep", action="store_true", help="only the --sweep row")
    ap.add_argument("--families", default="sg4,sg8,oa12,gd26u,msp6", help="families of --sweep")
    ap.add_argument("--populations", default="",
                    help="also the vectorised GA at these populations (comma-separated, e.g. 1024,4096,16384; "
                         "other settings the source's), each against the Python loop's per-evaluation "
                         "time measured in the same run at the source's population")
    args = ap.parse_args(argv)
    try:  # checked before any compile, not after minutes of work
        args.population_list = [int(p) for p in args.populations.split(",") if p.strip()]
    except ValueError:
        ap.error(f"--populations takes comma-separated integers, got {args.populations!r}")
    if any(p < 4 for p in args.population_list):
        ap.error(f"--populations must be at least 4 each, got {args.population_list}")

    import jax
    import jax.numpy as jnp
    import numpy as np

    from _checkout import map_root_packages

    map_root_packages()  # a source checkout on PYTHONPATH, not installed: diffcell.optim from optim/
    from diffcell.optim import ga_run
    from diffcell.optim.ga import TERMINATION_CODES
    from diffcell.hexapod.problem import hexapod_model

    dev = jax.devices()[0]
    log(f"device {dev.device_kind} ({dev.platform}), jax {jax.__version__}")
    dt, n_slices, generations = (0.1, 16, 5) if args.quick else (0.01, 48, 50)
    if args.dt is not None:
        dt = args.dt
    model = hexapod_model("sg4", "I", dt=dt, n_slices=n_slices)
    g = model.geometry
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    settings = thesis_settings(generations=generations, tolerance=1e-6, stall_generations=2).resolve(g.dim)
    lower, upper, x0 = (jnp.asarray(a, dtype) for a in (g.lower, g.upper, g.x0))
    key = jax.random.PRNGKey(args.seed)
    k1, k2 = jnp.asarray(0.1, dtype), jnp.asarray(100.0, dtype)

    out_path = args.out or Path(__file__).parent / "results" / (
        f"optim_ga_{dev.platform}{'_quick' if args.quick else ''}.json")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    res = {
        "benchmark": "optim_ga", "quick": args.quick, "complete": False,
        "device": str(dev.device_kind), "platform": dev.platform,
        "host": platform.node(), "jax": jax.__version__, "dtype": str(jnp.dtype(dtype)),
        "command": " ".join(["python -u bench/optim_ga.py", *(argv if argv is not None else sys.argv[1:])]),
        "problem": {"geometry": "sg4", "case": "I", "k1": 0.1, "k2": 100.0, "dt": dt,
                    "n_slices": n_slices, "samples": int(model.case.t.shape[0])},
        "settings": {"population": settings.population, "generations": settings.generations,
                     "tolerance": settings.tolerance, "stall_generations": settings.stall_generations},
        "skipped": [],
    }

    def save():
        out_path.write_text(json.dumps(res, indent=2) + "\n")

    def left():
        return args.max_seconds - (time.perf_counter() - T_START)

    save()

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

    def program(evaluate, s):
        run = jax.jit(lambda key: ga_run(None, lower, upper, key, x0, s, cost_and_constraints=evaluate))
        t0 = time.perf_counter()
        exe = run.lower(key).compile()
        return exe, time.perf_counter() - t0

    def summary(out, t):
        ev = int(out.evaluations)
        return {"seconds": t, "evaluations": ev, "generations": int(out.generations),
                "termination": TERMINATION_CODES[int(out.termination)], "best_f": float(out.best_f),
                "evaluations_per_s": ev / t, "seconds_per_evaluation": t / ev}

    res["goals"] = {}
    def finish():
        res["complete"] = True
        res["total_s"] = time.perf_counter() - T_START
        save()
        print(json.dumps(res, indent=2), flush=True)
        log(f"wrote {out_path}")

    if args.only_sweep:
        sweep_row(args, res, save, left, dt, n_slices, generations)
        finish()
        return

    # ---- vectorised: compile, warm-up, best of --repeats
    log("compiling the vectorised GA (whole run in one program) ...")
    vec, t_compile_vec = program(batched, settings)
    log(f"compiled in {t_compile_vec:.1f} s; running {args.repeats} timed runs")
    jax.block_until_ready(vec(key))
    out_vec, times = timed_runs(vec, key, args.repeats, "vectorised run")
    t_vec = min(times)
    res["vectorised"] = {**summary(out_vec, t_vec), "compile_s": t_compile_vec, "runs_s": times}
    res["goals"]["vectorised_under_0.1_s"] = t_vec < 0.1
    save()

    # ---- Python loop
    if left() < 30:
        res["skipped"].append("python_loop (budget spent)")
        log("budget spent: the Python-loop GA is skipped")
    else:
        full = args.loop_generations <= 0
        s_loop = settings if full else thesis_settings(
            population=settings.population, generations=args.loop_generations, tolerance=0.0,
            stall_generations=max(args.loop_generations, 1)).resolve(g.dim)
        log("compiling the single-design evaluation and the Python-loop GA ...")
        t0 = time.perf_counter()
        jax.block_until_ready(one(x0))
        t_compile_one = time.perf_counter() - t0
        loop, t_compile_loop = program(looped, s_loop)
        log(f"compiled in {t_compile_one:.1f} s + {t_compile_loop:.1f} s; warm-up run")
        t = time.perf_counter()
        out_loop = jax.block_until_ready(loop(key))
        t_loop = time.perf_counter() - t
        log(f"  warm-up run: {t_loop:.2f} s")
        if left() > 2 * t_loop:  # else the warm-up run (compiled already) is the timed one
            t = time.perf_counter()
            out_loop = jax.block_until_ready(loop(key))
            t_loop = time.perf_counter() - t
            log(f"  timed run: {t_loop:.2f} s")
        else:
            res["python_loop_note"] = "budget: the warm-up run is the timed run"
        ev = int(out_loop.evaluations)
        row = {"seconds": t_loop, "evaluations": ev, "seconds_per_evaluation": t_loop / ev,
               "evaluations_per_s": ev / t_loop, "compile_single_design_s": t_compile_one,
               "compile_s": t_compile_loop, "generations_timed": int(s_loop.generations),
               "full_run": full, "termination": TERMINATION_CODES[int(out_loop.termination)],
               "generations": int(out_loop.generations), "best_f": float(out_loop.best_f)}
        if full:
            res["speedup"] = t_loop / t_vec
        else:
            row["full_run_seconds_extrapolated"] = row["seconds_per_evaluation"] * res["vectorised"]["evaluations"]
            row["note"] = (f"timed over {s_loop.generations} generations (stall test off); the full-run "
                           "time is extrapolated from the per-evaluation rate (both programs also compute the "
                           "padding rows of the initial population, which are not counted)")
            res["speedup_extrapolated"] = row["full_run_seconds_extrapolated"] / t_vec
        res["python_loop"] = row
        res["speedup_per_evaluation"] = row["seconds_per_evaluation"] / res["vectorised"]["seconds_per_evaluation"]
        res["goals"]["speedup_at_least_1000x"] = res["speedup_per_evaluation"] >= 1000
        log(f"  Python loop: {row['seconds_per_evaluation'] * 1e3:.3f} ms per evaluation; "
            f"vectorised {res['vectorised']['seconds_per_evaluation'] * 1e6:.2f} us; "
            f"speed-up per evaluation {res['speedup_per_evaluation']:.0f}x")
    if args.population_list and "python_loop" in res:
        population_rows(args, res, save, left, lambda s: program(batched, s), summary, key, generations, g.dim)
    if args.sweep or args.only_sweep:
        sweep_row(args, res, save, left, dt, n_slices, generations)
    finish()


def timed_runs(exe, key, repeats: int, label: str | None = None):
    """``exe(key)`` run ``max(repeats, 1)`` times after its warm-up: ``(last output, wall seconds
    per run)``; ``label``: log each run under it."""
    import jax

    times = []
    for i in range(max(repeats, 1)):
        t = time.perf_counter()
        out = jax.block_until_ready(exe(key))
        times.append(time.perf_counter() - t)
        if label:
            log(f"  {label} {i + 1}: {times[-1] * 1e3:.2f} ms, {int(out.evaluations)} evaluations")
    return out, times


def population_rows(args, res, save, left, compile_ga, summary, key, generations, dim):
    """The vectorised GA at larger populations (``--populations``), each timed after compilation
    (best of ``--repeats``) and compared per evaluation with the Python-loop GA of this run. The
    loop evaluates one design per launch, so its seconds per evaluation do not depend on the
    population; the vectorised GA's fall as the batch fills the device."""
    import jax

    loop_rate = res["python_loop"]["seconds_per_evaluation"]
    res["populations"] = rows = []
    for pop in args.population_list:
        if left() < 30:
            res["skipped"].append(f"population {pop} (budget spent)")
            log(f"budget spent: population {pop} skipped")
            continue
        s = thesis_settings(population=pop, generations=generations, tolerance=1e-6,
                       stall_generations=2).resolve(dim)
        log(f"population {pop}: compiling the vectorised GA ...")
        exe, t_compile = compile_ga(s)
        jax.block_until_ready(exe(key))  # warm-up
        out, times = timed_runs(exe, key, args.repeats)
        row = {"population": pop, **summary(out, min(times)), "runs_s": times, "compile_s": t_compile}
        row["speedup_per_evaluation"] = loop_rate / row["seconds_per_evaluation"]
        rows.append(row)
        save()
        log(f"  {min(times) * 1e3:.2f} ms, {row['evaluations']} evaluations, "
            f"{row['seconds_per_evaluation'] * 1e6:.3f} us each: {row['speedup_per_evaluation']:.0f}x the loop")
    if rows:
        res["goals"]["speedup_at_least_1000x_at_some_population"] = max(
            r["speedup_per_evaluation"] for r in rows) >= 1000


def sweep_row(args, res, save, left, dt, n_slices, generations):
    """The sweep row: per family, the grid's 4 GA runs (cases I, II x k2 100, 10) as ONE program
    (:func:`diffcell.jobs.sweep_runs.batched_ga`, the sweep's own path) timed after compilation, and
    the SAME GA (``ga_run``, the same settings) of one of those runs (case I, k2 = 100) whose
    generations evaluate each design by a jitted single-design call in a Python loop, timed over
    ``--loop-generations`` generations (stall test off). Speed-up per evaluation: the loop's
    seconds per evaluation (over all families) / the batched programs' seconds per evaluation
    (over all families; the batch computes every row until its slowest run stops, only counted
    evaluations enter the rate)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from diffcell.optim import ga_run
    from diffcell.hexapod.problem import hexapod_model
    from diffcell.jobs.sweep_runs import _cost_and_constraints_case, batched_ga

    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    # the thesis sweep's sampling (configs/sweeps/thesis.yaml: dt 0.02 s) unless --dt or --quick
    dt = args.dt if args.dt is not None else (dt if args.quick else 0.02)
    runs = [("I", 100.0), ("I", 10.0), ("II", 100.0), ("II", 10.0)]
    row = {"families": {}, "runs_per_program": len(runs), "dt": dt, "n_slices": n_slices,
           "generations": generations, "loop_generations": args.loop_generations}
    res["sweep"] = row
    for name in [f.strip() for f in args.families.split(",") if f.strip()]:
        if left() < 60:  # a family's compile and timed runs take about a minute on one H100
            res["skipped"].append(f"sweep {name} (budget: {left():.0f} s left, under 60 s)")
            log(f"budget: {left():.0f} s left, under the 60 s a family needs: sweep family {name} skipped")
            continue
        models = [hexapod_model(name, c, dt=dt, n_slices=n_slices) for c, _ in runs]
        g = models[0].geometry
        settings = thesis_settings(generations=generations, tolerance=1e-6, stall_generations=2).resolve(g.dim)
        evaluate = _cost_and_constraints_case(models[0].evaluate_case)
        case_args = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[m.case_args for m in models])
        k1s, k2s, seeds = [0.1] * len(runs), [k2 for _, k2 in runs], [0] * len(runs)
        log(f"sweep {name}: compiling the batched GA ({len(runs)} runs, population {settings.population}) ...")
        out, t_compile, _ = batched_ga(evaluate, g.lower, g.upper, g.x0, settings, k1s, k2s, seeds,
                                       case_args=case_args)
        times = []
        for _ in range(max(args.repeats, 1)):
            out, _, t_run = batched_ga(evaluate, g.lower, g.upper, g.x0, settings, k1s, k2s, seeds,
                                       case_args=case_args)
            times.append(t_run)
        ev = int(np.sum(out["evaluations"]))
        fam = {"population": settings.population, "variables": g.dim, "compile_s": t_compile,
               "batched_s": min(times), "batched_runs_s": times, "evaluations": ev,
               "generations": out["generations"].tolist(), "best_f": out["f"].tolist()}
        row["families"][name] = fam
        save()
        log(f"  batched: {min(times) * 1e3:.1f} ms, {ev} evaluations (compile {t_compile:.1f} s)")
        if args.loop_generations <= 0 or left() < 45:
            continue
        # the same GA (case I, k2 = 100), each design evaluated alone, one launch each
        m = models[0]
        k1, k2 = jnp.asarray(0.1, dtype), jnp.asarray(100.0, dtype)

        def batched(x, m=m):
            o = m.evaluate(x, k1, k2)
            return o["F"], o["constraints"]

        one = jax.jit(lambda x, b=batched: b(x[None]))

        def looped(x, one=one, batched=batched):
            def host(xs):
                rows = [one(jnp.asarray(r)) for r in np.asarray(xs)]
                return (np.stack([np.asarray(f)[0] for f, _ in rows]).astype(xs.dtype),
                        np.stack([np.asarray(c)[0] for _, c in rows]).astype(xs.dtype))
            return jax.pure_callback(host, jax.eval_shape(batched, x), x)

        s_loop = thesis_settings(population=settings.population, generations=args.loop_generations,
                            tolerance=0.0, stall_generations=args.loop_generations).resolve(g.dim)
        lower, upper, x0 = (jnp.asarray(a, dtype) for a in (g.lower, g.upper, g.x0))
        t0 = time.perf_counter()
        jax.block_until_ready(one(x0))
        loop = jax.jit(lambda key: ga_run(None, lower, upper, key, x0, s_loop,
                                          cost_and_constraints=looped)).lower(jax.random.PRNGKey(0)).compile()
        t_compile_loop = time.perf_counter() - t0
        jax.block_until_ready(loop(jax.random.PRNGKey(0)))  # warm-up
        t0 = time.perf_counter()
        out_loop = jax.block_until_ready(loop(jax.random.PRNGKey(0)))
        t_loop = time.perf_counter() - t0
        fam["python_loop"] = {"seconds": t_loop, "evaluations": int(out_loop.evaluations),
                              "seconds_per_evaluation": t_loop / int(out_loop.evaluations),
                              "generations_timed": args.loop_generations, "compile_s": t_compile_loop}
        save()
        log(f"  Python loop: {fam['python_loop']['seconds_per_evaluation'] * 1e3:.3f} ms per evaluation")
    fams = [f for f in row["families"].values() if "python_loop" in f]
    if fams:
        vec = sum(f["batched_s"] for f in fams) / sum(f["evaluations"] for f in fams)
        loop = (sum(f["python_loop"]["seconds"] for f in fams)
                / sum(f["python_loop"]["evaluations"] for f in fams))
        row["batched_seconds_per_evaluation"] = vec
        row["loop_seconds_per_evaluation"] = loop
        row["speedup_per_evaluation"] = loop / vec
        row["families_compared"] = [n for n, f in row["families"].items() if "python_loop" in f]
        res["goals"]["sweep_speedup_at_least_1000x"] = loop / vec >= 1000
        log(f"sweep GAs: batched {vec * 1e6:.2f} us per evaluation, loop {loop * 1e3:.3f} ms: "
            f"{loop / vec:.0f}x per evaluation")
    save()


if __name__ == "__main__":
    main()
