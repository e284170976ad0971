"""diffcell/ThermalMonitoring-v0: the JAX core, the Gymnasium adapters, safety of the features.

Each env's jitted reset and step compile for several seconds: the rendered (PI450) single env
and the vector env are module fixtures, each shared by two tests (the rendered image's features
against the exact ones run on the rendered env's compiled step; the collision on the vector
env's compiled step)."""

import dataclasses

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import diffcell.envs  # noqa: F401  (registers the env)
from diffcell.control.servoing import OBS_SIZE, ring_features, split_observation
from diffcell.envs.thermal import ThermalMonitoringVectorEnv
from diffcell.robots import fk

LOST = dict(max_lost_time=0.05, lost_grace=0.0)


@pytest.fixture(scope="module")
def rendered():
    """The single env with the PI450's rendered image (its jitted reset and step compiled once)."""
    return gym.make("diffcell/ThermalMonitoring-v0", camera="pi450", render_image=True, **LOST)


@pytest.fixture(scope="module")
def venv():
    return gym.make_vec("diffcell/ThermalMonitoring-v0", num_envs=3, scenario="random", episode_time=0.03)


@pytest.mark.parametrize("render", [False, True])
def test_check_env_and_no_nan_when_the_features_leave_the_image(render, request):
    env = request.getfixturevalue("rendered") if render else gym.make("diffcell/ThermalMonitoring-v0", **LOST)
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


def test_vector_entry_point_is_the_batched_core_with_autoreset(venv):
    assert isinstance(venv.unwrapped, ThermalMonitoringVectorEnv)
    obs, _ = venv.reset(seed=1)
    assert obs.shape == (3, OBS_SIZE)
    assert len({tuple(np.round(o[32:35], 6)) for o in obs}) == 3  # three different obstacle paths
    for _ in range(3):
        obs, rew, term, trunc, info = venv.step(np.zeros((3, 7), np.float32))
    assert trunc.all() and np.all(np.isfinite(rew))
    obs, rew, term, trunc, info = venv.step(np.zeros((3, 7), np.float32))  # next-step autoreset
    assert not trunc.any() and np.allclose(obs[:, -1], 0.0)


def test_collision_terminates_and_is_penalised(venv):
    # The wrist case's obstacle path with no miss distance and no retreat (and the case's speed 0):
    # the sphere's centre stays on the wrist point of the arm's skeleton. One step of the vector
    # env's compiled (vmapped) core step from reset states given that path.
    core = venv.unwrapped.core
    path = dataclasses.replace(core.obstacle_path(None, "link6"), miss=jnp.asarray(0.0), retreat=jnp.asarray(0.0))
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    s = venv.unwrapped._reset(keys)
    batched = jax.tree_util.tree_map(lambda x, like: jnp.broadcast_to(jnp.asarray(x, like.dtype), like.shape),
                                     path, s.path)
    zero = jnp.zeros((3, 7), jnp.float32)  # the adapter's action dtype: the compiled step, no new compile
    s = venv.unwrapped._step(dataclasses.replace(s, path=batched), zero, keys)
    assert np.all(s.terminated) and np.all(s.info["collided"]) and np.all(s.reward < -50)


def test_image_features_agree_with_the_exact_ring_features(rendered):
    """Rendered + processed PI450 image vs the exact projection of the ring, near the desired
    pose, spot hot: one step of the rendered env's compiled core step from a state put there."""
    env = rendered.unwrapped
    core = env.core
    sc = core.scene
    s0 = env._reset(jax.random.PRNGKey(0))
    q = sc.q_desired + jnp.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.02, 0.0])
    far = dataclasses.replace(s0.path, target=jnp.full(3, 5.0, s0.path.target.dtype),
                              miss=jnp.zeros_like(s0.path.miss), retreat=jnp.zeros_like(s0.path.retreat),
                              speed=jnp.zeros_like(s0.path.speed))  # the obstacle parked at (5, 5, 5) m
    like = lambda v, x: jnp.asarray(v, x.dtype)  # noqa: E731
    s0 = dataclasses.replace(s0, q=like(q, s0.q), time=like(3.49, s0.time), heat=like([60.0, 0.0], s0.heat), path=far)
    s = env._step(s0, jnp.zeros(7, jnp.float32))  # zero joint rates: q stays; t = 3.5 s
    i = split_observation(s.obs)
    f = ring_features(core.camera, fk(core.robot, s.q), sc.hole, sc.panel_normal, sc.ring_radius)
    assert np.allclose(s.q, q)
    assert float(i["visible"]) == 1.0 and bool(f["visible"])
    np.testing.assert_allclose(i["mean"], f["mean"], atol=1.0)  # the hot spot's centre, px
    assert float(s.heat[0]) == pytest.approx(60.0, abs=1.0)  # the spot's temperature after the step...
    assert float(i["t_max"]) == pytest.approx(float(s.heat[0]), abs=0.5)  # ...is the image's maximum
