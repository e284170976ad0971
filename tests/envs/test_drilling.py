"""Drilling environments: Gymnasium conformance, the batched core, robustness to bad actions and
the classical controller against the SPEC §1.4 figures."""

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import diffcell.envs  # noqa: F401  (registers the ids)
from diffcell.envs.drilling import DrillingConfig, DrillingEnv
from diffcell.robots import fk

N = 50  # envs of the batched env


@pytest.fixture(scope="module")
def vec():
    """One batched env (one compile of its reset and step) with every domain-randomisation range
    open and 5-step episodes."""
    envs = gym.make_vec("diffcell/DrillingForce-v0", num_envs=N, max_steps=5,
                        misalignment_deg=(0.0, 15.0), force_setpoint=(50.0, 200.0), stiffness=(5e4, 2e5),
                        friction=(0.3, 0.6), sensor_noise=(0.5, 0.05), sensor_bias=(0.0, 1.0))
    yield envs
    envs.close()


def test_check_env_single(vec):
    # Gymnasium's checker on the single env of the same config. Its own jitted reset and step
    # would be two more compiles (~8 s) of the core the vector env has compiled, so it runs the
    # vector env's programs on N copies of its state (what the checker checks is the single env's
    # adapter: spaces, seeding, reset/step API; its own jitted programs run in
    # tests/envs/test_jig.py::test_check_env_jig, the same adapter class over the jig core).
    v = vec.unwrapped
    env = gym.make("diffcell/DrillingForce-v0", config=v.config).unwrapped
    copies = jax.jit(lambda tree: jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (N,) + x.shape), tree))
    first = jax.jit(lambda tree: jax.tree_util.tree_map(lambda x: x[0], tree))
    keys = jnp.stack([jax.random.PRNGKey(0)] * N)
    env._reset = lambda key: first(v._reset_all(copies(key)))
    env._step = lambda s, a: first(v._step_all(copies(s), copies(a), keys))
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs.shape == (24,) and obs.dtype == np.float32
    assert set(info) >= {"misalignment_deg", "skating_mm", "thrust_N"}


def test_vector_env_spaces_autoreset_and_random_actions(vec):
    # The batched env for the spaces, NEXT_STEP autoreset, 2 500 random actions and NaN actions.
    envs = vec
    assert envs.observation_space.shape == (N, 24) and envs.action_space.shape == (N, 6)
    assert envs.single_action_space == gym.spaces.Box(-1, 1, (6,), np.float32)
    obs, info = envs.reset(seed=0)
    assert obs.shape == (N, 24)
    # the drawn misalignments fill the configured range (reset applies the tilt)
    mis = info["misalignment_deg"]
    assert mis.min() >= 0.0 and mis.max() <= 15.0 + 1e-3 and mis.min() < 2.0 and mis.max() > 13.0
    rng = np.random.default_rng(0)
    for k in range(50):  # 50 x N = 2 500 random actions, autoresets every 6 steps
        obs, rew, term, trunc, info = envs.step(rng.uniform(-1, 1, (N, 6)).astype(np.float32))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
        if k == 4:
            assert np.all(term | trunc)  # every episode ends at max_steps (or earlier)
        if k == 5:  # next step: reset, zero reward, nothing finished, time back at zero
            assert not np.any(term | trunc) and np.all(rew == 0) and np.all(info["time_s"] == 0)
    bad = np.full((N, 6), np.nan, np.float32)
    obs, rew, term, trunc, info = envs.step(bad)
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))


def test_home_configurations_put_the_drill_on_the_hole_along_the_normal():
    for tool in ("pointing", "hanging"):
        from diffcell.envs.drilling import HOLE, HOME_Q

        env = DrillingEnv(DrillingConfig(tool=tool, home_q=HOME_Q[tool], hole=HOLE[tool]))
        T = np.asarray(fk(env.robot, env._home_q))
        np.testing.assert_allclose(T[:3, 3], HOLE[tool], atol=1e-5)
        np.testing.assert_allclose(T[:3, 2], [0, 1, 0], atol=1e-5)


def _press_rollout(env, keys, steps=300, start=3):
    """Batched rollout (vmap over episodes, one scan): zero action until sample ``start``, then a
    constant 1 mm push along the drill axis (a step in the command). Returns the reset states,
    final states and the joint trajectories (B, steps, 7)."""
    a_push = jnp.zeros(6, env.dtype).at[2].set(1e-3 / env.config.action_position)

    def one(key):
        s0 = env.reset(key)

        def body(s, k):
            s = env.step(s, jnp.where(k >= start, a_push, 0.0))
            return s, s.q

        s, q = jax.lax.scan(body, s0, jnp.arange(steps))
        return s0, s, q

    return jax.jit(jax.vmap(one))(keys)


def test_per_episode_delay_reaches_the_servo_exactly_d_samples_later():
    # One program for delays 0..5 (static line length 5, each episode's delay drawn in reset).
    # Independent truth: the robot is kinematic against the contact and the CLIK reference does
    # not depend on the delay (aligned start: the drawn tilt axis does not matter), so the joints
    # of an episode with delay d follow those of a d = 0 episode shifted by d samples, and first
    # move d samples after the command steps. The drill is pushed 1 mm past the panel face and
    # held there: in steady state f_z = K * 1 mm for each episode's K, no tangential force, no moment
    # (SPEC's elastic environment).
    lo, hi, start = 0, 5, 3
    ranges = dict(misalignment_deg=(0.0, 0.0), stiffness=(5e4, 2e5), friction=(0.3, 0.6), cut_start_s=100.0,
                  approach_gap=0.0, max_steps=400)
    ranged = DrillingEnv(DrillingConfig(delay_steps=(lo, hi), **ranges), dtype=jnp.float64)
    keys = jax.random.split(jax.random.PRNGKey(7), 32)
    s0, final, q = _press_rollout(ranged, keys, start=start)
    draws, q, q0 = np.asarray(s0.params.delay_steps), np.asarray(q), np.asarray(s0.q)
    assert set(draws.tolist()) == set(range(lo, hi + 1))  # the draws fill the range
    w = np.asarray(final.wrench)
    np.testing.assert_allclose(w[:, 2], np.asarray(s0.params.stiffness) * 1e-3, rtol=2e-3)
    assert np.abs(w[:, [0, 1, 3, 4]]).max() < 1e-2
    ref = int(np.argmax(draws == 0))
    for i, d in enumerate(draws):
        moved = np.abs(q[i] - q0[i]).max(axis=1) > 1e-9
        assert not moved[:start + d].any() and moved[start + d]  # sample start + d is the first response
        np.testing.assert_allclose(q[i, d:], q[ref, :q.shape[1] - d], rtol=0, atol=1e-12)
    # A fixed delay of 3 is bit-identical to the range form's episodes that drew 3 (every leaf).
    fixed = DrillingEnv(DrillingConfig(delay_steps=3, **ranges), dtype=jnp.float64)
    _, final3, q3 = _press_rollout(fixed, keys, start=start)
    assert final3.delay.shape[1:] == (3, 7) and final.delay.shape[1:] == (hi, 7)
    rows = np.flatnonzero(draws == 3)
    for path, a in jax.tree_util.tree_leaves_with_path(final3):
        name = jax.tree_util.keystr(path)
        b = np.asarray(_at(final, path))[rows]
        if name == ".delay":
            b = b[:, hi - 3:]  # the ranged line also holds older references
        np.testing.assert_array_equal(np.asarray(a)[rows], b, err_msg=name)
    np.testing.assert_array_equal(np.asarray(q3)[rows], q[rows])


def _at(tree, path):
    for p in path:
        tree = getattr(tree, p.name) if hasattr(p, "name") else tree[p.key]
    return tree


def test_delay_config_errors_are_clear():
    for bad in ((5, 3), (1.0, 2.0), (1, 2, 3), -1, 2.5):
        with pytest.raises(ValueError, match="delay_steps"):
            DrillingConfig(delay_steps=bad)
    assert DrillingConfig(delay_steps=[2, 6]).delay_steps == (2, 6)  # a list (YAML) becomes a hashable tuple
