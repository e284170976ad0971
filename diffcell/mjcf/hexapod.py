"""MuJoCo / MJX models of a Stewart platform (SPEC §2): one design's MJCF, its closed-chain
initial state, one compiled MJX model batched over the designs of a geometry family, and a
forward simulation with position-driven legs that returns the leg forces.

Model (every mass property comes from :mod:`diffcell.hexapod.bodies`, the one source of truth):

* world: the base plate, a box geom (top face at z = 0 of the base frame), welded to the ground;
* per leg ``i = 1..6`` (bodies ``2i - 1`` and ``2i``):

  - ``leg{i}_chassis`` at ``a_i``, orientation ``R0_i = leg_home_frames(A, B, home_pose)[i]``
    (z along the leg at the home pose, x horizontal), holding the universal joint as two hinges,
    ``leg{i}_u1`` about x and then ``leg{i}_u2`` about the rotated y, so that the chassis
    orientation is ``R0_i Rx(t1) Ry(t2)`` (the U-joint model of ``bodies.py``; MuJoCo composes
    the joints of one body in order); inertial of the 0.40 m chassis cylinder, centre of mass
    0.20 m up the leg;
  - ``leg{i}_shaft``, child of the chassis at ``(0, 0, l_i(home))``, with the slide
    ``leg{i}_slide`` along the leg (z). The slide coordinate is ``s_i = l_i - l_i(home)``, so the
    shaft-body origin is always the top joint centre ``b_i``; inertial of the 0.35 m shaft,
    centre of mass 0.175 m below ``b_i``;
  - the spherical joint at ``b_i``: a site-based ``connect`` equality between the site
    ``leg{i}_ball`` (shaft-body origin) and the site ``top{i}`` (``B[i]`` in the platform frame).
    A connect constraint *is* a ball joint (it pins two points and leaves the relative rotation
    free), so no extra body is added: the closed chain has 6 (free platform) + 6 x 3 (U + P) =
    24 dofs and 18 constraint rows, 6 net dofs, no redundant constraint;
* ``platform``: a free body whose frame is the platform frame (top plate centre of mass), with
  the top-plate inertial and box geom; its child ``workobject`` (no joint, so welded) carries the
  payload inertial at ``payload.com`` (omitted when the payload mass is 0). Together they are
  ``bodies.platform_mass / platform_com / platform_inertia``.

Legs are capsules of the SPEC's cylinder lengths and radii (MJX has no cylinder collisions);
every collision is off (``contype = conaffinity = 0`` and the contact flag disabled): this is a
closed-chain dynamics model. Geoms carry no mass (``inertiafromgeom = false``); inertials are
explicit.

Actuation. Each slide has a ``position`` actuator, ``force = kp (ctrl - s) - kv s'``, and a
motion drive, a joint equality ``drive{i}`` (``s_i = polycoef[0]``, inactive by default) as stiff
as the ball joints. :func:`simulate_leg_forces` runs either

* ``"prescribed"`` (default): the drives impose the inverse-kinematics leg lengths, the ideal
  motion actuation of the source's SimMechanics model; leg force = drive force + actuator force;
* ``"servo"``: the position actuators alone, ``ctrl = s_ref + (kv/kp) s_ref'`` (a PD on position
  and velocity, no velocity lag); leg force = actuator force. Finite servo stiffness lets poorly
  conditioned designs deflect under load (the SPEC's initial hexapod tilts ~4 deg under the
  500 N drilling thrust at kp = 3e6 N/m, and its leg forces then differ from the rigid inverse
  dynamics by ~40 %), which is why "prescribed" is the default for leg-force studies.

Both report the force between chassis and shaft, less the slide armature's inertial share
``armature * s''`` (see :data:`DEFAULT_ARMATURE`). Leg forces are positive pushing the platform
away from the base along ``u_i = (b_i - a_i) / l_i`` (the project's sign convention).

qpos layout (``nq = 25``): ``[t1_1, t2_1, s_1, ..., t1_6, t2_6, s_6, p (3), quat (4, w first)]``;
qvel (``nv = 24``): ``[t1', t2', s'] x 6, v (3, base frame), omega (3, platform frame)``.

Batching over designs follows MuJoCo Playground's domain randomisation: one template
``mjx.Model`` (``mjx.put_model`` of the first design) and a pure JAX function
(:func:`design_fields`) that computes from ``(A, B)`` every model field a design changes
(:data:`DESIGN_FIELDS`, including ``body_invweight0``, which MuJoCo's compiler derives from the
mass matrix at ``qpos0`` and which scales the constraints' regularisation); ``jax.vmap`` of it
and ``model.tree_replace`` give the batched model, whose ``in_axes`` are 0 on those fields.

Known difference MuJoCo CPU vs MJX (mujoco 4.0.1): the CPU engine puts the velocity-product
term ``-J' qvel`` into the reference acceleration of connect constraints; MJX's JAX backend
does not. From rest the two agree to round-off; in motion MJX's constraints drift by about
``J' qvel / k`` (``k ~ 1 / timeconst^2``: ~1e-8 m at the case studies' speeds), and after 20
steps of a fast transient the states differ at the 1e-4 relative level.

Closure and accuracy (tests/hexapod/test_mjx.py, float64, 1 ms steps): connect-constraint error
< 1e-6 m along case II, a few 1e-6 m holding kN leg forces; leg forces within 4e-4 (RMS,
relative) of the analytic inverse dynamics along case I and 1e-4 along case II outside the
30 ms after each switch of the 500 N force (the soft constraints take a few steps to pick up
a step load).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from diffcell.mjcf import import_mjx
from diffcell.hexapod.bodies import (
    CHASSIS_LENGTH,
    CHASSIS_RADIUS,
    SHAFT_LENGTH,
    SHAFT_RADIUS,
    WORKOBJECT,
    HexapodBodies,
    Payload,
    hexapod_bodies,
    leg_home_frames,
    universal_joint_angles,
)
from diffcell.hexapod.geometry import INITIAL_POSE, geometry
from diffcell.hexapod.kinematics import leg_lengths, platform_joints
from diffcell.spatial import xyz_rate_matrix, xyz_to_matrix

mjx = import_mjx()  # mujoco.mjx, without its notices about the optional warp-lang

__all__ = [
    "GRAVITY",
    "DEFAULT_KP",
    "DEFAULT_KV",
    "DEFAULT_ARMATURE",
    "DEFAULT_SOLIMP",
    "DEFAULT_SOLIMP_F32",
    "DESIGN_FIELDS",
    "NQ",
    "NV",
    "PLATFORM_BODY",
    "PLATFORM_QPOS",
    "SLIDE_DOFS",
    "hexapod_mjcf",
    "hexapod_model",
    "matrix_to_quat",
    "initial_qpos",
    "initial_qvel",
    "design_fields",
    "HexapodModels",
    "batched_models",
    "batched_models_from_joints",
    "SimulationResult",
    "simulate_leg_forces",
    "simulate_case",
    "ACTUATIONS",
    "closure_error",
]

GRAVITY = 9.81  # m/s^2, along -z of the base frame

# Servo gains and slide armature (configurable). The shaft (0.46 kg) sits between the servo and
# the stiff ball constraint; with nothing but its own mass on the slide dof, the explicit servo
# stiffness and the implicit damping make that light body unstable at a 1 ms step (it blows up
# for kp = 1e6 N/m, and for kv = 1e4 N s/m even at kp = 1e5 N/m). A slide armature of 3 kg
# (*assumed*: ball-screw and motor inertia reflected to the slide) removes it up to
# kp = 3e6 N/m. Its inertial force ``armature * s''`` is subtracted from the actuator force when
# leg forces are reported (leg force = force between chassis and shaft), so it does not bias the
# comparison with the analytic inverse dynamics (which knows no armature).
# kp = 3e6 N/m sags 0.03 mm per 100 N of leg force; with ~12 kg of effective mass per leg the
# servo's natural frequency is ~500 rad/s, and kv = 1e4 N s/m damps it at a ratio ~0.8.
DEFAULT_KP = 3.0e6  # N/m
DEFAULT_KV = 1.0e4  # N s/m
DEFAULT_ARMATURE = 3.0  # kg
# Stiff connect constraints (and slide drives): impedance at MuJoCo's maximum 0.9999 and a
# solref timeconst of 2 timesteps (the smallest MuJoCo accepts). The closure error is then
# < 1e-6 m along the case studies; at rest it is the soft constraints' steady deflection, which
# grows with the load: ~6e-8 m at 260 N leg forces, ~1.5e-6 m at 2 kN.
DEFAULT_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)
# In float32 (MJX's default, and GPUs) that impedance leaves the constraint solve too stiff for
# the precision: leg forces along case I come out 7-33 % RMS off. At 0.99 case I is within ~1 %
# (closure ~6e-6 m), but the softer constraints deflect under the 500 N thrust of case II:
# 1.2 % for msp6's x0, 9 % for the poorly conditioned SPEC initial hexapod (closure 1e-4 m).
# batched_models* pick this one when x64 is off; use x64 for accurate leg forces.
DEFAULT_SOLIMP_F32 = (0.99, 0.99, 0.001, 0.5, 2.0)

NLEG = 6
NQ = 3 * NLEG + 7
NV = 3 * NLEG + 6
PLATFORM_BODY = 2 * NLEG + 1  # body id of the platform (0 is the world)
_CHASSIS_BODIES = 1 + 2 * np.arange(NLEG)
_SHAFT_BODIES = _CHASSIS_BODIES + 1
BASE_GEOM, TOP_GEOM = 0, 2 * NLEG + 1  # geom ids of the base and top plates
SLIDE_DOFS = 3 * np.arange(NLEG) + 2  # qpos = qvel address of each slide (hinges come before)
PLATFORM_QPOS = 3 * NLEG  # qpos (and qvel) address of the free joint
# Site ids (MuJoCo numbers sites in depth-first body order): leg{i}_ball on the shafts first,
# then the platform's top{i}.
_BALL_SITES = np.arange(NLEG)
_TOP_SITES = NLEG + np.arange(NLEG)
# Equality ids: ball{i} connects 0..5, then the slide motion drives drive{i} 6..11.
_DRIVE_EQS = NLEG + np.arange(NLEG)

# Model fields that depend on the design (A, B); every other field of the compiled model is the
# same for all designs (the tests check both statements against per-design compiles).
DESIGN_FIELDS = (
    "body_pos",
    "body_quat",
    "body_mass",
    "body_subtreemass",
    "body_inertia",
    "body_invweight0",
    "dof_invweight0",
    "dof_M0",
    "geom_size",
    "geom_aabb",
    "geom_rbound",
    "site_pos",
)


# --------------------------------------------------------------------------- small helpers

def matrix_to_quat(R):
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix R (3, 3); pure JAX, branch-free.

    Shepperd's method: of four algebraically equivalent formulas the one with the largest square
    root is used (robust for any rotation); the roots are guarded so that unselected branches
    never produce NaN gradients. ``w >= 0`` whenever the trace branch is taken.
    """
    R = jnp.asarray(R)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    k = jnp.argmax(jnp.stack([tr, R[0, 0], R[1, 1], R[2, 2]]))

    def root(x):
        return 2.0 * jnp.sqrt(jnp.maximum(x, 1e-12))

    s0 = root(1.0 + tr)
    q0 = jnp.stack([0.25 * s0, (R[2, 1] - R[1, 2]) / s0, (R[0, 2] - R[2, 0]) / s0, (R[1, 0] - R[0, 1]) / s0])
    s1 = root(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
    q1 = jnp.stack([(R[2, 1] - R[1, 2]) / s1, 0.25 * s1, (R[0, 1] + R[1, 0]) / s1, (R[0, 2] + R[2, 0]) / s1])
    s2 = root(1.0 - R[0, 0] + R[1, 1] - R[2, 2])
    q2 = jnp.stack([(R[0, 2] - R[2, 0]) / s2, (R[0, 1] + R[1, 0]) / s2, 0.25 * s2, (R[1, 2] + R[2, 1]) / s2])
    s3 = root(1.0 - R[0, 0] - R[1, 1] + R[2, 2])
    q3 = jnp.stack([(R[1, 0] - R[0, 1]) / s3, (R[0, 2] + R[2, 0]) / s3, (R[1, 2] + R[2, 1]) / s3, 0.25 * s3])
    q = jnp.stack([q0, q1, q2, q3])[k]
    return q / jnp.linalg.norm(q)


def _fmt(x) -> str:
    """Shortest round-trip text of float(s): the compiled model holds exactly these values."""
    return " ".join(repr(float(v)) for v in np.atleast_1d(np.asarray(x, dtype=float)))


@jax.jit
def _design_numbers(A, B, home_pose):
    """Per-design numbers of the MJCF (jitted: op-by-op JAX on tiny arrays is slow)."""
    R0 = leg_home_frames(A, B, home_pose)
    return dict(
        leg_quat=jax.vmap(matrix_to_quat)(R0),
        l_home=leg_lengths(A, B, home_pose),
        platform_quat=matrix_to_quat(xyz_to_matrix(home_pose[3:])),
    )


# --------------------------------------------------------------------------- MJCF

def hexapod_mjcf(
    A,
    B,
    bodies: HexapodBodies | None = None,
    home_pose=INITIAL_POSE,
    timestep: float = 0.001,
    *,
    kp: float = DEFAULT_KP,
    kv: float = DEFAULT_KV,
    armature: float = DEFAULT_ARMATURE,
    solref: Sequence[float] | None = None,
    solimp: Sequence[float] = DEFAULT_SOLIMP,
    iterations: int = 10,
    ls_iterations: int = 20,
    tolerance: float = 1e-10,
    model_name: str = "hexapod",
) -> str:
    """MJCF text of one Stewart platform (bodies, joints and layout: module docstring).

    Args:
      A: (6, 3) base (universal) joint centres, base frame, m.
      B: (6, 3) top (spherical) joint centres, platform frame, m.
      bodies: mass properties ``hexapod_bodies(A, B, payload)``; default: with the case studies'
        50 kg work-object.
      home_pose: (6,) pose [m, rad XYZ] at which the bodies are placed (``qpos0``): the leg home
        frames put z along the legs there; hinge angles and slide coordinates are 0 there.
      timestep: physics step (s).
      kp, kv: slide position-servo gains (N/m, N s/m).
      armature: slide armature (kg), the actuator inertia reflected to the slide.
      solref: ``(timeconst s, dampratio)`` of the connect constraints and of the slide motion
        drives; default ``(2 timestep, 1)``.
      solimp: their impedance (MuJoCo's five numbers).
      iterations, ls_iterations, tolerance: Newton solver settings (with equality constraints
        only the problem is quadratic: Newton converges in one or two iterations).
    Returns:
      The MJCF string (implicitfast integrator, gravity 9.81 m/s^2 along -z, contacts off).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    home_pose = np.asarray(home_pose, dtype=float)
    if bodies is None:
        bodies = hexapod_bodies(jnp.asarray(A), jnp.asarray(B), WORKOBJECT)
    bd = jax.tree_util.tree_map(lambda x: np.asarray(x, dtype=float), bodies)
    num = {k: np.asarray(v) for k, v in _design_numbers(jnp.asarray(A), jnp.asarray(B), jnp.asarray(home_pose)).items()}
    if solref is None:
        solref = (2.0 * timestep, 1.0)
    for name, I in (("top plate", bd.top_inertia), ("payload", bd.payload_inertia)):
        # Both are boxes aligned with the platform frame; a diagonal inertia keeps body_iquat
        # the identity for every design (no eigen-decomposition in the batched path).
        if np.max(np.abs(I - np.diag(np.diag(I)))) > 1e-12 * max(np.max(np.abs(I)), 1e-30):
            raise ValueError(f"{name} inertia must be diagonal in the platform frame")

    ch_I, sh_I = _fmt(bd.chassis_inertia), _fmt(bd.shaft_inertia)
    legs = []
    for i in range(NLEG):
        n = i + 1
        legs.append(f"""
    <body name="leg{n}_chassis" pos="{_fmt(A[i])}" quat="{_fmt(num['leg_quat'][i])}">
      <joint name="leg{n}_u1" type="hinge" axis="1 0 0"/>
      <joint name="leg{n}_u2" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 {_fmt(bd.chassis_com)}" mass="{_fmt(bd.chassis_mass)}" diaginertia="{ch_I}"/>
      <geom name="leg{n}_chassis" type="capsule" fromto="0 0 0 0 0 {_fmt(CHASSIS_LENGTH)}" size="{_fmt(CHASSIS_RADIUS)}" rgba="0.6 0.6 0.65 1"/>
      <body name="leg{n}_shaft" pos="0 0 {_fmt(num['l_home'][i])}">
        <joint name="leg{n}_slide" type="slide" axis="0 0 1" armature="{_fmt(armature)}"/>
        <inertial pos="0 0 {_fmt(-bd.shaft_com)}" mass="{_fmt(bd.shaft_mass)}" diaginertia="{sh_I}"/>
        <geom name="leg{n}_shaft" type="capsule" fromto="0 0 {_fmt(-SHAFT_LENGTH)} 0 0 0" size="{_fmt(SHAFT_RADIUS)}" rgba="0.85 0.85 0.9 1"/>
        <site name="leg{n}_ball" pos="0 0 0" size="0.015"/>
      </body>
    </body>""")
    sites = "".join(f"""
      <site name="top{i + 1}" pos="{_fmt(B[i])}" size="0.012" rgba="1 0.3 0.3 1"/>""" for i in range(NLEG))
    workobject = ""
    if float(bd.payload_mass) > 0.0:
        workobject = f"""
      <body name="workobject" pos="{_fmt(bd.payload_com)}">
        <inertial pos="0 0 0" mass="{_fmt(bd.payload_mass)}" diaginertia="{_fmt(np.diag(bd.payload_inertia))}"/>
        <geom name="workobject" type="box" size="{_fmt(0.5 * bd.payload_size)}" rgba="0.3 0.5 0.8 0.6"/>
      </body>"""
    equality = "".join(f"""
    <connect name="ball{i + 1}" site1="leg{i + 1}_ball" site2="top{i + 1}" solref="{_fmt(solref)}" solimp="{_fmt(solimp)}"/>"""
                       for i in range(NLEG))
    # Motion drives (inactive unless switched on): slide{i} = polycoef[0], rewritten each step
    # by simulate_leg_forces(actuation="prescribed").
    equality += "".join(f"""
    <joint name="drive{i + 1}" joint1="leg{i + 1}_slide" polycoef="0 0 0 0 0" active="false" solref="{_fmt(solref)}" solimp="{_fmt(solimp)}"/>"""
                        for i in range(NLEG))
    actuators = "".join(f"""
    <position name="leg{i + 1}" joint="leg{i + 1}_slide" kp="{_fmt(kp)}" kv="{_fmt(kv)}"/>""" for i in range(NLEG))
    return f"""<mujoco model="{model_name}">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{_fmt(timestep)}" gravity="0 0 {_fmt(-GRAVITY)}" integrator="implicitfast"
          solver="Newton" iterations="{int(iterations)}" ls_iterations="{int(ls_iterations)}" tolerance="{_fmt(tolerance)}">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <geom name="base_plate" type="box" pos="0 0 {_fmt(-0.5 * bd.base_size[2])}" size="{_fmt(0.5 * bd.base_size)}" rgba="0.5 0.5 0.5 1"/>{''.join(legs)}
    <body name="platform" pos="{_fmt(home_pose[:3])}" quat="{_fmt(num['platform_quat'])}">
      <freejoint name="platform"/>
      <inertial pos="0 0 0" mass="{_fmt(bd.top_mass)}" diaginertia="{_fmt(np.diag(bd.top_inertia))}"/>
      <geom name="top_plate" type="box" size="{_fmt(0.5 * bd.top_size)}" rgba="0.7 0.7 0.7 1"/>{sites}{workobject}
    </body>
  </worldbody>
  <equality>{equality}
  </equality>
  <actuator>{actuators}
  </actuator>
</mujoco>
"""


def hexapod_model(A, B, bodies: HexapodBodies | None = None, home_pose=INITIAL_POSE, **kwargs) -> mujoco.MjModel:
    """Compiled CPU ``mujoco.MjModel`` of :func:`hexapod_mjcf` (same arguments)."""
    return mujoco.MjModel.from_xml_string(hexapod_mjcf(A, B, bodies, home_pose, **kwargs))


# --------------------------------------------------------------------------- closed-chain state

def _leg_coordinates(A, B, pose, home_pose):
    """(t1, t2, s), each (6,), at ``pose``: U-joint hinge angles (rad) and slides (m)."""
    R0 = leg_home_frames(A, B, home_pose)
    d = platform_joints(B, pose) - A
    l = jnp.linalg.norm(d, axis=-1)
    t1, t2 = jax.vmap(universal_joint_angles)(R0, d / l[:, None])
    return t1, t2, l - leg_lengths(A, B, home_pose)


def initial_qpos(A, B, pose, home_pose=INITIAL_POSE):
    """qpos (25,) with the platform at ``pose`` and every connect constraint satisfied exactly.

    Args:
      A, B: (6, 3) joint centres (base frame, platform frame), m.
      pose: (6,) platform pose [x, y, z m, phi, theta, psi rad XYZ Euler].
      home_pose: (6,) the model's home pose (as given to :func:`hexapod_mjcf`).
    Returns:
      ``[t1, t2, s] x 6`` (each leg's inverse kinematics: ``universal_joint_angles`` of its
      direction in its home frame, ``s = l - l(home)``), the platform position (3) and
      quaternion (4, w first).
    """
    A, B, pose = jnp.asarray(A), jnp.asarray(B), jnp.asarray(pose)
    t1, t2, s = _leg_coordinates(A, B, pose, jnp.asarray(home_pose, pose.dtype))
    legs = jnp.stack([t1, t2, s], axis=-1).reshape(-1)
    return jnp.concatenate([legs, pose[:3], matrix_to_quat(xyz_to_matrix(pose[3:]))])


def initial_qvel(A, B, pose, pose_rate, home_pose=INITIAL_POSE):
    """qvel (24,) consistent with the closed chain for the pose rate ``pose_rate`` (6,)
    [m/s, XYZ Euler-angle rates rad/s] at ``pose`` (6,).

    Leg rates are the time derivative of the inverse kinematics (``jax.jvp``); the free joint
    takes the linear velocity (base frame) and the angular velocity ``R^T T(x) rates``
    (platform frame, MuJoCo's free-joint convention).
    """
    A, B, pose, pose_rate = (jnp.asarray(x) for x in (A, B, pose, pose_rate))
    home = jnp.asarray(home_pose, pose.dtype)
    _, (dt1, dt2, ds) = jax.jvp(lambda x: _leg_coordinates(A, B, x, home), (pose,), (pose_rate,))
    legs = jnp.stack([dt1, dt2, ds], axis=-1).reshape(-1)
    omega = xyz_to_matrix(pose[3:]).T @ (xyz_rate_matrix(pose[3:]) @ pose_rate[3:])
    return jnp.concatenate([legs, pose_rate[:3], omega])


# --------------------------------------------------------------------------- batched designs

def _invweights(model: mjx.Model):
    """``(body_invweight0 (nbody, 2), dof_invweight0 (nv,), dof_M0 (nv,))`` as MuJoCo's
    ``mj_setConst`` computes them at ``qpos0``: body: ``J M^-1 J^T`` with the Jacobian at the
    body's centre of mass, translation and rotation diagonals averaged; dof: diagonal of
    ``M^-1``, free-joint translation and rotation averaged; ``dof_M0``: diagonal of M.

    ``body_invweight0`` scales the connect constraints' regularisation and ``dof_invweight0``
    the slide drives', so both must follow the design; ``dof_M0`` is unused by MJX and kept so
    that the batched model equals a per-design compile.
    """
    d = mjx.make_data(model).replace(qpos=model.qpos0)
    d = mjx.kinematics(model, d)
    d = mjx.com_pos(model, d)
    d = mjx.crb(model, d)
    M = mjx.full_m(model, d)
    Minv = jnp.linalg.inv(M)

    def body(i):
        jacp, jacr = mjx.jac(model, d, d.xipos[i], i)
        J = jnp.concatenate([jacp.T, jacr.T])  # (6, nv)
        W = J @ Minv @ J.T
        return jnp.stack([jnp.trace(W[:3, :3]) / 3.0, jnp.trace(W[3:, 3:]) / 3.0])

    bw = jax.vmap(body)(jnp.arange(1, model.nbody))
    bw = jnp.concatenate([jnp.zeros((1, 2), bw.dtype), bw])
    dw = jnp.diag(Minv)
    f = PLATFORM_QPOS
    dw = dw.at[f:f + 3].set(jnp.mean(dw[f:f + 3])).at[f + 3:f + 6].set(jnp.mean(dw[f + 3:f + 6]))
    return bw, dw, jnp.diag(M)


def design_fields(template: mjx.Model, A, B, payload: Payload = WORKOBJECT, home_pose=INITIAL_POSE) -> dict:
    """Model fields of the design ``(A, B)`` (6, 3) for a template compiled by
    :func:`hexapod_mjcf` with the same payload and home pose; pure JAX (``vmap``/``grad``).

    Returns:
      ``{field: array}`` for every name of :data:`DESIGN_FIELDS`, with the template's shapes.
    """
    dt = template.body_pos.dtype
    A, B = jnp.asarray(A, dt), jnp.asarray(B, dt)
    home = jnp.asarray(home_pose, dt)
    bd = hexapod_bodies(A, B, payload)
    num = _design_numbers(A, B, home)
    body_pos = template.body_pos.at[_CHASSIS_BODIES].set(A)
    body_pos = body_pos.at[_SHAFT_BODIES].set(jnp.zeros((NLEG, 3), dt).at[:, 2].set(num["l_home"]))
    body_quat = template.body_quat.at[_CHASSIS_BODIES].set(num["leg_quat"])
    body_mass = template.body_mass.at[PLATFORM_BODY].set(bd.top_mass)
    body_inertia = template.body_inertia.at[PLATFORM_BODY].set(jnp.diag(bd.top_inertia))
    # Subtree masses: a chassis holds its shaft, the platform its work-object, the world all.
    sub = body_mass.at[_CHASSIS_BODIES].add(body_mass[_SHAFT_BODIES])
    sub = sub.at[PLATFORM_BODY].set(jnp.sum(body_mass[PLATFORM_BODY:]))
    sub = sub.at[0].set(jnp.sum(body_mass))
    plates = np.array([BASE_GEOM, TOP_GEOM])
    half = jnp.stack([0.5 * bd.base_size, 0.5 * bd.top_size])
    fields = dict(
        body_pos=body_pos,
        body_quat=body_quat,
        body_mass=body_mass,
        body_subtreemass=sub,
        body_inertia=body_inertia,
        geom_size=template.geom_size.at[plates].set(half),
        # Bounding data of the two plate boxes (collisions are off; kept for an identical model).
        geom_aabb=template.geom_aabb.at[plates, 3:].set(half),
        geom_rbound=template.geom_rbound.at[plates].set(jnp.linalg.norm(half, axis=-1)),
        site_pos=template.site_pos.at[_TOP_SITES].set(B),
    )
    bw, dw, m0 = _invweights(template.replace(**fields))
    fields.update(body_invweight0=bw, dof_invweight0=dw, dof_M0=m0)
    return fields


def _design_independent(model: mjx.Model) -> mjx.Model:
    """The template with its one design-dependent *static* (numpy) field neutralised: MJX keeps
    a numpy copy of ``geom_rbound`` for height-field collisions, which would make every design
    (and family) a different jit cache key. There are no height fields and no contacts here."""
    impl = model._impl.replace(geom_rbound_hfield=np.zeros_like(model._impl.geom_rbound_hfield))
    return model.replace(_impl=impl)


_batched_design_fields = jax.jit(jax.vmap(design_fields, in_axes=(None, 0, 0, None, None)))


def _in_axes(model: mjx.Model):
    """vmap ``in_axes`` of a batched model: 0 on :data:`DESIGN_FIELDS`, None elsewhere."""
    axes = jax.tree_util.tree_map(lambda _: None, model)
    return axes.tree_replace({f: 0 for f in DESIGN_FIELDS})


@dataclasses.dataclass(frozen=True)
class HexapodModels:
    """A family's designs as one batched MJX model.

    Attributes:
      model: ``mjx.Model`` whose :data:`DESIGN_FIELDS` have a leading design axis (N, ...).
      A, B: (N, 6, 3) joint centres, m.
      template: the CPU ``mujoco.MjModel`` of the first design (the MJX template's source).
      home_pose: (6,) home pose of every model.
      payload: the payload every design carries.
    """

    model: mjx.Model
    A: jax.Array
    B: jax.Array
    template: mujoco.MjModel
    home_pose: np.ndarray
    payload: Payload

    @property
    def size(self) -> int:
        """Number of designs N."""
        return int(self.A.shape[0])

    @property
    def in_axes(self):
        """``jax.vmap`` in_axes of :attr:`model` (0 on the design fields, None elsewhere)."""
        return _in_axes(self.model)


def batched_models(
    geometry_name: str,
    params_batch,
    payload: Payload = WORKOBJECT,
    home_pose=INITIAL_POSE,
    **mjcf_options,
) -> HexapodModels:
    """One compiled MJX model for the designs ``params_batch`` (N, k) of family ``geometry_name``
    (see :func:`batched_models_from_joints`)."""
    g = geometry(geometry_name)
    A, B = jax.vmap(g.build)(jnp.atleast_2d(jnp.asarray(params_batch)))
    return batched_models_from_joints(A, B, payload, home_pose, **mjcf_options)


def model_template(A, B, payload: Payload = WORKOBJECT, home_pose=INITIAL_POSE,
                   **mjcf_options) -> tuple[mjx.Model, mujoco.MjModel]:
    """The MJX template of every hexapod model and its CPU source: the design ``A``, ``B``
    (6, 3) m compiled by MuJoCo (:func:`hexapod_mjcf`, ``mjcf_options`` as
    :func:`batched_models_from_joints`) and put with ``mjx.put_model``; no JAX program is
    compiled. Its :data:`DESIGN_FIELDS` are MuJoCo's numbers for this design:
    :func:`design_fields` gives any design's (it overwrites every entry of those fields that
    depends on the design, so a model built from this template is the same whichever design
    the template came from)."""
    if not jax.config.jax_enable_x64:
        mjcf_options.setdefault("solimp", DEFAULT_SOLIMP_F32)
    A, B = np.asarray(A), np.asarray(B)
    mj = hexapod_model(A, B, hexapod_bodies(jnp.asarray(A), jnp.asarray(B), payload),
                       np.asarray(home_pose, float), **mjcf_options)
    return _design_independent(mjx.put_model(mj)), mj


def batched_models_from_joints(A, B, payload: Payload = WORKOBJECT, home_pose=INITIAL_POSE,
                               **mjcf_options) -> HexapodModels:
    """One compiled MJX model for the designs with joints ``A``, ``B`` (N, 6, 3), m (designs of
    any families may be mixed: every hexapod has the same model structure).

    The template is compiled from the first design with :func:`hexapod_mjcf` (``mjcf_options``:
    timestep, kp, kv, armature, solref, solimp, solver settings) and put with
    ``mjx.put_model``; :func:`design_fields` is vmapped over the designs (no per-design
    compile). The model's floats follow JAX's x64 flag; in float32 the constraint impedance
    defaults to :data:`DEFAULT_SOLIMP_F32`. Map a function over the designs with
    ``jax.vmap(f, in_axes=(models.in_axes, ...))(models.model, ...)``.
    """
    A, B = jnp.asarray(A), jnp.asarray(B)
    if A.ndim != 3 or A.shape[1:] != (NLEG, 3) or B.shape != A.shape:
        raise ValueError(f"A and B must be (N, 6, 3), got {A.shape} and {B.shape}")
    home = np.asarray(home_pose, float)
    template, mj = model_template(A[0], B[0], payload, home, **mjcf_options)
    dt = template.body_pos.dtype
    fields = _batched_design_fields(template, A.astype(dt), B.astype(dt), payload, jnp.asarray(home, dt))
    return HexapodModels(model=template.tree_replace(fields), A=A, B=B, template=mj, home_pose=home,
                         payload=payload)


# --------------------------------------------------------------------------- simulation

ACTUATIONS = ("prescribed", "servo")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SimulationResult:
    """Forward simulation of N designs along a pose trajectory of T samples.

    Attributes:
      leg_force: (N, T, 6) leg forces at the trajectory times: the force between chassis and
        shaft along the slide (N, > 0 pushing the platform away from the base).
      closure_error: (N, T) largest distance between the two sites of any connect constraint
        over the physics steps of each sample interval, m.
      platform_pos: (N, T, 3) simulated platform position at the trajectory times, m.
      platform_quat: (N, T, 4) simulated platform orientation (w first).
      leg_length_error: (N, T, 6) simulated minus commanded leg length at the trajectory
        times, m (servo sag and lag, or drive-constraint softness).
    """

    leg_force: jax.Array
    closure_error: jax.Array
    platform_pos: jax.Array
    platform_quat: jax.Array
    leg_length_error: jax.Array


def closure_error(d):
    """Largest connect-constraint violation (m) of MJX or MuJoCo data ``d``: a scalar."""
    xpos = d.site_xpos
    return jnp.max(jnp.linalg.norm(xpos[_BALL_SITES] - xpos[_TOP_SITES], axis=-1))


def _hermite(p0, m0, p1, m1, tau, dt):
    """Cubic Hermite segment on [t_k, t_k + dt] at ``tau`` in [0, 1]: value, rate, 2nd rate."""
    t2, t3 = tau * tau, tau * tau * tau
    p = (2 * t3 - 3 * t2 + 1) * p0 + (t3 - 2 * t2 + tau) * dt * m0 + (3 * t2 - 2 * t3) * p1 + (t3 - t2) * dt * m1
    v = ((6 * t2 - 6 * tau) * (p0 - p1) + (3 * t2 - 4 * tau + 1) * dt * m0 + (3 * t2 - 2 * tau) * dt * m1) / dt
    a = ((12 * tau - 6) * (p0 - p1) + (6 * tau - 4) * dt * m0 + (6 * tau - 2) * dt * m1) / (dt * dt)
    return p, v, a


def _drive_gains(model):
    """``(b, k imp)`` of the slide drives: their reference acceleration is
    ``-b s' - k imp (s - polycoef0)`` (MuJoCo's soft-constraint model, impedance taken at 0)."""
    timeconst = jnp.maximum(model.eq_solref[_DRIVE_EQS, 0], 2 * model.opt.timestep)
    dampratio = model.eq_solref[_DRIVE_EQS, 1]
    dmin = jnp.clip(model.eq_solimp[_DRIVE_EQS, 0], mujoco.mjMINIMP, mujoco.mjMAXIMP)
    dmax = jnp.clip(model.eq_solimp[_DRIVE_EQS, 1], mujoco.mjMINIMP, mujoco.mjMAXIMP)
    k = 1.0 / (dmax * dmax * timeconst * timeconst * dampratio * dampratio)
    b = 2.0 / (dmax * timeconst)
    return b, k * dmin


def _slide_references(A, B, home, poses, rates, forces, n_settle: int, dt):
    """The settle hold and the slides' reference samples, shared by the MJX and the MuJoCo
    simulations: ``(poses, forces)`` with the first sample held for ``n_settle`` intervals
    before them (the drives take up the weights), the slide references ``s_ref`` (n_settle + T,
    6) m, their slopes ``s_rate`` (exact ``l' = (dl/dx) x'`` from ``rates``, else central
    differences) and both shifted by one sample (the Hermite segments' ends)."""
    l_home = leg_lengths(A, B, home)

    def hold(x, scale):  # prefix n_settle copies of scale * x[0]
        return jnp.concatenate([jnp.broadcast_to(x[:1], (n_settle,) + x.shape[1:]) * scale, x])

    poses, forces = hold(poses, 1.0), hold(forces, 1.0)
    s_ref = jax.vmap(lambda x: leg_lengths(A, B, x))(poses) - l_home  # (n_settle + T, 6)
    if rates is None:  # slopes by central differences of the samples
        s_pad = jnp.concatenate([s_ref[:1], s_ref, s_ref[-1:]])
        s_rate = (s_pad[2:] - s_pad[:-2]) / (2 * dt)
    else:  # exact slopes l' = (dl/dx) x'
        rates = hold(rates, 0.0)
        s_rate = jax.vmap(lambda x, xd: jax.jvp(lambda y: leg_lengths(A, B, y), (x,), (xd,))[1])(poses, rates)
    s_next = jnp.concatenate([s_ref[1:], s_ref[-1:]])
    r_next = jnp.concatenate([s_rate[1:], s_rate[-1:]])
    return poses, forces, s_ref, s_rate, s_next, r_next


def _simulate_one(model, A, B, home, poses, rates, forces, force_point, prescribed, substeps, n_settle,
                  n_samples=None):
    """One design: (leg forces (T, 6), closure (T,), pos (T, 3), quat (T, 4), length error);
    with ``n_samples`` (traced int) only the first ``n_samples`` samples are simulated, the
    rest are zeros."""
    h = model.opt.timestep
    dt = substeps * h
    kp = model.actuator_gainprm[:, 0]
    kv = -model.actuator_biasprm[:, 2]
    armature = model.dof_armature[SLIDE_DOFS]
    poses, forces, s_ref, s_rate, s_next, r_next = _slide_references(A, B, home, poses, rates, forces,
                                                                     n_settle, dt)
    b_drive, k_drive = _drive_gains(model)
    drive_rows = 3 * NLEG + np.arange(NLEG)  # efc rows: 18 connect rows, then the 6 drives

    def xfrc(d, f):
        # Force f (3,) at force_point (platform frame) -> MuJoCo's applied wrench: force and
        # torque about the platform body's centre of mass, base frame.
        point = d.xpos[PLATFORM_BODY] + d.xmat[PLATFORM_BODY] @ force_point
        torque = jnp.cross(point - d.xipos[PLATFORM_BODY], f)
        return jnp.zeros((model.nbody, 6), f.dtype).at[PLATFORM_BODY].set(jnp.concatenate([f, torque]))

    def frame(d, k):
        record = (d.qpos[PLATFORM_QPOS:PLATFORM_QPOS + 3], d.qpos[PLATFORM_QPOS + 3:],
                  d.qpos[SLIDE_DOFS] - s_ref[k])

        def sub(carry, j):
            d, err = carry
            s, sd, sdd = _hermite(s_ref[k], s_rate[k], s_next[k], r_next[k], j / substeps, dt)
            # Drive target led so that the soft constraint's dynamics
            # s'' = -b s' - k imp (s - target) are solved by s = s_ref (no lag). Written in
            # both actuations: inactive drives (servo) ignore it.
            target = s + (b_drive * sd + sdd) / k_drive
            m = model.tree_replace({"eq_data": model.eq_data.at[_DRIVE_EQS, 0].set(target)})
            ctrl = s + (kv / kp) * sd  # servo: PD on position and velocity
            d = mjx.step(m, d.replace(ctrl=ctrl, xfrc_applied=xfrc(d, forces[k])))
            # Leg force: actuator plus drive-constraint force on the slide, less the slide
            # armature's inertial share (armature * s'' at this step's state).
            drive = d._impl.efc_force[drive_rows] * d._impl.efc_J[drive_rows][:, SLIDE_DOFS].sum(-1)
            leg = d.actuator_force + drive - armature * d.qacc[SLIDE_DOFS]
            return (d, jnp.maximum(err, closure_error(d))), leg

        (d, err), legs = jax.lax.scan(sub, (d, jnp.zeros((), s_ref.dtype)), jnp.arange(substeps))
        # The first substep's forces are evaluated at the state of the sample time.
        return d, (legs[0], err) + record

    d = mjx.make_data(model)
    d = d.replace(qpos=initial_qpos(A, B, poses[0], home),
                  eq_active=d.eq_active.at[_DRIVE_EQS].set(prescribed))
    step = frame
    if n_samples is not None:
        # A padded trajectory's tail is not simulated: the simulation is causal, so the real
        # samples' numbers are those of the whole run (unbatched n_samples: a real branch)
        zeros = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype),
                                       jax.eval_shape(frame, d, 0)[1])

        def step(d, k):
            return jax.lax.cond(k < n_settle + n_samples, frame, lambda d, k: (d, zeros), d, k)
    _, out = jax.lax.scan(step, d, jnp.arange(poses.shape[0]))
    return jax.tree_util.tree_map(lambda x: x[n_settle:], out)


@functools.partial(jax.jit, static_argnames=("substeps", "n_settle"))
def _simulate_batch(model, A, B, home, poses, rates, forces, point, prescribed, substeps, n_settle,
                    n_samples=None):
    def one(m, a, b, x, xd, f, p, on):
        return _simulate_one(m, a, b, home, x, xd, f, p, on, substeps, n_settle, n_samples)

    rate_axis = None if rates is None else 0
    return jax.vmap(one, in_axes=(_in_axes(model), 0, 0, 0, rate_axis, 0, 0, 0))(
        model, A, B, poses, rates, forces, point, prescribed)


def simulate_leg_forces(
    models: HexapodModels,
    trajectory_poses,
    dt: float = 0.01,
    forces=None,
    force_point=None,
    *,
    trajectory_rates=None,
    settle_time: float = 0.3,
    actuation: str | Sequence[str] = "prescribed",
    n_samples=None,
) -> SimulationResult:
    """Forward-simulate every design along a pose trajectory, legs driven to the inverse
    kinematics (leg lengths) of the poses; returns the leg forces.

    The slide references are cubic Hermite interpolants of the sampled leg lengths (slopes from
    ``trajectory_rates`` through ``l' = (dl/dx) x'``, else central differences), evaluated at
    every physics step (implicitfast, model timestep). Two actuations:

    * ``"prescribed"`` (default): ideal motion actuation, as a SimMechanics joint actuator driven
      by a motion signal: the slide drives (joint equality constraints, stiff like the ball
      joints, their targets led by ``(b s' + s'') / (k imp)`` so that the soft constraint has no
      lag) impose the reference; the position servos get the same reference and stay idle. Leg
      force = drive-constraint force + actuator force. Leg lengths track to < 1e-6 m.
    * ``"servo"``: the position actuators alone (``ctrl = s_ref + (kv/kp) s_ref'``); leg force =
      actuator force. Finite servo stiffness: poorly conditioned designs deflect under load
      (the SPEC's initial hexapod tilts by ~4 deg under the 500 N drilling force with
      kp = 3e6 N/m), so the forces are those of the deflected pose.

    The actuation is data, not a compile-time switch: one batch may mix them (a sequence of N
    names). In both, the slide armature's inertial force is removed (leg force = force between
    chassis and shaft). Before ``t_0`` the platform holds the first pose for ``settle_time`` so
    that the record starts at rest; external forces are held over each sample interval.
    ``lax.scan`` over time, ``vmap`` over designs; one jit compile per (N, T, dt, settle) and
    dtype, shared by every family, design and actuation.

    Args:
      models: from :func:`batched_models` or :func:`batched_models_from_joints`.
      trajectory_poses: (T, 6) poses for all designs, or (N, T, 6), sampled every ``dt``
        [m, rad XYZ Euler].
      dt: sample interval (s), a multiple of the model timestep.
      forces: (T, 3) or (N, T, 3) external force on the platform, base frame (N); None: none.
      force_point: (3,) or (N, 3) its application point, platform frame (m); default the
        platform-frame origin.
      trajectory_rates: optional (T, 6) or (N, T, 6) pose rates [m/s, Euler-angle rates rad/s].
      settle_time: hold time before the record (s), rounded to whole samples.
      actuation: ``"prescribed"`` or ``"servo"``, or one of them per design (N,).
      n_samples: optional int (may be traced, one for every design): only the first
        ``n_samples`` samples are simulated, the rest of the record is zeros -- a trajectory
        padded to a common length (one program for cases of different lengths) skips its
        padding; the real samples' numbers are those of the whole simulation (it is causal).
    Returns:
      :class:`SimulationResult`.
    """
    model = models.model
    h = float(models.template.opt.timestep)
    substeps = int(round(dt / h))
    if substeps < 1 or abs(substeps * h - dt) > 1e-5 * dt:  # float32 times: 1e-5 slack
        raise ValueError(f"dt={dt} s must be a multiple of the model timestep {h} s")
    N = models.size
    dtype = model.body_pos.dtype
    names = [actuation] * N if isinstance(actuation, str) else list(actuation)
    if len(names) != N or any(a not in ACTUATIONS for a in names):
        raise ValueError(f"actuation must be one of {ACTUATIONS} or {N} of them, got {actuation!r}")
    prescribed = jnp.asarray([a == "prescribed" for a in names])

    def per_design(x):
        x = jnp.asarray(x, dtype)
        return jnp.broadcast_to(x, (N,) + x.shape) if x.ndim == 2 else x

    poses = per_design(trajectory_poses)
    T = poses.shape[1]
    forces = per_design(jnp.zeros((T, 3)) if forces is None else forces)
    rates = None if trajectory_rates is None else per_design(trajectory_rates)
    point = jnp.broadcast_to(jnp.zeros(3, dtype) if force_point is None else jnp.asarray(force_point, dtype), (N, 3))
    if poses.shape != (N, T, 6) or forces.shape != (N, T, 3) or (rates is not None and rates.shape != poses.shape):
        raise ValueError(f"poses {poses.shape}, forces {forces.shape} do not match {N} designs x {T} samples")
    out = _simulate_batch(model, models.A.astype(dtype), models.B.astype(dtype),
                          jnp.asarray(models.home_pose, dtype), poses, rates, forces, point, prescribed,
                          substeps=substeps, n_settle=int(round(settle_time / dt)),
                          n_samples=None if n_samples is None else jnp.asarray(n_samples, jnp.int32))
    return SimulationResult(*out)


_references_program = jax.jit(_slide_references, static_argnames=("n_settle",))


def simulate_leg_forces_mujoco(
    A,
    B,
    trajectory_poses,
    dt: float = 0.01,
    forces=None,
    force_point=None,
    *,
    trajectory_rates=None,
    settle_time: float = 0.3,
    actuation: str = "prescribed",
    n_samples: int | None = None,
    payload: Payload = WORKOBJECT,
    home_pose=INITIAL_POSE,
    **mjcf_options,
) -> SimulationResult:
    """:func:`simulate_leg_forces` of ONE design with MuJoCo's C engine (``mujoco.mj_step``) on
    the host: the same MJCF model (:func:`hexapod_mjcf` of ``A``, ``B``, ``payload``, with the
    options of :func:`model_template`), the same references, drives, applied forces and
    read-outs, step for step; the numbers agree with MJX's to the constraint solver's tolerance.

    Why: MJX's thousands of sequential steps are latency-bound on a GPU and slow to compile
    for XLA's CPU backend; MuJoCo's C step compiles nothing, so a sweep's
    re-evaluation of a few dozen optima takes seconds on the host's cores
    (:func:`diffcell.hexapod.problem.reevaluate_layout` ``"mujoco"``). Not differentiable, not
    batched: one design per call (threads may run calls side by side).

    Args: as :func:`simulate_leg_forces` for one design: ``A``, ``B`` (6, 3) m; poses (T, 6),
      forces (T, 3) N, force point (3,) m, rates (T, 6); ``actuation`` one name; ``n_samples``
      a Python int (the samples after it are zeros).
    Returns:
      :class:`SimulationResult` of one design (no leading N axis), NumPy float64.
    """
    if actuation not in ACTUATIONS:
        raise ValueError(f"actuation must be one of {ACTUATIONS}, got {actuation!r}")
    if not jax.config.jax_enable_x64:  # the MJX model's constraint softness in float32
        mjcf_options.setdefault("solimp", DEFAULT_SOLIMP_F32)
    A, B = np.asarray(A, float), np.asarray(B, float)
    home = np.asarray(home_pose, float)
    m = hexapod_model(A, B, hexapod_bodies(jnp.asarray(A), jnp.asarray(B), payload), home,
                      **mjcf_options)
    m.opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE  # efc_J as (nefc, nv), as MJX keeps it
    h = float(m.opt.timestep)
    substeps = int(round(dt / h))
    if substeps < 1 or abs(substeps * h - dt) > 1e-5 * dt:
        raise ValueError(f"dt={dt} s must be a multiple of the model timestep {h} s")
    n_settle = int(round(settle_time / dt))
    poses = np.asarray(trajectory_poses, float)
    T = poses.shape[0]
    forces = np.zeros((T, 3)) if forces is None else np.asarray(forces, float)
    point = np.zeros(3) if force_point is None else np.asarray(force_point, float)
    rates = None if trajectory_rates is None else jnp.asarray(trajectory_rates)
    refs = _references_program(jnp.asarray(A), jnp.asarray(B), jnp.asarray(home), jnp.asarray(poses),
                               rates, jnp.asarray(forces), n_settle=n_settle, dt=substeps * h)
    _, held_forces, s_ref, s_rate, s_next, r_next = (np.asarray(a, float) for a in refs)
    b_drive, k_drive = (np.asarray(a, float) for a in _drive_gains(m))
    kp, kv = m.actuator_gainprm[:, 0].copy(), -m.actuator_biasprm[:, 2].copy()
    armature = m.dof_armature[SLIDE_DOFS].copy()
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(initial_qpos(A, B, poses[0], home))
    d.eq_active[_DRIVE_EQS] = actuation == "prescribed"
    n_run = n_settle + (T if n_samples is None else min(int(n_samples), T))
    out = {"leg": np.zeros((n_settle + T, NLEG)), "err": np.zeros(n_settle + T),
           "pos": np.zeros((n_settle + T, 3)), "quat": np.zeros((n_settle + T, 4)),
           "len": np.zeros((n_settle + T, NLEG))}
    # every substep's drive targets and servo controls at once (the MJX loop's per-step
    # formulas, vectorised: the Python loop below only feeds MuJoCo)
    tau = (np.arange(substeps) / substeps)[None, :, None]
    sl = slice(0, n_run)
    s, sd, sdd = _hermite(s_ref[sl, None], s_rate[sl, None], s_next[sl, None], r_next[sl, None],
                          tau, substeps * h)
    targets = s + (b_drive * sd + sdd) / k_drive
    controls = s + (kv / kp) * sd
    drive_eq = set(int(e) for e in _DRIVE_EQS)
    ball, top = slice(int(_BALL_SITES[0]), int(_BALL_SITES[-1]) + 1), slice(int(_TOP_SITES[0]), int(_TOP_SITES[-1]) + 1)
    eq_data, ctrl, xfrc = m.eq_data, d.ctrl, d.xfrc_applied[PLATFORM_BODY]
    xpos, xmat, xipos = d.xpos[PLATFORM_BODY], d.xmat[PLATFORM_BODY].reshape(3, 3), d.xipos[PLATFORM_BODY]
    for k in range(n_run):
        out["pos"][k] = d.qpos[PLATFORM_QPOS:PLATFORM_QPOS + 3]
        out["quat"][k] = d.qpos[PLATFORM_QPOS + 3:]
        out["len"][k] = d.qpos[SLIDE_DOFS] - s_ref[k]
        f = held_forces[k]
        err2 = 0.0
        for j in range(substeps):
            eq_data[_DRIVE_EQS, 0] = targets[k, j]
            ctrl[:] = controls[k, j]
            # the applied wrench from the previous step's kinematics, as the MJX step has it
            r = xpos + xmat @ point - xipos
            xfrc[:3] = f
            xfrc[3:] = (r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2], r[0] * f[1] - r[1] * f[0])
            mujoco.mj_step(m, d)
            if j == 0:
                rows = [i for i in range(d.nefc) if d.efc_type[i] == mujoco.mjtConstraint.mjCNSTR_EQUALITY
                        and int(d.efc_id[i]) in drive_eq]
                drive = np.zeros(NLEG)
                if rows:
                    J = d.efc_J.reshape(d.nefc, m.nv)[rows][:, SLIDE_DOFS]
                    drive[np.asarray(d.efc_id[rows]) - _DRIVE_EQS[0]] = d.efc_force[rows] * J.sum(-1)
                out["leg"][k] = d.actuator_force + drive - armature * d.qacc[SLIDE_DOFS]
            gap = d.site_xpos[ball] - d.site_xpos[top]
            err2 = max(err2, float((gap * gap).sum(-1).max()))
        out["err"][k] = np.sqrt(err2)
    cut = slice(n_settle, None)
    return SimulationResult(out["leg"][cut], out["err"][cut], out["pos"][cut], out["quat"][cut],
                            out["len"][cut])


def simulate_case(models: HexapodModels, case, *, settle_time: float = 0.3,
                  actuation: str | Sequence[str] = "prescribed") -> SimulationResult:
    """:func:`simulate_leg_forces` along a :class:`diffcell.hexapod.cases.Case` (its poses and
    pose rates, sample interval, external force and application point), for every design."""
    return simulate_leg_forces(models, case.pose, dt=case.dt, forces=case.force, force_point=case.force_point,
                               trajectory_rates=case.velocity, settle_time=settle_time, actuation=actuation)
