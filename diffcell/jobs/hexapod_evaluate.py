"""The job behind ``diffcell hexapod evaluate``: one design along the case studies (SPEC §2.2)."""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.config import HexapodEvaluateConfig
from diffcell.hexapod import workspace as ws
from diffcell.hexapod.bodies import Payload, hexapod_bodies
from diffcell.hexapod.cases import case_study
from diffcell.hexapod.design import evaluate
from diffcell.hexapod.dynamics import inverse_dynamics
from diffcell.hexapod.geometry import geometry
from diffcell.hexapod.kinematics import leg_lengths

__all__ = ["run_hexapod_evaluate", "FIGURE_CASES"]

# Trajectory 1, trajectory 2, trajectory 1 with the +x force, and the -y robustness force.
FIGURE_CASES = ("I", "traj2", "II", "robust")


def run_hexapod_evaluate(cfg: HexapodEvaluateConfig,
                         progress: Callable[[str, int, int], None] | None = None) -> dict[str, Any]:
    """Evaluate the configured design; returns a JSON-ready dict plus ``_arrays`` for figures."""
    report = lambda stage, done, total: progress and progress(stage, done, total)
    dtype = jnp.float64 if cfg.float64 else jnp.float32
    g = geometry(cfg.geometry)
    params = jnp.asarray(cfg.design_vector(), dtype)
    payload = Payload(mass=cfg.payload.mass, size=tuple(cfg.payload.size), com=tuple(cfg.payload.com))
    A, B = g.build(params)
    bodies = hexapod_bodies(A, B, payload)
    l_min, l_max = cfg.leg_length_range
    cases = {name: case_study(name, cfg.dt, payload) for name in FIGURE_CASES}
    cases = {k: jax.tree_util.tree_map(lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, c)
             for k, c in cases.items()}

    total = len(FIGURE_CASES) + 2
    report("evaluate", 0, total)
    ev = jax.jit(lambda p, c: evaluate(g, p, c, cfg.k1, cfg.k2, payload, cfg.leg_length_range,
                                       n_slices=cfg.workspace.n_slices,
                                       workspace_floor=cfg.workspace.floor))
    per_case, forces, lengths = {}, {}, {}
    id_fn = jax.jit(lambda c: inverse_dynamics(A, B, bodies, c))
    len_fn = jax.jit(jax.vmap(lambda x: leg_lengths(A, B, x)))
    for i, name in enumerate(FIGURE_CASES):
        e = jax.tree_util.tree_map(np.asarray, ev(params, cases[name]))
        per_case[name] = {k: (bool(v) if v.dtype == bool else float(v)) for k, v in vars(e).items()}
        forces[name] = np.asarray(id_fn(cases[name]))
        lengths[name] = np.asarray(len_fn(cases[name].pose))
        report("evaluate", i + 1, total)
    main = dict(per_case[cfg.case])
    floor = cfg.workspace.floor
    V_grid = float(ws.workspace_volume_grid(A, B, l_min, l_max, resolution=cfg.workspace.grid_resolution,
                                            floor=floor))
    report("evaluate", total - 1, total)
    z_lo, z_hi = (float(z) for z in ws.workspace_z_range(A, B, l_min, l_max, floor=floor))
    zs = np.linspace(z_lo, z_hi, 60)
    areas = np.asarray(ws.slice_areas(A, B, jnp.asarray(zs, dtype), l_min, l_max, floor=floor))
    report("evaluate", total, total)

    g0 = geometry("sg4")
    A0, B0 = (np.asarray(x) for x in g0.build(jnp.asarray(g0.x0, dtype)))
    result = {
        "geometry": cfg.geometry,
        "case": cfg.case,
        "k1": cfg.k1,
        "k2": cfg.k2,
        "variables": {n: float(v) for n, v in zip(g.names, np.asarray(params))},
        "A": np.asarray(A).tolist(),
        "B": np.asarray(B).tolist(),
        **{k: main[k] for k in ("F", "W1", "V_W", "max_force_positioning", "max_force_manufacturing",
                                "min_leg_margin", "min_inverse_condition", "in_bounds",
                                "legs_in_range", "away_from_singularity", "feasible")},
        "W2": main["W2"],
        "V_W_grid": V_grid,
        "cases": per_case,
        "masses_kg": {"top_plate": float(bodies.top_mass), "payload": float(bodies.payload_mass),
                      "chassis": float(bodies.chassis_mass), "shaft": float(bodies.shaft_mass)},
    }
    arrays = {"A": np.asarray(A), "B": np.asarray(B), "A0": A0, "B0": B0,
              "t": {k: np.asarray(c.t) for k, c in cases.items()}, "forces": forces,
              "lengths": lengths, "zs": zs, "areas": areas, "leg_range": (l_min, l_max)}
    # Cross-sections of the workspace at four heights for the figure (grid membership).
    levels = np.linspace(z_lo, z_hi, 6)[1:-1]
    span = max(l_max, 0.3)
    xy = np.linspace(-span, span, 161)
    X, Y = np.meshgrid(xy, xy, indexing="xy")
    masks = []
    for z in levels:
        pts = jnp.asarray(np.stack([X, Y, np.full_like(X, z)], -1), dtype)
        masks.append(np.asarray(ws.inside_workspace(A, B, pts, l_min, l_max, floor=floor)))
    arrays["sections"] = {"z": levels, "x": xy, "y": xy, "masks": masks}
    return {**result, "_arrays": arrays}
