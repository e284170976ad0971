"""MuJoCo / MJX scene of the drilling cell (SPEC §1): the COMAU SmartSix on its track built from
the DH table of :func:`diffcell.robots.comau_smartsix_track`, the F/T sensor at the flange, the
drilling tool, the compliant panel, an optional jig plate and an optional clamping robot.

Model (angles in radians: ``<compiler angle="radian"/>``):

* **One body per DH frame.** Body ``link{i}`` *is* DH frame ``i`` at ``q = 0``:
  ``pos``/``quat`` = ``A_i(0)`` relative to ``link{i-1}``. Joint ``i`` acts about the z axis of
  frame ``i - 1``; expressed in body ``i``'s own coordinates its axis is ``R_i(0)^T e_z`` through
  the point ``-R_i(0)^T p_i(0)`` (frame ``i - 1``'s origin), so MuJoCo's ``qpos`` equals the DH
  joint vector (track in m, the rest in rad) and :func:`diffcell.robots.fk` is the kinematics
  of the model (a test). Joint ranges are the robot's DH limits.
* **Links** are capsules from frame ``i - 1``'s origin to frame ``i``'s (radius 0.08 m for the
  arm, *assumed*), a small sphere where the two coincide. Masses (*assumed*, the COMAU
  SmartSix weighs about 170 kg): track carriage 60 kg, then 55, 40, 25, 12, 5, 1 kg; inertias
  follow from the capsules (``inertiafromgeom``). Links do not collide (contype 0).
* **Servo.** One ``position`` actuator per joint, ``kp = wn^2 I_a``, ``kv = 2 zeta wn I_a`` on a
  joint armature ``I_a`` (reflected motor inertia, *assumed* large enough to dominate the link
  inertia seen by the joint) and the links' weight compensated (``gravcomp="1"``, as the robot
  controller does; the tool's weight is not, so it loads the F/T sensor), with ``wn, zeta`` = :data:`diffcell.control.force.SERVO_WN`,
  ``SERVO_ZETA`` (the identified joint dynamics the compensators were designed for). The 8 ms
  delay line lives in the environment, not in MJCF.
* **F/T sensor.** ``tool`` is a child body of the flange (welded) whose origin is the flange;
  the site ``ft_site`` at its origin, axes = flange axes, carries a MuJoCo ``force`` and
  ``torque`` sensor: the wrench the flange applies to the tool (MuJoCo's convention), i.e. in
  static contact ``-(contact wrench + tool weight)`` about the flange. A site ``tcp`` marks the
  TCP (z = drill axis).
* **Tool**: a capsule drill (MJX has no cylinder-box collisions) of radius 0.01 m whose tip
  sphere touches the TCP (``CellScene.drill_contact="tip"``: only that sphere collides);
  pointing (along flange z, 350 mm) or hanging (``Ry(pi/2)``, offset (325, 0, 25) mm: along
  flange x). Tool mass 3 kg (*assumed*) plus the spindle body.
* **Panel**: a box on a compliant mount, the only body the drill collides with -- the SPEC's
  elastic environment built from joints, so that its stiffness is in N/m and does not depend on
  the robot's inertia: the panel body (``panel_mount``, origin at ``panel_point`` on the front
  face, z along the normal) rides on three slide joints (normal stiffness ``K``, tangential
  ``tangential_ratio K``) and two hinges about the tangential axes (``k_rot = K r^2 / 4``, the
  reduced model's pressure-foot spring bed of radius ``r = mount_radius``), all damped with
  ``damping_ratio x stiffness`` and weight-compensated; its mass (5 kg) and rotational inertia
  are small, so its own modes (~140 rad/s) sit above the servo. The contact between tool and panel
  is hard (``solref`` (0.004 s, 1): twice the 2 ms timestep, ``solimp`` 0.99, on every colliding
  geom so that MuJoCo's mixing changes nothing; ~3e7 N/m, far stiffer than the mount) with
  friction: stick moves the panel with the tip against its tangential springs (the reduced
  model's stick anchor), slip beyond ``mu f_n`` is skating.
* **Robot servo vs contact.** The design model takes the position-controlled robot as stiff
  against the contact forces (its identified ``q_d -> q`` dynamics do not depend on the load):
  the joint armatures :data:`ARMATURE` (*assumed*) are large against the links' inertia, so the
  servo's Cartesian stiffness at the tip (~1e7 N/m) is two orders above the panel's and the
  joints follow ``wn, zeta`` whatever the contact does.
* **Jig** (optional): a plate in front of the panel with a square bush hole (four boxes).
* **Clamping robot** (optional): a second COMAU on its track facing the first from the far side
  of the panel (bodies prefixed ``clamp_``), same servo; it does not collide.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from diffcell.control.force import SERVO_WN, SERVO_ZETA
from diffcell.robots import SerialRobot, comau_smartsix_track, dh_transform

__all__ = ["CellScene", "cell_mjcf", "cell_model", "put_mjx_model", "warp_buffer_sizes", "LINK_MASSES", "TOOL_MASS", "ARMATURE", "FAST_SOLVER",
           "MUJOCO_BUDGET"]

LINK_MASSES = (60.0, 55.0, 40.0, 25.0, 12.0, 5.0, 1.0)  # kg, assumed (see module docstring)
ARMATURE = (40000.0, 4000.0, 4000.0, 2000.0, 400.0, 400.0, 200.0)  # kg (track) or kg m^2, assumed: servo stiff vs contact
TOOL_MASS = 3.0  # kg, assumed
LINK_RADIUS = 0.08  # m
DRILL_RADIUS = 0.01  # m
FOOT_POINTS = 6  # contact spheres of the optional pressure foot (a tilted foot lands within 13 % of its rim height)
FOOT_SPHERE = 0.003  # m, their radius
PANEL_MASS = 5.0  # kg, the moving part of the compliant panel (assumed)
PANEL_INERTIA = 5.0e-4  # kg m^2 about the tangential axes (assumed: rotational mode above the servo)
CONTACT = 'solref="0.004 1" solimp="0.99 0.99 0.001"'  # hard tool-panel contact (see the module docstring)
PANEL_JOINTS = ("panel_t1", "panel_t2", "panel_n", "panel_r1", "panel_r2")
# MuJoCo's own solver budget (its <option> defaults), the scene's default until 2026-12-18:
# bench/drilling_env.py --scenes mujoco_budget measures it against the defaults in the same run.
MUJOCO_BUDGET = dict(solver_iterations=100, ls_iterations=50, tolerance=1.0e-8, ls_tolerance=0.01)
# The scene's solver budget (the CellScene defaults since 2026-12-18, issue 5): 10 Newton / 20
# line-search iterations. The classical controller meets SPEC 1.4 on the MJX grid with it in
# float32 and float64 like with MUJOCO_BUDGET (docs/drilling.md); every smaller budget tried
# (10 line-search iterations, 5 Newton iterations, a raised tolerance) broke the float32 contact
# solve. Its first GPU bench row went non-finite, measured with TF32 matrix products, not the full
# float32 the environment runs (diffcell/precision.py).
FAST_SOLVER = dict(solver_iterations=10, ls_iterations=20)


def mount_stiffness(stiffness, tangential_ratio: float, mount_radius: float) -> list:
    """Stiffness of the panel mount joints (5) in :data:`PANEL_JOINTS` order: tangential, tangential,
    normal (N/m), rotations about the two tangential axes (N·m/rad). ``stiffness`` K (N/m) may be a
    JAX array (per-episode randomisation)."""
    k_rot = stiffness * mount_radius**2 / 4.0
    return [tangential_ratio * stiffness, tangential_ratio * stiffness, stiffness, k_rot, k_rot]


@dataclasses.dataclass(frozen=True)
class CellScene:
    """What goes into the scene (SI units, robot base frame = world frame).

    Attributes:
      tool: ``"pointing"`` or ``"hanging"``.
      panel_point: (3,) point on the panel's front face (m).
      panel_normal: (3,) drilling direction, into the panel (unit after normalisation).
      panel_size: (width, height, thickness) m.
      stiffness: panel mount normal stiffness K (N/m); tangential_ratio: K_t / K; damping_ratio:
        damping / stiffness of every mount joint (s); mount_radius: r of the rotational stiffness
        ``K r^2 / 4`` (m); friction: sliding friction coefficient.
      jig: add a jig plate with a bush hole centred on ``panel_point``;
      jig_thickness, jig_hole: plate thickness (m) and bush hole side (m).
      clamp_robot: add the clamping robot on the far side.
      timestep: s (2 ms, the robot interface period).
      foot_radius: > 0 adds a pressure foot of that radius (m) around the drill tip: ``FOOT_POINTS``
        spheres on a ring in the TCP plane (default 0: the drill tip is the only contact).

    Cost of an MJX step (every candidate geom pair allocates contacts and constraint rows every
    step, touching or not; under ``vmap`` the solver runs as many iterations as the slowest env):
      drill_contact: ``"capsule"`` (default): the whole capsule collides (two capsule-box
        contact points); ``"tip"``: only the sphere at its tip, the only part that can reach the
        panel (one sphere-box contact; the capsule stays as a visual geom).
      joint_limits: the robot's joint ranges as limit constraints (7 rows every step; default
        True). False keeps them in ``jnt_range`` only.
        (``"tip"`` with ``joint_limits=False`` saves 1 contact and 7 rows, but the classical
        controller then saw a one-off 96-216 N tangential spike in 1 of the 12 grid episodes on
        MJX: not the default.)
      solver_iterations, ls_iterations: MuJoCo's ``iterations`` / ``ls_iterations`` (Newton).
        Under ``vmap`` MJX runs every line-search iteration of every Newton iteration (a scan of
        ``lax.cond``, i.e. of selects) and the Newton ``while_loop`` until the slowest env exits,
        so the cost is about (Newton iterations of the slowest env) x ``ls_iterations``.
        Defaults 10 / 20 (:data:`FAST_SOLVER`; MuJoCo's 100 / 50 is :data:`MUJOCO_BUDGET`): in
        float32 the bench's press needs up to 8 Newton iterations (float64: 1) and line searches of
        up to ~30; 5 Newton or 10 line-search iterations give force spikes of tens of newtons in
        closed loop (docs/drilling.md).
      tolerance, ls_tolerance: MuJoCo's ``tolerance`` (Newton exit: cost improvement and gradient,
        both divided by ``trace(M)``) and ``ls_tolerance`` (line-search acceptance, relative).
        ``trace(M)`` is ~5e4 here (the servo armatures), so 1e-6 already exits before the
        contacts are solved; in float32 the line search accepts at ``8 eps`` of the slope, so
        ``ls_tolerance`` hardly matters. Defaults: MuJoCo's 1e-8 and 0.01.
      impratio: frictional-to-normal impedance ratio of the elliptic cone. Default 1, MuJoCo's
        own (10 until 2026-12-18): on the bench's press the float32 solve then needs fewer Newton
        iterations (the slowest of 32 envs 2.8 per step instead of 4.4) and line searches (0.7
        instead of 2.2 on average), the press force is the same (51.8 N), and the classical
        controller meets SPEC 1.4 on the MJX grid with it in float32 and float64 with the same
        metrics (docs/drilling.md).
      cone: friction cone, ``"elliptic"`` (default) or ``"pyramidal"``.
      foot_points: spheres of the pressure foot (default :data:`FOOT_POINTS`, the number the
        environment's start pose assumes; fewer only for cost measurements).
    """

    tool: str = "pointing"
    panel_point: tuple = (0.4, 1.6, 1.1)
    panel_normal: tuple = (0.0, 1.0, 0.0)
    panel_size: tuple = (1.0, 1.0, 0.010)
    stiffness: float = 1.0e5
    tangential_ratio: float = 0.5
    damping_ratio: float = 2.0e-3
    mount_radius: float = 0.03
    friction: float = 0.3
    jig: bool = False
    jig_thickness: float = 0.010
    jig_hole: float = 0.024
    clamp_robot: bool = False
    timestep: float = 0.002
    foot_radius: float = 0.0
    drill_contact: str = "capsule"
    joint_limits: bool = True
    solver_iterations: int = 10
    ls_iterations: int = 20
    cone: str = "elliptic"
    foot_points: int = FOOT_POINTS
    tolerance: float = 1.0e-8
    ls_tolerance: float = 0.01
    impratio: float = 1.0

    def __post_init__(self):
        if self.drill_contact not in ("tip", "capsule"):
            raise ValueError(f"CellScene.drill_contact: expected 'tip' or 'capsule', got {self.drill_contact!r}")
        if self.cone not in ("elliptic", "pyramidal"):
            raise ValueError(f"CellScene.cone: expected 'elliptic' or 'pyramidal', got {self.cone!r}")
        if int(self.foot_points) < 3:
            raise ValueError(f"CellScene.foot_points: at least 3 (a moment in every direction), got {self.foot_points}")
        if int(self.solver_iterations) < 1 or int(self.ls_iterations) < 1:
            raise ValueError("CellScene: solver_iterations and ls_iterations must be >= 1, got "
                             f"{self.solver_iterations}, {self.ls_iterations}")
        for name in ("tolerance", "ls_tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v < 1.0):
                raise ValueError(f"CellScene.{name}: expected a finite number in [0, 1), got {v!r}")
        if not (isinstance(self.impratio, (int, float)) and math.isfinite(self.impratio) and self.impratio >= 1.0):
            raise ValueError(f"CellScene.impratio: expected a finite number >= 1 (MuJoCo's frictional-to-normal "
                             f"impedance ratio), got {self.impratio!r}")


def _f(x) -> str:
    return " ".join(repr(float(v)) for v in np.atleast_1d(np.asarray(x, float)))


def _quat(R) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, float).ravel())
    return q


def _frame_from_normal(n):
    """Rotation whose z axis is ``n`` (3,) and x axis horizontal where possible."""
    n = np.asarray(n, float) / np.linalg.norm(n)
    ref = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(ref, n)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(n, x), n])


def _robot_xml(robot: SerialRobot, prefix: str, base_pos, base_R, tool_xml: str,
               joint_limits: bool = True) -> tuple[str, str]:
    """Bodies and actuators of one robot; returns (worldbody xml, actuator xml). ``joint_limits``:
    the ranges are limit constraints (else stored in ``jnt_range`` only)."""
    kinds = robot.joint_types
    T0 = np.asarray(robot.base, float)
    R_b = np.asarray(base_R, float) @ T0[:3, :3]
    p_b = np.asarray(base_pos, float) + np.asarray(base_R, float) @ T0[:3, 3]
    lo, hi = np.asarray(robot.q_lower), np.asarray(robot.q_upper)
    opened = [f'<body name="{prefix}link0" pos="{_f(p_b)}" quat="{_f(_quat(R_b))}">',
              '<geom type="box" size="0.2 0.2 0.05" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0" mass="0"/>']
    acts = []
    wn, zeta = SERVO_WN, SERVO_ZETA
    for i, kind in enumerate(kinds):
        A = np.asarray(dh_transform(robot.alpha[i], robot.a[i], robot.d[i], robot.theta[i]), float)
        R, p = A[:3, :3], A[:3, 3]
        jpos, jaxis = -R.T @ p, R.T @ np.array([0.0, 0.0, 1.0])
        jtype = "hinge" if kind == "R" else "slide"
        name = f"{prefix}joint{i + 1}"
        seg = float(np.linalg.norm(p))
        geom = (f'<geom type="capsule" fromto="{_f(jpos)} 0 0 0" size="{LINK_RADIUS}" mass="{LINK_MASSES[i]}" '
                if seg > 1e-6 else f'<geom type="sphere" size="{LINK_RADIUS}" mass="{LINK_MASSES[i]}" ')
        geom += 'contype="0" conaffinity="0" rgba="0.9 0.5 0.1 1"/>'
        opened.append(f'<body name="{prefix}link{i + 1}" pos="{_f(p)}" quat="{_f(_quat(R))}" gravcomp="1">')
        opened.append(f'<joint name="{name}" type="{jtype}" pos="{_f(jpos)}" axis="{_f(jaxis)}" '
                      f'range="{float(lo[i])!r} {float(hi[i])!r}" limited="{str(bool(joint_limits)).lower()}" '
                      f'armature="{ARMATURE[i]}" damping="0"/>')
        opened.append(geom)
        Ia = ARMATURE[i]
        acts.append(f'<position name="{prefix}servo{i + 1}" joint="{name}" kp="{wn * wn * Ia!r}" '
                    f'kv="{2 * zeta * wn * Ia!r}"/>')
    opened.append(tool_xml)
    body = "\n".join(opened) + "\n" + "</body>" * (len(kinds) + 1)
    return body, "\n".join(acts)


def _tool_xml(robot: SerialRobot, prefix: str, with_sensor: bool, foot_radius: float = 0.0,
              drill_contact: str = "capsule", foot_points: int = FOOT_POINTS) -> str:
    T = np.asarray(robot.tool, float)
    tip, axis = T[:3, 3], T[:3, 2]
    # The drill runs along the approach axis and ends (sphere surface) at the TCP.
    # Pointing: from the flange along z; hanging: from the flange axis out along flange x. (The
    # tool transform may come in float32: compare the axis with a tolerance.)
    pointing = np.allclose(axis, [0.0, 0.0, 1.0], atol=1e-6)
    start = tip - axis * (0.350 - DRILL_RADIUS) if pointing else np.array([0.0, 0.0, tip[2]])
    end = tip - axis * DRILL_RADIUS
    # friction 0: MuJoCo takes the larger friction of the two geoms, so the panel's value applies.
    if drill_contact == "capsule":
        drill = (f'<geom name="{prefix}drill" type="capsule" fromto="{_f(start)} {_f(end)}" size="{DRILL_RADIUS}" '
                 f'mass="{TOOL_MASS}" contype="1" conaffinity="0" condim="3" friction="0 0 0" {CONTACT} rgba="0.7 0.7 0.8 1"/>')
    else:
        # Only the tip can reach the panel: the capsule is visual (same mass), its tip sphere
        # (same radius and centre as the capsule's end cap) collides -- one sphere-box contact.
        drill = (f'<geom name="{prefix}drill_shank" type="capsule" fromto="{_f(start)} {_f(end)}" size="{DRILL_RADIUS}" '
                 f'mass="{TOOL_MASS}" contype="0" conaffinity="0" rgba="0.7 0.7 0.8 1"/>'
                 f'<geom name="{prefix}drill" type="sphere" pos="{_f(end)}" size="{DRILL_RADIUS}" mass="0" '
                 f'contype="1" conaffinity="0" condim="3" friction="0 0 0" {CONTACT} rgba="0.7 0.7 0.8 1"/>')
    if foot_radius > 0:
        # Pressure foot: FOOT_POINTS small spheres on a ring of radius foot_radius around the drill
        # axis, their surfaces in the TCP plane (a tilted foot lands on its edge: the restoring
        # moment of the reduced model's foot; MJX has no cylinder collisions).
        R = T[:3, :3]
        for i in range(foot_points):
            a = 2 * np.pi * i / foot_points
            c = tip + R @ np.array([foot_radius * np.cos(a), foot_radius * np.sin(a), -FOOT_SPHERE])
            drill += (f'<geom name="{prefix}foot{i}" type="sphere" pos="{_f(c)}" size="{FOOT_SPHERE}" mass="0.01" '
                      f'contype="1" conaffinity="0" condim="3" friction="0 0 0" {CONTACT} rgba="0.3 0.3 0.3 1"/>')
    sites = (f'<site name="{prefix}ft_site" pos="0 0 0" size="0.02"/>'
             f'<site name="{prefix}tcp" pos="{_f(tip)}" quat="{_f(_quat(T[:3, :3]))}" size="0.005"/>')
    return f'<body name="{prefix}tool" pos="0 0 0">{drill}{sites if with_sensor else ""}</body>'


def cell_mjcf(scene: CellScene = CellScene()) -> str:
    """MJCF text of the drilling cell."""
    robot = comau_smartsix_track(scene.tool)
    n = np.asarray(scene.panel_normal, float)
    n /= np.linalg.norm(n)
    Rp = _frame_from_normal(n)
    w, h, t = scene.panel_size
    contact = f'{CONTACT} friction="{scene.friction!r} 0.005 0.0001"'
    # The compliant panel (module docstring): a body on 3 slides + 2 hinges with springs in SI units.
    stiff = mount_stiffness(scene.stiffness, scene.tangential_ratio, scene.mount_radius)
    axes = ("1 0 0", "0 1 0", "0 0 1", "1 0 0", "0 1 0")
    joints = "".join(f'<joint name="{nm}" type="{"slide" if i < 3 else "hinge"}" axis="{ax}" stiffness="{k!r}" '
                     f'damping="{scene.damping_ratio * k!r}"/>' for i, (nm, ax, k) in enumerate(zip(PANEL_JOINTS, axes, stiff)))
    panel = (f'<body name="panel_mount" pos="{_f(scene.panel_point)}" quat="{_f(_quat(Rp))}" gravcomp="1">{joints}'
             f'<inertial pos="0 0 0" mass="{PANEL_MASS!r}" diaginertia="{PANEL_INERTIA!r} {PANEL_INERTIA!r} {PANEL_INERTIA!r}"/>'
             f'<geom name="panel" type="box" pos="0 0 {t / 2!r}" size="{w / 2!r} {h / 2!r} {t / 2!r}" '
             f'contype="0" conaffinity="1" condim="3" {contact} rgba="0.8 0.8 0.6 1"/></body>')
    world = []
    if scene.jig:
        s, tj = scene.jig_hole, scene.jig_thickness
        jc = np.asarray(scene.panel_point, float) - n * tj / 2
        half = 0.1  # plate half-size (m)
        arm = (half - s / 2) / 2
        for nm, (du, dv, su, sv) in {"n": (0, s / 2 + arm, half, arm), "s": (0, -(s / 2 + arm), half, arm),
                                     "e": (s / 2 + arm, 0, arm, s / 2), "w": (-(s / 2 + arm), 0, arm, s / 2)}.items():
            pos = jc + Rp[:, 0] * du + Rp[:, 1] * dv
            world.append(f'<geom name="jig_{nm}" type="box" pos="{_f(pos)}" quat="{_f(_quat(Rp))}" '
                         f'size="{su!r} {sv!r} {tj / 2!r}" contype="0" conaffinity="1" condim="3" {contact} '
                         f'rgba="0.4 0.6 0.8 1"/>')
    body, acts = _robot_xml(robot, "", np.zeros(3), np.eye(3),
                            _tool_xml(robot, "", True, scene.foot_radius, scene.drill_contact, int(scene.foot_points)),
                            scene.joint_limits)
    world.insert(0, body)  # the drilling robot's joints first: qpos[:7] is the DH joint vector
    if scene.clamp_robot:
        # Mirror of the drilling robot through the panel: rotated by pi about the panel's vertical
        # axis through the drilling point, so that it reaches the same point from behind.
        p0 = np.asarray(scene.panel_point, float) + n * t
        Rz = np.array([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])
        base = p0 + Rz @ (-np.asarray(scene.panel_point, float)) + n * 0.0
        cbody, cacts = _robot_xml(comau_smartsix_track("pointing"), "clamp_", base, Rz,
                                  _tool_xml(comau_smartsix_track("pointing"), "clamp_", False), scene.joint_limits)
        world.append(cbody)
        acts += "\n" + cacts
    world.append(panel)  # after the robots: its 5 joints come last in qpos
    return f"""<mujoco model="drilling_cell">
  <compiler angle="radian" inertiafromgeom="auto" autolimits="true"/>
  <option timestep="{scene.timestep!r}" integrator="implicitfast" cone="{scene.cone}" impratio="{float(scene.impratio)!r}"
          iterations="{int(scene.solver_iterations)}" ls_iterations="{int(scene.ls_iterations)}"
          tolerance="{float(scene.tolerance)!r}" ls_tolerance="{float(scene.ls_tolerance)!r}"/>
  <worldbody>
{chr(10).join(world)}
  </worldbody>
  <actuator>
{acts}
  </actuator>
  <sensor>
    <force name="ft_force" site="ft_site"/>
    <torque name="ft_torque" site="ft_site"/>
  </sensor>
</mujoco>
"""


def cell_model(scene: CellScene = CellScene()) -> mujoco.MjModel:
    """Compiled MuJoCo model of :func:`cell_mjcf` (``mjx.put_model`` it for MJX)."""
    return mujoco.MjModel.from_xml_string(cell_mjcf(scene))


def put_mjx_model(m: mujoco.MjModel, impl: str = "jax"):
    """``mjx.put_model(m, impl=impl)``: ``"jax"`` (MJX-JAX) or ``"warp"`` (MJX-Warp, needs
    warp-lang). For MJX-Warp the notices that a world used its whole Newton or line-search budget
    are off: the scene's budget is small on purpose (:data:`FAST_SOLVER`, checked on the
    closed-loop grid) and MJX-JAX stops at the same limits silently; Warp would print them from
    the kernels at every such step. Buffer overflows (contacts beyond ``naconmax``, rows beyond
    ``njmax``) still print."""
    from diffcell.mjcf import import_mjx
    mjx = import_mjx()

    if impl not in ("jax", "warp"):
        raise ValueError(f"put_mjx_model: impl expected 'jax' or 'warp', got {impl!r}")
    mx = mjx.put_model(m, impl=impl)
    if impl == "warp":
        from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

        budget = int(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
        mx = mx.tree_replace({"opt._impl.warn_overflow": int(mx.opt._impl.warn_overflow) & ~budget})
    return mx


def warp_buffer_sizes(m: mujoco.MjModel, worlds: int) -> dict:
    """MJX-Warp's buffers for ``worlds`` envs stepped together: ``naconmax`` (contacts of the
    whole batch) = ``worlds`` x the scene's candidate contacts, ``njmax`` (rows per env) = its
    constraint rows -- the counts MJX-JAX allocates for one world (every candidate, touching or not)."""
    from diffcell.mjcf import import_mjx
    mjx = import_mjx()

    d = mjx.put_data(m, mujoco.MjData(m))._impl
    return {"naconmax": int(worlds) * int(d.contact.dist.shape[0]), "njmax": int(d.efc_J.shape[0])}
