"""The drilling-configuration job behind ``diffcell drill-config`` (SPEC §1.3).

Turns a validated :class:`diffcell.config.DrillConfig` into a report: per drill point the
optimal joints, track position, force transmission ratio along the drill axis, force ellipsoid
and CLIK history; and (beyond the source, which did one hole) a force-capability map over a
grid of holes covering the panel. No file I/O here: the CLI writes what this returns.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.config import DrillConfig, panel_axes
from diffcell.control.clik import (
    ClikSettings,
    DrillingWeights,
    optimize_drilling_configuration,
)
from diffcell.manipulability import force_ellipsoid
from diffcell.robots import COMAU_CONVENTION, comau_smartsix_track, fk, jacobian, joint_frames

__all__ = ["build_robot", "hole_grid", "run_drill_config"]

_optimize = jax.jit(optimize_drilling_configuration, static_argnames=("starts", "settings", "spread"))


def build_robot(cfg: DrillConfig):
    """The COMAU on its track with the configured tool and track range."""
    robot = comau_smartsix_track(cfg.robot.tool)
    lo, hi = cfg.robot.track_range
    return dataclasses.replace(
        robot,
        q_lower=robot.q_lower.at[0].set(lo),
        q_upper=robot.q_upper.at[0].set(hi),
    )


def hole_grid(cfg: DrillConfig):
    """Grid of holes over the panel: points (rows, columns, 3) m and in-plane coords (m)."""
    p, m = cfg.panel, cfg.capability_map
    n = np.asarray(p.normal, float) / np.linalg.norm(p.normal)
    u, v = panel_axes(n)
    us = np.linspace(-p.width / 2 + m.edge_margin, p.width / 2 - m.edge_margin, m.columns)
    vs = np.linspace(-p.height / 2 + m.edge_margin, p.height / 2 - m.edge_margin, m.rows)
    if m.columns == 1:
        us = np.zeros(1)
    if m.rows == 1:
        vs = np.zeros(1)
    V, U = np.meshgrid(vs, us, indexing="ij")
    pts = np.asarray(p.center) + U[..., None] * u + V[..., None] * v
    return pts, us, vs


def _settings(cfg: DrillConfig) -> ClikSettings:
    c = cfg.clik
    return ClikSettings(iterations=c.iterations, k1=c.k1, k2=c.k2, tolerance=c.tolerance,
                        task_tolerance=c.task_tolerance, max_step=c.max_step, damping=c.damping)


def _solve(robot, cfg, points, key):
    n = np.asarray(cfg.panel.normal, float)
    n = n / np.linalg.norm(n)
    dtype = jnp.float64 if cfg.float64 else jnp.float32
    pts = jnp.asarray(points, dtype)
    approaches = jnp.broadcast_to(jnp.asarray(n, dtype), pts.shape)
    w = cfg.weights
    res = _optimize(robot, pts, approaches, key, starts=cfg.clik.starts, settings=_settings(cfg),
                    weights=DrillingWeights(w.k3, w.k4, w.k5), spread=cfg.clik.spread)
    return jax.tree_util.tree_map(np.asarray, res)


def run_drill_config(cfg: DrillConfig, progress: Callable[[str, int, int], None] | None = None
                     ) -> dict[str, Any]:
    """Run the optimisation for the configured points and the capability map.

    Args:
      cfg: validated config.
      progress: optional ``callback(stage, done, total)`` for progress display.

    Returns:
      dict with ``points`` (list of per-point dicts, JSON-ready), ``capability_map`` (or None),
      and ``_arrays`` (numpy data for the figures; not JSON).
    """
    report = lambda stage, done, total: progress and progress(stage, done, total)
    robot = build_robot(cfg)
    key = jax.random.PRNGKey(cfg.seed)
    k_points, k_map = jax.random.split(key)
    normal = np.asarray(cfg.panel.normal, float) / np.linalg.norm(cfg.panel.normal)

    report("drill points", 0, 1)
    res = _solve(robot, cfg, np.asarray(cfg.points, float), k_points)
    report("drill points", 1, 1)

    points_out = []
    arrays: dict[str, Any] = {"robot": robot, "normal": normal, "frames": [], "ellipsoids": [],
                              "tcp": []}
    for i, point in enumerate(cfg.points):
        q = res.q[i]
        J = np.asarray(jacobian(robot, jnp.asarray(q)))
        ell = force_ellipsoid(jnp.asarray(J[:3]))
        T = np.asarray(fk(robot, jnp.asarray(q)))
        arrays["frames"].append(np.asarray(joint_frames(robot, jnp.asarray(q))))
        arrays["ellipsoids"].append((np.asarray(ell.lengths), np.asarray(ell.axes)))
        arrays["tcp"].append(T)
        c = np.asarray(COMAU_CONVENTION.from_dh(jnp.asarray(q)))
        points_out.append({
            "point_m": list(map(float, point)),
            "drill_direction": normal.tolist(),
            "feasible": bool(res.feasible[i]),
            "task_reached": bool(res.task_reached[i]),
            "clik_converged": bool(res.converged[i]),
            "within_joint_limits": bool(res.within_limits[i]),
            "arm_behind_panel": bool(res.behind_panel[i]),
            "q_dh_rad": q.tolist(),
            "track_position_m": float(q[0]),
            "q_comau_deg": np.degrees(c[1:]).tolist(),
            "force_transmission_ratio": float(res.beta[i]),
            "force_ellipsoid_semi_axes": np.asarray(ell.lengths).tolist(),
            "force_ellipsoid_axes": np.asarray(ell.axes).T.tolist(),
            "major_axis_misalignment_deg": float(np.degrees(res.misalignment[i])),
            "W": float(res.objective[i]),
            "W1": float(res.W1[i]),
            "W2": float(res.W2[i]),
            "W3": float(res.W3[i]),
            "tcp_position_error_m": float(np.linalg.norm(T[:3, 3] - np.asarray(point))),
            "drill_axis_error_deg": float(np.degrees(np.arccos(np.clip(T[:3, 2] @ normal, -1, 1)))),
            "clik_iterations": int(res.clik.iterations[i]),
            "clik_task_error_history": res.clik.task_error[i].tolist(),
            "clik_objective_history": res.clik.objective[i].tolist(),
            "start_objective": res.start_objective[i].tolist(),
            "start_feasible": res.start_feasible[i].tolist(),
            "chosen_start": int(res.chosen_start[i]),
        })

    capability = None
    if cfg.capability_map.enabled:
        grid, us, vs = hole_grid(cfg)
        flat = grid.reshape(-1, 3)
        b = cfg.capability_map.batch
        chunks = -(-len(flat) // b)
        parts = []
        report("capability map", 0, chunks)
        for k in range(chunks):  # fixed-size chunks: one compile, visible progress
            chunk = flat[k * b:(k + 1) * b]
            pad = b - len(chunk)
            padded = np.concatenate([chunk, np.repeat(chunk[-1:], pad, axis=0)]) if pad else chunk
            r = _solve(robot, cfg, padded, k_map)
            parts.append(jax.tree_util.tree_map(lambda x: x[: len(chunk)], r))
            report("capability map", k + 1, chunks)
        merged = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *parts)
        shape = grid.shape[:2]
        capability = {
            "u_m": us.tolist(),
            "v_m": vs.tolist(),
            "points_m": grid.tolist(),
            "force_transmission_ratio": merged.beta.reshape(shape).tolist(),
            "feasible": merged.feasible.reshape(shape).tolist(),
            "track_position_m": merged.q[:, 0].reshape(shape).tolist(),
            "major_axis_misalignment_deg": np.degrees(merged.misalignment).reshape(shape).tolist(),
            "W": merged.objective.reshape(shape).tolist(),
        }
    return {"robot": robot.name, "points": points_out, "capability_map": capability,
            "_arrays": arrays}
