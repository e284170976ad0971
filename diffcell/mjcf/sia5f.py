"""MuJoCo / MJX scene of the thermographic monitoring cell (SPEC §4.1, §4.4): the Yaskawa SIA5F
built from its DH table, the eye-in-hand thermal camera at the flange, the vertical panel with
the drilling point, and the sphere obstacle (a mocap body).

DH to MJCF: ``A_i = Rz(q_i + theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``. Body ``link{i}`` sits at DH
frame ``i-1`` and carries the hinge ``j{i}`` about its z axis; its child is placed at
``(a_i, 0, d_i)`` with orientation ``Rx(alpha_i)``, so every body frame after its joint equals the
analytic DH frame and joint ``j{i}`` reads ``q_i`` (DH convention). The robot base body is
``diffcell.robots.yaskawa_sia5f().base`` (0.81 m above the world origin). Links are capsules along
the segments between consecutive frame origins -- the same skeleton the avoidance task uses --
with radius ``link_radius`` (*assumed* 0.04 m); zero-length segments have no geom. The site
``camera`` and the MuJoCo camera ``thermal`` are at the flange (camera frame = flange frame; the
MuJoCo camera looks along its -z, hence ``Rx(pi)`` from the OpenCV-style camera frame), with the
simulation camera's vertical field of view (2 atan(512 / 800)).

This scene is for visualisation and MJX cross-checks (tests/test_mjcf_sia5f.py); the env itself
integrates the kinematics directly (joint-velocity commands are tracked exactly), which is what
the source's V-REP kinematic simulation did.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from diffcell.mjcf import import_mjx
from diffcell.robots import SerialRobot, yaskawa_sia5f

mjx = import_mjx()  # mujoco.mjx, without its notices about the optional warp-lang

__all__ = ["sia5f_xml", "sia5f_model", "mjx_flange_poses"]


def _quat_rx(alpha):
    return f"{math.cos(alpha / 2):.17g} {math.sin(alpha / 2):.17g} 0 0"


def _quat_of(R):
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, float).ravel())
    return " ".join(f"{x:.17g}" for x in q)


def sia5f_xml(robot: SerialRobot | None = None, panel_point=None, panel_normal=None,
              obstacle_radius: float = 0.05, link_radius: float = 0.04) -> str:
    """MJCF string of the monitoring scene (SI units). ``panel_point`` (3,) is the drilling point
    and ``panel_normal`` (3,) the panel normal towards the robot (default: the thesis scene of
    :func:`diffcell.control.servoing.thesis_scene`)."""
    robot = robot or yaskawa_sia5f()
    if panel_point is None or panel_normal is None:
        from diffcell.control.servoing import thesis_scene

        sc = thesis_scene(robot)
        panel_point = np.asarray(sc.hole) if panel_point is None else panel_point
        panel_normal = np.asarray(sc.panel_normal) if panel_normal is None else panel_normal
    alpha, a, d, theta = (np.asarray(x, float) for x in (robot.alpha, robot.a, robot.d, robot.theta))
    lo, hi = np.asarray(robot.q_lower, float), np.asarray(robot.q_upper, float)
    base = np.asarray(robot.base, float)
    n = np.asarray(panel_normal, float)
    n = n / np.linalg.norm(n)
    # panel: a thin box whose local z is the normal
    z = n
    x = np.cross([0.0, 0.0, 1.0], z)
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-9 else np.array([1.0, 0.0, 0.0])
    R_panel = np.stack([x, np.cross(z, x), z], 1)
    panel_centre = np.asarray(panel_point, float) - 0.0025 * n
    fovy = math.degrees(2 * math.atan(512.0 / 800.0))
    parts = [
        '<mujoco model="sia5f_thermal_cell">',
        '  <compiler angle="radian" autolimits="true"/>',
        '  <option timestep="0.01"/>',
        '  <worldbody>',
        '    <light pos="0 0 3" dir="0 0 -1"/>',
        '    <geom name="floor" type="plane" size="3 3 0.1" rgba="0.8 0.8 0.8 1"/>',
        f'    <geom name="panel" type="box" size="0.6 0.4 0.0025" pos="{panel_centre[0]:.17g} {panel_centre[1]:.17g} '
        f'{panel_centre[2]:.17g}" quat="{_quat_of(R_panel)}" rgba="0.3 0.3 0.35 1"/>',
        f'    <site name="hole" pos="{panel_point[0]:.17g} {panel_point[1]:.17g} {panel_point[2]:.17g}" size="0.005"/>',
        f'    <body name="obstacle" mocap="true" pos="2 2 2"><geom name="obstacle" type="sphere" '
        f'size="{obstacle_radius:.17g}" rgba="0.9 0.2 0.2 0.6" contype="0" conaffinity="0"/></body>',
        f'    <body name="base" pos="{base[0, 3]:.17g} {base[1, 3]:.17g} {base[2, 3]:.17g}" quat="{_quat_of(base[:3, :3])}">',
    ]
    indent = "      "
    for i in range(robot.dof):
        if i == 0:
            parts.append(f'{indent}<body name="link1">')
        else:
            parts.append(f'{indent}<body name="link{i + 1}" pos="{a[i - 1]:.17g} 0 {d[i - 1]:.17g}" '
                         f'quat="{_quat_rx(alpha[i - 1])}">')
        indent += "  "
        ref = f' ref="{-theta[i]:.17g}"' if theta[i] else ""
        parts.append(f'{indent}<joint name="j{i + 1}" type="hinge" axis="0 0 1" range="{lo[i]:.17g} {hi[i]:.17g}"'
                     f'{ref} limited="false"/>')
        parts.append(f'{indent}<inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>')
        if math.hypot(a[i], d[i]) > 1e-9:
            parts.append(f'{indent}<geom type="capsule" fromto="0 0 0 {a[i]:.17g} 0 {d[i]:.17g}" size="{link_radius}" '
                         f'rgba="0.2 0.4 0.8 1" contype="0" conaffinity="0"/>')
    parts.append(f'{indent}<body name="flange" pos="{a[-1]:.17g} 0 {d[-1]:.17g}" quat="{_quat_rx(alpha[-1])}">')
    parts.append(f'{indent}  <site name="camera" size="0.01"/>')
    parts.append(f'{indent}  <camera name="thermal" quat="0 1 0 0" fovy="{fovy:.6g}"/>')
    parts.append(f'{indent}</body>')
    for i in range(robot.dof):
        indent = indent[:-2]
        parts.append(f"{indent}</body>")
    parts += ["    </body>", "  </worldbody>", "</mujoco>"]
    return "\n".join(parts)


def sia5f_model(**kwargs) -> mujoco.MjModel:
    """Compiled MuJoCo model of :func:`sia5f_xml` (same keyword arguments)."""
    return mujoco.MjModel.from_xml_string(sia5f_xml(**kwargs))


def mjx_flange_poses(model: mujoco.MjModel, qs, mx: "mjx.Model | None" = None) -> jax.Array:
    """Flange (camera) poses (B, 4, 4) in the world from MJX kinematics, batched over ``qs``
    (B, 7) DH joints. ``mx``: the ``mjx.put_model(model)`` to reuse (built when None)."""
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "camera")
    mx = mjx.put_model(model) if mx is None else mx

    def one(q):
        dx = mjx.make_data(mx)
        dx = dx.replace(qpos=jnp.asarray(q, dx.qpos.dtype))
        dx = mjx.kinematics(mx, dx)
        R = dx.site_xmat[site].reshape(3, 3)
        p = dx.site_xpos[site]
        return jnp.eye(4, dtype=p.dtype).at[:3, :3].set(R).at[:3, 3].set(p)

    return jax.vmap(one)(jnp.asarray(qs))
