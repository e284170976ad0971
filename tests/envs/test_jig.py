"""JigInsertion-v0: Gymnasium conformance, the contact model against the geometry it models, and
the classical controller's full cycle (insertion despite offset and misalignment beyond the
clearance, drilling, extraction) -- with the sensor tare that makes it robust to F/T bias."""

import dataclasses

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import diffcell.envs  # noqa: F401
from diffcell.control.jig import JigController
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
    with pytest.raises(ValueError, match="tare_s"):
        JigController.for_env(JigConfig(), tare_s=-1.0)


@pytest.fixture(scope="module")
def jig():
    cfg = JigConfig()
    env = JigInsertionEnv(cfg, dtype=jnp.float64)
    n = np.asarray(env._n)
    R = np.asarray(env._T_home[:3, :3])  # drill axis along the bush axis
    u = np.cross([0.0, 0.0, 1.0], n)
    u /= np.linalg.norm(u)
    return cfg, env, n, R, u


def _pose(env, R, n, u, depth, offset, tilt=0.0):
    """TCP pose: nose ``depth`` below the jig face, ``offset`` along u off the bush axis, the axis
    tilted by ``tilt`` rad about n x u (the nose end towards +u)."""
    T = np.eye(4)
    k = np.cross(n, u)
    c, s = np.cos(tilt), np.sin(tilt)
    Rk = c * np.eye(3) + s * np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]]) + (1 - c) * np.outer(k, k)
    T[:3, :3] = Rk @ R
    T[:3, 3] = np.asarray(env._entry) + depth * n + offset * u
    return jnp.asarray(T)


def _line_distance(p, a, b):
    """Distance of point p from the line through a and b (2-D)."""
    d = (b - a) / np.linalg.norm(b - a)
    r = p - a
    return abs(r[0] * d[1] - r[1] * d[0])


def test_static_chamfer_contact_pushes_the_collet_towards_the_axis(jig):
    cfg, env, n, R, u = jig
    K = 1.0e5
    Rb, w, rc = cfg.bush_radius, cfg.chamfer, cfg.collet_radius
    e, s = 0.5e-3, 0.7e-3  # rim 0.15 mm into the chamfer (its surface is 0.55 mm deep there)
    f, m, depth, e_norm, f_panel, on_panel = env.bush_contact(_pose(env, R, n, u, s, e), K)
    f = np.asarray(f)
    # independent geometry: the rim point (radius, depth) against the 45 deg chamfer line from
    # (R_b + w, 0) to (R_b, w); the surface normal bisects the axis and the radius
    pen = _line_distance(np.array([e + rc, s]), np.array([Rb + w, 0.0]), np.array([Rb, w]))
    np.testing.assert_allclose(f, K * pen * (n + u) / np.sqrt(2), rtol=1e-9, atol=1e-12)
    assert np.dot(-f, u) < 0  # the reaction on the collet points towards the bush axis
    assert not bool(on_panel) and np.allclose(np.asarray(m), 0)
    # on the flat face beside the chamfer: the thrust only, along the axis
    f_face = np.asarray(env.bush_contact(_pose(env, R, n, u, 0.2e-3, Rb + w + 0.1e-3 - rc), K)[0])
    np.testing.assert_allclose(f_face, K * 0.2e-3 * n, rtol=1e-9)


def test_bore_contact_is_continuous_and_aligns_a_tilted_collet(jig):
    cfg, env, n, R, u = jig
    K = 1.0e5
    Rb, w, rc = cfg.bush_radius, cfg.chamfer, cfg.collet_radius
    # deep in the bore (5 mm): pressing the wall beyond the chamfer width changes the force by
    # the wall spring only -- no jump to a face force K s (~500 N)
    lo, hi = (np.asarray(env.bush_contact(_pose(env, R, n, u, 5e-3, Rb + w - rc + d), K)[0]) for d in (-1e-6, 1e-6))
    assert np.linalg.norm(hi - lo) < 2 * K * 2e-6 * 1.01  # two wall springs (nose, entry section)
    np.testing.assert_allclose(hi, 2 * K * (w + 1e-6) * u, rtol=1e-6, atol=1e-4)  # radial, outwards
    # a collet centred at the nose, tilted 1 deg: its section at the bore entry touches the wall
    # (lever 4 mm x 1 deg = 0.07 mm > clearance); the moment on the collet turns its axis onto n
    T = _pose(env, R, n, u, 5e-3, 0.0, tilt=np.deg2rad(1.0))
    f, m, *_ = env.bush_contact(T, K)
    z = np.asarray(T[:3, 2])
    assert np.linalg.norm(np.asarray(f)) > 0
    assert np.dot(-np.asarray(m), np.cross(z, n)) > 0


def test_classical_controller_inserts_drills_and_extracts():
    """One compiled episode run three times: (a) no sensor bias, the scheme without tare; (b) a bias,
    with the tare; (c) the same bias without the tare. Offset 0.5 mm and 2 deg: far beyond the
    0.05 mm clearance. (Unbatched: XLA compiles the vmapped scan in about twice the time, and the
    compile dominates; the evaluation job runs the env and the controller vmapped, in
    test_jig_evaluate.py.)"""
    steps = 3100
    cfg = JigConfig(misalignment_deg=(2.0, 2.0), offset_mm=(0.5, 0.5), max_steps=steps)
    assert cfg.offset_mm[0] * 1e-3 > cfg.bush_radius - cfg.collet_radius
    env = JigInsertionEnv(cfg)
    ctrl = JigController.for_env(cfg, tare_s=0.1)  # no sensor noise here: a short tare is exact
    bias = jnp.asarray([[0.0] * 6, [0.6, -0.4, 0.5, 0.03, -0.04, 0.0], [0.6, -0.4, 0.5, 0.03, -0.04, 0.0]])
    tare = jnp.asarray([0, ctrl.tare_steps, 0], jnp.int32)

    def run(key, b, tare_steps):
        pol = dataclasses.replace(ctrl, tare_steps=tare_steps)
        s0 = env.reset(key, {"sensor_bias": b})
        s, c = s0, pol.init()

        def body(carry, _):
            s, c = carry
            a, c = pol(c, s.obs)
            s = env.step(s, a)
            m = s.metrics
            return (s, c), (m["phase"], m["moment_Nm"], m["misalignment_deg"], m["lateral_offset_mm"], s.done)

        (s, c), tr = jax.lax.scan(body, (s, c), None, length=steps)
        return s, c, s0.obs[:6], tr

    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    episode = jax.jit(run)
    runs = [jax.tree_util.tree_map(np.asarray, episode(keys[i], bias[i], tare[i])) for i in range(3)]
    s, c, obs0, (phase, moment, angle, lateral, done) = jax.tree_util.tree_map(lambda *x: np.stack(x), *runs)
    success = np.asarray(s.metrics["success"])
    assert success.tolist() == [1.0, 1.0, 0.0]  # the bias breaks the untared scheme, the tare restores it
    # no noise: the tare is the reading before contact
    np.testing.assert_allclose(np.asarray(c.bias[1]), np.asarray(obs0[1]), atol=1e-6)
    clearance_mm = (cfg.bush_radius - cfg.collet_radius) * 1e3
    for e in (0, 1):
        alive = np.concatenate([[True], ~done[e][:-1]])
        ph = phase[e][alive]
        assert set(np.unique(ph)) == {0.0, 1.0, 2.0} and np.all(np.diff(ph) >= 0)  # in order
        drilling = alive & (phase[e] == 1)
        assert angle[e][drilling].max() < 2.0  # drilled within the angularity limit
        # centred in the bush while drilling: from 0.5 mm to the clearance plus a few microns of wall
        assert lateral[e][drilling].max() < clearance_mm + 0.06
        assert moment[e][alive].max() < 5.0


def test_residual_mode_corrects_the_tared_controller():
    from diffcell.control.jig import JigControllerState

    env = JigInsertionEnv(JigConfig(residual=True))
    assert isinstance(env._classical, JigController)
    assert isinstance(env._classical.init(), JigControllerState)
