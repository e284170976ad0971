import jax
import numpy as np

from diffcell import manipulability as mp
from diffcell.robots import comau_smartsix_track, jacobian


def test_ellipsoids_of_a_diagonal_jacobian():
    J = np.diag([2.0, 0.5, 1.0])
    v = mp.velocity_ellipsoid(J)
    f = mp.force_ellipsoid(J)
    np.testing.assert_allclose(v.lengths, [2.0, 1.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(f.lengths, [2.0, 1.0, 0.5], atol=1e-6)  # 1/sigma, descending
    np.testing.assert_allclose(abs(v.major_axis), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(abs(f.major_axis), [0, 1, 0], atol=1e-12)
    assert mp.force_transmission_ratio(J, np.array([0, 1.0, 0])) == 2.0
    assert mp.velocity_transmission_ratio(J, np.array([0, 1.0, 0])) == 0.5


def test_force_transmission_ratio_is_force_per_unit_torque_norm(rng):
    # f = beta(a) a must need exactly a unit joint-torque norm: ||J^T f|| = 1.
    robot = comau_smartsix_track("pointing")
    q = rng.uniform(np.asarray(robot.q_lower), np.asarray(robot.q_upper))
    Jp = np.asarray(jacobian(robot, q))[:3]
    for _ in range(5):
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        beta = float(mp.force_transmission_ratio(Jp, a))
        assert abs(np.linalg.norm(Jp.T @ (beta * a)) - 1.0) < 1e-12


def test_force_ellipsoid_surface_points_satisfy_its_equation(rng):
    J = rng.normal(size=(3, 7))
    e = mp.force_ellipsoid(J)
    for k in range(3):
        f = e.lengths[k] * e.axes[:, k]
        assert abs(f @ (J @ J.T) @ f - 1.0) < 1e-8
    ev = mp.velocity_ellipsoid(J)
    for k in range(3):
        v = ev.lengths[k] * ev.axes[:, k]
        assert abs(v @ np.linalg.solve(J @ J.T, v) - 1.0) < 1e-10


def test_transmission_ratio_gradient_matches_finite_differences(rng):
    J = rng.normal(size=(3, 6))
    a = np.array([0.3, -0.2, 0.9])
    g = np.asarray(jax.grad(mp.force_transmission_ratio)(J, a))
    h = 1e-6
    E = np.zeros_like(J)
    E[1, 2] = h
    num = (mp.force_transmission_ratio(J + E, a) - mp.force_transmission_ratio(J - E, a)) / (2 * h)
    assert abs(g[1, 2] - num) < 1e-7
