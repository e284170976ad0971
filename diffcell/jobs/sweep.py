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
from diffcell.hexapod.problem import REEVALUATE_CHUNK, REPORT_FIELDS, host_build, reevaluate
from diffcell.jobs.sweep_runs import RunSpec, canonical, protocol

__all__ = ["sweep_specs", "optimize_specs", "run_context", "stale_runs", "figure_data", "cross_case_rows", "robustness_rows",
           "pareto_sets", "FIGURE_CASES", "gd_comparison_rows", "protocol", "cell_rows", "trend_rows",
           "THESIS_VALUES", "thesis_rows", "reported_optima", "initial_design"]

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
    if GASettings.thesis(**{**ga, **extra}).max_run_evaluations(k) > cap:
        extra["max_evaluations"] = cap
    return extra


def sweep_specs(cfg: SweepConfig) -> list[RunSpec]:
    """Every run of the sweep, each once (a run asked for by several studies keeps the first
    study's name; :func:`studies` knows them all): the grid, the optimiser comparison, the GD2+6
    comparison, the extended GA's runs (its options carry ``hybrid``: the polish), the Pareto
    runs."""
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
    e = cfg.extended
    if e.enabled:
        extra = {**e.ga, "hybrid": e.hybrid.model_dump()}
        for g in cfg.geometries:
            for case in cfg.cases:
                for k1 in cfg.k1:
                    for k2 in cfg.k2:
                        for seed in e.seeds:
                            specs.append(_spec(cfg, g, case, k1, k2, "ga", seed, "extended", **extra))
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
    """Records by study: ``grid``, ``comparison``, ``gd_comparison``, ``extended``, ``pareto`` (a record may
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


def _family(record: dict) -> str:
    """The design family a record's F belongs to (the two-stage GA's gd26 designs are gd26u's)."""
    return "gd26u" if record["geometry"] == "gd26" else record["geometry"]


def _candidates(records: Sequence[dict]) -> dict:
    """Every feasible design any run found, as ``(W1, V_W, label)`` per ``(family, case)``:
    each record's optimum and each NSGA-II run's front. ``F = k1 W1 - k2 V_W`` of any cell then
    follows from them (a design found for one weighting counts for the others)."""
    out: dict = {}
    for r in records:
        key = (_family(r), r["case"])
        if r["method"] == "nsga2":
            W1s, Vs = (r.get("extra") or {}).get("pareto_W1"), (r.get("extra") or {}).get("pareto_V_W")
            if r.get("feasible") and W1s is not None:
                out.setdefault(key, []).extend((float(w), float(v), "nsga2 front")
                                               for w, v in zip(W1s, Vs) if w is not None and v is not None)
            continue
        if r.get("feasible") and r.get("W1") is not None and r.get("V_W") is not None:
            label = f"{protocol(r)} {r['method']} k2={r['k2']:g} seed {r['seed']}" if r["method"] == "ga" \
                else f"{r['method']} k2={r['k2']:g}"
            out.setdefault(key, []).append((float(r["W1"]), float(r["V_W"]), label))
    return out


def _gap_pct(f: float | None, best: float | None) -> float | None:
    if f is None or best is None:
        return None
    return 100.0 * (f - best) / max(abs(best), 1e-12)


def _ga_runs(records: Sequence[dict], name: str, g: str, case: str, k1: float, k2: float) -> list[dict]:
    """The feasible GA records of protocol ``name`` in the cell ``(g, case, k1, k2)``."""
    return [r for r in records if r["method"] == "ga" and protocol(r) == name and r["geometry"] == g
            and r["case"] == case and r["k1"] == k1 and r["k2"] == k2 and r.get("feasible")
            and r.get("F") is not None]


def cell_rows(records: Sequence[dict], cells: Sequence[tuple]) -> list[dict]:
    """One row per cell ``(geometry, case, k1, k2)`` of the grid: the best-known F (the best
    F of any feasible design any method and seed of the sweep found for the family and case,
    weighted with the cell's k1, k2), which run found it, and for the thesis-protocol GA and
    the extended GA their best F over the seeds, its gap to the best-known F (per cent of
    ``|F_best|``), the spread over the seeds (max - min F) and the number of seeds. The
    extended GA's best seed is the cell's reported optimum when it ran (else the thesis GA's);
    ``within_0.1pct`` says whether that optimum is within 0.1 % of the best-known F."""
    found = _candidates(records)
    rows = []
    for g, case, k1, k2 in cells:
        F = [(k1 * w - k2 * v, label) for w, v, label in found.get((g, case), [])]
        best, by = min(F) if F else (None, None)
        row = {"geometry": g, "case": case, "k1": k1, "k2": k2, "best_known_F": best, "best_known_by": by}
        reported = None
        for name in ("thesis", "extended"):
            fs = [float(r["F"]) for r in _ga_runs(records, name, g, case, k1, k2)]
            f = min(fs) if fs else None
            row.update({f"{name}_GA_F": f, f"{name}_gap_pct": _gap_pct(f, best),
                        f"{name}_spread": (max(fs) - min(fs)) if fs else None, f"{name}_seeds": len(fs)})
            if f is not None:
                reported = f
        row["reported_F"] = reported
        row["within_0.1pct"] = None if reported is None or best is None else bool(_gap_pct(reported, best) <= 0.1)
        rows.append(row)
    return rows


def _reported(records: Sequence[dict], g: str, case: str, k1: float, k2: float) -> dict | None:
    """The cell's reported optimum: the extended GA's best feasible seed, else the thesis GA's."""
    for name in ("extended", "thesis"):
        runs = _ga_runs(records, name, g, case, k1, k2)
        if runs:
            return min(runs, key=lambda r: float(r["F"]))
    return None


def reported_optima(records: Sequence[dict], cells: Sequence[tuple]) -> list[dict]:
    """Each cell's reported optimum among ``records`` (:func:`_reported`), in cell order."""
    out = [_reported(records, *c) for c in cells]
    return [r for r in out if r is not None]


def initial_design(geometry_name: str, case: str, model_options: dict) -> dict:
    """The family's initial design ``x0`` evaluated on ``case`` (k1 = 0.1, k2 = 100): its
    :data:`~diffcell.hexapod.problem.REPORT_FIELDS` as floats."""
    x0 = np.asarray(geometry(geometry_name).x0, float)[None]
    res = reevaluate(geometry_name, x0, case, 0.1, 100.0, **model_options)
    return {f: float(np.asarray(res[f])[0]) for f in REPORT_FIELDS}


def trend_rows(records: Sequence[dict], cells: Sequence[tuple]) -> list[dict]:
    """The weighting trend per family, case and k1 (the thesis's reading of its Table 3.8): the
    reported optimum of the smaller k2 (less weight on the workspace) has the smaller V_W and
    the smaller W1 than that of the larger k2. One row per pair of weightings next to each
    other in k2."""
    rows = []
    keys = sorted({(g, case, k1) for g, case, k1, _ in cells}, key=lambda t: [c[:3] for c in cells].index(t))
    for g, case, k1 in keys:
        k2s = sorted({k2 for gg, cc, kk, k2 in cells if (gg, cc, kk) == (g, case, k1)}, reverse=True)
        for hi, lo in zip(k2s, k2s[1:]):
            a, b = _reported(records, g, case, k1, hi), _reported(records, g, case, k1, lo)
            if a is None or b is None:
                continue
            rows.append({"geometry": g, "case": case, "k1": k1, "k2_high": hi, "k2_low": lo,
                         "V_W_L_high": a["V_W"] * 1e3, "V_W_L_low": b["V_W"] * 1e3,
                         "W1_N_high": a["W1"], "W1_N_low": b["W1"],
                         "trend_holds": bool(b["V_W"] < a["V_W"] and b["W1"] < a["W1"])})
    return rows


# The thesis's numbers that SPEC and the project's issues quote (its Tables 3.7 and 3.8 and the
# -y check of §3.2.5.3); the rest of those tables is not in the reference material. Each:
# (what, family, case, k2, field of ours, thesis value, SI unit, the difference's reason).
THESIS_VALUES = (
    ("initial design V_W (Table 3.8)", "sg4", "I", None, "V_W", 0.20086, "m^3",
     "matched: the floor is the base plane (the shells' centre plane gives 0.1899 m^3)"),
    ("GA optimum V_W, case I, k2 = 100 (Table 3.8)", "sg4", "I", 100.0, "V_W", 0.528, "m^3",
     "the stall rule: the thesis protocol's GA ends wherever two generations bring no gain "
     "(ours at seed 0 and the thesis's are two such stops); the reported optimum is the "
     "extended GA's polished one"),
    ("GA F, case I, k2 = 100 (Table 3.7)", "sg4", "I", 100.0, "F", -41.28, "",
     "not explained by the SPEC: with its V_W the thesis's F needs W1 = 115 N, while the weight "
     "of the 50 kg payload and the top plate alone (about 590 N over six legs inclined by about "
     "30 degrees) gives a leg-force norm ||tau|| of about 270 N, as ours (250 N); 115 N is about "
     "||tau|| / sqrt(6), a per-leg force, so the thesis's W1 may be a per-leg mean"),
    ("GA evaluations, case I, k2 = 100 (Table 3.7)", "sg4", "I", 100.0, "evaluations", 2280, "",
     "the stall rule: where a run stops after two stalled generations depends on its draws "
     "(seed), not on the settings, which are the thesis's"),
    ("max leg force under the -y load (§3.2.5.3)", "sg4", "II", 100.0, "robust", 1222.0, "N",
     "the designs differ: which of the thesis's designs it loaded is not in the SPEC (ours: the "
     "case-II k2 = 100 optimum), and its masses and load point are the SPEC's assumptions"),
    ("max leg force under the -y load (§3.2.5.3)", "oa12", "II", 100.0, "robust", 1972.0, "N",
     "as for SG4; the polished optimum is tuned to the +x thrust and carries the -y load badly "
     "(the robustness table shows it)"),
)


def thesis_rows(records: Sequence[dict], initial: dict | None, robust: Sequence[dict],
                comparison: Sequence[dict] = ()) -> list[dict]:
    """The thesis's quoted numbers (:data:`THESIS_VALUES`) next to ours, for the thesis-protocol
    GA's optimum of the cell (seed 0, the thesis's protocol) and for the cell's reported optimum
    (the extended GA's best seed). ``initial``: the SG4 initial design's evaluation on case I;
    ``robust``: the rows of :func:`robustness_rows` (of both optima); ``comparison``: the
    optimiser comparison's records (its thesis-protocol GA gives the evaluation count).
    ``difference_pct`` compares the thesis-protocol value with the thesis's."""
    def value(rec, field):
        if rec is None:
            return None
        if field == "robust":
            for r in robust:
                if (r["geometry"], r["case"], r["k2"], r["seed"], r.get("protocol")) == (
                        rec["geometry"], rec["case"], rec["k2"], rec["seed"], protocol(rec)):
                    return r["max_force_manufacturing_N_minus_y"]
            return None
        return rec.get(field)

    rows = []
    for what, g, case, k2, field, thesis, unit, reason in THESIS_VALUES:
        if k2 is None:
            ours = reported = None if initial is None else initial.get(field)
        elif field == "evaluations":
            ga = [r for r in comparison if r["method"] == "ga" and r["geometry"] == g
                  and r["case"] == case and r["k2"] == k2]
            ours, reported = (ga[0]["evaluations"] if ga else None), None
        else:
            own = [r for r in records if r["method"] == "ga" and protocol(r) == "thesis" and r["seed"] == 0
                   and r["geometry"] == g and r["case"] == case and r["k2"] == k2]
            ours = value(own[0] if own else None, field)
            reported = value(_reported(records, g, case, 0.1, k2), field)
        diff = None if ours is None else 100.0 * (float(ours) - thesis) / abs(thesis)
        rows.append({"quantity": what, "geometry": g, "thesis": thesis, "ours_thesis_protocol": ours,
                     "ours_reported": reported, "unit": unit, "difference_pct": diff, "reason": reason})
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
                     "method": r["method"], "protocol": protocol(r), "seed": r["seed"],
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
def _workspace_data(A, B, l_min, l_max, floor=ws.DEFAULT_FLOOR):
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
            floor=model_options.get("workspace_floor", ws.DEFAULT_FLOOR)))
        out.append({"A": A[i], "B": B[i], "A0": A0, "B0": B0, "t": times,
                    "forces": {c: forces[c][i] for c in FIGURE_CASES}, "zs": zs, "areas": areas,
                    "sections": {"z": levels, "x": xy, "y": xy, "masks": list(masks)},
                    "V_W": r["V_W"], "V_W_grid": float(vg)})
    return out
