"""The jobs behind ``diffcell optimize`` and ``diffcell sweep`` (SPEC §2.2-2.3).

Pure compute and report assembly; the CLI writes what these return. A validated config becomes
a list of :class:`diffcell.jobs.sweep_runs.RunSpec`; :func:`diffcell.jobs.sweep_runs.run_sweep` runs them;
the functions here turn finished records into the sweep's tables and the data of its figures.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.config import OptimizeConfig, SweepConfig
from diffcell.hexapod import workspace as ws
from diffcell.hexapod.bodies import WORKOBJECT, hexapod_bodies
from diffcell.hexapod.cases import case_study
from diffcell.hexapod.dynamics import inverse_dynamics
from diffcell.hexapod.geometry import geometry
from diffcell.hexapod.problem import REEVALUATE_CHUNK, host_build, reevaluate
from diffcell.jobs.sweep_runs import RunSpec, canonical

__all__ = ["sweep_specs", "optimize_specs", "run_context", "stale_runs", "figure_data", "cross_case_rows", "robustness_rows",
           "pareto_sets", "FIGURE_CASES", "gd_comparison_rows"]

# Trajectory 1, trajectory 2, trajectory 1 with the +x force, and the -y robustness force.
FIGURE_CASES = ("I", "traj2", "II", "robust")
FIGURE_TITLES = {"I": "trajectory 1", "traj2": "trajectory 2", "II": "trajectory 1 + 500 N along +x",
                 "robust": "trajectory 1 + 500 N along -y"}


def _options(cfg, method: str, **extra) -> str:
    if method == "ga":
        return canonical({**cfg.ga, **extra})
    if method == "two_stage_ga":
        return canonical({"outer": {**cfg.two_stage.outer, **extra}, "inner": cfg.two_stage.inner})
    return canonical({**cfg.options.get(method, {}), **extra})


def run_context(cfg) -> str:
    """:attr:`RunSpec.context` of a config's runs: the precision and the package version."""
    from diffcell import __version__

    return canonical({"float64": bool(cfg.float64), "diffcell": __version__})


def _spec(cfg, geometry_name, case, k1, k2, method, seed, study, **extra) -> RunSpec:
    return RunSpec(geometry=geometry_name, case=case, k1=float(k1), k2=float(k2), method=method,
                   seed=int(seed), options=_options(cfg, method, **extra),
                   model=canonical(cfg.model.options()), study=study, context=run_context(cfg))


def stale_runs(stored: dict, specs) -> list[str]:
    """Which stored records (``{run directory name: record}``) are runs of ``specs`` computed
    under other settings: one line per record, naming the settings that differ (method
    options, model settings, precision or package version). Such a record has another run id,
    so it is never reused; this says why it is not."""
    current = {(s.geometry, s.case, float(s.k1), float(s.k2), s.method, int(s.seed)): s for s in specs}
    ids = {s.id for s in specs}
    lines = []
    for name, rec in sorted(stored.items()):
        if name in ids or not isinstance(rec, dict):
            continue
        try:
            key = (rec["geometry"], rec["case"], float(rec["k1"]), float(rec["k2"]), rec["method"],
                   int(rec["seed"]))
        except (KeyError, TypeError, ValueError):
            continue
        spec = current.get(key)
        if spec is None:
            continue
        ctx = json.loads(spec.context)
        differ = [what for what, old, new in (
            ("options", rec.get("options"), spec.options_dict()),
            ("model", rec.get("model"), json.loads(spec.model)),
            *((k, (rec.get("context") or {}).get(k), v) for k, v in ctx.items()))
            if canonical(old) != canonical(new)]
        lines.append(f"{name}: {', '.join(differ) or 'settings'} differ")
    return lines


def _ga_cap(ga: dict, k: int, cap: int) -> dict:
    """The comparison's GA settings on top of the sweep's: tolerance 1e-6 and the evaluation
    cap, each only where it changes something (a cap the GA cannot reach leaves the run equal
    to the grid's, which is then run once)."""
    from diffcell.optim import GASettings

    extra = {} if ga.get("tolerance", 1e-6) == 1e-6 else {"tolerance": 1e-6}
    if GASettings(**{**ga, **extra}).max_run_evaluations(k) > cap:
        extra["max_evaluations"] = cap
    return extra


def sweep_specs(cfg: SweepConfig) -> list[RunSpec]:
    """Every run of the sweep, each once (a run asked for by several studies keeps the first
    study's name; :func:`studies` knows them all): the grid, the optimiser comparison, the GD2+6
    comparison, the Pareto runs."""
    unique: dict[str, RunSpec] = {}
    for s in _all_specs(cfg):
        unique.setdefault(s.id, s)
    return list(unique.values())


def _all_specs(cfg: SweepConfig) -> list[RunSpec]:
    specs: list[RunSpec] = []
    for g in cfg.geometries:
        for case in cfg.cases:
            for k1 in cfg.k1:
                for k2 in cfg.k2:
                    for method in cfg.methods:
                        for seed in cfg.seeds:
                            specs.append(_spec(cfg, g, case, k1, k2, method, seed, "grid"))
    c = cfg.comparison
    if c.enabled:
        caps = {"ga": _ga_cap(cfg.ga, geometry(c.geometry).dim, c.max_evaluations),
                "sqp": {"max_evaluations": c.max_evaluations, "tolerance": 1e-6}}
        for m in c.methods:
            specs.append(_spec(cfg, c.geometry, c.case, c.k1, c.k2, m, c.seed, "comparison",
                               **caps.get(m, {})))
    d = cfg.gd_comparison
    if d.enabled:
        specs.append(_spec(cfg, "gd26", d.case, d.k1, d.k2, "two_stage_ga", d.seed, "gd_comparison"))
        specs.append(_spec(cfg, "gd26u", d.case, d.k1, d.k2, "ga", d.seed, "gd_comparison"))
    p = cfg.pareto
    if p.enabled:
        for g in p.geometries:
            for case in p.cases:
                specs.append(_spec(cfg, g, case, cfg.k1[0], cfg.k2[0], "nsga2", p.seed, "pareto",
                                   population=p.population, generations=p.generations))
    return specs


def optimize_specs(cfg: OptimizeConfig) -> list[RunSpec]:
    """The one run of ``diffcell optimize``."""
    return [_spec(cfg, cfg.geometry, cfg.case, cfg.k1, cfg.k2, cfg.method, cfg.seed, "optimize")]


def studies(cfg: SweepConfig, records: dict[str, dict]) -> dict[str, list[dict]]:
    """Records by study: ``grid``, ``comparison``, ``gd_comparison``, ``pareto`` (a record may
    serve several: the comparison's GA on SG4 is also a grid run when the settings agree)."""
    out: dict[str, list[dict]] = {}
    for s in _all_specs(cfg):
        if s.id in records:
            out.setdefault(s.study, []).append(records[s.id])
    return out


def gd_comparison_rows(records: Sequence[dict]) -> list[dict]:
    """GD2+6: the source's two-stage GA against the single-stage GA on gd26u."""
    rows = []
    for r in records:
        rows.append({"method": r["method"], "parameterisation": r["geometry"], "case": r["case"],
                     "k2": r["k2"], "F": r["F"], "feasible": r["feasible"],
                     "V_W_L": r["V_W"] * 1e3, "max_force_positioning_N": r["max_force_positioning"],
                     "max_force_manufacturing_N": r["max_force_manufacturing"],
                     "evaluations": r["evaluations"], "wall_time_s": r["wall_time_s"],
                     "compile_time_s": r["compile_time_s"]})
    return rows


def _x(record: dict) -> np.ndarray:
    g = geometry(record["geometry"])
    return np.array([record["variables"][n] for n in g.names], float)


def _on_case(records: Sequence[dict], case: str, model_options: dict) -> list[dict]:
    """Each record's design evaluated on ``case`` with its own weights (one batched call per
    family and weighting)."""
    out: list[dict | None] = [None] * len(records)
    for g in sorted({r["geometry"] for r in records}):
        idx = [i for i, r in enumerate(records) if r["geometry"] == g]
        res = reevaluate(g, np.stack([_x(records[i]) for i in idx]), case,
                         [records[i]["k1"] for i in idx], [records[i]["k2"] for i in idx],
                         **model_options)
        for j, i in enumerate(idx):
            out[i] = {f: res[f][j] for f in res}
    return out


def cross_case_rows(grid: Sequence[dict], model_options: dict) -> list[dict]:
    """Designs optimised for case I evaluated on case II, next to the case-II optima of the same
    family and weights (SPEC §2.2: designs tested off their optimisation task)."""
    key = lambda r, case: (r["geometry"], r["k1"], r["k2"], r["method"], r["seed"], case)  # noqa: E731
    twins = {key(r, r["case"]): r for r in grid}
    first = [r for r in grid if r["case"] == "I"]
    rows = []
    for r, on2 in zip(first, _on_case(first, "II", model_options)):
        twin = twins.get(key(r, "II"))
        rows.append({"geometry": r["geometry"], "k1": r["k1"], "k2": r["k2"], "method": r["method"],
                     "seed": r["seed"], "F_caseI_design_on_II": float(on2["F"]),
                     "F_caseII_optimum": None if twin is None else twin["F"],
                     "max_force_manufacturing_N_caseI_design": float(on2["max_force_manufacturing"]),
                     "max_force_manufacturing_N_caseII_optimum": None if twin is None
                     else twin["max_force_manufacturing"],
                     "feasible_on_II": bool(on2["feasible"])})
    return rows


def robustness_rows(grid: Sequence[dict], model_options: dict) -> list[dict]:
    """Every grid optimum under the -y robustness load (case ``robust``) against the +x drilling
    thrust of case II: the largest leg force while the 500 N force acts."""
    rows = []
    plus, minus = _on_case(grid, "II", model_options), _on_case(grid, "robust", model_options)
    for r, p, m in zip(grid, plus, minus):
        rows.append({"geometry": r["geometry"], "case": r["case"], "k1": r["k1"], "k2": r["k2"],
                     "method": r["method"], "seed": r["seed"],
                     "max_force_manufacturing_N_plus_x": float(p["max_force_manufacturing"]),
                     "max_force_manufacturing_N_minus_y": float(m["max_force_manufacturing"]),
                     "feasible_minus_y": bool(m["feasible"])})
    return rows


def pareto_sets(pareto: Sequence[dict], grid: Sequence[dict]) -> list[dict]:
    """One entry per NSGA-II run: its front (W1 N, V_W m^3) and the weighted-sum optima of the
    grid on the same family and case, by k2."""
    out = []
    for p in pareto:
        marks = [{"k1": r["k1"], "k2": r["k2"], "W1": r["W1"], "V_W": r["V_W"], "method": r["method"]}
                 for r in grid if r["geometry"] == p["geometry"] and r["case"] == p["case"]]
        out.append({"geometry": p["geometry"], "case": p["case"],
                    "W1": p["extra"]["pareto_W1"], "V_W": p["extra"]["pareto_V_W"], "optima": marks})
    return out


# --------------------------------------------------------------------------- figure data

_FORCES: dict = {}


def _forces_fn(case_name: str, dt: float):
    """``(fn, t)``: ``fn(A (C, 6, 3), B (C, 6, 3)) -> (C, T, 6)`` leg forces along the case,
    ``t`` (T,) its sample times. One compiled program for every case: the case is an argument,
    padded to the longest figure case by repeating its last sample (the padded rows are cut
    off), and A, B are arguments too, so every family and design shares it."""
    key = (dt, jax.config.jax_enable_x64)
    if key not in _FORCES:
        dtype = jax.dtypes.canonicalize_dtype(jnp.float64)  # float32 unless x64 is on
        cases = {c: jax.tree_util.tree_map(
            lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x,
            case_study(c, dt)) for c in FIGURE_CASES}
        n = max(c.t.shape[0] for c in cases.values())

        def padded(case):
            rep = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], n - x.shape[0], axis=0)])  # noqa: E731
            return dataclasses.replace(
                case, t=rep(case.t), pose=rep(case.pose), velocity=rep(case.velocity),
                acceleration=rep(case.acceleration), force=rep(case.force),
                positioning=rep(case.positioning), manufacturing=rep(case.manufacturing), name="")

        program = jax.jit(jax.vmap(lambda A, B, case: inverse_dynamics(
            A, B, hexapod_bodies(A, B, WORKOBJECT), case), in_axes=(0, 0, None)))
        _FORCES[key] = (program, {c: (padded(case), case.t.shape[0], np.asarray(case.t))
                                  for c, case in cases.items()})
    program, cases = _FORCES[key]
    case, m, t = cases[case_name]
    return (lambda A, B: program(A, B, case)[:, :m]), t


@functools.partial(jax.jit, static_argnames="floor")
def _workspace_data(A, B, l_min, l_max, floor="shell_centres"):
    z_lo, z_hi = ws.workspace_z_range(A, B, l_min, l_max, floor=floor)
    zs = z_lo + (z_hi - z_lo) * jnp.linspace(0.0, 1.0, 60, dtype=A.dtype)
    areas = ws.slice_areas(A, B, zs, l_min, l_max, floor=floor)
    levels = z_lo + (z_hi - z_lo) * jnp.asarray([0.2, 0.4, 0.6, 0.8], A.dtype)
    xy = jnp.linspace(-0.7, 0.7, 121, dtype=A.dtype)
    X, Y = jnp.meshgrid(xy, xy, indexing="xy")
    masks = jax.vmap(lambda z: ws.inside_workspace(
        A, B, jnp.stack([X, Y, jnp.full_like(X, z)], -1), l_min, l_max, floor=floor))(levels)
    volume_grid = ws.workspace_volume_grid(A, B, l_min, l_max, resolution=32, floor=floor)
    return zs, areas, levels, xy, masks, volume_grid


def figure_data(records: Sequence[dict], model_options: dict) -> list[dict[str, Any]]:
    """Per record: the arrays of its figures (joints of the design and of the SPEC's initial
    design, leg forces along :data:`FIGURE_CASES`, workspace slices and cross-sections).

    Leg forces come from one vmapped inverse-dynamics program per case for all designs (in
    fixed-size chunks, so every family shares it)."""
    if not records:
        return []
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64)  # float32 unless x64 is on
    A = np.stack([np.asarray(r["A"], float) for r in records])
    B = np.stack([np.asarray(r["B"], float) for r in records])
    n, chunk = len(records), REEVALUATE_CHUNK
    padded = -(-n // chunk) * chunk
    Ap = jnp.asarray(np.concatenate([A, np.repeat(A[-1:], padded - n, 0)]), dtype)
    Bp = jnp.asarray(np.concatenate([B, np.repeat(B[-1:], padded - n, 0)]), dtype)
    dt = float(model_options.get("dt", 0.01))
    forces, times = {}, {}
    for c in FIGURE_CASES:
        fn, t = _forces_fn(c, dt)
        forces[c] = np.concatenate([np.asarray(fn(Ap[i:i + chunk], Bp[i:i + chunk]))
                                    for i in range(0, padded, chunk)])[:n]
        times[c] = t
    l_min, l_max = model_options.get("leg_range", (0.45, 0.70))
    g0 = geometry("sg4")
    A0, B0, _ = (np.asarray(x)[0] for x in host_build("sg4")(jnp.asarray(g0.x0)[None]))
    out = []
    for i, r in enumerate(records):
        zs, areas, levels, xy, masks, vg = (np.asarray(v) for v in _workspace_data(
            jnp.asarray(A[i], dtype), jnp.asarray(B[i], dtype), l_min, l_max,
            floor=model_options.get("workspace_floor", "shell_centres")))
        out.append({"A": A[i], "B": B[i], "A0": A0, "B0": B0, "t": times,
                    "forces": {c: forces[c][i] for c in FIGURE_CASES}, "zs": zs, "areas": areas,
                    "sections": {"z": levels, "x": xy, "y": xy, "masks": list(masks)},
                    "V_W": r["V_W"], "V_W_grid": float(vg)})
    return out
