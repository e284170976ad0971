"""diffcell.optim's GA and NSGA-II against pymoo at equal evaluation budgets.

Standard problems, written here in JAX and checked against pymoo's own definitions at random
points before anything runs (the suite stops if they disagree):

* constrained (CEC2006 G01, G04, G06, G07, G09, G10: inequality constraints, known optima);
* 30-D multimodal and valley functions (Ackley, Rastrigin, Griewank, Rosenbrock);
* multi-objective fronts (ZDT1, ZDT2, ZDT3 with 30 variables, DTLZ2 with 3 objectives).

Single-objective problems run ``diffcell.optim.GA`` with its general-purpose defaults (only the
budget set: ``GASettings(max_evaluations=B)``) against pymoo's ``GA()`` and ``DE()`` with their
defaults and the termination ``("n_eval", B)``; multi-objective ones run ``NSGA2`` against
pymoo's ``NSGA2()`` at the same population and generations, scored by pymoo's hypervolume.
Every reported design is re-checked in float64 by pymoo's evaluation: a design counts as
feasible only at zero total violation there.

Run (CPU, a few minutes; float64 unless --float32)::

    python bench/pymoo_suite.py --out bench/results/pymoo_suite_cpu.json
    python bench/pymoo_suite.py --problems g06 ackley --seeds 2 --budget 5000   # quick look
    python bench/pymoo_suite.py --ga '{"stall_generations": null}' --label no_stall

The JSON holds every run; the Markdown table printed at the end is what BENCHMARKS.md quotes.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--problems", nargs="*", default=None, help="subset of problem names")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--budget", type=int, default=20000, help="evaluations per run")
    ap.add_argument("--float32", action="store_true", help="run diffcell in float32")
    ap.add_argument("--ga", default="{}", help="JSON GASettings fields on top of the defaults")
    ap.add_argument("--label", default="defaults", help="name of this GA configuration")
    ap.add_argument("--no-pymoo", action="store_true", help="skip the pymoo runs")
    ap.add_argument("--out", default=None, help="JSON file for every run")
    return ap.parse_args()


ARGS = _parse() if __name__ == "__main__" else None
if ARGS is not None and not ARGS.float32:
    import jax

    jax.config.update("jax_enable_x64", True)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402


# ---------------------------------------------------------------------------------------------
# Problems (JAX): x (B, k) -> f (B,), g (B, m) <= 0, or F (B, n_obj)
# ---------------------------------------------------------------------------------------------


class Spec(NamedTuple):
    pymoo: tuple            # (name, kwargs) for pymoo.problems.get_problem
    kind: str               # "constrained" | "multimodal" | "multi-objective"
    cost: Callable | None = None
    constraints: Callable | None = None
    objectives: Callable | None = None
    optimum: float | None = None   # best known f (single-objective)


def _c(*cols):
    return jnp.stack(cols, axis=1)


def g01(x):
    return 5 * x[:, :4].sum(1) - 5 * (x[:, :4] ** 2).sum(1) - x[:, 4:13].sum(1)


def g01_g(x):
    return _c(2 * x[:, 0] + 2 * x[:, 1] + x[:, 9] + x[:, 10] - 10,
              2 * x[:, 0] + 2 * x[:, 2] + x[:, 9] + x[:, 11] - 10,
              2 * x[:, 1] + 2 * x[:, 2] + x[:, 10] + x[:, 11] - 10,
              -8 * x[:, 0] + x[:, 9], -8 * x[:, 1] + x[:, 10], -8 * x[:, 2] + x[:, 11],
              -2 * x[:, 3] - x[:, 4] + x[:, 9], -2 * x[:, 5] - x[:, 6] + x[:, 10],
              -2 * x[:, 7] - x[:, 8] + x[:, 11])


def g04(x):
    return 5.3578547 * x[:, 2] ** 2 + 0.8356891 * x[:, 0] * x[:, 4] + 37.293239 * x[:, 0] - 40792.141


def g04_g(x):
    u = 85.334407 + 0.0056858 * x[:, 1] * x[:, 4] + 0.0006262 * x[:, 0] * x[:, 3] \
        - 0.0022053 * x[:, 2] * x[:, 4]
    v = 80.51249 + 0.0071317 * x[:, 1] * x[:, 4] + 0.0029955 * x[:, 0] * x[:, 1] \
        + 0.0021813 * x[:, 2] ** 2
    w = 9.300961 + 0.0047026 * x[:, 2] * x[:, 4] + 0.0012547 * x[:, 0] * x[:, 2] \
        + 0.0019085 * x[:, 2] * x[:, 3]
    return _c(-u, u - 92, -v + 90, v - 110, -w + 20, w - 25)


def g06(x):
    return (x[:, 0] - 10) ** 3 + (x[:, 1] - 20) ** 3


def g06_g(x):
    return _c(-(x[:, 0] - 5) ** 2 - (x[:, 1] - 5) ** 2 + 100,
              (x[:, 0] - 6) ** 2 + (x[:, 1] - 5) ** 2 - 82.81)


def g07(x):
    return (x[:, 0] ** 2 + x[:, 1] ** 2 + x[:, 0] * x[:, 1] - 14 * x[:, 0] - 16 * x[:, 1]
            + (x[:, 2] - 10) ** 2 + 4 * (x[:, 3] - 5) ** 2 + (x[:, 4] - 3) ** 2
            + 2 * (x[:, 5] - 1) ** 2 + 5 * x[:, 6] ** 2 + 7 * (x[:, 7] - 11) ** 2
            + 2 * (x[:, 8] - 10) ** 2 + (x[:, 9] - 7) ** 2 + 45)


def g07_g(x):
    return _c(4 * x[:, 0] + 5 * x[:, 1] - 3 * x[:, 6] + 9 * x[:, 7] - 105,
              10 * x[:, 0] - 8 * x[:, 1] - 17 * x[:, 6] + 2 * x[:, 7],
              -8 * x[:, 0] + 2 * x[:, 1] + 5 * x[:, 8] - 2 * x[:, 9] - 12,
              3 * (x[:, 0] - 2) ** 2 + 4 * (x[:, 1] - 3) ** 2 + 2 * x[:, 2] ** 2 - 7 * x[:, 3] - 120,
              5 * x[:, 0] ** 2 + 8 * x[:, 1] + (x[:, 2] - 6) ** 2 - 2 * x[:, 3] - 40,
              x[:, 0] ** 2 + 2 * (x[:, 1] - 2) ** 2 - 2 * x[:, 0] * x[:, 1] + 14 * x[:, 4] - 6 * x[:, 5],
              0.5 * (x[:, 0] - 8) ** 2 + 2 * (x[:, 1] - 4) ** 2 + 3 * x[:, 4] ** 2 - x[:, 5] - 30,
              -3 * x[:, 0] + 6 * x[:, 1] + 12 * (x[:, 8] - 8) ** 2 - 7 * x[:, 9])


def g09(x):
    return ((x[:, 0] - 10) ** 2 + 5 * (x[:, 1] - 12) ** 2 + x[:, 2] ** 4 + 3 * (x[:, 3] - 11) ** 2
            + 10 * x[:, 4] ** 6 + 7 * x[:, 5] ** 2 + x[:, 6] ** 4 - 4 * x[:, 5] * x[:, 6]
            - 10 * x[:, 5] - 8 * x[:, 6])


def g09_g(x):
    v1, v2 = 2 * x[:, 0] ** 2, x[:, 1] ** 2
    return _c(v1 + 3 * v2 ** 2 + x[:, 2] + 4 * x[:, 3] ** 2 + 5 * x[:, 4] - 127,
              7 * x[:, 0] + 3 * x[:, 1] + 10 * x[:, 2] ** 2 + x[:, 3] - x[:, 4] - 282,
              23 * x[:, 0] + v2 + 6 * x[:, 5] ** 2 - 8 * x[:, 6] - 196,
              2 * v1 + v2 - 3 * x[:, 0] * x[:, 1] + 2 * x[:, 2] ** 2 + 5.0 * x[:, 5] - 11 * x[:, 6])


def g10(x):
    return x[:, 0] + x[:, 1] + x[:, 2]


def g10_g(x):
    return _c(-1 + 0.0025 * (x[:, 3] + x[:, 5]), -1 + 0.0025 * (-x[:, 3] + x[:, 4] + x[:, 6]),
              -1 + 0.01 * (-x[:, 4] + x[:, 7]),
              100 * x[:, 0] - x[:, 0] * x[:, 5] + 833.33252 * x[:, 3] - 83333.333,
              x[:, 1] * x[:, 3] - x[:, 1] * x[:, 6] - 1250 * x[:, 3] + 1250 * x[:, 4],
              x[:, 2] * x[:, 4] - x[:, 2] * x[:, 7] - 2500.0 * x[:, 4] + 1250000)


def ackley(x):
    n = x.shape[1]
    return (-20 * jnp.exp(-0.2 * jnp.sqrt(jnp.sum(x ** 2, 1) / n))
            - jnp.exp(jnp.sum(jnp.cos(2 * jnp.pi * x), 1) / n) + 20 + jnp.e)


def rastrigin(x):
    return 10.0 * x.shape[1] + jnp.sum(x ** 2 - 10 * jnp.cos(2 * jnp.pi * x), 1)


def griewank(x):
    i = jnp.arange(1, x.shape[1] + 1, dtype=x.dtype)
    return 1 + jnp.sum(x ** 2, 1) / 4000 - jnp.prod(jnp.cos(x / jnp.sqrt(i)), 1)


def rosenbrock(x):
    return jnp.sum(100 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (x[:, :-1] - 1) ** 2, 1)


def _zdt(h):
    def objectives(x):
        f1 = x[:, 0]
        g = 1 + 9 * jnp.sum(x[:, 1:], 1) / (x.shape[1] - 1)
        return jnp.stack([f1, g * h(f1, g)], 1)
    return objectives


zdt1 = _zdt(lambda f1, g: 1 - jnp.sqrt(f1 / g))
zdt2 = _zdt(lambda f1, g: 1 - (f1 / g) ** 2)
zdt3 = _zdt(lambda f1, g: 1 - jnp.sqrt(f1 / g) - (f1 / g) * jnp.sin(10 * jnp.pi * f1))


def dtlz2(x, n_obj=3):
    g = jnp.sum((x[:, n_obj - 1:] - 0.5) ** 2, 1)
    t = x[:, :n_obj - 1] * jnp.pi / 2
    out = []
    for i in range(n_obj):
        f = 1 + g
        for j in range(n_obj - 1 - i):
            f = f * jnp.cos(t[:, j])
        if i > 0:
            f = f * jnp.sin(t[:, n_obj - 1 - i])
        out.append(f)
    return jnp.stack(out, 1)


PROBLEMS = {
    "g01": Spec(("g1", {}), "constrained", g01, g01_g, optimum=-15.0),
    "g04": Spec(("g4", {}), "constrained", g04, g04_g, optimum=-30665.538671783317),
    "g06": Spec(("g6", {}), "constrained", g06, g06_g, optimum=-6961.813875580138),
    "g07": Spec(("g7", {}), "constrained", g07, g07_g, optimum=24.306209068179),
    "g09": Spec(("g9", {}), "constrained", g09, g09_g, optimum=680.630057374402),
    "g10": Spec(("g10", {}), "constrained", g10, g10_g, optimum=7049.24802052867),
    "ackley": Spec(("ackley", {"n_var": 30}), "multimodal", ackley, optimum=0.0),
    "rastrigin": Spec(("rastrigin", {"n_var": 30}), "multimodal", rastrigin, optimum=0.0),
    "griewank": Spec(("griewank", {"n_var": 30}), "multimodal", griewank, optimum=0.0),
    "rosenbrock": Spec(("rosenbrock", {"n_var": 30}), "multimodal", rosenbrock, optimum=0.0),
    "zdt1": Spec(("zdt1", {"n_var": 30}), "multi-objective", objectives=zdt1),
    "zdt2": Spec(("zdt2", {"n_var": 30}), "multi-objective", objectives=zdt2),
    "zdt3": Spec(("zdt3", {"n_var": 30}), "multi-objective", objectives=zdt3),
    "dtlz2": Spec(("dtlz2", {"n_var": 12, "n_obj": 3}), "multi-objective", objectives=dtlz2),
}
# hypervolume reference points (pymoo's HV on the raw objectives)
HV_REFERENCE = {"zdt1": [1.1, 1.1], "zdt2": [1.1, 1.1], "zdt3": [1.1, 1.1],
                "dtlz2": [1.1, 1.1, 1.1]}


def pymoo_problem(spec: Spec):
    from pymoo.problems import get_problem

    name, kwargs = spec.pymoo
    return get_problem(name, **kwargs)


def pymoo_values(pp, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """pymoo's F (N, n_obj) and total violation (N,) of designs x (N, k), in float64."""
    out = pp.evaluate(np.atleast_2d(np.asarray(x, np.float64)), return_as_dictionary=True)
    F = np.atleast_2d(out["F"]).reshape(len(np.atleast_2d(x)), -1)
    G = out.get("G")
    if G is None or np.size(G) == 0:
        return F, np.zeros(len(F))
    G = np.atleast_2d(G).reshape(len(F), -1)
    return F, np.maximum(G, 0.0).sum(1)


def check_definitions(names) -> None:
    """The JAX problems equal pymoo's at 64 random points of the box (relative 1e-9)."""
    rng = np.random.default_rng(0)
    for name in names:
        spec = PROBLEMS[name]
        pp = pymoo_problem(spec)
        x = pp.xl + (pp.xu - pp.xl) * rng.random((64, pp.n_var))
        F_ref, _ = pymoo_values(pp, x)
        xj = jnp.asarray(x, jnp.float64)
        if spec.objectives is not None:
            F = np.asarray(spec.objectives(xj))
        else:
            F = np.asarray(spec.cost(xj))[:, None]
        scale = np.maximum(1.0, np.abs(F_ref))
        assert np.all(np.abs(F - F_ref) <= 1e-9 * scale), f"{name}: objectives differ from pymoo"
        if spec.constraints is not None:
            G_ref = pymoo_problem(spec).evaluate(x, return_as_dictionary=True)["G"]
            G = np.asarray(spec.constraints(xj))
            assert np.allclose(G, G_ref, rtol=1e-9, atol=1e-9), f"{name}: constraints differ"


# ---------------------------------------------------------------------------------------------
# Runs
# ---------------------------------------------------------------------------------------------


def diffcell_problem(name: str):
    from diffcell.optim import Problem

    spec = PROBLEMS[name]
    pp = pymoo_problem(spec)
    return Problem(cost=spec.cost, lower=pp.xl, upper=pp.xu, constraints=spec.constraints,
                   objectives=spec.objectives, name=name)


def run_ours(name: str, seed: int, budget: int, ga_fields: dict) -> dict:
    from diffcell.optim import GA, NSGA2, GASettings, NSGA2Settings, run

    spec = PROBLEMS[name]
    problem = diffcell_problem(name)
    t0 = time.perf_counter()
    if spec.objectives is not None:
        pop = 100
        res = run(NSGA2(NSGA2Settings(population=pop, generations=budget // pop - 1)), problem,
                  seed)
        front = np.asarray(res.extra["pareto_x"])
        return {"x": front.tolist(), "evaluations": res.evaluations,
                "wall_s": time.perf_counter() - t0,
                "compile_s": res.extra.get("compile_time_s", 0.0)}
    res = run(GA(GASettings(**{"max_evaluations": budget, **ga_fields})), problem, seed)
    return {"x": np.asarray(res.x).tolist(), "f_reported": res.f, "evaluations": res.evaluations,
            "termination": res.termination, "wall_s": time.perf_counter() - t0,
            "compile_s": res.extra.get("compile_time_s", 0.0),
            "generations": res.extra.get("generations"),
            "constraint_tolerance": res.extra.get("constraint_tolerance"),
            "dtype": res.extra.get("dtype")}


def run_pymoo(name: str, algorithm: str, seed: int, budget: int) -> dict:
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.algorithms.soo.nonconvex.de import DE
    from pymoo.algorithms.soo.nonconvex.ga import GA
    from pymoo.optimize import minimize

    spec = PROBLEMS[name]
    pp = pymoo_problem(spec)
    algo = {"ga": GA, "de": DE, "nsga2": NSGA2}[algorithm]()
    t0 = time.perf_counter()
    res = minimize(pp, algo, ("n_eval", budget), seed=seed, verbose=False)
    wall = time.perf_counter() - t0
    n_eval = int(res.algorithm.evaluator.n_eval)
    if spec.objectives is not None:
        X = res.opt.get("X")
        return {"x": np.atleast_2d(X).tolist(), "evaluations": n_eval, "wall_s": wall}
    X = res.X if res.X is not None else res.pop.get("X")[0]   # None: no feasible design
    return {"x": np.asarray(X).ravel().tolist(), "evaluations": n_eval, "wall_s": wall}


def score(name: str, record: dict) -> dict:
    """f and total violation (pymoo's float64 evaluation) or hypervolume of a run."""
    spec = PROBLEMS[name]
    pp = pymoo_problem(spec)
    if spec.objectives is not None:
        from pymoo.indicators.hv import HV

        F, viol = pymoo_values(pp, np.asarray(record["x"]))
        F = F[viol <= 0.0]
        return {"hv": float(HV(ref_point=np.asarray(HV_REFERENCE[name]))(F)) if len(F) else 0.0}
    F, viol = pymoo_values(pp, np.asarray(record["x"])[None])
    return {"f": float(F[0, 0]), "violation": float(viol[0]), "feasible": bool(viol[0] <= 0.0)}


def summarise(name: str, runs: list[dict]) -> dict:
    spec = PROBLEMS[name]
    if spec.objectives is not None:
        hv = np.array([r["hv"] for r in runs])
        return {"median_hv": float(np.median(hv)), "mean_hv": float(hv.mean()),
                "worst_hv": float(hv.min())}
    feas = [r for r in runs if r["feasible"]]
    gaps = np.array([r["f"] - spec.optimum for r in feas]) if feas else np.array([np.inf])
    # an infeasible run scores +inf: the median counts it as the worst
    all_gaps = np.array([r["f"] - spec.optimum if r["feasible"] else np.inf for r in runs])
    return {"feasible": f"{len(feas)}/{len(runs)}", "median_gap": float(np.median(all_gaps)),
            "best_gap": float(gaps.min()), "worst_gap": float(all_gaps.max())}


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "inf"
    return f"{v:.3g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"


def main():
    args = ARGS
    names = args.problems or list(PROBLEMS)
    unknown = sorted(set(names) - set(PROBLEMS))
    if unknown:
        sys.exit(f"unknown problem(s) {unknown}; known: {sorted(PROBLEMS)}")
    ga_fields = json.loads(args.ga)
    check_definitions(names)
    print(f"definitions agree with pymoo on {len(names)} problems; budget {args.budget}, "
          f"{args.seeds} seeds, diffcell {'float32' if args.float32 else 'float64'}", flush=True)
    records, summary = [], {}
    for name in names:
        spec = PROBLEMS[name]
        algos = ["ours"] + ([] if args.no_pymoo else
                            (["nsga2"] if spec.objectives is not None else ["ga", "de"]))
        summary[name] = {}
        for algo in algos:
            runs = []
            for seed in range(args.seeds):
                rec = (run_ours(name, seed, args.budget, ga_fields) if algo == "ours"
                       else run_pymoo(name, algo, seed, args.budget))
                rec.update(score(name, rec), problem=name, algorithm=algo, seed=seed)
                runs.append(rec)
                records.append(rec)
            summary[name][algo] = {**summarise(name, runs),
                                   "evaluations": int(np.median([r["evaluations"] for r in runs])),
                                   "median_wall_s": float(np.median([r["wall_s"] for r in runs]))}
            print(f"  {name:10s} {algo:5s} {summary[name][algo]}", flush=True)

    lines = [f"| problem | kind | diffcell GA ({args.label}) | pymoo GA | pymoo DE |",
             "|---|---|---|---|---|"]
    mo = ["| problem | diffcell NSGA-II HV | pymoo NSGA-II HV | ratio |", "|---|---|---|---|"]
    for name in names:
        s, spec = summary[name], PROBLEMS[name]
        if spec.objectives is not None:
            if "nsga2" in s:
                mo.append(f"| {name} | {s['ours']['median_hv']:.5f} | {s['nsga2']['median_hv']:.5f} "
                          f"| {s['ours']['median_hv'] / s['nsga2']['median_hv']:.4f} |")
            continue
        cells = [f"{_fmt(s[a]['median_gap'])} ({s[a]['feasible']})" if a in s else "-"
                 for a in ("ours", "ga", "de")]
        lines.append(f"| {name} | {spec.kind} | " + " | ".join(cells) + " |")
    table = "\n".join(lines) + "\n\n" + "\n".join(mo)
    print("\nmedian gap to the best-known f over seeds (feasible runs / runs; an infeasible run "
          "counts as inf):\n" + table)
    if args.out:
        meta = {"budget": args.budget, "seeds": args.seeds, "label": args.label,
                "ga": ga_fields, "dtype": "float32" if args.float32 else "float64",
                "device": f"CPU ({platform.processor() or platform.machine()}), "
                          f"jax {jax.__version__}", "command": " ".join(sys.argv)}
        Path(args.out).write_text(json.dumps({"meta": meta, "summary": summary, "table": table,
                                              "runs": records}, separators=(",", ":")))


if __name__ == "__main__":
    main()
