import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell import spatial


def test_rotations_are_orthonormal_and_match_rodrigues(rng):
    for axis, fn in zip(np.eye(3), (spatial.rotx, spatial.roty, spatial.rotz)):
        ang = rng.uniform(-3, 3)
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rodrigues = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K
        np.testing.assert_allclose(fn(ang), rodrigues, atol=1e-14)


def test_skew_is_cross_product(rng):
    r, v = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(spatial.skew(r) @ v, np.cross(r, v), atol=1e-14)


@pytest.mark.parametrize("theta", [0.3, 1.2, 2.9])
def test_zyz_round_trip(rng, theta):
    ang = np.array([rng.uniform(-3, 3), theta, rng.uniform(-3, 3)])
    R = spatial.zyz_to_matrix(ang)
    np.testing.assert_allclose(spatial.matrix_to_zyz(R), ang, atol=1e-12)


def test_zyz_singular_orientation_is_finite_and_consistent():
    R = spatial.rotz(0.7)  # theta = 0: phi and psi not separable
    ang = spatial.matrix_to_zyz(R)
    np.testing.assert_allclose(spatial.zyz_to_matrix(ang), R, atol=1e-12)
    g = jax.grad(lambda a: spatial.matrix_to_zyz(spatial.rotz(a)).sum())(0.7)
    assert np.isfinite(g)


def test_zyz_rate_matrix_matches_finite_differences(rng):
    ang = np.array([0.4, 1.1, -0.6])
    rate = rng.normal(size=3)
    h = 1e-6
    Rp = spatial.zyz_to_matrix(ang + h * rate)
    Rm = spatial.zyz_to_matrix(ang - h * rate)
    W = (Rp - Rm) / (2 * h) @ np.asarray(spatial.zyz_to_matrix(ang)).T
    omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
    np.testing.assert_allclose(spatial.zyz_rate_matrix(ang) @ rate, omega, atol=1e-8)


def test_xyz_rate_matrix_matches_finite_differences(rng):
    ang = np.array([0.3, -0.5, 0.8])
    rate = rng.normal(size=3)
    h = 1e-6
    Rp = spatial.xyz_to_matrix(ang + h * rate)
    Rm = spatial.xyz_to_matrix(ang - h * rate)
    W = (Rp - Rm) / (2 * h) @ np.asarray(spatial.xyz_to_matrix(ang)).T
    omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
    np.testing.assert_allclose(spatial.xyz_rate_matrix(ang) @ rate, omega, atol=1e-8)


def test_damped_pinv_is_exact_far_from_singularity_and_bounded_at_it(rng):
    J = rng.normal(size=(5, 7))
    np.testing.assert_allclose(spatial.damped_pinv(J), np.linalg.pinv(J), atol=1e-10)
    Js = J.copy()
    Js[4] = Js[3]  # rank 4
    P = np.asarray(spatial.damped_pinv(Js))
    assert np.all(np.isfinite(P))
    assert np.linalg.norm(P, 2) < 1e3
    g = jax.grad(lambda M: spatial.damped_pinv(M).sum())(jnp.asarray(Js))
    assert np.all(np.isfinite(g))


def test_invert_transform(rng):
    T = spatial.homogeneous(spatial.zyz_to_matrix(rng.normal(size=3)), rng.normal(size=3))
    np.testing.assert_allclose(spatial.invert_transform(T) @ T, np.eye(4), atol=1e-14)
