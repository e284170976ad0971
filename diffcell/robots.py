"""Serial robots of the cell: DH models, forward kinematics, Jacobians, joint conventions.

Models (SPEC §1.1, §4.1):

* :func:`comau_smartsix_track` -- COMAU SmartSix on a linear track (7 DOF: track + 6 axes),
  base ``T_b0 = Rx(-pi/2) Rz(-pi/2)``, optional drilling tool (``"pointing"`` or ``"hanging"``).
* :func:`yaskawa_sia5f` -- Yaskawa SIA5F (7 DOF), base 0.81 m above the world origin, thermal
  camera frame at the flange.

Standard DH: ``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``; a revolute joint adds ``q_i`` to
``theta_i``, a prismatic joint adds ``q_i`` to ``d_i``. All quantities are SI (m, rad); joint
vectors are in the *DH convention* unless a function says otherwise -- see
:class:`JointConvention` for the controllers' conventions.

Everything here is a pure function of pytrees and is ``jit``/``vmap``/``grad`` friendly:
batch over configurations with ``jax.vmap(fk, in_axes=(None, 0))``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.spatial import (
    homogeneous,
    matrix_to_zyz,
    roty,
    rotx,
    rotz,
    zyz_rate_matrix,
)

__all__ = [
    "SerialRobot",
    "JointConvention",
    "comau_smartsix_track",
    "yaskawa_sia5f",
    "COMAU_CONVENTION",
    "YASKAWA_CONTROLLER_CONVENTION",
    "YASKAWA_PENDANT_CONVENTION",
    "dh_transform",
    "joint_frames",
    "fk",
    "jacobian",
    "analytic_jacobian",
    "tcp_pose_zyz",
    "within_limits",
]

ToolName = Literal["pointing", "hanging"]


def _pytree_dataclass(cls):
    """Frozen dataclass registered as a JAX pytree; fields with ``static=True`` are metadata."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    return jax.tree_util.register_dataclass(cls)


def _static(**kwargs):
    return dataclasses.field(metadata={"static": True}, **kwargs)


@_pytree_dataclass
class SerialRobot:
    """A serial manipulator described by a standard-DH table.

    Attributes:
      name: model name (static).
      joint_types: ``"R"`` (revolute) or ``"P"`` (prismatic) per joint (static), length n.
      alpha, a, d, theta: (n,) DH constants (rad, m, m, rad); the joint variable is added to
        ``theta`` (revolute) or ``d`` (prismatic).
      base: (4, 4) transform from the reference (robot base / world) frame to DH frame 0.
      tool: (4, 4) transform from the flange (frame n) to the TCP; its z axis is the approach axis.
      q_lower, q_upper: (n,) joint limits in the DH convention (rad or m).
      qd_max: (n,) joint speed limits (rad/s or m/s).
    """

    alpha: jax.Array
    a: jax.Array
    d: jax.Array
    theta: jax.Array
    base: jax.Array
    tool: jax.Array
    q_lower: jax.Array
    q_upper: jax.Array
    qd_max: jax.Array
    joint_types: tuple[str, ...] = _static()
    name: str = _static(default="robot")

    @property
    def dof(self) -> int:
        return len(self.joint_types)

    @property
    def q_mid(self) -> jax.Array:
        """(n,) centre of the joint ranges."""
        return 0.5 * (self.q_lower + self.q_upper)

    def with_tool(self, tool) -> "SerialRobot":
        """Same robot with another (4, 4) flange-to-TCP transform."""
        return dataclasses.replace(self, tool=jnp.asarray(tool, dtype=self.tool.dtype))

    def with_base(self, base) -> "SerialRobot":
        """Same robot with another (4, 4) reference-to-frame-0 transform."""
        return dataclasses.replace(self, base=jnp.asarray(base, dtype=self.base.dtype))


@_pytree_dataclass
class JointConvention:
    """Affine map between a controller's joint readings ``c`` and DH joints ``q``.

    ``q = sign * c + offset`` for positions; velocities and accelerations use the sign only
    (SPEC §1.1, §4.1). ``sign`` and ``offset`` are (n,).
    """

    sign: jax.Array
    offset: jax.Array

    def to_dh(self, c, derivative: bool = False):
        """Controller joints (n,) -> DH joints (n,). ``derivative=True`` for rates/accelerations."""
        c = jnp.asarray(c)
        return self.sign * c + (0.0 if derivative else self.offset)

    def from_dh(self, q, derivative: bool = False):
        """DH joints (n,) -> controller joints (n,). ``derivative=True`` for rates/accelerations."""
        q = jnp.asarray(q)
        return self.sign * (q - (0.0 if derivative else self.offset))

    def limits_to_dh(self, lower, upper):
        """Convert controller-convention limits to DH-convention (lower, upper)."""
        lo, hi = self.to_dh(jnp.asarray(lower)), self.to_dh(jnp.asarray(upper))
        return jnp.minimum(lo, hi), jnp.maximum(lo, hi)


_PI = math.pi
_DEG = _PI / 180.0

# COMAU: c = [track, axis1, ..., axis6];  q2 = -c2, q3 = c3 - pi/2, q4 = -c4 - pi/2, q5 = -c5,
# q6 = c6, q7 = pi - c7 (SPEC §1.1).
COMAU_CONVENTION = JointConvention(
    sign=jnp.array([1.0, -1.0, 1.0, -1.0, -1.0, 1.0, -1.0]),
    offset=jnp.array([0.0, 0.0, -_PI / 2, -_PI / 2, 0.0, 0.0, _PI]),
)
# Yaskawa SIA5F controller: q4 = y4 - pi/2, q5 = -y5, q7 = -y7 (SPEC §4.1).
YASKAWA_CONTROLLER_CONVENTION = JointConvention(
    sign=jnp.array([1.0, 1.0, 1.0, 1.0, -1.0, 1.0, -1.0]),
    offset=jnp.array([0.0, 0.0, 0.0, -_PI / 2, 0.0, 0.0, 0.0]),
)
# Yaskawa teach pendant readings: q2 = -y2, q4 = y4 + pi/2 (SPEC §4.1).
YASKAWA_PENDANT_CONVENTION = JointConvention(
    sign=jnp.array([1.0, -1.0, 1.0, 1.0, 1.0, 1.0, 1.0]),
    offset=jnp.array([0.0, 0.0, 0.0, _PI / 2, 0.0, 0.0, 0.0]),
)

# Assumed limits (SPEC §1.1), COMAU convention: track 0..3 m, then axes 1..6 in degrees.
_COMAU_LOWER = np.array([0.0, -170, -85, -170, -210, -130, -270]) * np.r_[1.0, [_DEG] * 6]
_COMAU_UPPER = np.array([3.0, 170, 155, 0, 210, 130, 270]) * np.r_[1.0, [_DEG] * 6]
# Assumed speeds (SPEC §1.1: 140-550 deg/s): SmartSix datasheet values; track 1 m/s.
_COMAU_QD_MAX = np.array([1.0, 140, 160, 170, 450, 375, 550]) * np.r_[1.0, [_DEG] * 6]

COMAU_TOOLS = {
    "pointing": (np.eye(3), np.array([0.0, 0.0, 0.350])),
    "hanging": (None, np.array([0.325, 0.0, 0.025])),  # rotation Ry(pi/2), built below
}


def _tool_transform(tool):
    if tool is None:
        return jnp.eye(4)
    if tool == "pointing":
        return homogeneous(jnp.eye(3), jnp.array([0.0, 0.0, 0.350]))
    if tool == "hanging":
        return homogeneous(roty(_PI / 2), jnp.array([0.325, 0.0, 0.025]))
    raise ValueError(f"unknown COMAU tool {tool!r}: expected 'pointing', 'hanging' or None")


def comau_smartsix_track(tool: ToolName | None = "pointing") -> SerialRobot:
    """COMAU SmartSix on its linear track (SPEC §1.1), 7 DOF, DH convention, SI units.

    Args:
      tool: ``"pointing"`` (TCP 350 mm along the flange z axis), ``"hanging"``
        (``Ry(pi/2)``, offset (0.325, 0, 0.025) m) or ``None`` (TCP at the flange).
    """
    lower, upper = COMAU_CONVENTION.limits_to_dh(_COMAU_LOWER, _COMAU_UPPER)
    return SerialRobot(
        alpha=jnp.array([_PI / 2, -_PI / 2, 0.0, -_PI / 2, _PI / 2, -_PI / 2, 0.0]),
        a=jnp.array([0.0, 0.150, 0.590, 0.130, 0.0, 0.0, 0.0]),
        d=jnp.array([0.0, 0.450, 0.0, 0.0, 0.64707, 0.0, 0.095]),
        theta=jnp.array([_PI / 2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        base=homogeneous(rotx(-_PI / 2) @ rotz(-_PI / 2)),
        tool=_tool_transform(tool),
        q_lower=lower,
        q_upper=upper,
        qd_max=jnp.asarray(_COMAU_QD_MAX),
        joint_types=("P", "R", "R", "R", "R", "R", "R"),
        name=f"comau_smartsix_track[{tool}]",
    )


# Calibration configuration q2..q7 in DH terms (SPEC §1.1); the track position is free.
COMAU_CALIBRATION_ARM = np.array([0.0, -_PI / 2, 0.0, 0.0, _PI / 2, _PI])

# Assumed SIA5F limits (Yaskawa datasheet, controller convention, deg): S, L, E, U, R, B, T.
_SIA5F_LIMIT = np.array([180, 110, 170, 130, 180, 110, 180]) * _DEG


def yaskawa_sia5f(base_height: float = 0.81) -> SerialRobot:
    """Yaskawa SIA5F (SPEC §4.1), 7 revolute joints, camera frame = flange frame.

    Args:
      base_height: height (m) of the robot base frame above the world origin (scene value 0.81).
    """
    lower, upper = YASKAWA_CONTROLLER_CONVENTION.limits_to_dh(-_SIA5F_LIMIT, _SIA5F_LIMIT)
    return SerialRobot(
        alpha=jnp.array([-_PI / 2, _PI / 2, _PI / 2, _PI / 2, -_PI / 2, _PI / 2, 0.0]),
        a=jnp.array([0.0, 0.0, 0.085, 0.060, 0.0, 0.0, 0.0]),
        d=jnp.array([0.0, 0.0, 0.270, 0.0, 0.270, 0.0, 0.148]),
        theta=jnp.zeros(7),
        base=homogeneous(jnp.eye(3), jnp.array([0.0, 0.0, float(base_height)])),
        tool=jnp.eye(4),
        q_lower=lower,
        q_upper=upper,
        qd_max=jnp.full(7, 200.0 * _DEG),
        joint_types=("R",) * 7,
        name="yaskawa_sia5f",
    )


def dh_transform(alpha, a, d, theta):
    """Standard DH link transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` -> (4, 4)."""
    ca, sa = jnp.cos(alpha), jnp.sin(alpha)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    z, o = jnp.zeros_like(ct), jnp.ones_like(ct)
    return jnp.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [z, sa, ca, d * o],
            [z, z, z, o],
        ]
    )


def joint_frames(robot: SerialRobot, q) -> jax.Array:
    """Frames of the DH chain in the reference frame: (n+1, 4, 4); [0] frame 0, [n] the flange."""
    q = jnp.asarray(q)
    T = robot.base
    frames = [T]
    # The joint count is a static 6-7: unrolling lets XLA fuse the chain.
    for i, kind in enumerate(robot.joint_types):
        theta = robot.theta[i] + (q[i] if kind == "R" else 0.0)
        d = robot.d[i] + (q[i] if kind == "P" else 0.0)
        T = T @ dh_transform(robot.alpha[i], robot.a[i], d, theta)
        frames.append(T)
    return jnp.stack(frames)


def fk(robot: SerialRobot, q) -> jax.Array:
    """Forward kinematics: (n,) DH joints -> (4, 4) reference-to-TCP transform (m)."""
    return joint_frames(robot, q)[-1] @ robot.tool


def jacobian(robot: SerialRobot, q) -> jax.Array:
    """Geometric Jacobian at the TCP, reference-frame axes: (6, n), rows [linear; angular]."""
    frames = joint_frames(robot, q)
    p_e = (frames[-1] @ robot.tool)[:3, 3]
    cols = []
    for i, kind in enumerate(robot.joint_types):
        z = frames[i][:3, 2]
        if kind == "R":
            cols.append(jnp.concatenate([jnp.cross(z, p_e - frames[i][:3, 3]), z]))
        else:
            cols.append(jnp.concatenate([z, jnp.zeros(3, z.dtype)]))
    return jnp.stack(cols, axis=1)


def tcp_pose_zyz(robot: SerialRobot, q) -> jax.Array:
    """TCP pose as (6,) ``[x, y, z, phi, theta, psi]`` (m, ZYZ rad) in the reference frame."""
    T = fk(robot, q)
    return jnp.concatenate([T[:3, 3], matrix_to_zyz(T[:3, :3])])


def analytic_jacobian(robot: SerialRobot, q) -> jax.Array:
    """Analytic Jacobian for ZYZ angles: (6, n), ``d[p, phi, theta, psi]/dq``.

    ``J = blockdiag(I, T(phi_e)) J_A`` (SPEC §0), so ``J_A = blockdiag(I, T^-1) J``. It is
    singular where sin(theta) = 0 (approach axis parallel to the reference z axis); there the
    rows are computed with a least-squares solve and should not be used.
    """
    J = jacobian(robot, q)
    angles = tcp_pose_zyz(robot, q)[3:]
    T = zyz_rate_matrix(angles)
    ang = jnp.linalg.solve(T, J[3:])
    return jnp.concatenate([J[:3], ang], axis=0)


def within_limits(robot: SerialRobot, q, margin: float = 0.0) -> jax.Array:
    """True where every joint of ``q`` (..., n) lies inside its limits (shrunk by ``margin``)."""
    q = jnp.asarray(q)
    return jnp.all((q >= robot.q_lower + margin) & (q <= robot.q_upper - margin), axis=-1)
