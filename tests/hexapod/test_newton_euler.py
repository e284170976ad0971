"""The closed-form Newton–Euler route against the two autodiff routes (and those two against each
other), and its element-wise linear algebra against numpy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.hexapod import dynamics as dyn
from diffcell.hexapod import newton_euler as ne
from diffcell.hexapod.bodies import WORKOBJECT, hexapod_bodies, leg_home_frames
from diffcell.hexapod.cases import Case, case_study
from diffcell.hexapod.geometry import INITIAL_POSE, geometry
from diffcell.hexapod.kinematics import inverse_condition_number, leg_lengths


@jax.jit
def _kane_and_lagrange(A, B, bodies, case):
    """Leg forces of the two autodiff routes along ``case`` (``inverse_dynamics``, leg home frames
    at the initial pose): one program (the Lagrangian route is slow to compile), shared by every
    design and every case of 27 samples (:func:`_every_third`), since they enter as arguments."""
    return [dyn.inverse_dynamics(A, B, bodies, case, method=m) for m in ("kane", "lagrange")]


def _every_third(case, **states):
    """Every third sample of a case study at dt=0.1 (27 samples), ``states`` replacing its pose
    rates or forces; nameless, so that every such case is the same jit cache key."""
    take = lambda x: x[::3]
    fields = dict(t=take(case.t), pose=take(case.pose), velocity=take(case.velocity),
                  acceleration=take(case.acceleration), force=take(case.force),
                  positioning=take(case.positioning), manufacturing=take(case.manufacturing))
    return Case(**{**fields, **states}, force_point=case.force_point)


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
    for ref in _kane_and_lagrange(A, B, bodies, _every_third(case, velocity=xd, acceleration=xdd, force=f)):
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
    # all four derivatives in one compiled program (eager, the unrolled solve's derivatives
    # dispatch op by op)
    jacobians = jax.jit(lambda *a: [[t(f, argnums=(0, 1))(*a) for f in (ours, dense)] for t in (jax.jacfwd, jax.jacrev)])
    for (got, ref) in jacobians(*args):  # forward mode, then reverse mode
        for g_, r_ in zip(got, ref):
            np.testing.assert_allclose(g_, r_, rtol=1e-10, atol=1e-12)


def test_elementwise_conditioning_matches_svd(rng):
    g = geometry("oa12")
    A, B = g.build(jnp.asarray(rng.uniform(g.lower, g.upper)))
    poses = case_study("traj2", dt=0.1).pose[::5]
    np.testing.assert_allclose(ne.inverse_condition_numbers(A, B, poses),
                               jax.vmap(lambda x: inverse_condition_number(A, B, x))(poses), rtol=1e-9)


# The compressed case and the Kane route of evaluate against its default Newton-Euler route:
# tests/hexapod/test_design.py::test_compressed_case_and_every_route_give_the_same_evaluation (moved
# there: its Newton-Euler evaluation is that file's compiled cost).


@pytest.mark.parametrize("name", ["gd26u"])
def test_kane_and_lagrange_agree(name):
    """Along a case study (moved here from test_dynamics.py: it shares the compiled routes of
    the random-state test above)."""
    g = geometry(name)
    A, B = g.build(jnp.asarray(g.x0))
    bodies = hexapod_bodies(A, B, WORKOBJECT)
    # every third sample: the move, the hold and the -y force (t = 6.0, 6.3, .., 7.8 s)
    case = _every_third(case_study("robust", dt=0.1))
    assert np.any(np.asarray(case.force)[:, 1] < 0) and np.ptp(np.asarray(case.pose)[:, 2]) > 0.1
    kane, lagrange = _kane_and_lagrange(A, B, bodies, case)
    np.testing.assert_allclose(kane, lagrange, rtol=1e-10, atol=1e-8)
    with pytest.raises(ValueError, match="unknown inverse-dynamics method"):
        dyn.inverse_dynamics(A, B, bodies, case, method="euler")
