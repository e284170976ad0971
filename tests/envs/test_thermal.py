"""diffcell/ThermalMonitoring-v0: the JAX core, the Gymnasium adapters, safety of the features."""

import dataclasses

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import diffcell.envs  # noqa: F401  (registers the env)
from diffcell.control.servoing import OBS_SIZE, split_observation
from diffcell.envs.thermal import ThermalMonitoring, ThermalMonitoringVectorEnv, ThermalParams


@pytest.mark.parametrize("render", [False, True])
def test_check_env_and_no_nan_when_the_features_leave_the_image(render):
    kw = {"camera": "pi450", "render_image": True} if render else {}
    env = gym.make("diffcell/ThermalMonitoring-v0", max_lost_time=0.05, lost_grace=0.0, **kw)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    feats = obs["features"] if render else obs
    assert feats.shape == (OBS_SIZE,) and feats.dtype == np.float32
    assert info["in_view"] == (not render)  # the PI450's narrow view misses the ring at the start pose
    # exact features are always there; image features only once the spot is hot (not at t = 0)
    assert feats[15] == (0.0 if render else 1.0)
    if render:
        assert obs["image"].shape == (288, 382) and np.all(np.isfinite(obs["image"]))
    turn = np.array([1.0, 0, 0, 0, 0, 0, 0], np.float32)  # joint 1 at 200 deg/s swings the camera away
    for _ in range(10 if render else 25):
        obs, rew, term, trunc, info = env.step(turn)
    feats = obs["features"] if render else obs
    assert np.all(np.isfinite(feats)) and np.isfinite(rew) and feats[15] == 0.0
    assert not info["in_view"] and term  # lost for longer than max_lost_time
    # NaN and out-of-range actions are sanitised, not propagated
    obs, rew, *_ = env.step(np.full(7, np.nan, np.float32))
    assert np.all(np.isfinite(obs["features"] if render else obs)) and np.isfinite(rew)


def test_vector_entry_point_is_the_batched_core_with_autoreset():
    venv = gym.make_vec("diffcell/ThermalMonitoring-v0", num_envs=3, scenario="random", episode_time=0.03)
    assert isinstance(venv.unwrapped, ThermalMonitoringVectorEnv)
    obs, _ = venv.reset(seed=1)
    assert obs.shape == (3, OBS_SIZE)
    assert len({tuple(np.round(o[32:35], 6)) for o in obs}) == 3  # three different obstacle paths
    for _ in range(3):
        obs, rew, term, trunc, info = venv.step(np.zeros((3, 7), np.float32))
    assert trunc.all() and np.all(np.isfinite(rew))
    obs, rew, term, trunc, info = venv.step(np.zeros((3, 7), np.float32))  # next-step autoreset
    assert not trunc.any() and np.allclose(obs[:, -1], 0.0)


def test_collision_terminates_and_is_penalised():
    env = ThermalMonitoring(ThermalParams(scenario="link6"))
    path = env.obstacle_path(None)
    env.obstacle_path = lambda key, scenario=None: dataclasses.replace(path, miss=jnp.asarray(0.0),
                                                                          retreat=jnp.asarray(0.0))
    s = env.step(env.reset(jax.random.PRNGKey(0)), jnp.zeros(7))
    assert bool(s.terminated) and bool(s.info["collided"]) and float(s.reward) < -50


def test_image_features_agree_with_the_exact_ring_features():
    """Rendered + processed PI450 image vs the exact projection, at the desired pose, spot hot."""
    env_f = ThermalMonitoring(ThermalParams(camera="pi450"))
    env_i = ThermalMonitoring(ThermalParams(camera="pi450", render_image=True))
    q = env_f.scene.q_desired + jnp.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.02, 0.0])
    heat = jnp.array([60.0, 0.0])
    obstacle = jnp.array([5.0, 5.0, 5.0])
    of, _, _ = env_f._observe(q, jnp.zeros(7), jnp.asarray(3.5), heat, obstacle, jax.random.PRNGKey(0))
    oi, img, _ = jax.jit(env_i._observe)(q, jnp.zeros(7), jnp.asarray(3.5), heat, obstacle, jax.random.PRNGKey(0))
    f, i = split_observation(of), split_observation(oi)
    assert float(i["visible"]) == 1.0 and float(f["visible"]) == 1.0
    np.testing.assert_allclose(i["mean"], f["mean"], atol=1.0)  # the hot spot's centre, px
    assert float(i["t_max"]) == pytest.approx(60.0, abs=0.5)
