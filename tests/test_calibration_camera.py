"""Thermal-camera calibration (SPEC §5): intrinsics from synthetic heated circle-grid images with
OpenCV, object calibration (unit quaternion), hand-eye least squares; known transforms recovered
from noisy synthetic data."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from diffcell import calibration as cal
from diffcell.spatial import homogeneous, invert_transform
from diffcell.vision.camera import pi450


def _plate_pose(rx, ry, rz, dist, shift):
    R = Rotation.from_euler("xyz", [rx, ry, rz], degrees=True).as_matrix()
    centre = np.array([4 * cal.PLATE_PITCH, 2.5 * cal.PLATE_PITCH, 0.0])
    return homogeneous(jnp.asarray(R), jnp.asarray(np.array([shift[0], shift[1], dist]) - R @ centre))


def test_intrinsics_from_synthetic_plate_images(rng):
    cam = pi450()
    render = jax.jit(lambda T, k: cal.render_calibration_plate(cam, T, k))
    grid = np.asarray(cal.circle_grid_points())
    poses = []
    while len(poses) < 15:  # random plate poses whose grid lies inside the image (8 px margin)
        T = _plate_pose(*rng.uniform(-25, 25, 2), rng.uniform(-10, 10), rng.uniform(0.42, 0.6),
                        rng.uniform(-0.03, 0.03, 2))
        p = grid @ np.asarray(T)[:3, :3].T + np.asarray(T)[:3, 3]
        uv = p[:, :2] / p[:, 2:] * 619.0495 + [191.5, 143.5]
        if uv.min() > 8 and uv[:, 0].max() < cam.width - 8 and uv[:, 1].max() < cam.height - 8:
            poses.append(T)
    images = [np.asarray(render(T, jax.random.PRNGKey(i))) for i, T in enumerate(poses)]
    out = cal.calibrate_intrinsics(images, (cam.width, cam.height))
    assert all(out["found"])
    K = out["K"]
    np.testing.assert_allclose([K[0, 0], K[1, 1]], [619.0495] * 2, rtol=5e-3)
    np.testing.assert_allclose([K[0, 2], K[1, 2]], [191.5, 143.5], atol=2.0)
    assert out["rms"] < 0.3
    # the recovered plate poses are the rendered ones
    R0 = cv2.Rodrigues(out["rvecs"][0])[0]
    np.testing.assert_allclose(out["tvecs"][0], np.asarray(poses[0])[:3, 3], atol=3e-3)
    assert np.degrees(np.arccos(np.clip((np.trace(R0.T @ np.asarray(poses[0])[:3, :3]) - 1) / 2, -1, 1))) < 0.5
    with pytest.raises(ValueError):
        cal.calibrate_intrinsics([np.full((cam.height, cam.width), 20.0)] * 3, (cam.width, cam.height))


def test_object_calibration_recovers_a_known_pose(rng):
    R = Rotation.from_euler("zyx", [30, -20, 10], degrees=True).as_matrix()
    o = np.array([-0.1220, -0.7203, -0.2232])  # the source's T_o^b translation
    holes = np.c_[rng.uniform(-0.3, 0.3, (7, 2)), rng.uniform(-0.01, 0.01, 7)]  # 7 touched holes
    measured = o + holes @ R.T + rng.normal(0, 2e-4, (7, 3))  # 0.2 mm touch-probe noise
    est = cal.object_calibration(jnp.asarray(holes), jnp.asarray(measured))
    np.testing.assert_allclose(est.origin, o, atol=1e-3)
    assert Rotation.from_matrix(np.asarray(est.rotation) @ R.T).magnitude() < np.radians(0.1)
    np.testing.assert_allclose(jnp.linalg.norm(est.quaternion), 1.0, atol=1e-12)
    # a second method (Kabsch / SVD, scipy) gives the same rotation
    kabsch, _ = Rotation.align_vectors(measured - measured.mean(0), holes - holes.mean(0))
    np.testing.assert_allclose(est.rotation, kabsch.as_matrix(), atol=1e-9)
    # noise-free, 4 points: exact
    exact = cal.object_calibration(jnp.asarray(holes[:4]), jnp.asarray(o + holes[:4] @ R.T))
    np.testing.assert_allclose(exact.rotation, R, atol=1e-10)
    assert float(exact.residual_rms) < 1e-10


def test_hand_eye_least_squares_recovers_the_camera_mount(rng):
    T_ce = homogeneous(jnp.asarray(Rotation.from_euler("xyz", [2, -3, 90], degrees=True).as_matrix()),
                       jnp.array([0.0088, 0.0203, 0.0915]))  # the source's T_c^e translation
    T_ob = homogeneous(jnp.asarray(Rotation.from_euler("z", 15, degrees=True).as_matrix()),
                       jnp.array([-0.1220, -0.7203, -0.2232]))
    n = 12
    T_be = []
    for _ in range(n):
        R = Rotation.from_euler("xyz", rng.uniform(-30, 30, 3), degrees=True).as_matrix()
        T_be.append(homogeneous(jnp.asarray(R), jnp.asarray(rng.uniform(-0.2, 0.2, 3) + [0.0, -0.4, 0.4])))
    T_be = jnp.stack(T_be)
    # camera in the object frame, as the plate extrinsics would report it, with noise
    T_oc = []
    for i in range(n):
        T = invert_transform(T_ob) @ T_be[i] @ T_ce
        dR = Rotation.from_rotvec(rng.normal(0, np.radians(0.2), 3)).as_matrix()
        T_oc.append(homogeneous(T[:3, :3] @ jnp.asarray(dR), T[:3, 3] + jnp.asarray(rng.normal(0, 1e-3, 3))))
    T_oc = jnp.stack(T_oc)
    est, res = cal.hand_eye_least_squares(T_be, T_ob, T_oc)
    np.testing.assert_allclose(est[:3, 3], T_ce[:3, 3], atol=1.5e-3)
    assert Rotation.from_matrix(np.asarray(est[:3, :3] @ T_ce[:3, :3].T)).magnitude() < np.radians(0.3)
    assert res.shape == (n, 2) and float(res[:, 0].max()) < 5e-3
    # OpenCV's AX = XB solver (Tsai), which does not use T_o^b, agrees
    T_co = jax.vmap(invert_transform)(T_oc)  # object (target) in the camera
    R_cv, t_cv = cv2.calibrateHandEye(np.asarray(T_be[:, :3, :3]), np.asarray(T_be[:, :3, 3]),
                                      np.asarray(T_co[:, :3, :3]), np.asarray(T_co[:, :3, 3]))
    np.testing.assert_allclose(t_cv.ravel(), T_ce[:3, 3], atol=5e-3)
    assert Rotation.from_matrix(R_cv @ np.asarray(T_ce[:3, :3]).T).magnitude() < np.radians(0.5)
