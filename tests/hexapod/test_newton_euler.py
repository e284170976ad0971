"""The closed-form Newton–Euler route against the two autodiff routes, and its element-wise
linear algebra against numpy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.hexapod import dynamics as dyn
from diffcell.hexapod import newton_euler as ne
from diffcell.hexapod.bodies import WORKOBJECT, hexapod_bodies, leg_home_frames
from diffcell.hexapod.cases import case_study, compress_case
from diffcell.hexapod.design import evaluate
from diffcell.hexapod.geometry import INITIAL_POSE, geometry
from diffcell.hexapod.kinematics import inverse_condition_number, leg_lengths


@pytest.mark.parametrize("name", ["sg4", "gd26u"])
def test_newton_euler_equals_kane_and_lagrange_at_random_states(name, rng):
    g = geometry(name)
    A, B = g.build(jnp.asarray(rng.uniform(g.lower, g.upper)))
    bodies = hexapod_bodies(A, B, WORKOBJECT)
    R0 = leg_home_frames(A, B, jnp.asarray(INITIAL_POSE))
    case = case_study("II", dt=0.1)
    pose = case.pose[::3]
    n = pose.shape[0]
    # Fast, arbitrary motions and forces, not just the gentle case-study profile.
    xd = jnp.asarray(rng.normal(size=(n, 6)) * 0.5)
    xdd = jnp.asarray(rng.normal(size=(n, 6)) * 2.0)
    f = jnp.asarray(rng.normal(size=(n, 3)) * 300.0)
    tau, lengths = ne.leg_forces_and_lengths(A, B, bodies, R0, ne.platform_motion(pose, xd, xdd),
                                             f, case.force_point)
    # The Lagrangian route is the reference but slow to compile: one family checks against it.
    for method in ("kane", "lagrange") if name == "sg4" else ("kane",):
        ref = jax.jit(jax.vmap(lambda x, v, a, F: dyn.inverse_dynamics_at(A, B, bodies, R0, x, v, a, F, case.force_point,
                                                                  method=method)))(pose, xd, xdd, f)
        np.testing.assert_allclose(tau, ref, rtol=1e-9, atol=1e-8 * float(jnp.max(jnp.abs(ref))))
    np.testing.assert_allclose(lengths, jax.vmap(lambda x: leg_lengths(A, B, x))(pose), rtol=1e-13)
    one = dyn.inverse_dynamics_at(A, B, bodies, R0, pose[3], xd[3], xdd[3], f[3], case.force_point,
                                  method="newton_euler")
    np.testing.assert_allclose(one, tau[3], rtol=1e-12)


def test_householder_solve_and_jacobi_singular_values_match_numpy(rng):
    M = rng.normal(size=(50, 6, 6))
    b = rng.normal(size=(50, 6))
    rows = [[jnp.asarray(M[:, r, c]) for c in range(6)] for r in range(6)]
    x = jnp.stack(ne.solve_householder(rows, [jnp.asarray(b[:, r]) for r in range(6)]), -1)
    np.testing.assert_allclose(x, np.linalg.solve(M, b[..., None])[..., 0], rtol=1e-9, atol=1e-9)
    rolled = jnp.stack(ne.solve_householder(rows, [jnp.asarray(b[:, r]) for r in range(6)], unroll=False), -1)
    np.testing.assert_allclose(rolled, np.linalg.solve(M, b[..., None])[..., 0], rtol=1e-9, atol=1e-9)
    s = np.sort(np.stack(ne.singular_values_jacobi(rows), -1), -1)[:, ::-1]
    np.testing.assert_allclose(s, np.linalg.svd(M, compute_uv=False), rtol=1e-10)
    # A singular system gives non-finite values (flagged by the evaluator), never a silent number.
    M[:, :, 0] = M[:, :, 1]
    rows = [[jnp.asarray(M[:, r, c]) for c in range(6)] for r in range(6)]
    x = jnp.stack(ne.solve_householder(rows, [jnp.asarray(b[:, r]) for r in range(6)]), -1)
    assert np.all(~np.isfinite(np.asarray(x)).all(-1) | (np.abs(np.asarray(x)).max(-1) > 1e10))


def test_householder_solve_derivatives_in_both_modes_match_a_dense_solve(rng):
    """The unrolled solve is differentiated implicitly (custom_linear_solve): its forward- and
    reverse-mode derivatives in the matrix and the right-hand side are those of LAPACK's solve."""
    M = rng.normal(size=(6, 6)) + 3.0 * np.eye(6)
    b = rng.normal(size=6)

    def ours(m, v):
        return jnp.stack(ne.solve_householder([[m[r, c] for c in range(6)] for r in range(6)],
                                              [v[r] for r in range(6)]))

    def dense(m, v):
        return jnp.linalg.solve(m, v)

    args = (jnp.asarray(M), jnp.asarray(b))
    for transform in (jax.jacfwd, jax.jacrev):
        for got, ref in zip(transform(ours, argnums=(0, 1))(*args), transform(dense, argnums=(0, 1))(*args)):
            np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)


def test_elementwise_conditioning_matches_svd(rng):
    g = geometry("oa12")
    A, B = g.build(jnp.asarray(rng.uniform(g.lower, g.upper)))
    poses = case_study("traj2", dt=0.1).pose[::5]
    np.testing.assert_allclose(ne.inverse_condition_numbers(A, B, poses),
                               jax.vmap(lambda x: inverse_condition_number(A, B, x))(poses), rtol=1e-9)


def test_compressed_case_and_every_route_give_the_same_evaluation(rng):
    case = case_study("II", dt=0.05)  # hold phases of 19 and 40 identical samples
    small = compress_case(case)
    assert small.t.shape[0] < 0.65 * case.t.shape[0]
    np.testing.assert_allclose(float(small.samples), case.t.shape[0])
    g = geometry("sg4")
    p = jnp.asarray(rng.uniform(g.lower, g.upper))
    full = jax.jit(lambda q: evaluate(g, q, case, n_slices=16, compress=False, method="kane", time_chunk=32))(p)
    for kw in ({}, {"time_chunk": 40, "slice_batch": 5}):
        ev = jax.jit(lambda q: evaluate(g, q, case, n_slices=16, **kw))(p)
        for field in ("F", "W1", "V_W", "max_force_positioning", "max_force_manufacturing",
                      "min_leg_margin", "min_inverse_condition"):
            np.testing.assert_allclose(getattr(ev, field), getattr(full, field), rtol=1e-9, err_msg=f"{kw} {field}")
        assert bool(ev.feasible) == bool(full.feasible)
    # A traced case cannot be compressed: evaluated as it is, same numbers.
    traced = jax.jit(lambda c: evaluate(g, p, c, n_slices=16).F)(case)
    np.testing.assert_allclose(traced, full.F, rtol=1e-9)
