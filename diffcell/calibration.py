"""Calibration by linear least squares.

* Payload (end-effector) identification of SPEC §1.5: from N static F/T readings with known
  sensor orientations, estimate the tool mass ``m`` and centre of gravity ``r`` (sensor frame)
  so that the readings can be compensated for the tool's weight.

With ``g_s = R_s^T [0, 0, -g]`` (gravity in sensor axes) each reading obeys::

    [f; mu] = [[g_s, 0_3x3], [0_3x1, -S(g_s)]] [m; m r]

Stacked over configurations this is ``b = A theta``, solved with ``lstsq``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from diffcell.spatial import skew

__all__ = [
    "STANDARD_GRAVITY",
    "PayloadEstimate",
    "payload_regressor",
    "payload_wrench",
    "identify_payload",
    "payload_estimates_vs_count",
    "compensate_payload",
]

STANDARD_GRAVITY = 9.81  # m/s^2, as in the source


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PayloadEstimate:
    """Least-squares payload estimate.

    Attributes:
      mass: () kg.
      center_of_gravity: (3,) m, sensor frame.
      residual_rms: () RMS of the wrench residual (N and N·m mixed).
      condition: () condition number of the stacked regressor (large: poor excitation).
    """

    mass: jax.Array
    center_of_gravity: jax.Array
    residual_rms: jax.Array
    condition: jax.Array


def _gravity_in_sensor(R_sensor, g):
    return R_sensor.T @ jnp.array([0.0, 0.0, -g], dtype=R_sensor.dtype)


def payload_regressor(R_sensor, g: float = STANDARD_GRAVITY):
    """Regressor (6, 4) of one reading for sensor orientation ``R_sensor`` (3, 3) in the base."""
    gs = _gravity_in_sensor(R_sensor, g)
    top = jnp.concatenate([gs[:, None], jnp.zeros((3, 3), gs.dtype)], axis=1)
    bottom = jnp.concatenate([jnp.zeros((3, 1), gs.dtype), -skew(gs)], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def payload_wrench(R_sensor, mass, center_of_gravity, g: float = STANDARD_GRAVITY):
    """Wrench (6,) ``[f; mu]`` (N, N·m, sensor axes) that a payload exerts on the sensor."""
    gs = _gravity_in_sensor(R_sensor, g)
    f = mass * gs
    return jnp.concatenate([f, jnp.cross(center_of_gravity, f)])


def identify_payload(R_sensors, wrenches, g: float = STANDARD_GRAVITY) -> PayloadEstimate:
    """Estimate mass and centre of gravity from N readings.

    Args:
      R_sensors: (N, 3, 3) sensor orientations in the base frame.
      wrenches: (N, 6) readings ``[f; mu]`` (N, N·m), sensor axes, bias already removed.

    At least two orientations whose gravity directions differ are needed to observe all of
    ``r``; ``condition`` tells how well the poses excite the parameters.
    """
    A = jax.vmap(lambda R: payload_regressor(R, g))(R_sensors).reshape(-1, 4)
    b = wrenches.reshape(-1)
    theta, *_ = jnp.linalg.lstsq(A, b)
    mass = theta[0]
    cog = theta[1:] / jnp.where(jnp.abs(mass) > 1e-12, mass, 1.0)
    residual = A @ theta - b
    s = jnp.linalg.svd(A, compute_uv=False)
    return PayloadEstimate(
        mass=mass,
        center_of_gravity=cog,
        residual_rms=jnp.sqrt(jnp.mean(residual**2)),
        condition=s[0] / jnp.maximum(s[-1], 1e-300),
    )


def payload_estimates_vs_count(R_sensors, wrenches, counts, g: float = STANDARD_GRAVITY):
    """Estimates using the first ``k`` readings for each ``k`` in ``counts`` (Python ints).

    Returns a list of :class:`PayloadEstimate`, one per count (the source reports the estimates
    against the number of configurations used).
    """
    return [identify_payload(R_sensors[:k], wrenches[:k], g) for k in counts]


def compensate_payload(R_sensor, wrench, estimate: PayloadEstimate, g: float = STANDARD_GRAVITY):
    """Remove the identified payload's weight from a reading (6,) -> contact wrench (6,)."""
    return wrench - payload_wrench(R_sensor, estimate.mass, estimate.center_of_gravity, g)
