"""Multi-task priority, obstacle avoidance, blends and the monitoring controller."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.control import servoing as sv
from diffcell.control import tasks
from diffcell.robots import fk, joint_frames, yaskawa_sia5f

# Compiles and first eager dispatches dominate this file: the tests share one controller, built
# once, and jitted programs of it (a first eager call of a large function dispatches and compiles
# every primitive on its own, which costs more than one compile of the whole).

def test_lower_priority_tasks_leave_higher_ones_unchanged(rng):
    Ja, Jb, Jc = (jnp.asarray(rng.normal(size=(m, 7))) for m in (2, 3, 1))
    sa, sb, sc = (jnp.asarray(rng.normal(size=m)) for m in (2, 3, 1))
    q2, q3, q_ab = jax.jit(lambda Ja, Jb, Jc, sa, sb, sc: (
        tasks.priority_velocities([Ja, Jb], [sa, sb], damping=0.0),
        tasks.priority_velocities([Ja, Jb, Jc], [sa, sb, sc], damping=0.0),
        tasks.priority_velocities([jnp.concatenate([Ja, Jb])], [jnp.concatenate([sa, sb])], 0.0)))(
        Ja, Jb, Jc, sa, sb, sc)
    np.testing.assert_allclose(Ja @ q3, sa, atol=1e-10)  # J_a q' equals the task-a command
    np.testing.assert_allclose(Ja @ (q3 - q2), 0.0, atol=1e-10)  # task c does not disturb a or b
    np.testing.assert_allclose(Jb @ (q3 - q2), 0.0, atol=1e-10)
    # with b compatible with a (stacked rank 5 <= 7 and b fed its SR-consistent command), b holds too
    np.testing.assert_allclose(jnp.concatenate([Ja, Jb]) @ q_ab, jnp.concatenate([sa, sb]), atol=1e-10)
    with pytest.raises(ValueError):
        tasks.priority_velocities([Ja], [])
    # a task below a 1-row one: the exact form meets it whenever the stacked system can (7 x 7,
    # solved directly); the SR form keeps the higher task but not, in general, the lower one
    J1, J6 = jnp.asarray(rng.normal(size=(1, 7))), jnp.asarray(rng.normal(size=(6, 7)))
    s1, s6 = jnp.asarray(rng.normal(size=1)), jnp.asarray(rng.normal(size=6))
    q1 = np.linalg.pinv(np.asarray(J1)) @ np.asarray(s1)
    truth = np.linalg.solve(np.concatenate([J1, J6]), np.concatenate([s1, s6]))

    @jax.jit
    def below(J1, J6, s6, q1):
        N1 = tasks.null_space(J1, 0.0)
        return (q1 + tasks.null_space_task(J6, s6, q1, N1, "exact", 0.0, 0.0),
                q1 + tasks.null_space_task(J6, s6, q1, N1, "sr", 0.0, 0.0), N1)

    exact, sr, N1 = below(J1, J6, s6, jnp.asarray(q1))
    np.testing.assert_allclose(exact, truth, atol=1e-9)
    np.testing.assert_allclose(J1 @ sr, s1, atol=1e-10)
    assert float(jnp.linalg.norm(J6 @ sr - s6)) > 1e-3
    with pytest.raises(ValueError, match="priority mode"):
        tasks.null_space_task(J6, s6, q1, N1, "strict")
    with pytest.raises(ValueError, match="priority must be"):
        sv.monitoring_controller(priority="strict")


def test_sigmoid_blend_values_and_no_overflow():
    assert float(tasks.sigmoid_blend(0.4, 50.0, 0.4)) == pytest.approx(0.5)
    np.testing.assert_allclose(tasks.sigmoid_blend(0.2, 50.0, 0.4), 1 / (1 + np.exp(-50 * 0.2)))
    big = tasks.sigmoid_blend(jnp.array([-1e6, 1e6]), 50.0, 0.4)
    np.testing.assert_allclose(big, [1.0, 0.0])
    # the temperature switch of SPEC §4.4
    np.testing.assert_allclose(tasks.sigmoid_blend(20.0, 0.2, 45.0), 1 / (1 + np.exp(-0.2 * 25)))


def test_point_jacobian_and_avoidance_direction(rng):
    robot = yaskawa_sia5f()
    q = jnp.asarray(rng.uniform(-1, 1, 7))
    for link in (2, 4, 6):
        F = joint_frames(robot, q)
        local = jnp.linalg.solve(F[link + 1], jnp.array([0.02, -0.01, 0.03, 1.0]))
        point = lambda qq: (joint_frames(robot, qq)[link + 1] @ local)[:3]
        np.testing.assert_allclose(tasks.point_jacobian(robot, q, point(q), link), jax.jacfwd(point)(q), atol=1e-10)
    # closest point against dense sampling of the skeleton
    obstacle = jnp.array([0.3, 0.2, 0.9])
    seg = np.asarray(tasks.link_segments(robot, q))
    s = np.linspace(0, 1, 2001)[:, None, None]
    pts = (seg[:, 0] + s * (seg[:, 1] - seg[:, 0])).reshape(-1, 3)
    _, _, d = tasks.closest_link_point(robot, q, obstacle, 0.05)
    assert float(d) == pytest.approx(np.min(np.linalg.norm(pts - obstacle, axis=1)) - 0.05, abs=1e-4)
    # J_OA is the rate of the distance; both mappings increase it, dls at V_max
    for mapping in ("transpose", "dls"):
        oa = tasks.obstacle_avoidance(robot, q, obstacle, 0.05, 0.2, mapping)
        h = 1e-6
        rate = (tasks.closest_link_point(robot, q + h * oa["qd"], obstacle, 0.05)[2]
                - tasks.closest_link_point(robot, q - h * oa["qd"], obstacle, 0.05)[2]) / (2 * h)
        np.testing.assert_allclose(rate, oa["J"] @ oa["qd"], rtol=1e-5)
        assert float(rate) > 0
    J = oa["J"][0]
    assert float(J @ oa["qd"]) == pytest.approx(0.2 * (J @ J) / (J @ J + 0.01))
    # the soft minimum (smoothing tau): J_OA is the rate of its distance, which lies within
    # tau log(segments) below the closest pair's
    soft = lambda qq: tasks.obstacle_avoidance(robot, qq, obstacle, 0.05, 0.2, "dls", 0.1, 0.01)
    so = soft(q)
    rate = (soft(q + h * so["qd"])["distance"] - soft(q - h * so["qd"])["distance"]) / (2 * h)
    np.testing.assert_allclose(rate, so["J"] @ so["qd"], rtol=1e-5)
    assert float(d) - 0.01 * np.log(7) - 1e-12 <= float(so["distance"]) <= float(d)
    with pytest.raises(ValueError):
        tasks.obstacle_avoidance(robot, q, obstacle, mapping="push")


def test_joint_speed_limit_scales_uniformly():
    lim = jnp.full(7, np.radians(200.0))
    qd = jnp.array([10.0, -2.0, 0.5, 0.0, 1.0, 3.0, -7.0])
    out, scale = tasks.limit_joint_speed(qd, lim)
    assert float(jnp.max(jnp.abs(out) / lim)) == pytest.approx(1.0)
    np.testing.assert_allclose(out / scale, qd)
    small, s1 = tasks.limit_joint_speed(0.1 * lim, lim)
    assert float(s1) == 1.0


@jax.jit
def _features(controller, q):
    scene = controller.scene
    return sv.ring_features(controller.camera, fk(controller.robot, q), scene.hole, scene.panel_normal,
                            scene.ring_radius)


@jax.jit
def _obs(controller, q, obstacle, t_max, time=10.0):
    f = _features(controller, q)
    return sv.join_observation({"ellipse": f["ellipse"], "points": f["points"].reshape(-1), "mean": f["mean"],
                                "variance": f["variance"], "visible": f["visible"], "t_max": t_max, "q": q,
                                "qd": jnp.zeros(7), "distance": 0.0, "obstacle": obstacle, "time": time})


_components = jax.jit(lambda controller, obs: controller.components(obs))


@pytest.fixture(scope="module")
def ctrl():
    # monitoring_controller() with its default scene, thesis_scene(), built under jit (eagerly its
    # kinematics and ring features dispatch op by op)
    return sv.monitoring_controller(scene=jax.jit(sv.thesis_scene)())


def test_monitoring_law_priorities_speed_limit_and_batching(ctrl):
    scene = ctrl.scene
    q = scene.q_desired + jnp.array([0.05, -0.04, 0.03, 0.02, -0.05, 0.04, 0.1])
    wrist = joint_frames(ctrl.robot, q)[6, :3, 3]
    near = _obs(ctrl, q, wrist + jnp.array([0.0, 0.0, -0.2]), 60.0)  # hot, obstacle close
    comp = lambda obs: _components(ctrl, obs)
    c = comp(near)
    assert float(c["lambda_d"]) > 0.99 and float(c["lambda_T"]) < 0.05
    # the IBVS tasks live in the avoidance task's null space, the optical axis in the FOV's too
    oa = tasks.obstacle_avoidance(ctrl.robot, q, wrist + jnp.array([0.0, 0.0, -0.2]), ctrl.obstacle_radius,
                                  0.2, "dls", 0.1, ctrl.oa_smoothing)
    lam = c["lambda_d"]
    np.testing.assert_allclose(c["J_oa"] @ c["qd_ibvs_oa"],
                               c["J_oa"] @ (lam * oa["qd"] + (1 - lam) * c["qd_fov"]), atol=1e-9)
    # likewise the position task under the avoidance (both null-space forms)
    np.testing.assert_allclose(c["J_oa"] @ c["qd_pc_oa"], c["J_oa"] @ (lam * oa["qd"] + (1 - lam) * c["qd_pc"]),
                               atol=1e-9)
    N = tasks.null_space(jnp.concatenate([c["J_oa"], c["J_fov"]]))
    np.testing.assert_allclose(jnp.concatenate([c["J_oa"], c["J_fov"]]) @ (N @ c["qd_opt"]), 0.0, atol=1e-6)
    # the command never exceeds 200 deg/s even when single tasks ask for more
    far_off = _obs(ctrl, q, jnp.array([5.0, 5.0, 5.0]), 60.0)
    far_off = far_off.at[11:13].set(far_off[11:13] + 4000.0)  # a huge FOV error
    cc = comp(far_off)
    assert float(jnp.max(jnp.abs(cc["qd_raw"]))) > np.radians(200)
    assert float(jnp.max(jnp.abs(cc["qd"]))) == pytest.approx(np.radians(200))
    # a policy: observation -> action in [-1, 1], jit-able and batched
    batch = jnp.stack([near, far_off])
    a = jax.jit(jax.vmap(ctrl))(batch)
    assert a.shape == (2, 7) and float(jnp.max(jnp.abs(a))) <= 1.0 + 1e-12
    np.testing.assert_allclose(a[0], c["qd"] / ctrl.robot.qd_max, atol=1e-10)
    # features out of view: the IBVS terms switch off, the action stays finite
    lost = near.at[15].set(0.0).at[:15].set(0.0)
    cl = comp(lost)
    assert np.all(np.isfinite(np.asarray(cl["qd"]))) and float(jnp.abs(cl["qd_fov"]).max()) == 0.0


def test_ibvs_on_the_ring_converges_to_the_desired_features(ctrl):
    """Pure IBVS (FOV task, then the optical axis in its null space), no obstacle, 6 s at 100 Hz."""
    scene = ctrl.scene
    q0 = scene.q_desired + jnp.array([0.06, -0.05, 0.04, 0.05, -0.04, 0.05, 0.1])
    # the 600 steps as a Python loop over the programs of the test above (a lax.scan would be a
    # third compile of the law; the loop runs in a fraction of a second)
    q = q0
    for _ in range(600):
        q = q + 0.01 * _components(ctrl, _obs(ctrl, q, jnp.array([5.0, 5.0, 5.0]), 80.0))["qd"]
    f0 = _features(ctrl, q0)
    f = _features(ctrl, q)
    assert float(jnp.linalg.norm(f0["mean"] - scene.s_m_des)) > 50
    np.testing.assert_allclose(f["mean"], scene.s_m_des, atol=0.5)
    np.testing.assert_allclose(f["variance"], scene.s_v_des, rtol=0.01)
    angle = lambda qq: np.degrees(np.arccos(float(-fk(ctrl.robot, qq)[:3, 2] @ scene.panel_normal)))
    assert angle(q) < 0.3 * angle(q0) and angle(q) < 1.5


def test_thesis_scene_matches_spec(ctrl):
    from diffcell.robots import tcp_pose_zyz

    scene = ctrl.scene  # thesis_scene()
    np.testing.assert_allclose(scene.s_m_des, [512, 512], atol=1e-9)
    np.testing.assert_allclose(scene.s_v_des, [290.2494] * 2, rtol=1e-9)
    robot = yaskawa_sia5f()

    @jax.jit
    def check(scene):
        q_i = sv.pose_ik(robot, scene.x_start, scene.q_desired)
        return fk(robot, scene.q_desired), tcp_pose_zyz(robot, q_i)

    T, x_i = check(scene)
    np.testing.assert_allclose(scene.hole - T[:3, 3], [0.7, 0, 0], atol=1e-9)
    np.testing.assert_allclose(x_i, scene.x_start, atol=1e-8)
