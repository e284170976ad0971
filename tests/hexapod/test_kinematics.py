import jax
import jax.numpy as jnp
import numpy as np

from diffcell.hexapod import kinematics as kin
from diffcell.hexapod.cases import FINAL_POSE
from diffcell.hexapod.geometry import INITIAL_POSE, geometry


def _design(name="sg4"):
    g = geometry(name)
    return g.build(jnp.asarray(g.x0))


def test_analytic_jacobian_matches_finite_differences():
    A, B = _design("oa12")
    x = jnp.asarray(FINAL_POSE)
    JA = np.asarray(kin.analytic_jacobian(A, B, x))
    h = 1e-6
    num = np.stack([(kin.leg_lengths(A, B, x + h * e) - kin.leg_lengths(A, B, x - h * e)) / (2 * h)
                    for e in np.eye(6)], axis=1)
    np.testing.assert_allclose(JA, num, atol=1e-8)


def test_geometric_jacobian_maps_twists_to_leg_rates(rng):
    A, B = _design("msp6")
    x = jnp.asarray(FINAL_POSE)
    v, w = rng.normal(size=3), rng.normal(size=3)
    # Move the platform rigidly by the twist for a small time and difference the leg lengths.
    h = 1e-6
    from diffcell.spatial import skew, xyz_to_matrix

    R = np.asarray(xyz_to_matrix(x[3:]))
    def lengths_after(dt):
        Rt = (np.eye(3) + dt * np.asarray(skew(w)) + 0.5 * dt**2 * np.asarray(skew(w)) @ np.asarray(skew(w))) @ R
        b = np.asarray(x[:3]) + dt * v + np.asarray(B) @ Rt.T
        return np.linalg.norm(b - np.asarray(A), axis=1)
    rate = (lengths_after(h) - lengths_after(-h)) / (2 * h)
    np.testing.assert_allclose(np.asarray(kin.jacobian(A, B, x)) @ np.concatenate([v, w]), rate, atol=1e-7)


def test_statics_residual_is_zero_and_weight_gives_positive_forces(rng):
    A, B = _design("sg4")
    x = jnp.asarray(FINAL_POSE)
    f, m = rng.normal(size=3) * 100, rng.normal(size=3) * 10
    tau = np.asarray(kin.statics(A, B, x, jnp.concatenate([f, m])))
    u = np.asarray(kin.leg_directions(A, B, x))
    rb = np.asarray(kin.platform_joints(B, x)) - np.asarray(x[:3])
    np.testing.assert_allclose((tau[:, None] * u).sum(0) + f, 0, atol=1e-9)
    np.testing.assert_allclose(np.cross(rb, tau[:, None] * u).sum(0) + m, 0, atol=1e-9)
    weight = kin.statics(A, B, jnp.asarray(INITIAL_POSE), jnp.array([0, 0, -500.0, 0, 0, 0]))
    assert np.all(np.asarray(weight) > 0)
    np.testing.assert_allclose(weight, 500.0 / 6 / np.asarray(u[:, 2]).mean(), rtol=0.05)


def test_inverse_condition_number_detects_singularity():
    A, B = _design("sg4")
    assert 0 < float(kin.inverse_condition_number(A, B, jnp.asarray(INITIAL_POSE))) <= 1
    # Base and top joints on the same circle at the same angles, platform rotated 90 deg about z
    # would be a classic singularity; simplest: all top joints collapsed to one point.
    B_point = jnp.zeros_like(B).at[:, 2].set(B[0, 2])
    assert float(kin.inverse_condition_number(A, B_point, jnp.asarray(INITIAL_POSE))) < 1e-8


def test_batched_leg_lengths_equal_one_by_one(rng):
    g = geometry("sg8")
    P = rng.uniform(g.lower, g.upper, size=(5, g.dim))
    A, B = jax.vmap(g.build)(jnp.asarray(P))
    L = jax.jit(jax.vmap(kin.leg_lengths, in_axes=(0, 0, None)))(A, B, jnp.asarray(FINAL_POSE))
    for i in range(5):
        np.testing.assert_allclose(L[i], kin.leg_lengths(A[i], B[i], jnp.asarray(FINAL_POSE)), atol=1e-14)
