"""The design cost of SPEC §2.2 and the figures reported per design.

``F = k1 W1 + k2 W2`` with ``W1 = (1/N) sum_k ||tau(k)||`` (mean leg-force norm along the case,
N) and ``W2 = -V_W`` (positional workspace volume at zero orientation, m^3, Gosselin's slice
method). ``evaluate`` is pure: ``jax.vmap(lambda p: evaluate(geom, p, case))(params)`` evaluates a
batch of designs in one call, and it is differentiable in ``params``.

Feasibility (``feasible``): the design is inside its (possibly side-dependent) bounds, every leg
length stays in ``[l_min, l_max]`` along the whole case, and the Jacobian's inverse condition
number stays above ``min_inverse_condition`` (distance from singularity). Infeasible designs keep
finite numbers: leg forces of a singular design are clipped at ``force_cap`` so that a GA can
rank them; nothing returns NaN.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from diffcell.hexapod.bodies import WORKOBJECT, Payload, hexapod_bodies, leg_home_frames
from diffcell.hexapod.cases import Case, compress_case
from diffcell.hexapod.dynamics import inverse_dynamics, inverse_dynamics_at
from diffcell.hexapod.newton_euler import inverse_condition_numbers, leg_forces_and_lengths, platform_motion
from diffcell.hexapod.geometry import INITIAL_POSE, LEG_LENGTH_RANGE, Geometry
from diffcell.hexapod.kinematics import inverse_condition_number, leg_lengths
from diffcell.hexapod.workspace import DEFAULT_FLOOR, checked_floor, workspace_volume

__all__ = ["DesignEvaluation", "evaluate", "leg_forces"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DesignEvaluation:
    """Everything reported for one design (scalars unless noted; SI).

    Attributes:
      F: cost ``k1 W1 + k2 W2``. W1: mean leg-force norm (N). W2: ``-V_W`` (m^3). V_W (m^3).
      max_force_positioning: largest |leg force| while the platform moves (N).
      max_force_manufacturing: largest |leg force| while the external force acts (N; 0 if none).
      min_leg_margin: smallest distance of a leg length from its limits along the case (m;
        negative: outside the range).
      min_inverse_condition: smallest ``sigma_min/sigma_max`` of J along the case.
      in_bounds, legs_in_range, away_from_singularity, feasible: bool.
    """

    F: jax.Array
    W1: jax.Array
    W2: jax.Array
    V_W: jax.Array
    max_force_positioning: jax.Array
    max_force_manufacturing: jax.Array
    min_leg_margin: jax.Array
    min_inverse_condition: jax.Array
    in_bounds: jax.Array
    legs_in_range: jax.Array
    away_from_singularity: jax.Array
    feasible: jax.Array


def leg_forces(geometry: Geometry, params, case: Case, payload: Payload = WORKOBJECT):
    """Leg forces (T, 6) N of the design ``params`` along ``case`` (inverse dynamics)."""
    A, B = geometry.build(jnp.asarray(params))
    return inverse_dynamics(A, B, hexapod_bodies(A, B, payload), case)


def _compressed(case: Case) -> Case:
    """``compress_case(case)`` when the case is concrete; a traced case is used as it is."""
    try:
        return compress_case(case)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return case


METHODS = ("newton_euler", "kane", "lagrange")


def evaluate(geometry: Geometry, params, case: Case, k1: float = 0.1, k2: float = 100.0,
             payload: Payload = WORKOBJECT, leg_range=LEG_LENGTH_RANGE, n_slices: int = 48,
             condition_stride: int = 10, min_inverse_condition: float = 1e-3,
             force_cap: float = 1e6, method: str = "newton_euler", time_chunk: int = 0,
             compress: bool = True, slice_batch: int = 8,
             condition_poses=None, workspace_floor: str = DEFAULT_FLOOR) -> DesignEvaluation:
    """Evaluate one design (SPEC §2.2).

    Args:
      geometry: the family (static). params: (k,) design variables (SI).
      case: :class:`diffcell.hexapod.cases.Case`.
      k1, k2: cost weights (source: k1 = 0.1 with k2 = 100 or 10).
      payload: the welded work-object. leg_range: (l_min, l_max) m.
      n_slices: slices of the workspace integration (static).
      condition_stride: the Jacobian's conditioning is checked every this many samples (static;
        an SVD per sample would dominate the cost).
      min_inverse_condition: feasibility threshold on ``sigma_min/sigma_max``.
      force_cap: |leg force| ceiling (N) applied to singular designs' non-finite forces.
      method: inverse-dynamics route: ``"newton_euler"`` (default: closed form, fastest, see
        :mod:`diffcell.hexapod.newton_euler`), ``"kane"`` or ``"lagrange"`` (autodiff routes of
        :mod:`diffcell.hexapod.dynamics`; same numbers to round-off).
      time_chunk: samples evaluated side by side per scan step (static; 0: all at once). A
        speed/memory knob that does not change the results.
      compress: merge runs of identical samples first (:func:`compress_case`; exact). Only
        possible for a concrete case (one closed over, not passed as a traced argument).
      slice_batch: workspace slices computed side by side (static; 0: all; default 8, the fastest
        on an H100 at large batches; see
        :func:`diffcell.hexapod.workspace.workspace_volume`).
      condition_poses: (C, 6) poses at which the Jacobian's conditioning is checked, instead of
        every ``condition_stride``-th sample of the (compressed) case; lets a caller pass a case
        padded to a common length as a traced argument (padding repeats the last sample with
        weight 0) and keep exactly the conditioning checks of the unpadded case.
      workspace_floor: the workspace's floor (static; ``"shell_centres"`` or ``"base_plane"``,
        :data:`diffcell.hexapod.workspace.WORKSPACE_FLOORS`).
    """
    checked_floor(workspace_floor, "workspace_floor")
    if method not in METHODS:
        raise ValueError(f"unknown inverse-dynamics method {method!r}: expected one of {', '.join(METHODS)}")
    params = jnp.asarray(params)
    A, B = geometry.build(params)
    if compress:
        case = _compressed(case)
    try:  # a payload of arrays (differentiated in) cannot be a static argument
        hash(payload)
        of_joints = _evaluate_joints
    except TypeError:
        of_joints = _evaluate_joints_traced
    F, W1, volume, max_pos, max_man, margin, inv_cond = of_joints(
        A, B, case, k1, k2, condition_poses, payload=payload,
        leg_range=(float(leg_range[0]), float(leg_range[1])), n_slices=int(n_slices),
        condition_stride=int(condition_stride), force_cap=float(force_cap), method=method,
        time_chunk=int(time_chunk), slice_batch=int(slice_batch), workspace_floor=workspace_floor)
    in_bounds = geometry.in_bounds(params)
    legs_ok = margin >= 0
    regular = inv_cond >= min_inverse_condition
    return DesignEvaluation(
        F=F,
        W1=W1,
        W2=-volume,
        V_W=volume,
        max_force_positioning=max_pos,
        max_force_manufacturing=max_man,
        min_leg_margin=margin,
        min_inverse_condition=inv_cond,
        in_bounds=in_bounds,
        legs_in_range=legs_ok,
        away_from_singularity=regular,
        feasible=in_bounds & legs_ok & regular,
    )


# Why a jit of its own: everything after ``geometry.build`` depends on the joints alone, and
# JAX caches a jitted function's trace per argument shapes. The sweep traces the cost inside a
# dozen programs (a GA per family, NSGA-II, the two-stage GA, the SLSQP baselines' value,
# gradient and batch, the re-evaluations): with this the user-level Python of the cost (~10^4
# element-wise operations) is traced once per shape, and every other program transforms
# (vmap, grad) the cached trace. XLA inlines the call, so the compiled programs are the same.
def _evaluate_joints_traced(A, B, case: Case, k1, k2, condition_poses, *, payload: Payload,
                     leg_range: tuple, n_slices: int, condition_stride: int, force_cap: float,
                     method: str, time_chunk: int, slice_batch: int,
                     workspace_floor: str = DEFAULT_FLOOR):
    """:func:`evaluate` from the joint centres ``A``, ``B`` (6, 3) m on: ``(F, W1, V_W,
    max_force_positioning, max_force_manufacturing, min_leg_margin, min_inverse_condition)``."""
    bodies = hexapod_bodies(A, B, payload)
    R0 = leg_home_frames(A, B, jnp.asarray(INITIAL_POSE, A.dtype))
    l_min, l_max = leg_range

    # Samples are processed in chunks of ``time_chunk``: vectorised inside a chunk (wide, fused
    # kernels), scanned over chunks (memory of one chunk per design).
    n = case.t.shape[0]
    time_chunk = n if time_chunk <= 0 else min(time_chunk, n)
    chunks = -(-n // time_chunk)
    pad = chunks * time_chunk - n

    def padded(x, fill=None):
        tail = jnp.repeat(x[-1:], pad, axis=0) if fill is None else jnp.full((pad,) + x.shape[1:], fill, x.dtype)
        return jnp.concatenate([x, tail]).reshape((chunks, time_chunk) + x.shape[1:])

    weight = jnp.ones(n, A.dtype) if case.weight is None else case.weight.astype(A.dtype)
    samples = (padded(case.pose), padded(case.velocity), padded(case.acceleration), padded(case.force),
               padded(case.positioning, False), padded(case.manufacturing, False), padded(weight, 0.0))

    def forces_and_lengths(x, xd, xdd, f):
        if method == "newton_euler":
            tau, lengths = leg_forces_and_lengths(A, B, bodies, R0, platform_motion(x, xd, xdd), f,
                                                  case.force_point)
        else:
            tau = jax.vmap(lambda *s: inverse_dynamics_at(A, B, bodies, R0, *s, case.force_point,
                                                          method=method))(x, xd, xdd, f)
            lengths = jax.vmap(lambda p: leg_lengths(A, B, p))(x)
        tau = jnp.clip(jnp.nan_to_num(tau, nan=force_cap, posinf=force_cap, neginf=-force_cap),
                       -force_cap, force_cap)
        return tau, lengths

    def step(carry, chunk):
        total, max_pos, max_man, margin = carry
        x, xd, xdd, f, positioning, manufacturing, w = chunk
        tau, lengths = forces_and_lengths(x, xd, xdd, f)
        absmax = jnp.max(jnp.abs(tau), axis=-1)
        m = jnp.min(jnp.minimum(lengths - l_min, l_max - lengths), axis=-1)
        return (total + jnp.sum(w * jnp.sqrt(jnp.sum(tau * tau, axis=-1))),
                jnp.maximum(max_pos, jnp.max(jnp.where(positioning, absmax, 0.0))),
                jnp.maximum(max_man, jnp.max(jnp.where(manufacturing, absmax, 0.0))),
                jnp.minimum(margin, jnp.min(jnp.where(w > 0, m, jnp.inf)))), None

    zero = jnp.zeros((), A.dtype)
    init = (zero, zero, zero, zero + jnp.inf)
    if chunks == 1:
        (total, max_pos, max_man, margin), _ = step(init, jax.tree_util.tree_map(lambda s: s[0], samples))
    else:
        (total, max_pos, max_man, margin), _ = jax.lax.scan(step, init, samples)
    W1 = total / jnp.sum(weight)
    sampled = case.pose[::condition_stride] if condition_poses is None else condition_poses
    if method == "newton_euler":
        inv_cond = jnp.min(inverse_condition_numbers(A, B, sampled))
    else:
        inv_cond = jnp.min(jax.vmap(lambda x: inverse_condition_number(A, B, x))(sampled))
    volume = workspace_volume(A, B, l_min, l_max, n_slices=n_slices, slice_batch=slice_batch,
                              floor=workspace_floor)
    return k1 * W1 - k2 * volume, W1, volume, max_pos, max_man, margin, inv_cond


_evaluate_joints = jax.jit(_evaluate_joints_traced, static_argnames=(
    "payload", "leg_range", "n_slices", "condition_stride", "force_cap", "method", "time_chunk",
    "slice_batch", "workspace_floor"))
