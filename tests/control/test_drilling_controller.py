"""The classical force/moment controller (diffcell.control.drilling) in the drilling environment:
SPEC §1.4's reported behaviour on part of the source's grid, and the policy interface."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.config import DrillingEvaluateConfig
from diffcell.control.drilling import ClassicalController
from diffcell.envs.drilling import DrillingConfig, DrillingEnv
from diffcell.jobs.drilling_evaluate import episode_metrics


def test_controller_is_a_batched_jittable_policy():
    ctrl = ClassicalController.for_env(DrillingConfig())
    obs = jnp.zeros((4, 24)).at[:, 8].set(1.0)  # f_d = 100 N along z, no contact yet
    state = ctrl.init((4,))
    step = jax.jit(ctrl)
    action, state = step(state, obs)
    assert action.shape == (4, 6) and state.x.shape[:2] == (4, 5) and state.R.shape == (4, 3, 3)
    # pushes forward along the drill axis only, and integrates the error (grows step by step)
    assert np.all(np.asarray(action[:, 2]) > 0) and np.allclose(action[:, [0, 1, 3, 4, 5]], 0)
    a2, _ = step(state, obs)
    assert np.all(np.asarray(a2[:, 2]) > np.asarray(action[:, 2]))
    # Approach: before contact the f_z loop tracks min(contact force, f_d), so the approach (and
    # the impact) is the same for 100 N and 200 N.
    a200, _ = step(ctrl.init((4,)), obs.at[:, 8].set(2.0))
    np.testing.assert_allclose(np.asarray(a200), np.asarray(action), rtol=1e-6)


def test_contact_handling_pushes_along_the_current_axis_and_limits_the_rotation_rate():
    ctrl = ClassicalController.for_env(DrillingConfig())
    step = jax.jit(ctrl.step)
    s = ctrl.init()
    # A large moment error (3 N·m about x, in contact at 40 N): the orientation correction grows
    # by at most max_rotation_rate * dt per sample.
    obs = jnp.zeros(24).at[2].set(0.4).at[8].set(1.0).at[3].set(-3.0 / 5.0)
    angles = []
    for _ in range(40):
        s, dx = step(s, obs)
        angles.append(float(jnp.linalg.norm(dx[3:])))
    rates = np.diff(angles) / ctrl.dt
    assert rates.max() <= ctrl.max_rotation_rate * (1 + 1e-4) and rates.max() > 0.9 * ctrl.max_rotation_rate
    # Then only a normal-force error: the position increments follow the commanded (rotated)
    # drill axis, not the nominal one.
    obs = jnp.zeros(24).at[2].set(0.0).at[8].set(1.0)
    s1, dx1 = step(s, obs)
    s2, dx2 = step(s1, obs)
    axis = np.asarray(s2.R)[:, 2]
    move = np.asarray(dx2[:3] - dx1[:3])
    assert np.linalg.norm(move) > 0 and np.arccos(axis[2]) > np.deg2rad(1.0)
    np.testing.assert_allclose(move / np.linalg.norm(move), axis, atol=1e-5)


GRID = [(f, a) for f in (50.0, 200.0) for a in (5.0, 15.0)]


def _episodes(env, controller, keys, overrides, steps):
    """The per-step arrays (E, T) of :func:`diffcell.jobs.drilling_evaluate.rollout` (its metrics
    and wrench, same reset and step loop), the episodes run one at a time through one jitted,
    unbatched scan: compiles dominate this file, and XLA takes about twice as long to compile the
    vmapped scan. (The controller's batching is tested above; the job's vmapped rollout runs in
    tests/test_cli.py's evaluate test.)"""
    if controller == "classical":
        ctrl = ClassicalController.for_env(env.config, env.dtype)
        init, apply = ctrl.init, ctrl
    else:  # "none": a zero action
        init, apply = (lambda: jnp.zeros((), env.dtype)), (lambda c, obs: (jnp.zeros(6, obs.dtype), c))

    @jax.jit
    def one(key, ov):
        def body(carry, _):
            s, c = carry
            a, c = apply(c, s.obs)
            s = env.step(s, a)
            return (s, c), {**s.metrics, "wrench": s.wrench, "done": s.done}

        return jax.lax.scan(body, (env.reset(key, ov), init()), None, length=steps)[1]

    runs = [one(keys[i], {k: v[i] for k, v in overrides.items()}) for i in range(len(keys))]
    return jax.tree_util.tree_map(lambda *x: np.stack([np.asarray(v) for v in x]), *runs)


@pytest.fixture(scope="module")
def corners():
    # The corners of the source's grid, f_d in {50, 200} N x misalignment {5, 15} deg, over 1.2 s
    # (contact, alignment, settling, start of the cut); one compile shared by the tests below.
    cfg = DrillingEvaluateConfig(steps=600)
    env = DrillingEnv(cfg.env.to_env_config())
    keys = jax.random.split(jax.random.PRNGKey(0), len(GRID))
    overrides = {"force_setpoint": jnp.asarray([g[0] for g in GRID]),
                 "misalignment": jnp.deg2rad(jnp.asarray([g[1] for g in GRID]))}
    traj = _episodes(env, "classical", keys, overrides, cfg.steps)
    return cfg, env, keys, overrides, traj


def test_classical_controller_meets_the_reported_behaviour(corners):
    cfg, _, _, _, traj = corners
    for i, (f_d, a) in enumerate(GRID):
        m = episode_metrics(traj, i, f_d, cfg)
        assert m["max_moment_Nm"] < 5.0
        assert m["max_tangential_N"] < 12.0
        assert m["normal_settle_s"] is not None and m["normal_settle_s"] < 0.8
        assert m["tangential_settle_s"] is not None and m["tangential_settle_s"] < 0.8
        assert m["final_misalignment_deg"] < 0.1  # decays to zero from 5-15 deg
        assert m["skating_mm"] < 0.5
        # force set-point held over the last 0.1 s before the cut starts
        t = traj["time_s"][i]
        sel = (t > 0.9) & (t < 1.0)
        np.testing.assert_allclose(traj["thrust_N"][i][sel], f_d, rtol=0.02)


def test_residual_mode_with_zero_action_is_the_classical_controller(corners):
    # The residual env with a zero action (controller "none") runs the same episodes as the
    # classical controller on the plain env (the fixture): same wrench over the first 0.3 s.
    cfg, env, keys, overrides, traj = corners
    residual = DrillingEnv(dataclasses.replace(env.config, residual=True))
    res = _episodes(residual, "none", keys, overrides, 150)
    np.testing.assert_allclose(res["wrench"], traj["wrench"][:, :150], atol=1e-3)
    np.testing.assert_allclose(res["misalignment_deg"], traj["misalignment_deg"][:, :150], atol=1e-4)
    assert res["thrust_N"][:, -1].min() > 10.0  # in contact: the comparison is not trivial
