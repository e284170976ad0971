"""Serial-robot kinematics against an independent DH product and finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell import robots
from diffcell.spatial import matrix_to_zyz


def _textbook_fk(alpha, a, d, theta, types, base, tool, q):
    """Independent DH chain: product of elementary 4x4 matrices, plain numpy."""

    def Rz(t):
        return np.array([[np.cos(t), -np.sin(t), 0, 0], [np.sin(t), np.cos(t), 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])

    def Rx(t):
        return np.array([[1, 0, 0, 0], [0, np.cos(t), -np.sin(t), 0], [0, np.sin(t), np.cos(t), 0], [0, 0, 0, 1]])

    def Tz(s):
        M = np.eye(4)
        M[2, 3] = s
        return M

    def Tx(s):
        M = np.eye(4)
        M[0, 3] = s
        return M

    T = np.array(base)
    for i, kind in enumerate(types):
        th = theta[i] + (q[i] if kind == "R" else 0.0)
        dd = d[i] + (q[i] if kind == "P" else 0.0)
        T = T @ Rz(th) @ Tz(dd) @ Tx(a[i]) @ Rx(alpha[i])
    return T @ np.array(tool)


def _random_q(robot, rng):
    return rng.uniform(np.asarray(robot.q_lower), np.asarray(robot.q_upper))


ROBOTS = [
    robots.comau_smartsix_track("pointing"),
    robots.comau_smartsix_track("hanging"),
    robots.comau_smartsix_track(None),
    robots.yaskawa_sia5f(),
]


@pytest.mark.parametrize("robot", ROBOTS, ids=lambda r: r.name)
def test_fk_matches_textbook_dh_product(robot, rng):
    # The SPEC's DH tables typed in here a second time, in mm and degrees.
    if robot.name.startswith("comau"):
        alpha = np.deg2rad([90, -90, 0, -90, 90, -90, 0])
        a = np.array([0, 150, 590, 130, 0, 0, 0]) / 1000
        d = np.array([0, 450, 0, 0, 647.07, 0, 95]) / 1000
        theta = np.deg2rad([90, 0, 0, 0, 0, 0, 0])
        types = "PRRRRRR"
        c, s = np.cos(-np.pi / 2), np.sin(-np.pi / 2)
        base = np.eye(4)
        base[:3, :3] = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    else:
        alpha = np.deg2rad([-90, 90, 90, 90, -90, 90, 0])
        a = np.array([0, 0, 85, 60, 0, 0, 0]) / 1000
        d = np.array([0, 0, 270, 0, 270, 0, 148]) / 1000
        theta = np.zeros(7)
        types = "RRRRRRR"
        base = np.eye(4)
        base[2, 3] = 0.81
    tool = np.asarray(robot.tool)
    for _ in range(5):
        q = _random_q(robot, rng)
        expected = _textbook_fk(alpha, a, d, theta, types, base, tool, q)
        np.testing.assert_allclose(robots.fk(robot, q), expected, atol=1e-12)


def test_comau_tools_from_spec():
    q = np.array([0.5, 0.2, -1.0, 0.3, 0.4, 0.9, 2.0])
    flange = robots.fk(robots.comau_smartsix_track(None), q)
    pointing = robots.fk(robots.comau_smartsix_track("pointing"), q)
    hanging = robots.fk(robots.comau_smartsix_track("hanging"), q)
    # Pointing: 350 mm along the flange z axis, same orientation.
    np.testing.assert_allclose(pointing[:3, 3], flange[:3, 3] + 0.35 * flange[:3, 2], atol=1e-12)
    # Hanging: Ry(pi/2) turns the approach axis onto the flange x axis.
    np.testing.assert_allclose(hanging[:3, 2], flange[:3, 0], atol=1e-12)
    np.testing.assert_allclose(hanging[:3, 3], flange[:3, 3] + 0.325 * flange[:3, 0] + 0.025 * flange[:3, 2], atol=1e-12)


@pytest.mark.parametrize("robot", ROBOTS, ids=lambda r: r.name)
def test_geometric_jacobian_matches_finite_differences(robot, rng):
    q = _random_q(robot, rng)
    J = np.asarray(robots.jacobian(robot, q))
    h = 1e-6
    for i in range(robot.dof):
        dq = np.zeros(robot.dof)
        dq[i] = h
        Tp, Tm = np.asarray(robots.fk(robot, q + dq)), np.asarray(robots.fk(robot, q - dq))
        v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        W = (Tp[:3, :3] - Tm[:3, :3]) / (2 * h) @ np.asarray(robots.fk(robot, q))[:3, :3].T
        omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
        np.testing.assert_allclose(J[:3, i], v, atol=1e-7)
        np.testing.assert_allclose(J[3:, i], omega, atol=1e-7)


def test_analytic_jacobian_matches_finite_differences_of_zyz_pose(rng):
    robot = robots.comau_smartsix_track("pointing")
    for _ in range(3):
        q = _random_q(robot, rng)
        theta = float(matrix_to_zyz(robots.fk(robot, q)[:3, :3])[1])
        if min(theta, np.pi - theta) < 0.2:
            continue  # near the ZYZ representation singularity
        JA = np.asarray(robots.analytic_jacobian(robot, q))
        fd = np.asarray(jax.jacfwd(lambda x: robots.tcp_pose_zyz(robot, x))(jnp.asarray(q)))
        h = 1e-6
        num = np.stack([(np.asarray(robots.tcp_pose_zyz(robot, q + h * e)) -
                         np.asarray(robots.tcp_pose_zyz(robot, q - h * e))) / (2 * h)
                        for e in np.eye(robot.dof)], axis=1)
        np.testing.assert_allclose(JA, num, atol=1e-6)
        np.testing.assert_allclose(JA, fd, atol=1e-9)


def test_comau_calibration_pose_in_controller_convention():
    # COMAU's calibration position reads axis 3 = -90 deg and axis 5 = +90 deg on the pendant.
    q = np.concatenate([[1.0], robots.COMAU_CALIBRATION_ARM])
    c = np.asarray(robots.COMAU_CONVENTION.from_dh(q))
    np.testing.assert_allclose(np.degrees(c[1:]), [0, 0, -90, 0, 90, 0], atol=1e-12)
    assert c[0] == pytest.approx(1.0)  # the track reads the same in both conventions


@pytest.mark.parametrize("conv", [robots.COMAU_CONVENTION, robots.YASKAWA_CONTROLLER_CONVENTION,
                                  robots.YASKAWA_PENDANT_CONVENTION])
def test_convention_round_trips(conv, rng):
    c = rng.normal(size=7)
    np.testing.assert_allclose(conv.from_dh(conv.to_dh(c)), c, atol=1e-14)
    np.testing.assert_allclose(conv.to_dh(conv.from_dh(c)), c, atol=1e-14)
    # Rates carry the sign only: differentiate the position map.
    rate = jax.jacfwd(conv.to_dh)(jnp.asarray(c)) @ c
    np.testing.assert_allclose(conv.to_dh(c, derivative=True), rate, atol=1e-14)


def test_comau_convention_formulas():
    c = np.array([0.7, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    q = np.asarray(robots.COMAU_CONVENTION.to_dh(c))
    np.testing.assert_allclose(q, [0.7, -0.1, 0.2 - np.pi / 2, -0.3 - np.pi / 2, -0.4, 0.5, np.pi - 0.6])


def test_sia5f_desired_configuration_reaches_spec_pose():
    # SPEC §4.4: q_d = [0, pi/4, 0, pi/4, 0, pi/2, pi/2] gives x_d = [0.4590, 0, 0.6708, 0, 90, -90]
    # (m, ZYZ deg, world frame with the base 0.81 m up).
    robot = robots.yaskawa_sia5f()
    qd = np.array([0, np.pi / 4, 0, np.pi / 4, 0, np.pi / 2, np.pi / 2])
    pose = np.asarray(robots.tcp_pose_zyz(robot, qd))
    np.testing.assert_allclose(pose[:3], [0.4590, 0.0, 0.6708], atol=6e-5)
    np.testing.assert_allclose(np.degrees(pose[3:]), [0, 90, -90], atol=1e-6)


def test_batched_jit_grad_and_float32(rng):
    robot = robots.comau_smartsix_track("pointing")
    qs = np.stack([_random_q(robot, rng) for _ in range(16)])
    batched = jax.jit(jax.vmap(robots.fk, in_axes=(None, 0)))(robot, qs)
    for q, T in zip(qs, batched):
        np.testing.assert_allclose(T, robots.fk(robot, q), atol=1e-12)
    g = jax.grad(lambda q: robots.fk(robot, q)[1, 3])(jnp.asarray(qs[0]))
    np.testing.assert_allclose(g, robots.jacobian(robot, qs[0])[1], atol=1e-12)
    robot32 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), robot)
    T32 = robots.fk(robot32, jnp.asarray(qs[0], jnp.float32))
    assert T32.dtype == jnp.float32
    np.testing.assert_allclose(T32, robots.fk(robot, qs[0]), atol=1e-5)


def test_within_limits():
    robot = robots.comau_smartsix_track()
    assert bool(robots.within_limits(robot, robot.q_mid))
    assert not bool(robots.within_limits(robot, robot.q_upper + 0.1))


def test_unknown_tool_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown COMAU tool"):
        robots.comau_smartsix_track("sideways")
