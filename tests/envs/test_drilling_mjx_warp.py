"""``DrillingForce-v0`` on MJX-Warp (``physics="mjx", mjx_impl="warp"``): MuJoCo Warp kernels
behind the same ``mjx.step`` (warp-lang runs them on the CPU here). Checked against the second
implementation, MJX-JAX, on the same scene: the classical controller's closed loop gives the same
forces, skating and alignment; the Gymnasium vector env steps and auto-resets (Warp keeps the
contacts of the whole batch in shared buffers, so the states are merged with ``Data.where``);
bad settings are refused with a clear message."""

import gymnasium as gym
import jax
import numpy as np
import pytest

import diffcell.envs  # noqa: F401  (registers the ids)
from diffcell.control.drilling import ClassicalController
from diffcell.envs.drilling import DrillingConfig, DrillingEnv, closed_loop

pytest.importorskip("warp", reason="MJX-Warp needs warp-lang (`make test` installs the warp extra)")
pytestmark = pytest.mark.slow  # one MJX-JAX closed loop compiles for ~30 s on a 2-core CPU

STEPS = 600  # 1.2 s: contact, alignment, thrust ramp, the cut's start


@pytest.fixture(autouse=True, scope="module")
def _quiet_warp():
    import warp

    warp.config.quiet = True


def _closed_loop(impl):
    cfg = DrillingConfig(misalignment_deg=(0.0, 15.0), force_setpoint=(50.0, 200.0), physics="mjx",
                         mjx_impl=impl, mjx_worlds=4)
    env = DrillingEnv(cfg)
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    s = jax.jit(lambda k: closed_loop(env, ClassicalController.for_env(cfg), k, STEPS))(keys)
    return {k: np.asarray(v) for k, v in s.metrics.items()}


def test_warp_closed_loop_matches_mjx_jax():
    warp, jax_ = _closed_loop("warp"), _closed_loop("jax")
    assert np.all(warp["in_contact"] == 1) and np.all(jax_["in_contact"] == 1)
    assert np.ptp(jax_["thrust_N"]) > 50  # the four episodes differ (set-points 50-200 N)
    np.testing.assert_allclose(warp["thrust_N"], jax_["thrust_N"], atol=1.5)  # N
    np.testing.assert_allclose(warp["force_error_N"], jax_["force_error_N"], atol=1.5)
    np.testing.assert_allclose(warp["tangential_N"], jax_["tangential_N"], atol=0.2)
    np.testing.assert_allclose(warp["moment_Nm"], jax_["moment_Nm"], atol=0.05)
    np.testing.assert_allclose(warp["misalignment_deg"], jax_["misalignment_deg"], atol=0.1)
    np.testing.assert_allclose(warp["skating_mm"], jax_["skating_mm"], atol=0.02)
    np.testing.assert_allclose(warp["depth_mm"], jax_["depth_mm"], atol=0.02)


def test_warp_vector_env_steps_and_autoresets():
    envs = gym.make_vec("diffcell/DrillingForce-v0", num_envs=3, physics="mjx", mjx_impl="warp", max_steps=5)
    assert envs.unwrapped.config.mjx_worlds == 3  # the contact buffer holds this batch
    obs, _ = envs.reset(seed=0)
    rng = np.random.default_rng(0)
    done_seen = np.zeros(3, bool)
    for _ in range(8):  # truncation at step 5, then the NEXT_STEP autoreset
        obs, rew, term, trunc, info = envs.step(rng.uniform(-1, 1, (3, 6)).astype(np.float32))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
        done_seen |= term | trunc
    assert done_seen.all()
    envs.close()


def test_bad_mjx_settings_are_refused():
    with pytest.raises(ValueError, match="mjx_impl"):
        DrillingConfig(physics="mjx", mjx_impl="cuda")
    with pytest.raises(ValueError, match="mjx_worlds"):
        DrillingConfig(physics="mjx", mjx_impl="warp", mjx_worlds=0)
    from diffcell.training.envs import brax_env, make_task

    with pytest.raises(ValueError, match="Brax training needs mjx_impl='jax'"):
        brax_env(make_task("diffcell/DrillingForce-v0", {"physics": "mjx", "mjx_impl": "warp"}))
