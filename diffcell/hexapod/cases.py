"""The case studies of SPEC §2.2 as data: pose, velocity, acceleration samples and the external
force schedule.

* ``"I"``: positioning. The work-object moves from ``x_i = [0, 0, 0.5125, 0, 0, 0]`` to
  ``x_f = [0.0064, -0.0043, 0.6930, 8, -3, -1]`` (m, deg) in 5 s, cubic timing law (zero end
  velocities).
* ``"II"``: case I, then the platform holds the pose; from t = 6 s to 8 s a 500 N force along +x
  acts at ``p0 = workobject_COG_f + [0.10, 0, 0]`` (a drilling thrust).
* ``"traj2"``: case I towards ``x_f2 = [-0.0053, -0.0137, 0.6938, -8, 5, 3]`` (off-task test).
* ``"robust"``: case II with the force along -y (robustness task).

Euler-angle rates are the time derivatives of the pose vector (not angular velocity).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.hexapod.bodies import WORKOBJECT, Payload
from diffcell.hexapod.geometry import INITIAL_POSE
from diffcell.spatial import xyz_to_matrix

__all__ = ["Case", "case_study", "compress_case", "CASES", "FINAL_POSE", "FINAL_POSE_2", "cubic_trajectory"]

_D = math.pi / 180.0
FINAL_POSE = np.array([0.0064, -0.0043, 0.6930, 8 * _D, -3 * _D, -1 * _D])
FINAL_POSE_2 = np.array([-0.0053, -0.0137, 0.6938, -8 * _D, 5 * _D, 3 * _D])
MOVE_TIME = 5.0  # s
FORCE_START, FORCE_DURATION, FORCE_MAGNITUDE = 6.0, 2.0, 500.0  # s, s, N
CASES = ("I", "II", "traj2", "robust")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Case:
    """A sampled pose trajectory with an external-force schedule.

    Attributes:
      t: (T,) s.
      pose, velocity, acceleration: (T, 6) pose, its rate and second rate (m, rad, /s, /s^2).
      force: (T, 3) external force on the platform (N, base axes).
      force_point: (3,) its point of application, platform frame (m).
      positioning: (T,) bool, samples while the platform moves.
      manufacturing: (T,) bool, samples while the external force acts.
      weight: (T,) how many original samples each sample stands for (``None``: one each; see
        :func:`compress_case`).
      name: case key (static).
    """

    t: jax.Array
    pose: jax.Array
    velocity: jax.Array
    acceleration: jax.Array
    force: jax.Array
    force_point: jax.Array
    positioning: jax.Array
    manufacturing: jax.Array
    weight: jax.Array | None = None
    name: str = dataclasses.field(default="", metadata={"static": True})

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    @property
    def samples(self) -> jax.Array:
        """Number of original samples (sum of the weights), as an array."""
        return jnp.asarray(self.t.shape[0], self.t.dtype) if self.weight is None else jnp.sum(self.weight)


def compress_case(case: Case) -> Case:
    """Merge runs of consecutive identical samples (pose, rates, force and phase flags) into one
    sample whose ``weight`` counts them.

    Exact for everything :func:`diffcell.hexapod.design.evaluate` reports (sums are weighted,
    maxima and minima do not change); the hold phases of cases II and robust shrink from 301
    samples to three, so an evaluation does about 1.6x less work. ``t`` keeps each run's first
    time, so a compressed case is not for plotting. Needs concrete (non-traced) arrays.
    """
    cols = [np.asarray(x).reshape(len(case.t), -1) for x in
            (case.pose, case.velocity, case.acceleration, case.force, case.positioning, case.manufacturing)]
    rows = np.concatenate([c.astype(np.float64) for c in cols], axis=1)
    new_run = np.ones(len(rows), bool)
    new_run[1:] = np.any(rows[1:] != rows[:-1], axis=1)
    starts = np.flatnonzero(new_run)
    base = np.ones(len(rows)) if case.weight is None else np.asarray(case.weight, np.float64)
    weight = np.add.reduceat(base, starts)
    take = lambda x: jnp.asarray(np.asarray(x)[starts])
    return Case(t=take(case.t), pose=take(case.pose), velocity=take(case.velocity),
                acceleration=take(case.acceleration), force=take(case.force),
                force_point=case.force_point, positioning=take(case.positioning),
                manufacturing=take(case.manufacturing),
                weight=jnp.asarray(weight, np.asarray(case.t).dtype), name=case.name)


def cubic_trajectory(t, start, end, duration):
    """Cubic (third-order, zero end velocities) interpolation; returns pose, rate, second rate
    (each (T, 6)) at times ``t`` (T,); holds ``end`` after ``duration``."""
    tau = np.clip(np.asarray(t) / duration, 0.0, 1.0)
    moving = (np.asarray(t) <= duration)[:, None]
    s = 3 * tau**2 - 2 * tau**3
    sd = np.where(moving[:, 0], (6 * tau - 6 * tau**2) / duration, 0.0)
    sdd = np.where(moving[:, 0], (6 - 12 * tau) / duration**2, 0.0)
    delta = np.asarray(end) - np.asarray(start)
    return (np.asarray(start) + s[:, None] * delta, sd[:, None] * delta, sdd[:, None] * delta)


def case_study(name: str, dt: float = 0.01, payload: Payload = WORKOBJECT) -> Case:
    """Case ``name`` (one of :data:`CASES`) sampled every ``dt`` seconds.

    ``payload`` sets the work-object's centre of mass, which fixes where the drilling force of
    cases II and robust acts.
    """
    if name not in CASES:
        raise ValueError(f"unknown case study {name!r}: expected one of {', '.join(CASES)}")
    if not (np.isfinite(dt) and 0 < dt <= 0.1):
        raise ValueError(f"case study dt must be in (0, 0.1] s, got {dt}")
    end = FINAL_POSE_2 if name == "traj2" else FINAL_POSE
    with_force = name in ("II", "robust")
    t_end = FORCE_START + FORCE_DURATION if with_force else MOVE_TIME
    n = int(round(t_end / dt)) + 1
    t = np.arange(n) * dt
    pose, vel, acc = cubic_trajectory(t, INITIAL_POSE, end, MOVE_TIME)
    force = np.zeros((n, 3))
    manufacturing = np.zeros(n, bool)
    if with_force:
        manufacturing = (t >= FORCE_START - 1e-9) & (t < FORCE_START + FORCE_DURATION - 1e-9)
        direction = np.array([1.0, 0, 0]) if name == "II" else np.array([0, -1.0, 0])
        force[manufacturing] = FORCE_MAGNITUDE * direction
    # p0 = work-object COG at the final pose + [0.10, 0, 0] (base axes), in the platform frame.
    R_f = np.asarray(xyz_to_matrix(jnp.asarray(end[3:])))
    point = np.asarray(payload.com) + R_f.T @ np.array([0.10, 0.0, 0.0])
    return Case(t=jnp.asarray(t), pose=jnp.asarray(pose), velocity=jnp.asarray(vel),
                acceleration=jnp.asarray(acc), force=jnp.asarray(force),
                force_point=jnp.asarray(point), positioning=jnp.asarray(t <= MOVE_TIME + 1e-9),
                manufacturing=jnp.asarray(manufacturing), name=name)
