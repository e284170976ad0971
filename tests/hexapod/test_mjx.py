"""MuJoCo / MJX hexapod models (diffcell.mjcf.hexapod) against independent truths: the mass
properties of bodies.py, per-design compiles, a hand-written static balance of the legs and
platform, MuJoCo's own generalised-force balance, the analytic inverse dynamics along the case
studies, and MuJoCo's CPU engine.

One batched simulation (six designs of all five families, case II's 801 samples) is shared by
the tests that need forward dynamics, so that its one jit compile is paid once.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from diffcell.hexapod.bodies import WORKOBJECT, hexapod_bodies, leg_home_frames, leg_rotation
from diffcell.hexapod.cases import FINAL_POSE, FINAL_POSE_2, case_study
from diffcell.hexapod.dynamics import inverse_dynamics
from diffcell.hexapod.geometry import FAMILIES, INITIAL_POSE, geometry
from diffcell.hexapod.kinematics import leg_lengths, statics
from diffcell.mjcf import hexapod as hx

G = np.array([0.0, 0.0, -9.81])
FIVE = ("sg4", "sg8", "oa12", "gd26", "msp6")
assert set(FIVE) <= set(FAMILIES)


def _params(name, frac):
    """A design of family ``name`` at fraction ``frac`` of its (design-dependent) bounds."""
    g = geometry(name)
    p = g.lower + frac * (g.upper - g.lower)
    lo, hi = (np.asarray(b) for b in g.bounds(jnp.asarray(p)))
    return lo + frac * (hi - lo)


def _joints(name, frac=None):
    g = geometry(name)
    p = g.x0 if frac is None else _params(name, frac)
    A, B = g.build(jnp.asarray(p))
    return np.asarray(A), np.asarray(B)


def _rot(angles):
    c, s = np.cos(angles), np.sin(angles)
    Rx = np.array([[1, 0, 0], [0, c[0], -s[0]], [0, s[0], c[0]]])
    Ry = np.array([[c[1], 0, s[1]], [0, 1, 0], [-s[1], 0, c[1]]])
    Rz = np.array([[c[2], -s[2], 0], [s[2], c[2], 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


def _pose_of(pos, quat):
    """Pose (6,) [m, XYZ Euler rad] of a MuJoCo position and quaternion."""
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat))
    R = R.reshape(3, 3)
    return np.array([*pos, np.arctan2(-R[1, 2], R[2, 2]), np.arcsin(R[0, 2]), np.arctan2(-R[0, 1], R[0, 0])])


def _hand_statics(A, B, bodies, pose, force=None, point=None, home=INITIAL_POSE):
    """Leg forces (6,) holding ``pose`` at rest, by hand, numpy only.

    Unknowns: the forces F_i (3) the platform exerts on each shaft at b_i. Each leg (chassis +
    shaft) turns freely about the two hinge axes of its universal joint at a_i (x1 = the
    horizontal axis normal to the home leg direction, y2 normal to x1 and the leg), so the
    moments about a_i of F_i and of the leg weights vanish along x1 and y2 (12 equations); the
    platform balances -sum F_i against its and the payload's weights and the external force
    (6 equations). The actuator then balances the shaft along the leg:
    tau_i = -u_i . (F_i + m_shaft g).
    """
    A, B, pose, home = (np.asarray(x, float) for x in (A, B, pose, home))
    R, p = _rot(pose[3:]), pose[:3]
    b = p + B @ R.T
    bh = home[:3] + B @ _rot(home[3:]).T
    mc, ms = float(bodies.chassis_mass), float(bodies.shaft_mass)
    cc, cs = float(bodies.chassis_com), float(bodies.shaft_com)
    M, rhs, U = np.zeros((18, 18)), np.zeros(18), []
    for i in range(6):
        r = b[i] - A[i]
        u = r / np.linalg.norm(r)
        U.append(u)
        uh = (bh[i] - A[i]) / np.linalg.norm(bh[i] - A[i])
        x1 = np.cross([0.0, 0.0, 1.0], uh)
        x1 /= np.linalg.norm(x1)
        y2 = np.cross(u, x1)
        y2 /= np.linalg.norm(y2)
        weights = np.cross(cc * u, mc * G) + np.cross(r - cs * u, ms * G)
        for k, axis in enumerate((x1, y2)):
            M[2 * i + k, 3 * i:3 * i + 3] = np.cross(axis, r)  # axis . (r x F) = (axis x r) . F
            rhs[2 * i + k] = -axis @ weights
        rb = b[i] - p
        M[12:15, 3 * i:3 * i + 3] = np.eye(3)
        M[15:18, 3 * i:3 * i + 3] = np.array([[0, -rb[2], rb[1]], [rb[2], 0, -rb[0]], [-rb[1], rb[0], 0]])
    mw = float(bodies.payload_mass)
    rhs[12:15] = (float(bodies.top_mass) + mw) * G
    rhs[15:18] = np.cross(R @ np.asarray(bodies.payload_com), mw * G)
    if force is not None:
        rhs[12:15] += force
        rhs[15:18] += np.cross(R @ np.asarray(point), force)
    F = np.linalg.solve(M, rhs).reshape(6, 3)
    return np.array([-U[i] @ (F[i] + ms * G) for i in range(6)])


def _mujoco_statics(m, qpos, force=None, point_world=None):
    """Leg forces (6,) and connect forces (18,) from MuJoCo's generalised balance at rest:
    ``qfrc_bias - qfrc_applied = S tau + J_connect^T lambda`` (24 equations, 24 unknowns)."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    rhs = d.qfrc_bias.copy()
    if force is not None:
        applied = np.zeros(m.nv)
        mujoco.mj_applyFT(m, d, force, np.zeros(3), point_world, hx.PLATFORM_BODY, applied)
        rhs -= applied
    S = np.zeros((m.nv, 6))
    S[hx.SLIDE_DOFS, np.arange(6)] = 1.0
    J = d.efc_J.reshape(d.nefc, m.nv)[:18]  # the connect rows (drives are inactive)
    return np.linalg.solve(np.concatenate([S, J.T], axis=1), rhs)[:6]


# --------------------------------------------------------------------------- compile-level

def test_mjcf_compiles_for_every_family_with_the_masses_of_bodies_py():
    for name in FIVE:
        A, B = _joints(name)
        bodies = hexapod_bodies(jnp.asarray(A), jnp.asarray(B), WORKOBJECT)
        m = hx.hexapod_model(A, B, bodies)
        assert (m.nq, m.nv, m.nbody, m.neq, m.nu) == (hx.NQ, hx.NV, 15, 12, 6)
        assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        np.testing.assert_allclose(m.opt.gravity, G)
        assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)
        assert np.all(m.geom_type[1:13] == int(mujoco.mjtGeom.mjGEOM_CAPSULE))
        chassis, shaft = 1 + 2 * np.arange(6), 2 + 2 * np.arange(6)
        np.testing.assert_allclose(m.body_mass[chassis], float(bodies.chassis_mass), rtol=1e-14)
        np.testing.assert_allclose(m.body_mass[shaft], float(bodies.shaft_mass), rtol=1e-14)
        np.testing.assert_allclose(m.body_inertia[chassis], np.tile(bodies.chassis_inertia, (6, 1)), rtol=1e-14)
        np.testing.assert_allclose(m.body_inertia[shaft], np.tile(bodies.shaft_inertia, (6, 1)), rtol=1e-14)
        np.testing.assert_allclose(m.body_ipos[chassis, 2], float(bodies.chassis_com), rtol=1e-14)
        np.testing.assert_allclose(m.body_ipos[shaft, 2], -float(bodies.shaft_com), rtol=1e-14)
        # Platform + welded work-object = bodies.platform_* (mass, centre of mass, inertia).
        P = hx.PLATFORM_BODY
        np.testing.assert_allclose(m.body_subtreemass[P], float(bodies.platform_mass), rtol=1e-14)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(d.subtree_com[P] - d.xpos[P], np.asarray(bodies.platform_com), atol=1e-14)
        I = np.zeros((3, 3))
        for body in (P, P + 1):
            Rb = d.ximat[body].reshape(3, 3)
            r = d.xipos[body] - d.subtree_com[P]
            I += Rb @ np.diag(m.body_inertia[body]) @ Rb.T + m.body_mass[body] * (r @ r * np.eye(3) - np.outer(r, r))
        np.testing.assert_allclose(I, np.asarray(bodies.platform_inertia), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(m.geom_size[hx.TOP_GEOM], 0.5 * np.asarray(bodies.top_size), rtol=1e-14)
        np.testing.assert_allclose(m.geom_size[hx.BASE_GEOM], 0.5 * np.asarray(bodies.base_size), rtol=1e-14)
        # The home pose is qpos0: the chain is closed there.
        assert hx.closure_error(d) < 1e-15


def test_initial_state_closes_the_chain_with_the_leg_frames_of_bodies_py(rng):
    A, B = _joints("msp6", 0.4)
    m = hx.hexapod_model(A, B)
    d = mujoco.MjData(m)
    R0 = leg_home_frames(jnp.asarray(A), jnp.asarray(B), jnp.asarray(INITIAL_POSE))
    for pose in (FINAL_POSE, FINAL_POSE_2, INITIAL_POSE + np.r_[rng.normal(size=3) * 0.02, rng.normal(size=3) * 0.1]):
        rate = rng.normal(size=6) * 0.1
        d.qpos[:] = np.asarray(hx.initial_qpos(A, B, pose))
        d.qvel[:] = np.asarray(hx.initial_qvel(A, B, pose, rate))
        mujoco.mj_forward(m, d)
        assert hx.closure_error(d) < 1e-14
        assert np.max(np.abs(d.efc_vel[:18])) < 1e-14  # the connect rows see no velocity
        b = pose[:3] + B @ _rot(pose[3:]).T
        l = np.linalg.norm(b - A, axis=1)
        u = (b - A) / l[:, None]
        for i in range(6):
            Rleg = np.asarray(leg_rotation(R0[i], jnp.asarray(u[i])))
            np.testing.assert_allclose(d.xmat[1 + 2 * i].reshape(3, 3), Rleg, atol=1e-14)
            np.testing.assert_allclose(d.xipos[1 + 2 * i], A[i] + 0.20 * u[i], atol=1e-14)
            np.testing.assert_allclose(d.xipos[2 + 2 * i], b[i] - 0.175 * u[i], atol=1e-14)
        np.testing.assert_allclose(d.qpos[hx.SLIDE_DOFS], l - np.asarray(leg_lengths(A, B, jnp.asarray(INITIAL_POSE))),
                                   atol=1e-15)
        np.testing.assert_allclose(_pose_of(d.xpos[hx.PLATFORM_BODY], d.xquat[hx.PLATFORM_BODY]), pose, atol=1e-14)


def test_static_balance_by_hand_equals_mujoco_balance_and_legs_add_weight():
    """Two independent static balances agree; massless-leg statics (J^-T of the platform
    weight wrench) differ by the legs' weight share, i.e. the legs are really in the model."""
    case = case_study("II")
    for name, pose, force in (("sg4", FINAL_POSE, None), ("oa12", FINAL_POSE_2, np.array([200.0, -300.0, 100.0]))):
        A, B = _joints(name, None if name == "sg4" else 0.8)
        bodies = hexapod_bodies(jnp.asarray(A), jnp.asarray(B), WORKOBJECT)
        m = hx.hexapod_model(A, B, bodies)
        point = np.asarray(case.force_point)
        hand = _hand_statics(A, B, bodies, pose, force, point)
        world_point = pose[:3] + _rot(pose[3:]) @ point
        mj = _mujoco_statics(m, np.asarray(hx.initial_qpos(A, B, pose)), force, world_point)
        np.testing.assert_allclose(mj, hand, rtol=1e-9, atol=1e-8)
        f = float(bodies.platform_mass) * G + (0 if force is None else force)
        mom = np.cross(_rot(pose[3:]) @ np.asarray(bodies.platform_com), float(bodies.platform_mass) * G)
        if force is not None:
            mom += np.cross(_rot(pose[3:]) @ point, force)
        massless = np.asarray(statics(jnp.asarray(A), jnp.asarray(B), jnp.asarray(pose), jnp.asarray(np.r_[f, mom])))
        legs_weight = 6 * 9.81 * float(bodies.chassis_mass + bodies.shaft_mass)
        assert 0.1 * legs_weight < np.sum(hand - massless) < legs_weight


# --------------------------------------------------------------------------- batched models

# Six designs, one per family plus the SPEC's initial hexapod twice (servo actuation).
_BATCH = [("sg4", None), ("msp6", None), ("oa12", 0.8), ("gd26", 0.7), ("sg8", 0.8), ("sg4", None)]


@pytest.fixture(scope="module")
def batch():
    A, B = zip(*(_joints(n, f) for n, f in _BATCH))
    return hx.batched_models_from_joints(jnp.asarray(np.stack(A)), jnp.asarray(np.stack(B)))


def _leaves(model):
    """{path: array} of an mjx.Model's array leaves (statistics excluded: they only tune the
    CPU solver and rendering, MJX does not read them)."""
    return {jax.tree_util.keystr(k): np.asarray(v) for k, v in jax.tree_util.tree_leaves_with_path(model)
            if not jax.tree_util.keystr(k).startswith(".stat")}


def test_batched_model_fields_equal_per_design_compiles(batch):
    batched = _leaves(batch.model)
    design = {"." + f for f in hx.DESIGN_FIELDS}
    singles = []
    for i, (name, frac) in enumerate(_BATCH):
        A, B = _joints(name, frac)
        single = _leaves(mjx.put_model(hx.hexapod_model(A, B)))
        singles.append(single)
        assert single.keys() == batched.keys()
        for key, value in single.items():
            got = batched[key][i] if key in design else batched[key]
            np.testing.assert_allclose(got, value, rtol=1e-12, atol=1e-13, err_msg=f"{name} {key}")
    # DESIGN_FIELDS are exactly the fields that differ between designs (beyond round-off).
    differ = {k for k in singles[0]
              if any(not np.allclose(s[k], singles[0][k], rtol=1e-12, atol=1e-13) for s in singles[1:])}
    assert differ == design


def test_batched_models_of_a_family_and_vmap_over_designs():
    g = geometry("gd26")
    P = np.stack([_params("gd26", f) for f in (0.1, 0.3, 0.5, 0.7, 0.9, 0.35)])
    models = hx.batched_models("gd26", P)
    assert models.size == 6
    # Any per-design MJX function maps over the batch with models.in_axes.
    qpos = jax.vmap(lambda a, b: hx.initial_qpos(a, b, jnp.asarray(FINAL_POSE)))(models.A, models.B)

    def closure(m, q):
        d = mjx.forward(m, mjx.make_data(m).replace(qpos=q))
        return hx.closure_error(d)

    err = jax.jit(jax.vmap(closure, in_axes=(models.in_axes, 0)))(models.model, qpos)
    assert np.max(np.asarray(err)) < 1e-14
    A1, B1 = g.build(jnp.asarray(P[3]))
    np.testing.assert_allclose(models.model.site_pos[3, 6:], np.asarray(B1), atol=1e-15)


# --------------------------------------------------------------------------- forward dynamics

@pytest.fixture(scope="module")
def sim(batch):
    """Case II (801 samples at 0.01 s) for designs 0 and 1; the others hold a pose. Simulated
    with ``n_samples`` = all of them: the MJX evaluator's program (its cases are padded and
    ``n_samples`` skips the padding), which the padded-tail test runs again with fewer."""
    case = case_study("II")
    T = case.t.shape[0]
    hold = lambda x: np.tile(x, (T, 1))
    point = np.asarray(case.force_point)
    held_force = np.array([200.0, -300.0, 100.0])
    poses = [case.pose, case.pose, hold(FINAL_POSE_2), hold(FINAL_POSE), hold(INITIAL_POSE), hold(FINAL_POSE)]
    rates = [case.velocity, case.velocity] + [np.zeros((T, 6))] * 4
    forces = [case.force, case.force, hold(held_force)] + [np.zeros((T, 3))] * 3
    actuation = ["prescribed"] * 5 + ["servo"]
    kwargs = dict(dt=case.dt, forces=np.stack(forces), force_point=point, trajectory_rates=np.stack(rates),
                  actuation=actuation)
    result = hx.simulate_leg_forces(batch, np.stack(poses), **kwargs, n_samples=T)
    return dict(case=case, result=jax.tree_util.tree_map(np.asarray, result), poses=poses, forces=forces,
                point=point, held_force=held_force, batch=batch, kwargs=kwargs)


def test_closure_error_at_rest_and_along_the_case_studies(sim):
    err = sim["result"].closure_error
    assert np.all(np.isfinite(err))
    # Along case II (moving, then a 500 N drilling thrust): below a micrometre. The soft
    # constraints' steady deflection grows with the load: a few micrometres for the design
    # holding a pose against a 380 N force with leg forces of ~2 kN.
    print("closure error (m): case II", err[:2].max(axis=1), "held", err[2:5, -100:].max(axis=1))
    assert err[:2].max() < 1e-6
    assert err[2:5, -100:].max() < 5e-6
    # The drives track the commanded leg lengths to well under a micrometre.
    assert np.abs(sim["result"].leg_length_error[:5]).max() < 1e-6


def test_held_poses_give_the_leg_forces_of_the_static_balance(sim):
    """Designs 2-4 hold a pose (design 2 against a constant 380 N force). Their leg forces are
    the static balance at the pose the platform holds, which is the commanded one to within the
    constraints' softness (a few micrometres; more along the near-singular directions of the
    sg8 design, whose forces are correspondingly sensitive)."""
    r = sim["result"]
    for i in (2, 3, 4):
        A, B = _joints(*_BATCH[i])
        bodies = hexapod_bodies(jnp.asarray(A), jnp.asarray(B), WORKOBJECT)
        force = sim["held_force"] if i == 2 else None
        commanded = sim["poses"][i][-1]
        held = _pose_of(r.platform_pos[i, -1], r.platform_quat[i, -1])
        assert np.abs(held - commanded).max() < 2e-4  # m, rad
        at_held = _hand_statics(A, B, bodies, held, force, sim["point"])
        np.testing.assert_allclose(r.leg_force[i, -1], at_held, rtol=1e-5, atol=1e-4)
        at_commanded = _hand_statics(A, B, bodies, commanded, force, sim["point"])
        rel = np.abs(r.leg_force[i, -1] - at_commanded).max() / np.abs(at_commanded).max()
        print(f"held design {i} ({_BATCH[i][0]}): max |sim - statics(commanded pose)| / max |force| = {rel:.1e}")
        assert rel < (1e-2 if i == 4 else 2e-3)


def test_servo_actuation_holds_the_pose_of_its_static_balance(sim):
    """Position servos sag (kp finite): the leg forces are those of the static balance at the
    pose the platform actually holds, and the sag is force / kp. (The SPEC's initial hexapod
    has a weak rotation mode, ~15 rad/s and lightly damped by the servos, still ringing at the
    1e-3 level after 8 s.)"""
    r = sim["result"]
    A, B = _joints(*_BATCH[5])
    bodies = hexapod_bodies(jnp.asarray(A), jnp.asarray(B), WORKOBJECT)
    held = _pose_of(r.platform_pos[5, -1], r.platform_quat[5, -1])
    expected = _hand_statics(A, B, bodies, held)
    np.testing.assert_allclose(r.leg_force[5, -1], expected, rtol=3e-3, atol=0.1)
    np.testing.assert_allclose(r.leg_length_error[5, -1], -r.leg_force[5, -1] / hx.DEFAULT_KP, rtol=0.05, atol=1e-7)


def _transient_free(case, window=0.03):
    """Samples outside the first ``window`` seconds after each switch of the external force
    (the soft constraints take a few steps to pick up a 500 N step)."""
    t, f = np.asarray(case.t), np.asarray(case.force)
    switches = t[1:][np.any(f[1:] != f[:-1], axis=1)]
    keep = np.ones(t.shape, bool)
    for ts in switches:
        keep &= ~((t >= ts - 1e-9) & (t < ts + window - 1e-9))
    return keep


_inverse_dynamics = jax.jit(inverse_dynamics)  # eager vmap of it is slow (op by op)


@pytest.mark.parametrize("design", [0, 1])
def test_leg_forces_follow_the_analytic_inverse_dynamics_along_cases_I_and_II(sim, design):
    case2 = sim["case"]
    case1 = case_study("I")
    n1 = case1.t.shape[0]
    # Case II starts as case I (same samples, no external force yet), so case I's inverse
    # dynamics is the start of case II's: one compiled program for both designs and both cases.
    for field in ("pose", "velocity", "acceleration", "force"):
        np.testing.assert_array_equal(np.asarray(getattr(case2, field)[:n1]), np.asarray(getattr(case1, field)))
    A, B = _joints(*_BATCH[design])
    bodies = hexapod_bodies(jnp.asarray(A), jnp.asarray(B), WORKOBJECT)
    tau = sim["result"].leg_force[design]
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))
    ref2 = np.asarray(_inverse_dynamics(jnp.asarray(A), jnp.asarray(B), bodies, case2))
    ref1 = ref2[:n1]
    rel1 = rms(tau[:n1] - ref1) / rms(ref1)
    keep = _transient_free(case2)
    rel2 = rms(tau[keep] - ref2[keep]) / rms(ref2[keep])
    print(f"design {design}: RMS(sim - inverse dynamics) / RMS(force): case I {rel1:.2e}, case II {rel2:.2e} "
          f"(all samples {rms(tau - ref2) / rms(ref2):.2e})")
    assert rel1 < 0.03 and rel2 < 0.03
    assert rel1 < 2e-3 and rel2 < 5e-3  # what the model actually reaches (1e-3 level)


# One compiled MJX step for the two tests below. A plain mjx.put_model keeps a numpy copy of
# geom_rbound (height fields only; there are none) that makes every design its own jit cache key;
# hx._design_independent neutralises it, as the batched models do.
_step = jax.jit(mjx.step)


def _put_model(m):
    return hx._design_independent(mjx.put_model(m))


def test_mjx_step_matches_mujoco_cpu():
    A, B = _joints("oa12", 0.8)
    m = hx.hexapod_model(A, B)
    step = _step
    pose = FINAL_POSE_2
    s_ref = np.asarray(leg_lengths(jnp.asarray(A), jnp.asarray(B), jnp.asarray(pose))
                       - leg_lengths(jnp.asarray(A), jnp.asarray(B), jnp.asarray(INITIAL_POSE)))
    worst = {}
    for drives in (False, True):
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(hx.initial_qpos(A, B, pose))
        d.ctrl[:] = s_ref + 2e-5 * np.arange(6)  # servo offsets: the platform starts moving
        d.eq_active[6:] = drives
        m.eq_data[6:, 0] = s_ref + 1e-5 * np.arange(6)
        d.xfrc_applied[hx.PLATFORM_BODY] = [40.0, -30.0, 20.0, 3.0, -2.0, 1.0]
        mx = _put_model(m)
        dx = mjx.put_data(m, d)
        # First step from rest: the two engines agree to round-off.
        mujoco.mj_step(m, d)
        dx = step(mx, dx)
        np.testing.assert_allclose(np.asarray(dx.qvel), d.qvel, atol=1e-10)
        np.testing.assert_allclose(np.asarray(dx.actuator_force), d.actuator_force, atol=1e-7)
        for _ in range(19):
            mujoco.mj_step(m, d)
            dx = step(mx, dx)
        # In motion they part at the 1e-4 level (see the next test for why).
        dv = np.abs(np.asarray(dx.qvel) - d.qvel).max() / np.abs(d.qvel).max()
        df = np.abs(np.asarray(dx.actuator_force) - d.actuator_force).max() / np.abs(d.actuator_force).max()
        worst[drives] = (dv, df)
        assert dv < 2e-3 and df < 1e-3
        np.testing.assert_allclose(np.asarray(dx.qpos), d.qpos, atol=1e-8)
    print("MJX vs CPU after 20 steps, relative (qvel, actuator force):", worst)


def test_cpu_and_mjx_differ_by_the_velocity_product_term_of_the_connects(rng):
    """mujoco 4.0.1's CPU engine puts -J'qvel into the connect constraints' reference
    acceleration; MJX's JAX backend does not (so MJX drifts by J'qvel / k, ~1e-8 m here)."""
    A, B = _joints("msp6")
    m = hx.hexapod_model(A, B)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(hx.initial_qpos(A, B, FINAL_POSE))
    d.qvel[:] = np.asarray(hx.initial_qvel(A, B, FINAL_POSE, rng.normal(size=6) * 0.2))
    mujoco.mj_forward(m, d)

    def jacobian(qpos):
        e = mujoco.MjData(m)
        e.qpos[:] = qpos
        mujoco.mj_forward(m, e)
        return e.efc_J.reshape(e.nefc, m.nv)[:18].copy()

    h = 1e-6
    qp, qm = d.qpos.copy(), d.qpos.copy()
    mujoco.mj_integratePos(m, qp, d.qvel, h)
    mujoco.mj_integratePos(m, qm, d.qvel, -h)
    jdot_qvel = (jacobian(qp) - jacobian(qm)) @ d.qvel / (2 * h)
    np.testing.assert_allclose(d.efc_aref[:18], -jdot_qvel, rtol=1e-5, atol=1e-9 * np.abs(jdot_qvel).max())
    # mjx.step's data carries the constraint rows of its forward pass at the state it started
    # from (the integrator then only advances qpos, qvel, act and time).
    dx = _step(_put_model(m), mjx.put_data(m, d))
    assert np.abs(np.asarray(dx._impl.efc_aref)[:18]).max() < 1e-9 < np.abs(jdot_qvel).max()


def test_a_padded_tail_is_not_simulated_and_the_real_samples_are_unchanged(sim):
    """``n_samples``: only the first ``n_samples`` samples of a trajectory are simulated (the
    MJX evaluator's cases are padded to a common length by holding their last pose, and the
    padding is skipped); the simulation is causal, so they are those of the whole run, and the
    skipped tail is zeros. The whole run is the shared simulation (``n_samples`` = all 801:
    the same compiled program, so no second compile); its samples after the cut play the
    padding. (The last real sample sees the sample after it, here as in the whole run.)"""
    n = 12
    cut = hx.simulate_leg_forces(sim["batch"], np.stack(sim["poses"]), **sim["kwargs"], n_samples=n)
    whole = sim["result"]
    real = whole.leg_force[:, :n]
    np.testing.assert_allclose(np.asarray(cut.leg_force)[:, :n], real, rtol=1e-8,
                               atol=1e-8 * np.max(np.abs(real)))
    np.testing.assert_allclose(np.asarray(cut.platform_pos)[:, :n], whole.platform_pos[:, :n], rtol=0, atol=1e-12)
    for field in ("leg_force", "closure_error", "platform_pos", "platform_quat", "leg_length_error"):
        assert np.all(np.asarray(getattr(cut, field))[:, n:] == 0.0), field
    assert np.max(np.abs(real)) > 10.0  # the payload's weight: a real record, not zeros
