"""Inverse dynamics against independent truths: statics, Newton-Euler of the platform alone,
the power balance, and finite differences of an independently written potential energy."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.hexapod import dynamics as dyn
from diffcell.hexapod.bodies import NO_PAYLOAD, WORKOBJECT, hexapod_bodies, leg_home_frames
from diffcell.hexapod.cases import FINAL_POSE, case_study
from diffcell.hexapod.geometry import INITIAL_POSE, geometry
from diffcell.hexapod.kinematics import analytic_jacobian, leg_lengths, statics
from diffcell.spatial import xyz_rate_matrix, xyz_to_matrix


def _design(name="sg4"):
    g = geometry(name)
    return g.build(jnp.asarray(g.x0))


def _massless_legs(bodies):
    z = jnp.zeros_like(bodies.chassis_mass)
    return dataclasses.replace(bodies, chassis_mass=z, shaft_mass=z,
                               chassis_inertia=jnp.zeros(3), shaft_inertia=jnp.zeros(3))


def test_at_rest_with_massless_legs_equals_statics_of_the_weight():
    A, B = _design("oa12")
    bodies = _massless_legs(hexapod_bodies(A, B, WORKOBJECT))
    x = jnp.asarray(FINAL_POSE)
    R0 = leg_home_frames(A, B, jnp.asarray(INITIAL_POSE))
    tau = dyn.inverse_dynamics_at(A, B, bodies, R0, x, jnp.zeros(6), jnp.zeros(6))
    R = xyz_to_matrix(x[3:])
    f = jnp.array([0, 0, -9.81 * float(bodies.platform_mass)])
    m = jnp.cross(R @ bodies.platform_com, f)
    np.testing.assert_allclose(tau, statics(A, B, x, jnp.concatenate([f, m])), atol=1e-9)


def test_massless_legs_dynamics_equal_newton_euler_of_the_platform(rng):
    A, B = _design("sg4")
    bodies = _massless_legs(hexapod_bodies(A, B, WORKOBJECT))
    R0 = leg_home_frames(A, B, jnp.asarray(INITIAL_POSE))
    x = jnp.asarray(FINAL_POSE)
    xd = jnp.asarray(rng.normal(size=6) * 0.3)
    xdd = jnp.asarray(rng.normal(size=6))
    tau = dyn.inverse_dynamics_at(A, B, bodies, R0, x, xd, xdd)
    # Newton-Euler about the platform's centre of mass, written independently.
    R = np.asarray(xyz_to_matrix(x[3:]))
    T = np.asarray(xyz_rate_matrix(x[3:]))
    Tdot = np.asarray(jax.jvp(xyz_rate_matrix, (x[3:],), (xd[3:],))[1])
    w = T @ np.asarray(xd[3:])
    alpha = T @ np.asarray(xdd[3:]) + Tdot @ np.asarray(xd[3:])
    c = R @ np.asarray(bodies.platform_com)
    a_com = np.asarray(xdd[:3]) + np.cross(alpha, c) + np.cross(w, np.cross(w, c))
    m = float(bodies.platform_mass)
    I = R @ np.asarray(bodies.platform_inertia) @ R.T
    F = m * a_com - m * np.array([0, 0, -9.81])  # force the legs must supply
    M_com = I @ alpha + np.cross(w, I @ w)
    M_origin = M_com + np.cross(c, F)
    # The legs supply [F, M_origin] = -(external wrench that statics balances).
    np.testing.assert_allclose(tau, statics(A, B, x, -jnp.concatenate([jnp.asarray(F), jnp.asarray(M_origin)])),
                               rtol=1e-9, atol=1e-8)


# sg4's x0 and a 2 % larger design along case II (moving, holding, then the 500 N thrust): the
# batched inverse dynamics is compiled once here and shared by the two tests below.
_SG4 = geometry("sg4")
CASE_II = case_study("II", dt=0.1)


def _sg4_forces(p):
    A, B = _SG4.build(p)
    return dyn.inverse_dynamics(A, B, hexapod_bodies(A, B), CASE_II)


_batched_sg4_forces = jax.jit(jax.vmap(_sg4_forces))


@pytest.fixture(scope="module")
def sg4_forces():
    P = jnp.stack([jnp.asarray(_SG4.x0), jnp.asarray(_SG4.x0) * 1.02])
    return P, _batched_sg4_forces(P)


def test_power_balance_along_case_II(sg4_forces):
    A, B = _design("sg4")
    bodies = hexapod_bodies(A, B, WORKOBJECT)
    case = CASE_II  # the balance holds sample by sample: dt=0.1 checks it at 81 states
    tau = sg4_forces[1][0]  # x0's leg forces (hexapod_bodies' default payload is WORKOBJECT)
    R0 = leg_home_frames(A, B, jnp.asarray(INITIAL_POSE))

    @jax.jit  # one small compile instead of op-by-op dispatch of the vmapped energies
    def reference(case):
        ldot = jax.vmap(lambda x, xd: analytic_jacobian(A, B, x) @ xd)(case.pose, case.velocity)
        dE = jax.vmap(lambda x, xd, xdd: dyn.mechanical_power(A, B, bodies, R0, x, xd, xdd))(
            case.pose, case.velocity, case.acceleration)
        # External power: force . velocity of its point of application.
        point_vel = jax.vmap(lambda x, xd: jax.jvp(lambda y: y[:3] + xyz_to_matrix(y[3:]) @ case.force_point,
                                                   (x,), (xd,))[1])(case.pose, case.velocity)
        return ldot, dE, jnp.sum(case.force * point_vel, axis=-1)

    ldot, dE, p_ext = reference(case)
    power_legs = jnp.sum(tau * ldot, axis=-1)
    scale = float(jnp.max(jnp.abs(dE)))
    assert scale > 1.0  # the platform really moves
    np.testing.assert_allclose(power_legs, dE - p_ext, atol=1e-9 * scale)


def _potential_energy_numpy(A, B, x, bodies):
    """Potential energy written again in numpy from the SPEC's body description."""
    A, B, x = (np.asarray(v) for v in (A, B, x))
    cphi, sphi = np.cos(x[3]), np.sin(x[3])
    cth, sth = np.cos(x[4]), np.sin(x[4])
    cps, sps = np.cos(x[5]), np.sin(x[5])
    Rx = np.array([[1, 0, 0], [0, cphi, -sphi], [0, sphi, cphi]])
    Ry = np.array([[cth, 0, sth], [0, 1, 0], [-sth, 0, cth]])
    Rz = np.array([[cps, -sps, 0], [sps, cps, 0], [0, 0, 1]])
    R = Rx @ Ry @ Rz
    b = x[:3] + B @ R.T
    u = (b - A) / np.linalg.norm(b - A, axis=1, keepdims=True)
    z_platform = x[2] + (R @ np.asarray(bodies.platform_com))[2]
    z_chassis = (A + 0.20 * u)[:, 2]
    z_shaft = (b - 0.175 * u)[:, 2]
    return 9.81 * (float(bodies.platform_mass) * z_platform + float(bodies.chassis_mass) * z_chassis.sum()
                   + float(bodies.shaft_mass) * z_shaft.sum())


@pytest.mark.parametrize("name", ["sg4", "gd26", "msp6"])
def test_static_leg_forces_with_leg_weights_match_finite_differences_of_potential(name):
    A, B = _design(name)
    bodies = hexapod_bodies(A, B, WORKOBJECT)
    x = np.asarray(FINAL_POSE)
    R0 = leg_home_frames(A, B, jnp.asarray(INITIAL_POSE))
    tau = dyn.inverse_dynamics_at(A, B, bodies, R0, jnp.asarray(x), jnp.zeros(6), jnp.zeros(6))
    h = 1e-6
    grad_V = np.array([(_potential_energy_numpy(A, B, x + h * e, bodies) -
                        _potential_energy_numpy(A, B, x - h * e, bodies)) / (2 * h) for e in np.eye(6)])
    expected = np.linalg.solve(np.asarray(analytic_jacobian(A, B, jnp.asarray(x))).T, grad_V)
    np.testing.assert_allclose(tau, expected, rtol=1e-6, atol=1e-6)
    # Leg weights matter: they add to the massless-leg forces.
    tau_massless = dyn.inverse_dynamics_at(A, B, _massless_legs(bodies), R0, jnp.asarray(x),
                                           jnp.zeros(6), jnp.zeros(6))
    assert np.max(np.abs(np.asarray(tau) - np.asarray(tau_massless))) > 0.5


def test_inverse_dynamics_is_batched_jittable_and_differentiable(sg4_forces):
    P, batched = sg4_forces
    mean_norm = lambda tau: jnp.mean(jnp.linalg.norm(tau, axis=-1))

    def cost(p):
        tau = _sg4_forces(p)
        return mean_norm(tau), tau

    # One program for the unbatched forces and the gradient (the forces are its auxiliary output).
    (value, single), grad = jax.jit(jax.value_and_grad(cost, has_aux=True))(P[1])
    np.testing.assert_allclose(batched[1], single, atol=1e-10)
    np.testing.assert_allclose(value, mean_norm(batched[1]), rtol=1e-12)
    assert np.all(np.isfinite(np.asarray(grad)))
    h = 1e-6
    e = jnp.zeros(4).at[2].set(h)
    plus, minus = _batched_sg4_forces(jnp.stack([P[1] + e, P[1] - e]))  # the batched program again
    np.testing.assert_allclose(grad[2], (float(mean_norm(plus)) - float(mean_norm(minus))) / (2 * h), rtol=1e-5)


def test_case_data():
    c1, c2 = case_study("I"), case_study("II")
    assert c1.t.shape == (501,) and c2.t.shape == (801,)
    np.testing.assert_allclose(c1.pose[0], INITIAL_POSE)
    np.testing.assert_allclose(c1.pose[-1], FINAL_POSE)
    np.testing.assert_allclose(np.asarray(c1.velocity)[[0, -1]], 0, atol=1e-15)
    # Rates are derivatives of the samples.
    np.testing.assert_allclose(np.gradient(np.asarray(c1.pose), 0.01, axis=0)[1:-1],
                               np.asarray(c1.velocity)[1:-1], atol=2e-5)
    f = np.asarray(c2.force)
    assert np.all(f[np.asarray(c2.manufacturing)] == [500, 0, 0])
    assert np.isclose(np.asarray(c2.manufacturing).sum() * 0.01, 2.0)
    assert np.all(f[~np.asarray(c2.manufacturing)] == 0)
    with pytest.raises(ValueError, match="unknown case"):
        case_study("III")


# Kane against Lagrange along a case study: tests/hexapod/test_newton_euler.py::test_kane_and_lagrange_agree
# (moved there to share the compiled routes with its Newton-Euler comparison).
