"""``DrillingForce-v0`` with MJX physics (``physics="mjx"``): the batched Gymnasium vector env
steps the MJX scene; in static contact its F/T-based wrench is the one the joint servos balance
(an independent, joint-space statics check); the classical controller drills two points of the
source's grid within the SPEC §1.4 figures; the same closed loop on MJX-Warp
(``mjx_impl="warp"``: MuJoCo Warp kernels behind the same ``mjx.step``, warp-lang runs them on
the CPU here) gives the same forces, skating and alignment as this MJX-JAX one; Gymnasium's env
checker passes on the single env. The vector env's step is compiled once (batch 2) and shared by
every test: the MJX-JAX side of the Warp comparison is the grid run of the classical-controller
test (a second MJX-JAX program would be another ~60 s compile; the other MJX-Warp tests are in
test_drilling_mjx_warp.py)."""

import dataclasses

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffcell.envs  # noqa: F401  (registers the ids)
from gymnasium.utils.env_checker import check_env

from diffcell.control.drilling import ClassicalController
from diffcell.envs.drilling import DrillingEnv
from diffcell.mjcf.cell import PANEL_JOINTS, mount_stiffness
from diffcell.robots import fk

PRESS = 1e-3  # m, commanded past the panel face along the (aligned) drill axis
STEPS = 200  # 0.4 s: the servo and the contact settle (|qvel| ~1e-5 by then; before the cut starts at 1 s)
EPISODE = 2000  # 4 s: contact, alignment, thrust, then 1 mm at 2 mm/s from t >= 1 s (both done after ~1.5 s)
GRID = [(200.0, 10.0), (100.0, 15.0)]  # (set-point N, misalignment deg): two points of the source's grid
# 1.4 s: contact, alignment, thrust ramp and 0.4 s of the cut -- where MJX-Warp is compared. Not at
# the cut's start (1-1.2 s): there the 15 deg episode's tangential force swings by ~2 N as the
# thrust builds, and the two implementations differ by up to 0.25 N during that swing.
COMPARE = 700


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
    # the pressed state, kept (the grid run below steps the same vector env from other states)
    yield envs, first, (obs, rew, term, trunc, info), envs.unwrapped._state
    envs.close()


def test_mjx_vector_env_spaces_and_steps(pressed):
    envs, (obs0, rew0, term0, trunc0), (obs, rew, term, trunc, info), _ = pressed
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
    envs, state = pressed[0], pressed[3]
    core = envs.unwrapped.core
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


def _grid_overrides():
    keys = jax.random.split(jax.random.PRNGKey(0), len(GRID))
    ov = {"force_setpoint": jnp.asarray([g[0] for g in GRID]),
          "misalignment": jnp.deg2rad(jnp.asarray([g[1] for g in GRID]))}
    return keys, ov


@pytest.fixture(scope="module")
def grid_run(pressed):
    """The classical controller on the two grid points (SPEC §1.4), stepped by the fixture's
    compiled vector step from a reset with the grid's set-point and misalignment, until both
    episodes end. Returns the peaks, the last metrics of each episode and the metrics after
    ``COMPARE`` steps (both episodes still running)."""
    envs = pressed[0].unwrapped
    core = envs.core
    keys, ov = _grid_overrides()
    envs._state = jax.jit(jax.vmap(core.reset))(keys, ov)
    ctrl = ClassicalController.for_env(core.config)
    policy = jax.jit(ctrl)
    c, obs = ctrl.init((len(GRID),)), np.asarray(envs._state.obs)
    done = np.zeros(len(GRID), bool)
    peak = {"moment_Nm": np.zeros(len(GRID)), "tangential_N": np.zeros(len(GRID))}
    last, at_compare = {}, None
    for k in range(EPISODE):
        a, c = policy(c, obs)
        obs, rew, term, trunc, info = envs.step(np.asarray(a))
        for n in peak:
            peak[n] = np.where(done, peak[n], np.maximum(peak[n], info[n]))
        last = {n: np.where(done, last[n], info[n]) for n in info} if last else dict(info)
        done |= term | trunc
        if k == COMPARE - 1:
            assert not done.any()  # the comparison's horizon ends before the holes are through
            at_compare = dict(info)
        if done.all():
            break
    return peak, last, at_compare


def test_classical_controller_drills_the_grid_on_mjx_physics(grid_run):
    # Truth: the SPEC figures (moments < 5 N·m, tangential < 12 N, misalignment decaying to ~0)
    # and the hole drilled within the limits.
    peak, last, _ = grid_run
    assert np.all(last["success"] == 1.0), last
    assert np.all(peak["moment_Nm"] < 5.0) and np.all(peak["tangential_N"] < 12.0), peak
    assert np.all(last["misalignment_deg"] < 0.5) and np.all(last["skating_mm"] < 2.0)
    assert np.all(last["thrust_N"] > 0.8 * np.array([g[0] for g in GRID]))  # drilled at the set-point


def test_warp_closed_loop_matches_mjx_jax(pressed, grid_run):
    """The second implementation: the same scene, episodes and classical controller on MJX-Warp
    (one ``lax.scan`` of ``reset`` + ``COMPARE`` steps, as ``diffcell.envs.drilling.closed_loop``
    with the grid's reset overrides) against the MJX-JAX grid run after ``COMPARE`` steps."""
    pytest.importorskip("warp", reason="MJX-Warp needs warp-lang (`make test` installs the warp extra)")
    import warp

    warp.config.quiet = True
    cfg = dataclasses.replace(pressed[0].unwrapped.config, mjx_impl="warp", mjx_worlds=len(GRID))
    env = DrillingEnv(cfg)
    ctrl = ClassicalController.for_env(cfg)

    def run(keys, ov):
        s = jax.vmap(env.reset)(keys, ov)

        def body(carry, _):
            s, c = carry
            a, c = ctrl(c, s.obs)
            return (jax.vmap(env.step)(s, a), c), None

        (s, _), _ = jax.lax.scan(body, (s, ctrl.init((len(GRID),))), None, length=COMPARE)
        return s.metrics

    warp_ = {k: np.asarray(v) for k, v in jax.jit(run)(*_grid_overrides()).items()}
    jax_ = grid_run[2]
    assert np.all(warp_["in_contact"] == 1) and np.all(jax_["in_contact"] == 1)
    assert np.ptp(jax_["thrust_N"]) > 50  # the two episodes differ (set-points 100 and 200 N)
    assert np.all(jax_["depth_mm"] > 0.5)  # well into the cut
    np.testing.assert_allclose(warp_["thrust_N"], jax_["thrust_N"], atol=1.5)  # N
    np.testing.assert_allclose(warp_["force_error_N"], jax_["force_error_N"], atol=1.5)
    np.testing.assert_allclose(warp_["tangential_N"], jax_["tangential_N"], atol=0.2)
    np.testing.assert_allclose(warp_["moment_Nm"], jax_["moment_Nm"], atol=0.05)
    np.testing.assert_allclose(warp_["misalignment_deg"], jax_["misalignment_deg"], atol=0.1)
    np.testing.assert_allclose(warp_["skating_mm"], jax_["skating_mm"], atol=0.02)
    np.testing.assert_allclose(warp_["depth_mm"], jax_["depth_mm"], atol=0.02)


def test_check_env_mjx(pressed):
    # Gymnasium's checker on the single MJX env. Its own jitted MJX step would be another ~30-60 s
    # compile, so it runs the fixture's compiled batched programs on two copies of its state (the
    # single env's adapter code -- spaces, seeding, reset/step API -- is what the checker checks;
    # the core is the same DrillingEnv with physics="mjx"). The copies are made and taken apart
    # by jitted programs (leaf by leaf, eagerly, each of the MJX data's shapes compiled its own
    # stack and index: several seconds).
    vec = pressed[0].unwrapped
    env = gym.make("diffcell/DrillingForce-v0", config=vec.config).unwrapped
    pair = jax.jit(lambda tree: jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), tree))
    first = jax.jit(lambda tree: jax.tree_util.tree_map(lambda x: x[0], tree))
    env._reset = lambda key: first(vec._reset_all(jnp.stack([key, key])))
    env._step = lambda s, a: first(vec._step_all(pair(s), pair(a), jnp.stack([jax.random.PRNGKey(0)] * 2)))
    check_env(env, skip_render_check=True)
