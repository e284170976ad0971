"""``DrillingForce-v0`` on MJX-Warp (``physics="mjx", mjx_impl="warp"``): MuJoCo Warp kernels
behind the same ``mjx.step`` (warp-lang runs them on the CPU here): the Gymnasium vector env
steps and auto-resets (Warp keeps the contacts of the whole batch in shared buffers, so the
states are merged with ``Data.where``); bad settings are refused with a clear message.

The check against the second implementation, MJX-JAX (the classical controller's closed loop
gives the same forces, skating and alignment), is ``test_warp_closed_loop_matches_mjx_jax`` in
test_drilling_mjx.py: its MJX-JAX side is that file's grid run on its compiled vector step (a
closed loop of its own here would be another ~60 s MJX-JAX compile)."""

import gymnasium as gym
import numpy as np
import pytest

import diffcell.envs  # noqa: F401  (registers the ids)
from diffcell.envs.drilling import DrillingConfig

pytest.importorskip("warp", reason="MJX-Warp needs warp-lang (`make test` installs the warp extra)")
pytestmark = pytest.mark.slow  # the MJX-Warp vector env's step compiles for ~15 s on a 2-core CPU


@pytest.fixture(autouse=True, scope="module")
def _quiet_warp():
    import warp

    warp.config.quiet = True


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
