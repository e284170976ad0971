"""Closed-loop inverse kinematics with a null-space term, and drilling-configuration
optimisation (SPEC §1.2-1.3).

The discrete CLIK of the source::

    q_k = q_{k-1} + k1 J_A^+(q_{k-1}) e_k + (I - J_A^+ J_A) q0',   e_k = x_d - x_e(q_{k-1})
    q0' = k2 dW/dq

runs on a 5-D task -- TCP position and the first two ZYZ angles (phi, theta), i.e. the drill
axis -- leaving the rotation about the approach axis free. ``J_A^+`` is the damped
(singularity-robust) pseudo-inverse of :func:`diffcell.spatial.damped_pinv`.

Choices not fixed by the source, documented here and exposed in :class:`ClikSettings`:

* a step ``q_k - q_{k-1}`` longer than ``max_step`` (rad or m, Euclidean) is scaled down, so
  that starts far from the target cannot jump across the workspace;
* convergence means task error below ``task_tolerance`` *and* the projected null-space step
  ``||(I - J_A^+ J_A) q0'||`` below ``tolerance`` (the source's ``||q0'|| < 1e-3``; the raw
  ``q0'`` never vanishes while the task constrains the optimum, its projection does);
* the ZYZ task is singular when the approach axis is parallel to the reference z axis; the
  drilling scenarios (vertical panel) stay far from it.

Everything is pure and batched with ``vmap``: :func:`optimize_drilling_configuration` solves
``points x starts`` problems in one compiled call.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp

from diffcell.manipulability import force_transmission_ratio
from diffcell.robots import (
    SerialRobot,
    analytic_jacobian,
    fk,
    jacobian,
    joint_frames,
    tcp_pose_zyz,
    within_limits,
)
from diffcell.spatial import damped_pinv, safe_norm, wrap_angle

__all__ = [
    "ClikSettings",
    "ClikResult",
    "DrillingWeights",
    "DrillConfigResult",
    "drilling_target",
    "task_error",
    "clik",
    "drilling_objective_terms",
    "drilling_objective",
    "sample_configurations",
    "optimize_drilling_configuration",
    "behind_panel",
    "rotvec_matrix",
    "pose_error",
    "pose_clik_step",
]


@dataclasses.dataclass(frozen=True)
class ClikSettings:
    """Static CLIK settings (hashable: pass as a static argument).

    Attributes:
      iterations: number of CLIK iterations (source: 100).
      k1: task gain (dimensionless, 0 < k1 <= 1 for the discrete scheme).
      k2: null-space gain on dW/dq.
      tolerance: convergence threshold on the projected null-space step (source: 1e-3).
      task_tolerance: convergence threshold on the task error norm (m and rad mixed).
      max_step: largest joint step per iteration (Euclidean norm, rad/m).
      damping: maximum damping of the singularity-robust pseudo-inverse.
    """

    iterations: int = 100
    k1: float = 0.5
    k2: float = 0.3
    tolerance: float = 1e-3
    task_tolerance: float = 1e-4
    max_step: float = 0.2
    damping: float = 1e-2


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ClikResult:
    """Outcome of one CLIK run.

    Attributes:
      q: (n,) final joints (DH).
      task_error: (iterations,) task error norm before each iteration.
      objective: (iterations,) null-space objective W before each iteration (0 without one).
      null_step: (iterations,) norm of the projected null-space step.
      converged: () bool, both tolerances met (task reached and null-space step small).
      task_reached: () bool, final task error below ``task_tolerance``.
      iterations: () int, iterations taken until convergence (``settings.iterations`` if never).
    """

    q: jax.Array
    task_error: jax.Array
    objective: jax.Array
    null_step: jax.Array
    converged: jax.Array
    task_reached: jax.Array
    iterations: jax.Array


def drilling_target(point, approach):
    """5-D CLIK target (position m, ZYZ phi and theta rad) that puts the TCP at ``point`` (3,)
    with its approach (z) axis along ``approach`` (3,)."""
    a = approach / jnp.linalg.norm(approach)
    phi = jnp.arctan2(a[1], a[0])
    theta = jnp.arctan2(safe_norm(a[:2]), a[2])
    return jnp.concatenate([point, jnp.stack([phi, theta])])


def task_error(robot: SerialRobot, q, target):
    """5-D task error ``x_d - x_e(q)``: (5,), angles wrapped to [-pi, pi)."""
    pose = tcp_pose_zyz(robot, q)
    return jnp.concatenate([target[:3] - pose[:3], wrap_angle(target[3:5] - pose[3:5])])


def clik(
    robot: SerialRobot,
    q0,
    target,
    settings: ClikSettings = ClikSettings(),
    objective: Callable | None = None,
) -> ClikResult:
    """Run the discrete CLIK of SPEC §1.2 from ``q0`` (n,) towards ``target`` (5,).

    Args:
      robot: the serial robot.
      q0: (n,) initial DH joints.
      target: (5,) ``[x, y, z, phi, theta]`` (m, rad), e.g. from :func:`drilling_target`.
      settings: :class:`ClikSettings` (static).
      objective: optional ``W(q) -> ()`` maximised in the null space (``q0' = k2 dW/dq``).

    Returns:
      :class:`ClikResult`. Unreachable targets end with ``converged=False`` and a finite
      residual error; the damped inverse keeps every iterate finite.
    """
    n = robot.dof
    eye = jnp.eye(n, dtype=jnp.result_type(q0, float))
    w_and_grad = jax.value_and_grad(objective) if objective is not None else None

    def step(carry, _):
        q, done, its = carry
        e = task_error(robot, q, target)
        JA = analytic_jacobian(robot, q)[:5]
        JA_pinv = damped_pinv(JA, damping=settings.damping)
        if w_and_grad is not None:
            w, grad = w_and_grad(q)
            null = (eye - JA_pinv @ JA) @ (settings.k2 * grad)
        else:
            w, null = jnp.zeros((), q.dtype), jnp.zeros_like(q)
        dq = settings.k1 * (JA_pinv @ e) + null
        scale = jnp.minimum(1.0, settings.max_step / (safe_norm(dq) + 1e-12))
        e_norm, null_norm = jnp.linalg.norm(e), jnp.linalg.norm(null)
        ok = (e_norm < settings.task_tolerance) & (null_norm < settings.tolerance)
        now_done = done | ok
        q_next = jnp.where(now_done, q, q + scale * dq)
        its_next = its + jnp.where(now_done, 0, 1)
        return (q_next, now_done, its_next), (e_norm, w, null_norm)

    q0 = jnp.asarray(q0, dtype=eye.dtype)
    init = (q0, jnp.zeros((), bool), jnp.zeros((), jnp.int32))
    (q, done, its), (e_hist, w_hist, null_hist) = jax.lax.scan(
        step, init, None, length=settings.iterations
    )
    # The last scan iterate was not checked: check it once more.
    e_final = jnp.linalg.norm(task_error(robot, q, target))
    reached = e_final < settings.task_tolerance
    if objective is not None:
        converged = done | (reached & (null_hist[-1] < settings.tolerance))
    else:
        converged = done | reached
    return ClikResult(
        q=q,
        task_error=e_hist,
        objective=w_hist,
        null_step=null_hist,
        converged=converged,
        task_reached=reached,
        iterations=its,
    )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DrillingWeights:
    """Weights of ``W = -k3 W1 + k4 W2 + k5 W3`` (SPEC §1.3). The source gives none: the
    defaults (all 1) are *assumed*; W1 is in rad^2, W2 in 1/m^2, W3 dimensionless."""

    k3: float | jax.Array = 1.0
    k4: float | jax.Array = 1.0
    k5: float | jax.Array = 1.0


def drilling_objective_terms(robot: SerialRobot, q, approach) -> dict[str, jax.Array]:
    """Terms of the drilling objective at ``q`` (n,) for a unit drilling direction (3,).

    Returns a dict of scalars:
      ``W1`` = acos(|u^T a|)^2 with u the major axis of the translational force ellipsoid (rad^2);
      ``W2`` = beta(a)^2, the squared force transmission ratio along a (1/m^2);
      ``W3`` = -(1/(2n)) sum(((q - qbar) / (q_max - q_min))^2), joint centrality;
      ``beta`` = beta(a) (1/m); ``misalignment`` = acos(|u^T a|) (rad).
    """
    a = approach / jnp.linalg.norm(approach)
    Jp = jacobian(robot, q)[:3]
    _, eigvec = jnp.linalg.eigh(Jp @ Jp.T)
    u = eigvec[:, 0]  # smallest velocity semi-axis = longest force semi-axis
    c = jnp.abs(u @ a)
    # atan2 form of acos(|u.a|): finite gradient at perfect alignment, where acos' is infinite.
    misalignment = jnp.arctan2(safe_norm(jnp.cross(u, a)), c)
    beta = force_transmission_ratio(Jp, a)
    rng = robot.q_upper - robot.q_lower
    W3 = -jnp.sum(((q - robot.q_mid) / rng) ** 2) / (2 * robot.dof)
    return {"W1": misalignment**2, "W2": beta**2, "W3": W3, "beta": beta,
            "misalignment": misalignment}


def drilling_objective(robot: SerialRobot, q, approach, weights: DrillingWeights = DrillingWeights()):
    """``W = -k3 W1 + k4 W2 + k5 W3`` (SPEC §1.3), to be maximised; scalar."""
    t = drilling_objective_terms(robot, q, approach)
    return -weights.k3 * t["W1"] + weights.k4 * t["W2"] + weights.k5 * t["W3"]


def sample_configurations(robot: SerialRobot, key, count: int, spread: float = 0.5):
    """``count`` pseudo-random joint vectors (count, n), uniform in the joint ranges shrunk about
    their centres by ``spread`` (1 = the full range)."""
    u = jax.random.uniform(key, (count, robot.dof), minval=-1.0, maxval=1.0)
    half = 0.5 * (robot.q_upper - robot.q_lower)
    return robot.q_mid + spread * half * u


def behind_panel(robot: SerialRobot, q, point, approach, clearance: float = 0.0):
    """True when every DH frame origin and the flange lie on the robot's side of the panel
    plane through ``point`` (3,) with normal ``approach`` (3,), at least ``clearance`` (m) away.

    A cheap collision proxy: configurations that reach the hole from behind the panel are
    kinematically valid but physically impossible.
    """
    a = approach / jnp.linalg.norm(approach)
    origins = joint_frames(robot, q)[:, :3, 3]
    return jnp.all((origins - point) @ a <= -clearance)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DrillConfigResult:
    """Best configuration per drill point (leading axis P = points, m = starts).

    Attributes:
      q: (P, n) optimal DH joints.
      objective: (P,) W at the optimum; W1, W2, W3 its terms (P,).
      beta: (P,) force transmission ratio along the drilling direction (1/m).
      misalignment: (P,) angle between the force ellipsoid's major axis and the drill axis (rad).
      converged, task_reached, within_limits, behind_panel: (P,) bool for the chosen start.
      feasible: (P,) task reached, inside the joint limits and behind the panel.
      clik: :class:`ClikResult` of the chosen start, every leaf with a leading P axis.
      start_objective, start_feasible: (P, m) W and feasibility of every start.
      chosen_start: (P,) index of the chosen start.
    """

    q: jax.Array
    objective: jax.Array
    W1: jax.Array
    W2: jax.Array
    W3: jax.Array
    beta: jax.Array
    misalignment: jax.Array
    converged: jax.Array
    task_reached: jax.Array
    within_limits: jax.Array
    behind_panel: jax.Array
    feasible: jax.Array
    clik: ClikResult
    start_objective: jax.Array
    start_feasible: jax.Array
    chosen_start: jax.Array


def optimize_drilling_configuration(
    robot: SerialRobot,
    points,
    approaches,
    key,
    starts: int = 10,
    settings: ClikSettings = ClikSettings(),
    weights: DrillingWeights = DrillingWeights(),
    spread: float = 0.5,
) -> DrillConfigResult:
    """Maximise the force capability along the drill axis for each drill point (SPEC §1.3).

    For each of the P points, CLIK with the null-space gradient of W runs from ``starts``
    pseudo-random configurations (the same starts for every point); the best start that reaches
    the task inside the joint limits with the arm behind the panel wins (if none does, the one
    with the smallest final task error, flagged ``feasible=False``).

    Args:
      robot: the drilling robot (e.g. :func:`diffcell.robots.comau_smartsix_track`).
      points: (P, 3) drill points (m) in the robot reference frame.
      approaches: (P, 3) drilling directions (into the panel).
      key: ``jax.random`` key for the start configurations.
      starts, settings, spread: see :func:`clik` and :func:`sample_configurations`.
      weights: :class:`DrillingWeights`.

    Returns:
      :class:`DrillConfigResult`. Jit it with ``starts``, ``settings`` and ``spread`` static.
    """
    points = jnp.atleast_2d(points)
    approaches = jnp.broadcast_to(approaches, points.shape)
    q_starts = sample_configurations(robot, key, starts, spread).astype(points.dtype)

    def one(point, approach, q0):
        target = drilling_target(point, approach)
        res = clik(robot, q0, target, settings,
                   objective=lambda q: drilling_objective(robot, q, approach, weights))
        terms = drilling_objective_terms(robot, res.q, approach)
        W = -weights.k3 * terms["W1"] + weights.k4 * terms["W2"] + weights.k5 * terms["W3"]
        e_final = jnp.linalg.norm(task_error(robot, res.q, target))
        return res, terms, W, e_final

    per_start = jax.vmap(one, in_axes=(None, None, 0))
    res, terms, W, e_final = jax.vmap(per_start, in_axes=(0, 0, None))(points, approaches, q_starts)
    inside = within_limits(robot, res.q)
    behind = jax.vmap(jax.vmap(behind_panel, in_axes=(None, 0, None, None)), in_axes=(None, 0, 0, 0))(
        robot, res.q, points, approaches)
    feasible = res.task_reached & inside & behind
    score = jnp.where(feasible, W, -jnp.inf)
    best_feasible = jnp.argmax(score, axis=1)
    best_error = jnp.argmin(e_final, axis=1)
    chosen = jnp.where(jnp.any(feasible, axis=1), best_feasible, best_error)
    pick = lambda x: jnp.take_along_axis(x, chosen.reshape((-1,) + (1,) * (x.ndim - 1)), axis=1)[:, 0]
    best = jax.tree_util.tree_map(pick, res)
    return DrillConfigResult(
        q=best.q,
        objective=pick(W),
        W1=pick(terms["W1"]),
        W2=pick(terms["W2"]),
        W3=pick(terms["W3"]),
        beta=pick(terms["beta"]),
        misalignment=pick(terms["misalignment"]),
        converged=pick(res.converged),
        task_reached=pick(res.task_reached),
        within_limits=pick(inside),
        behind_panel=pick(behind),
        feasible=pick(feasible),
        clik=best,
        start_objective=W,
        start_feasible=feasible,
        chosen_start=chosen,
    )


# --------------------------------------------------------------------------- 6-D pose tracking


def rotvec_matrix(v):
    """Rotation matrix (3, 3) of a rotation vector ``v`` (3,) rad (Rodrigues; smooth at 0)."""
    th2 = jnp.sum(v * v)
    small = th2 < 1e-12
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    # Taylor series below 1e-6 rad keep the value and the gradient finite at v = 0.
    a = jnp.where(small, 1.0 - th2 / 6.0, jnp.sin(th) / th)
    b = jnp.where(small, 0.5 - th2 / 24.0, (1.0 - jnp.cos(th)) / jnp.where(small, 1.0, th2))
    K = jnp.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]], dtype=v.dtype)
    return jnp.eye(3, dtype=v.dtype) + a * K + b * (K @ K)


def pose_error(T_d, T):
    """6-D error ``[p_d - p; e_o]`` (m, rad) between (4, 4) poses, reference-frame axes.

    ``e_o = (n x n_d + s x s_d + a x a_d) / 2`` (Siciliano et al., *Robotics*, eq. 3.85): the
    axis-angle error times sin(angle), exact direction, accurate for the small errors of
    per-sample tracking.
    """
    e_p = T_d[:3, 3] - T[:3, 3]
    e_o = 0.5 * jnp.sum(jnp.cross(T[:3, :3].T, T_d[:3, :3].T), axis=0)
    return jnp.concatenate([e_p, e_o])


def pose_clik_step(robot: SerialRobot, q, T_d, gain: float = 1.0, damping: float = 1e-3,
                   limit_margin: float = 0.05):
    """One CLIK iteration on the full 6-D pose: ``q + gain W J_w^T (J_w J_w^T + l^2 I)^-1 e(q)``
    with ``J_w = J W``, clipped to the limits.

    Used at every 2 ms sample of the force controller (the target moves by micrometres per
    sample, so one iteration tracks it). Damped least squares with a constant damping ``l``
    (Nakamura and Hanafusa, 1986; Wampler, 1986): a 6 x 6 Cholesky solve instead of the SVD of
    :func:`diffcell.spatial.damped_pinv`, much cheaper batched on a GPU; far from singularities it
    differs from the exact pseudo-inverse by ``O(l^2 / sigma_min^2)`` (1e-6 relative here), and
    the closed loop removes that residual at the next sample. ``W`` is a weighted-least-norm
    weighting (Chan and Dubey, 1995): a joint within ``limit_margin`` (rad or m) of a limit gets a
    weight shrinking linearly to 1e-3, so the redundant joints take over its share of the motion
    instead of being clipped (which would stall the iteration). (n,) -> (n,).
    """
    e = pose_error(T_d, fk(robot, q))
    room = jnp.minimum(q - robot.q_lower, robot.q_upper - q)
    w = jnp.clip(room / limit_margin, 1e-3, 1.0)
    Jw = jacobian(robot, q) * w
    A = Jw @ Jw.T + (damping**2) * jnp.eye(6, dtype=Jw.dtype)
    dq = w * (Jw.T @ jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(A), e))
    return jnp.clip(q + gain * dq, robot.q_lower, robot.q_upper)
