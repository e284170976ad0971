"""The SIA5F MJCF scene reproduces the DH forward kinematics (MuJoCo and batched MJX)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from diffcell.mjcf.sia5f import mjx_flange_poses, sia5f_model
from diffcell.robots import fk, joint_frames, yaskawa_sia5f


def test_mujoco_and_mjx_kinematics_match_the_dh_model(rng):
    robot = yaskawa_sia5f()
    m = sia5f_model()
    d = mujoco.MjData(m)
    assert m.nq == 7
    qs = rng.uniform(-1.5, 1.5, (4, 7))
    for q in qs:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        T = np.asarray(fk(robot, jnp.asarray(q)))
        np.testing.assert_allclose(d.site("camera").xpos, T[:3, 3], atol=1e-9)
        np.testing.assert_allclose(d.site("camera").xmat.reshape(3, 3), T[:3, :3], atol=1e-9)
        F = np.asarray(joint_frames(robot, jnp.asarray(q)))
        for i in range(1, 8):  # body link{i} after its joint is DH frame i-1 rotated by q_i
            np.testing.assert_allclose(d.body(f"link{i}").xpos, F[i - 1][:3, 3], atol=1e-9)
    # batched MJX kinematics
    T_mjx = jax.jit(lambda q: mjx_flange_poses(m, q))(jnp.asarray(qs))
    T_dh = jax.vmap(lambda q: fk(robot, q))(jnp.asarray(qs))
    np.testing.assert_allclose(T_mjx, T_dh, atol=1e-5)  # MJX computes in float32 unless x64 is on
