"""MuJoCo / MJX drilling cell (diffcell.mjcf.cell) against the DH kinematics and a static
balance of the tool: the F/T sensor reads minus (contact wrench + tool weight) about the flange."""

import mujoco
import numpy as np
import pytest
from mujoco import mjx

from diffcell.mjcf.cell import FOOT_POINTS, MUJOCO_BUDGET, CellScene, cell_model
from diffcell.robots import comau_smartsix_track, fk

# Drilling configurations of `diffcell drill-config configs/cell/drill_{pointing,hanging}.yaml`.
Q_POINTING = np.array([0.06884722, 1.21793693, -0.87675668, -0.7980616, 1.29597988, 0.36725585, 3.2479022])
Q_HANGING = np.array([0.99866923, -0.41425822, -2.44379673, 0.67689921, -1.65829272, -0.41132681, 6.4419736])
NORMAL = np.array([0.0, 1.0, 0.0])


def test_model_kinematics_is_the_dh_table(rng):
    for tool in ("pointing", "hanging"):
        robot = comau_smartsix_track(tool)
        m = cell_model(CellScene(tool=tool))
        d = mujoco.MjData(m)
        # compiler angle="radian": the joint ranges are the DH limits, not degrees
        np.testing.assert_allclose(m.jnt_range[:7], np.stack([robot.q_lower, robot.q_upper], 1), rtol=1e-6)
        for _ in range(3):
            q = rng.uniform(robot.q_lower, robot.q_upper)
            d.qpos[:7] = q
            mujoco.mj_kinematics(m, d)
            T = np.asarray(fk(robot, q))
            s = m.site("tcp").id
            np.testing.assert_allclose(d.site_xpos[s], T[:3, 3], atol=1e-6)
            np.testing.assert_allclose(d.site_xmat[s].reshape(3, 3), T[:3, :3], atol=1e-6)


def _static_wrench(tool, q, depth, **scene_kw):
    robot = comau_smartsix_track(tool)
    T = np.asarray(fk(robot, q))
    m = cell_model(CellScene(tool=tool, panel_point=tuple(T[:3, 3] - depth * NORMAL), **scene_kw))
    d = mujoco.MjData(m)
    d.qpos[:7] = q
    d.ctrl[:7] = q
    for _ in range(1500):  # 3 s: the servo and the contact settle
        mujoco.mj_step(m, d)
    assert np.abs(d.qvel).max() < 1e-2  # quasi-static: MuJoCo's soft friction creeps slowly
    tool_id, site = m.body("tool").id, m.site("ft_site").id
    R, p = d.site_xmat[site].reshape(3, 3), d.site_xpos[site]
    F, M = np.zeros(3), np.zeros(3)
    for i in range(d.ncon):
        c = d.contact[i]
        f6 = np.zeros(6)
        mujoco.mj_contactForce(m, d, i, f6)  # in the contact frame, geom1 on geom2
        fw = c.frame.reshape(3, 3).T @ f6[:3]
        on_tool = fw if m.geom_bodyid[c.geom2] == tool_id else -fw
        F += on_tool
        M += np.cross(c.pos - p, on_tool)
    W = m.body_mass[tool_id] * np.array([0.0, 0.0, -9.81])
    F += W
    M += np.cross(d.xipos[tool_id] - p, W)
    return d.sensordata.copy(), -np.concatenate([R.T @ F, R.T @ M]), d.ncon


def test_drill_tip_is_the_tcp():
    # The capsule's tip sphere ends at the TCP: with the panel face `depth` before the TCP along
    # the drill axis, MuJoCo's contact distance is -depth (both mountings; the whole capsule
    # colliding, the default, or only its tip sphere).
    for tool, q, contact in (("pointing", Q_POINTING, "capsule"), ("hanging", Q_HANGING, "capsule"),
                             ("pointing", Q_POINTING, "tip")):
        T = np.asarray(fk(comau_smartsix_track(tool), q))
        for depth in (-1e-3, 5e-4):
            m = cell_model(CellScene(tool=tool, panel_point=tuple(T[:3, 3] - depth * NORMAL), drill_contact=contact))
            d = mujoco.MjData(m)
            d.qpos[:7] = q
            mujoco.mj_forward(m, d)
            dist = min((d.contact[i].dist for i in range(d.ncon)), default=np.inf)
            if depth < 0:
                assert d.ncon == 0
            else:
                np.testing.assert_allclose(dist, -depth, atol=2e-6)
    # With the optional pressure foot its spheres touch in the TCP plane too (aligned: 1 + FOOT_POINTS contacts).
    m = cell_model(CellScene(panel_point=tuple(np.asarray(fk(comau_smartsix_track("pointing"), Q_POINTING))[:3, 3]
                                               - 5e-4 * NORMAL), foot_radius=0.03))
    d = mujoco.MjData(m)
    d.qpos[:7] = Q_POINTING
    mujoco.mj_forward(m, d)
    assert d.ncon == 1 + FOOT_POINTS
    np.testing.assert_allclose([d.contact[i].dist for i in range(d.ncon)], -5e-4, atol=2e-6)
    # MuJoCo takes the larger friction of two geoms: the tool's are 0, so the panel's applies.
    assert np.all(m.geom_friction[[m.geom("drill").id, m.geom("foot0").id], 0] == 0)


def test_ft_sensor_reads_the_static_contact_wrench():
    for tool, q in (("pointing", Q_POINTING), ("hanging", Q_HANGING)):
        sensor, expected, ncon = _static_wrench(tool, q, depth=2e-4)
        assert ncon >= 1
        # the contact pushes back along the drill axis (flange z pointing, flange x hanging),
        # (a clearly non-zero load)
        axis = 2 if tool == "pointing" else 0
        assert abs(sensor[axis]) > 10.0
        np.testing.assert_allclose(sensor, expected, rtol=1e-3, atol=1e-3 * np.abs(expected).max())


def test_free_tool_reads_its_weight():
    sensor, expected, ncon = _static_wrench("pointing", Q_POINTING, depth=-0.05)
    assert ncon == 0
    np.testing.assert_allclose(np.linalg.norm(sensor[:3]), 3.0 * 9.81, rtol=1e-4)
    np.testing.assert_allclose(sensor, expected, atol=1e-6 * 30)


def test_optional_parts_compile_and_the_scene_goes_to_mjx():
    m = cell_model(CellScene(jig=True, clamp_robot=True))
    assert m.nu == 14 and m.ngeom > 16
    # put_model rejects features MJX does not support; stepping it is bench/drilling_env.py's job
    # (an MJX compile costs ~30 s of CPU, too much for the test suite).
    mx = mjx.put_model(cell_model(CellScene()))
    assert mx.nq == 7 + 5 and mx.nu == 7  # the robot, then the panel mount's 5 joints
    # What an MJX step allocates (every candidate pair, touching or not): with the foot, one
    # contact per foot sphere and two for the capsule drill (3 rows each: condim 3, elliptic) and 7
    # joint-limit rows; the tip-only drill without limit rows: 1 + FOOT_POINTS contacts, no limits.
    tip_only = {"drill_contact": "tip", "joint_limits": False}
    for options, ncon, nlimit in (({}, 2 + FOOT_POINTS, 7), (tip_only, 1 + FOOT_POINTS, 0)):
        d = mjx.make_data(mjx.put_model(cell_model(CellScene(foot_radius=0.03, **options))))
        assert d._impl.contact.dist.shape == (ncon,) and d._impl.efc_J.shape == (3 * ncon + nlimit, 12)
    with pytest.raises(ValueError, match="drill_contact"):
        CellScene(drill_contact="cylinder")


@pytest.mark.parametrize("budget", ["default", "mujoco"])
@pytest.mark.parametrize("foot_radius", [0.0, 0.03])
def test_panel_mount_is_the_elastic_panel_and_the_robot_stays_stiff(budget, foot_radius):
    # Aligned press 1 mm past the face (SPEC's elastic panel): Hooke's law on the mount's normal
    # joint, the hard contact and the stiff servo leave the panel displacement within 2 % of the
    # commanded 1 mm, i.e. the contact force is K * 1 mm regardless of the robot's inertia -- with
    # the scene's solver budget (the defaults, the environment's) and with MuJoCo's 100 / 50, with
    # and without the pressure foot (the environment's scene: 8 contacts sharing the load).
    K, depth = 1.0e5, 1e-3
    T = np.asarray(fk(comau_smartsix_track("pointing"), Q_POINTING))
    options = MUJOCO_BUDGET if budget == "mujoco" else {}
    m = cell_model(CellScene(panel_point=tuple(T[:3, 3] - depth * NORMAL), stiffness=K, foot_radius=foot_radius,
                             **options))
    d = mujoco.MjData(m)
    d.qpos[:7] = d.ctrl[:7] = Q_POINTING
    for _ in range(1000):  # 2 s
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    assert d.ncon == (1 + FOOT_POINTS if foot_radius else 1)
    x_n = d.qpos[m.joint("panel_n").qposadr[0]]
    f_n = 0.0
    for i in range(d.ncon):
        f6 = np.zeros(6)
        mujoco.mj_contactForce(m, d, i, f6)
        f_n += f6[0]
    np.testing.assert_allclose(f_n, K * x_n, rtol=1e-3)  # the spring carries the contact force
    np.testing.assert_allclose(x_n, depth, rtol=0.02)  # stiff robot, hard contact
    assert np.abs(d.site_xpos[m.site("tcp").id] - T[:3, 3]).max() < 0.02 * depth


def test_scene_solver_options_reach_mujoco_and_bad_ones_are_refused():
    m = cell_model(CellScene(solver_iterations=7, ls_iterations=3, tolerance=1e-7, ls_tolerance=0.2, impratio=2.0))
    assert (m.opt.iterations, m.opt.ls_iterations) == (7, 3)
    np.testing.assert_allclose([m.opt.tolerance, m.opt.ls_tolerance, m.opt.impratio], [1e-7, 0.2, 2.0])
    for bad in ({"tolerance": -1e-8}, {"ls_tolerance": float("nan")}, {"impratio": 0.5}):
        with pytest.raises(ValueError, match="tolerance|impratio"):
            CellScene(**bad)


def test_mjx_warp_steps_the_pressed_scene_like_mujoco():
    """MJX-Warp (MuJoCo Warp kernels behind ``mjx.step``; the GPU speed route of
    bench/drilling_env.py ``--mjx-impl warp``) against MuJoCo's C step in float64, the truth:
    the env's scene (drill tip and pressure foot pressed 0.5 mm into the panel on its mount),
    100 steps of 2 ms in float32 through a ``lax.scan``."""
    pytest.importorskip("warp", reason="MJX-Warp needs warp-lang (`make test` installs the warp extra)")
    import jax
    import warp

    warp.config.quiet = True
    robot = comau_smartsix_track("pointing")
    T = np.asarray(fk(robot, Q_POINTING))
    m = cell_model(CellScene(panel_point=tuple(T[:3, 3] - 5e-4 * NORMAL), foot_radius=0.03))
    d = mujoco.MjData(m)
    d.qpos[:7] = d.ctrl[:7] = Q_POINTING
    truth = mujoco.MjData(m)
    truth.qpos[:], truth.ctrl[:] = d.qpos, d.ctrl
    n = 100
    qpos, sensors = np.zeros((n, m.nq)), np.zeros((n, m.nsensordata))
    for k in range(n):
        mujoco.mj_step(m, truth)
        qpos[k], sensors[k] = truth.qpos, truth.sensordata
    assert np.abs(sensors[:, :3]).max() > 100.0  # the contact is loaded (the wrench peaks at ~160 N)

    mx = mjx.put_model(m, impl="warp")
    dx = mjx.put_data(m, d, impl="warp", naconmax=16, njmax=32)

    def rollout(dx):
        def step(dx, _):
            dx = mjx.step(mx, dx)
            return dx, (dx.qpos, dx.sensordata)
        return jax.lax.scan(step, dx, None, length=n)[1]

    wq, ws = (np.asarray(x) for x in jax.jit(rollout)(dx))
    # float32 kernels against float64 C (MJX-JAX in float32 is as close). A contact event (the
    # foot's rim) makes a one-step spike of a few tenths of N m: RMS over the run, and a max bound.
    np.testing.assert_allclose(wq, qpos, atol=5e-5)
    force_err, torque_err = ws[:, :3] - sensors[:, :3], ws[:, 3:6] - sensors[:, 3:6]
    assert np.sqrt(np.mean(force_err**2)) < 0.3 and np.abs(force_err).max() < 2.0  # N, of ~160 N
    assert np.sqrt(np.mean(torque_err**2)) < 0.05 and np.abs(torque_err).max() < 1.0  # N m
