import jax
import numpy as np

from diffcell.calibration import compensate_payload, identify_payload, payload_estimates_vs_count, payload_wrench
from diffcell.spatial import zyz_to_matrix


_zyz_to_matrix = jax.jit(jax.vmap(zyz_to_matrix))


def _readings(rng, n, mass, cog, noise_f=0.0, noise_m=0.0):
    # n random orientations in one call (the same draws as n calls of rng.uniform(-pi, pi, 3))
    R = np.asarray(_zyz_to_matrix(rng.uniform(-np.pi, np.pi, (n, 3))))
    # Independent forward model: weight in base frame rotated into the sensor, moment r x f.
    g_base = np.array([0, 0, -9.81 * mass])
    f = np.einsum("nji,j->ni", R, g_base)
    m = np.cross(cog, f)
    w = np.concatenate([f + rng.normal(0, noise_f, f.shape), m + rng.normal(0, noise_m, m.shape)], axis=1)
    return R, w


def test_exact_readings_give_exact_payload(rng):
    mass, cog = 7.3, np.array([0.012, -0.03, 0.11])
    R, w = _readings(rng, 6, mass, cog)
    est = identify_payload(R, w)
    assert abs(est.mass - mass) < 1e-10
    np.testing.assert_allclose(est.center_of_gravity, cog, atol=1e-10)
    assert est.residual_rms < 1e-10


def test_noisy_readings_recover_payload_and_improve_with_count(rng):
    mass, cog = 7.3, np.array([0.012, -0.03, 0.11])
    R, w = _readings(rng, 57, mass, cog, noise_f=0.5, noise_m=0.03)  # the source used 57 poses
    # jitted once for the 21 data sets (eagerly, every call re-runs the vmap and the dispatches)
    estimates = jax.jit(lambda R, w: payload_estimates_vs_count(R, w, [4, 57]))
    ests = estimates(R, w)
    assert abs(ests[-1].mass - mass) < 0.1
    np.testing.assert_allclose(ests[-1].center_of_gravity, cog, atol=5e-3)
    errs = []
    for seed in range(20):  # on average more poses give a better estimate
        r2 = np.random.default_rng(seed)
        R2, w2 = _readings(r2, 57, mass, cog, noise_f=0.5, noise_m=0.03)
        few, many = estimates(R2, w2)
        errs.append((abs(few.mass - mass), abs(many.mass - mass)))
    errs = np.array(errs)
    assert errs[:, 1].mean() < errs[:, 0].mean()


def test_compensation_removes_the_weight(rng):
    mass, cog = 4.0, np.array([0.0, 0.02, 0.08])
    R, w = _readings(rng, 5, mass, cog)
    est = identify_payload(R, w)
    contact = np.array([1.0, -2.0, 30.0, 0.1, 0.2, -0.3])
    reading = w[0] + contact
    np.testing.assert_allclose(compensate_payload(R[0], reading, est), contact, atol=1e-9)
    np.testing.assert_allclose(payload_wrench(R[0], mass, cog), w[0], atol=1e-12)


def test_identification_is_jittable(rng):
    R, w = _readings(rng, 8, 2.0, np.array([0.01, 0.0, 0.05]))
    est = jax.jit(identify_payload)(R, w)
    assert abs(est.mass - 2.0) < 1e-9
