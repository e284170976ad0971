"""CLIK and drilling-configuration optimisation (SPEC §1.2-1.3)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.control import clik as ck
from diffcell.robots import comau_smartsix_track, fk, jacobian, tcp_pose_zyz

ROBOT = comau_smartsix_track("pointing")
POINT = np.array([0.4, 1.6, 1.1])
NORMAL = np.array([0.0, 1.0, 0.0])

# Compiles dominate this file (a run of 100 iterations takes milliseconds), so the tests share a
# few jitted programs, each compiled once: CLIK without and with the drilling objective (the
# source's 100 iterations), the objective itself, and one batched optimisation.
SETTINGS = ck.ClikSettings(iterations=100)
_objective = jax.jit(lambda q: ck.drilling_objective(ROBOT, q, jnp.asarray(NORMAL)))
_clik = jax.jit(lambda q0, target: ck.clik(ROBOT, q0, target, SETTINGS))
_clik_opt = jax.jit(lambda q0, target: ck.clik(
    ROBOT, q0, target, SETTINGS, objective=lambda q: ck.drilling_objective(ROBOT, q, jnp.asarray(NORMAL))))


def test_clik_converges_on_reachable_targets(rng):
    for _ in range(4):
        q_true = np.asarray(ROBOT.q_mid) + rng.uniform(-0.5, 0.5, 7) * 0.5 * np.asarray(
            ROBOT.q_upper - ROBOT.q_lower)
        pose = np.asarray(tcp_pose_zyz(ROBOT, q_true))
        if min(pose[4], np.pi - pose[4]) < 0.2:
            continue
        q0 = q_true + rng.normal(0, 0.15, 7)
        res = _clik(q0, jnp.asarray(pose[:5]))
        assert bool(res.converged)
        T = np.asarray(fk(ROBOT, res.q))
        np.testing.assert_allclose(T[:3, 3], pose[:3], atol=1e-4)
        # The approach axis is the task; compare it directly (independent of the ZYZ map).
        target_axis = np.asarray(fk(ROBOT, q_true))[:3, 2]
        assert np.degrees(np.arccos(np.clip(T[:3, 2] @ target_axis, -1, 1))) < 0.01


def test_clik_reports_failure_on_unreachable_targets_without_nan():
    target = ck.drilling_target(jnp.array([6.0, 8.0, 1.0]), jnp.asarray(NORMAL))  # 10 m away
    res = _clik_opt(ROBOT.q_mid, target)
    assert not bool(res.converged) and not bool(res.task_reached)
    for leaf in jax.tree_util.tree_leaves(res):
        assert np.all(np.isfinite(np.asarray(leaf, float)))
    assert res.task_error[-1] > 1.0


def test_drilling_target_encodes_the_approach_axis(rng):
    for _ in range(5):
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        phi, theta = np.asarray(ck.drilling_target(jnp.zeros(3), jnp.asarray(a)))[3:]
        z = np.array([np.cos(phi) * np.sin(theta), np.sin(phi) * np.sin(theta), np.cos(theta)])
        np.testing.assert_allclose(z, a, atol=1e-12)


def test_objective_gradient_matches_finite_differences(rng):
    q = np.asarray(ROBOT.q_mid) + rng.normal(0, 0.3, 7)
    W = lambda x: ck.drilling_objective(ROBOT, x, jnp.asarray(NORMAL))
    g = np.asarray(jax.jit(jax.grad(W))(jnp.asarray(q)))
    h = 1e-6
    num = np.array([(_objective(q + h * e) - _objective(q - h * e)) / (2 * h) for e in np.eye(7)])
    np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-7)


def test_objective_terms_have_their_meaning(rng):
    q = np.asarray(ROBOT.q_mid) + rng.normal(0, 0.3, 7)
    t = ck.drilling_objective_terms(ROBOT, jnp.asarray(q), jnp.asarray(NORMAL))
    Jp = np.asarray(jacobian(ROBOT, q))[:3]
    np.testing.assert_allclose(t["W2"], 1.0 / (NORMAL @ Jp @ Jp.T @ NORMAL), rtol=1e-12)
    w, V = np.linalg.eigh(Jp @ Jp.T)
    np.testing.assert_allclose(t["W1"], np.arccos(min(1.0, abs(V[:, 0] @ NORMAL))) ** 2, atol=1e-10)
    assert float(ck.drilling_objective_terms(ROBOT, ROBOT.q_mid, jnp.asarray(NORMAL))["W3"]) == 0.0


def test_null_space_optimisation_raises_W_without_moving_the_tool():
    key = jax.random.PRNGKey(3)
    # 100 iterations (the source's) instead of 150: all six starts still reach the task, and a
    # loop over the starts shares the compiled programs of the other tests (vmap would not)
    q0s = np.asarray(ck.sample_configurations(ROBOT, key, 6, 0.5))
    target = ck.drilling_target(jnp.asarray(POINT), jnp.asarray(NORMAL))
    plain = jax.tree_util.tree_map(lambda *x: np.stack(x), *[_clik(q0, target) for q0 in q0s])
    opt = jax.tree_util.tree_map(lambda *x: np.stack(x), *[_clik_opt(q0, target) for q0 in q0s])
    both = np.asarray(plain.task_reached & opt.task_reached)
    assert both.sum() >= 2
    W_plain = np.array([float(_objective(q)) for q in plain.q])[both]
    W_opt = np.array([float(_objective(q)) for q in opt.q])[both]
    assert np.all(W_opt > W_plain - 1e-9) and np.any(W_opt > W_plain + 1e-2)
    # Same drill point and axis at the end: the null-space motion did not move the tool.
    for q in np.asarray(opt.q)[both]:
        T = np.asarray(fk(ROBOT, q))
        np.testing.assert_allclose(T[:3, 3], POINT, atol=1e-4)
        np.testing.assert_allclose(T[:3, 2], NORMAL, atol=1e-4)


PTS = np.array([[0.4, 1.6, 1.1], [0.0, 1.6, 1.3], [-0.2, 1.6, 1.25]])  # PTS[0] is POINT


@pytest.fixture(scope="module")
def batch():
    # One compile of the batched optimisation (3 points x 4 starts), shared by the two tests below.
    opt = jax.jit(ck.optimize_drilling_configuration, static_argnames=("starts", "settings", "spread"))
    normals = jnp.broadcast_to(jnp.asarray(NORMAL), PTS.shape)
    res = opt(ROBOT, jnp.asarray(PTS), normals, jax.random.PRNGKey(0), starts=4, settings=SETTINGS)
    return jax.tree_util.tree_map(np.asarray, res)


def test_optimisation_is_batched_over_points_and_matches_single_calls(batch):
    assert batch.q.shape == (3, 7) and batch.start_objective.shape == (3, 4)
    # The single calls: CLIK from each of the 4 starts for each point on its own (the single-run
    # program of the tests above, no vmap), and the selection redone here: the best W among the
    # starts that reach the task inside the joint limits with the arm behind the panel.
    q_starts = np.asarray(ck.sample_configurations(ROBOT, jax.random.PRNGKey(0), 4, 0.5))
    lower, upper = np.asarray(ROBOT.q_lower), np.asarray(ROBOT.q_upper)
    for i in range(3):
        target = ck.drilling_target(jnp.asarray(PTS[i]), jnp.asarray(NORMAL))
        runs = [_clik_opt(q0, target) for q0 in q_starts]
        W = np.array([float(_objective(r.q)) for r in runs])
        feasible = np.array([bool(r.task_reached) and bool(np.all((r.q >= lower) & (r.q <= upper)))
                             and bool(ck.behind_panel(ROBOT, r.q, PTS[i], NORMAL)) for r in runs])
        np.testing.assert_array_equal(batch.start_feasible[i], feasible)
        np.testing.assert_allclose(batch.start_objective[i], W, atol=1e-9)
        best = int(np.argmax(np.where(feasible, W, -np.inf)))
        assert int(batch.chosen_start[i]) == best
        np.testing.assert_allclose(runs[best].q, batch.q[i], atol=1e-9)
    assert np.all(batch.feasible)
    # The chosen start is the best feasible one.
    W = np.where(batch.start_feasible, batch.start_objective, -np.inf)
    np.testing.assert_allclose(batch.objective, W.max(axis=1), atol=1e-12)


def test_scenario_optimum_beats_every_other_start_and_stays_behind_panel(batch):
    # The scenario point is the batch's first, from 4 starts (the source's 10 only widen the vmap
    # over the starts, run through the same code).
    assert bool(batch.feasible[0]) and bool(batch.behind_panel[0])
    T = np.asarray(fk(ROBOT, batch.q[0]))
    np.testing.assert_allclose(T[:3, 3], POINT, atol=1e-4)
    assert 0.0 <= float(batch.q[0, 0]) <= 3.0
    assert float(batch.beta[0]) > 0
    assert np.all(batch.start_objective[0][batch.start_feasible[0]] <= batch.objective[0])


def test_behind_panel_detects_reaching_from_the_far_side():
    q = np.asarray(ROBOT.q_mid).copy()
    T = np.asarray(fk(ROBOT, q))
    far_point = T[:3, 3] - np.array([0, 0.5, 0])  # the panel plane behind the arm
    assert not bool(ck.behind_panel(ROBOT, q, far_point, NORMAL))
    near_point = T[:3, 3] + np.array([0, 5.0, 0])
    assert bool(ck.behind_panel(ROBOT, q, near_point, NORMAL))
