"""``DrillingForce-v0`` with MJX physics (``physics="mjx"``): the batched Gymnasium vector env
steps the MJX scene; in static contact its F/T-based wrench is the one the joint servos balance
(an independent, joint-space statics check); the classical controller drills two points of the
source's grid within the SPEC §1.4 figures; Gymnasium's env checker passes on the single env.
The vector env's step is compiled once (batch 2) and shared by the first three tests."""

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffcell.envs  # noqa: F401  (registers the ids)
from gymnasium.utils.env_checker import check_env

from diffcell.control.drilling import ClassicalController
from diffcell.mjcf.cell import PANEL_JOINTS, mount_stiffness
from diffcell.robots import fk

PRESS = 1e-3  # m, commanded past the panel face along the (aligned) drill axis
STEPS = 300  # 0.6 s: the servo and the contact settle (before the cut starts at 1 s)
EPISODE = 2000  # 4 s: contact, alignment, thrust, then 1 mm at 2 mm/s from t >= 1 s


pytestmark = pytest.mark.slow  # MJX compiles: ~30 s each on a 2-core CPU, 1-2 min under load


@pytest.fixture(scope="module")
def pressed():
    envs = gym.make_vec("diffcell/DrillingForce-v0", num_envs=2, physics="mjx", misalignment_deg=(0.0, 0.0),
                        force_setpoint=(100.0, 100.0), approach_gap=0.0, max_steps=EPISODE,
                        panel_thickness=0.001)  # a 1 mm skin: the same cut checks, 4x shorter episodes
    obs, info = envs.reset(seed=0)
    a = np.zeros((2, 6), np.float32)
    a[:, 2] = PRESS / envs.unwrapped.config.action_position
    first = None
    for k in range(STEPS):
        obs, rew, term, trunc, info = envs.step(a)
        if k == 0:
            first = (obs, rew, term, trunc)
    yield envs, first, (obs, rew, term, trunc, info)
    envs.close()


def test_mjx_vector_env_spaces_and_steps(pressed):
    envs, (obs0, rew0, term0, trunc0), (obs, rew, term, trunc, info) = pressed
    assert envs.observation_space.shape == (2, 24) and envs.action_space.shape == (2, 6)
    assert envs.single_action_space == gym.spaces.Box(-1, 1, (6,), np.float32)
    for o in (obs0, obs):
        assert o.shape == (2, 24) and o.dtype == np.float32 and envs.observation_space.contains(o)
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew)) and rew.shape == (2,)
    assert not np.any(term | trunc)
    assert set(info) >= {"thrust_N", "skating_mm", "misalignment_deg"}
    assert np.all(info["thrust_N"] > 10.0)  # pressing the panel


def test_mjx_ft_reading_is_the_static_wrench_the_panel_mount_balances(pressed):
    # Independent statics on the other side of the contact: at rest the tool's wrench on the
    # panel is what the mount's springs hold, k_i x_i along (about) each mount joint axis (the panel
    # body is weight-compensated) -- against the env's wrench from the F/T path (reading, payload
    # compensation, transform to the TCP).
    envs = pressed[0]
    core = envs.unwrapped.core
    state = envs.unwrapped._state
    plant, m = core._plant, core._plant.mj_model
    data = state.physics
    qd = np.asarray(data.qvel, float)
    assert np.abs(qd).max() < 1e-3  # at rest
    R_p = np.asarray(data.xmat, float)[:, plant.panel_body]  # panel axes: tangential, tangential, normal
    for i in range(2):
        x = np.array([float(data.qpos[i, m.joint(n).qposadr[0]]) for n in PANEL_JOINTS])
        k = mount_stiffness(float(state.params.stiffness[i]), core.config.tangential_ratio, core.config.foot_radius)
        f = R_p[i] @ (np.asarray(k[:3]) * x[:3])  # the tool's force on the panel, world
        mu = R_p[i] @ np.r_[np.asarray(k[3:]) * x[3:], 0.0]  # its moment about the panel origin
        T = np.asarray(fk(core.robot, jnp.asarray(np.asarray(data.qpos[i, :7]))), float)
        mu_tcp = mu + np.cross(np.asarray(data.xpos, float)[i, plant.panel_body] - T[:3, 3], f)
        expected = np.r_[T[:3, :3].T @ f, T[:3, :3].T @ mu_tcp]
        measured = np.asarray(state.wrench[i], float)
        assert expected[2] > 50.0  # the 1 mm press: ~K x 1 mm
        np.testing.assert_allclose(measured, expected, atol=0.01 * expected[2])


def test_classical_controller_drills_the_grid_on_mjx_physics(pressed):
    # Two points of the source's grid (SPEC §1.4), stepped by the fixture's compiled vector step
    # from a reset with the grid's set-point and misalignment. Truth: the SPEC figures (moments
    # < 5 N·m, tangential < 12 N, misalignment decaying to ~0) and the hole drilled within the limits.
    envs = pressed[0].unwrapped
    core = envs.core
    grid = [(200.0, 10.0), (100.0, 15.0)]
    keys = jax.random.split(jax.random.PRNGKey(0), len(grid))
    ov = {"force_setpoint": jnp.asarray([g[0] for g in grid]), "misalignment": jnp.deg2rad(jnp.asarray([g[1] for g in grid]))}
    envs._state = jax.jit(jax.vmap(core.reset))(keys, ov)
    ctrl = ClassicalController.for_env(core.config)
    policy = jax.jit(ctrl)
    c, obs = ctrl.init((len(grid),)), np.asarray(envs._state.obs)
    done = np.zeros(len(grid), bool)
    peak = {"moment_Nm": np.zeros(len(grid)), "tangential_N": np.zeros(len(grid))}
    last = {}
    for _ in range(EPISODE):
        a, c = policy(c, obs)
        obs, rew, term, trunc, info = envs.step(np.asarray(a))
        for k in peak:
            peak[k] = np.where(done, peak[k], np.maximum(peak[k], info[k]))
        last = {k: np.where(done, last[k], info[k]) for k in info} if last else dict(info)
        done |= term | trunc
        if done.all():
            break
    assert np.all(last["success"] == 1.0), last
    assert np.all(peak["moment_Nm"] < 5.0) and np.all(peak["tangential_N"] < 12.0), peak
    assert np.all(last["misalignment_deg"] < 0.5) and np.all(last["skating_mm"] < 2.0)
    assert np.all(last["thrust_N"] > 0.8 * np.array([g[0] for g in grid]))  # drilled at the set-point


def test_check_env_mjx(pressed):
    # Gymnasium's checker on the single MJX env. Its own jitted MJX step would be another ~30-60 s
    # compile, so it runs the fixture's compiled batched programs on two copies of its state (the
    # single env's adapter code -- spaces, seeding, reset/step API -- is what the checker checks;
    # the core is the same DrillingEnv with physics="mjx").
    vec = pressed[0].unwrapped
    env = gym.make("diffcell/DrillingForce-v0", config=vec.config).unwrapped
    pair = lambda tree: jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), tree)
    first = lambda tree: jax.tree_util.tree_map(lambda x: x[0], tree)
    env._reset = lambda key: first(vec._reset_all(jnp.stack([key, key])))
    env._step = lambda s, a: first(vec._step_all(pair(s), pair(a), jnp.stack([jax.random.PRNGKey(0)] * 2)))
    check_env(env, skip_render_check=True)
