"""JigInsertion-v0: Gymnasium conformance and the classical controller's full cycle (insertion
despite offset and misalignment beyond the clearance, drilling, extraction)."""

import gymnasium as gym
import jax
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import diffcell.envs  # noqa: F401
from diffcell.control.drilling import ClassicalController
from diffcell.envs.jig import JigConfig, JigInsertionEnv


def test_check_env_jig():
    # The vector adapter is the DrillingForce one over another core (tested there).
    env = gym.make("diffcell/JigInsertion-v0", max_steps=40)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    obs, rew, term, trunc, info = env.step(np.full(6, np.nan, np.float32))  # NaN: safe
    assert np.all(np.isfinite(obs)) and info["phase"] == 0 and info["invalid_action"] == 1
    assert gym.spec("diffcell/JigInsertion-v0").vector_entry_point.endswith("JigInsertionVectorEnv")


def test_bad_jig_config_is_rejected():
    with pytest.raises(ValueError, match="offset_mm"):
        JigConfig(offset_mm=(0.0, 5.0))
    with pytest.raises(ValueError, match="collet_radius"):
        JigConfig(collet_radius=0.007)


def test_classical_controller_inserts_drills_and_extracts():
    cfg = JigConfig(misalignment_deg=(2.0, 2.0), offset_mm=(0.5, 0.5), max_steps=3200)
    # offset 0.5 mm and 2 deg: both far beyond the 0.05 mm clearance
    assert cfg.offset_mm[0] * 1e-3 > cfg.bush_radius - cfg.collet_radius
    env = JigInsertionEnv(cfg)
    ctrl = ClassicalController.for_env(cfg)

    def run(key):
        s, c = env.reset(key), ctrl.init()

        def body(carry, _):
            s, c = carry
            a, c = ctrl(c, s.obs)
            s = env.step(s, a)
            return (s, c), (s.metrics["phase"], s.metrics["moment_Nm"], s.metrics["misalignment_deg"])

        (s, c), (phase, moment, angle) = jax.lax.scan(body, (s, c), None, length=cfg.max_steps)
        return s, phase, moment, angle

    s, phase, moment, angle = jax.jit(run)(jax.random.PRNGKey(1))
    phase = np.asarray(phase)
    assert bool(s.terminated) and float(s.metrics["success"]) == 1.0
    assert set(np.unique(phase)) == {0.0, 1.0, 2.0}
    assert np.all(np.diff(phase) >= 0)  # insertion -> drilling -> extraction, in order
    assert float(np.asarray(angle)[phase == 1].max()) < 2.0  # drilled within the angularity limit
    assert float(np.asarray(moment).max()) < 5.0
