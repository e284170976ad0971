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
from diffcell.hexapod.cases import Case
from diffcell.hexapod.dynamics import inverse_dynamics, inverse_dynamics_at
from diffcell.hexapod.geometry import INITIAL_POSE, LEG_LENGTH_RANGE, Geometry
from diffcell.hexapod.kinematics import inverse_condition_number, leg_lengths
from diffcell.hexapod.workspace import workspace_volume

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


def evaluate(geometry: Geometry, params, case: Case, k1: float = 0.1, k2: float = 100.0,
             payload: Payload = WORKOBJECT, leg_range=LEG_LENGTH_RANGE, n_slices: int = 48,
             condition_stride: int = 10, min_inverse_condition: float = 1e-3,
             force_cap: float = 1e6, method: str = "kane", time_chunk: int = 16) -> DesignEvaluation:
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
      method: inverse-dynamics route, ``"kane"`` (default, cheaper) or ``"lagrange"``.
      time_chunk: samples evaluated side by side per scan step (static; a speed/memory knob
        that does not change the results).
    """
    params = jnp.asarray(params)
    A, B = geometry.build(params)
    bodies = hexapod_bodies(A, B, payload)
    R0 = leg_home_frames(A, B, jnp.asarray(INITIAL_POSE, A.dtype))
    l_min, l_max = leg_range

    # Samples are processed in chunks of ``time_chunk``: vmapped inside a chunk (wide, fused
    # kernels), scanned over chunks (memory of one chunk per design). One sample per scan step
    # is launch-bound on a GPU; the whole trajectory at once does not fit for 1e5 designs.
    n = case.t.shape[0]
    chunks = -(-n // time_chunk)
    pad = chunks * time_chunk - n

    def padded(x, fill=None):
        tail = jnp.repeat(x[-1:], pad, axis=0) if fill is None else jnp.full((pad,) + x.shape[1:], fill, x.dtype)
        return jnp.concatenate([x, tail]).reshape((chunks, time_chunk) + x.shape[1:])

    weight = padded(jnp.ones(n, A.dtype), 0.0)
    samples = (padded(case.pose), padded(case.velocity), padded(case.acceleration), padded(case.force),
               padded(case.positioning, False), padded(case.manufacturing, False), weight)

    def forces(x, xd, xdd, f):
        tau = inverse_dynamics_at(A, B, bodies, R0, x, xd, xdd, f, case.force_point, method=method)
        return jnp.clip(jnp.nan_to_num(tau, nan=force_cap, posinf=force_cap, neginf=-force_cap),
                        -force_cap, force_cap)

    def step(carry, chunk):
        total, max_pos, max_man, margin = carry
        x, xd, xdd, f, positioning, manufacturing, w = chunk
        tau = jax.vmap(forces)(x, xd, xdd, f)
        absmax = jnp.max(jnp.abs(tau), axis=-1)
        lengths = jax.vmap(lambda p: leg_lengths(A, B, p))(x)
        m = jnp.min(jnp.minimum(lengths - l_min, l_max - lengths), axis=-1)
        return (total + jnp.sum(w * jnp.linalg.norm(tau, axis=-1)),
                jnp.maximum(max_pos, jnp.max(jnp.where(positioning, absmax, 0.0))),
                jnp.maximum(max_man, jnp.max(jnp.where(manufacturing, absmax, 0.0))),
                jnp.minimum(margin, jnp.min(jnp.where(w > 0, m, jnp.inf)))), None

    zero = jnp.zeros((), A.dtype)
    (total, max_pos, max_man, margin), _ = jax.lax.scan(step, (zero, zero, zero, zero + jnp.inf), samples)
    W1 = total / case.t.shape[0]
    sampled = case.pose[::condition_stride]
    inv_cond = jnp.min(jax.vmap(lambda x: inverse_condition_number(A, B, x))(sampled))
    volume = workspace_volume(A, B, l_min, l_max, n_slices=n_slices)
    in_bounds = geometry.in_bounds(params)
    legs_ok = margin >= 0
    regular = inv_cond >= min_inverse_condition
    return DesignEvaluation(
        F=k1 * W1 - k2 * volume,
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
