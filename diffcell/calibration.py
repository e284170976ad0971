"""Calibration by least squares.

* Payload (end-effector) identification of SPEC §1.5: from N static F/T readings with known
  sensor orientations, estimate the tool mass ``m`` and centre of gravity ``r`` (sensor frame)
  so that the readings can be compensated for the tool's weight.
* Thermal camera calibration of SPEC §5: synthetic images of the heated circle-grid plate
  (:func:`render_calibration_plate`), intrinsics with OpenCV's circle-grid detector and
  ``calibrateCamera`` (:func:`calibrate_intrinsics`), object calibration with the unit-quaternion
  least squares (:func:`object_calibration`), and the eye-in-hand (hand-eye) transform in least
  squares over all snapshots (:func:`hand_eye_least_squares`).

With ``g_s = R_s^T [0, 0, -g]`` (gravity in sensor axes) each reading obeys::

    [f; mu] = [[g_s, 0_3x3], [0_3x1, -S(g_s)]] [m; m r]

Stacked over configurations this is ``b = A theta``, solved with ``lstsq``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from diffcell.spatial import skew

__all__ = [
    "STANDARD_GRAVITY",
    "PayloadEstimate",
    "payload_regressor",
    "payload_wrench",
    "identify_payload",
    "payload_estimates_vs_count",
    "compensate_payload",
    "PLATE_ROWS",
    "PLATE_COLS",
    "PLATE_PITCH",
    "PLATE_HOLE_DIAMETER",
    "circle_grid_points",
    "render_calibration_plate",
    "detect_circle_grid",
    "calibrate_intrinsics",
    "ObjectCalibration",
    "object_calibration",
    "rotation_mean",
    "hand_eye_least_squares",
]

STANDARD_GRAVITY = 9.81  # m/s^2, as in the source


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PayloadEstimate:
    """Least-squares payload estimate.

    Attributes:
      mass: () kg.
      center_of_gravity: (3,) m, sensor frame.
      residual_rms: () RMS of the wrench residual (N and N·m mixed).
      condition: () condition number of the stacked regressor (large: poor excitation).
    """

    mass: jax.Array
    center_of_gravity: jax.Array
    residual_rms: jax.Array
    condition: jax.Array


def _gravity_in_sensor(R_sensor, g):
    return R_sensor.T @ jnp.array([0.0, 0.0, -g], dtype=R_sensor.dtype)


def payload_regressor(R_sensor, g: float = STANDARD_GRAVITY):
    """Regressor (6, 4) of one reading for sensor orientation ``R_sensor`` (3, 3) in the base."""
    gs = _gravity_in_sensor(R_sensor, g)
    top = jnp.concatenate([gs[:, None], jnp.zeros((3, 3), gs.dtype)], axis=1)
    bottom = jnp.concatenate([jnp.zeros((3, 1), gs.dtype), -skew(gs)], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def payload_wrench(R_sensor, mass, center_of_gravity, g: float = STANDARD_GRAVITY):
    """Wrench (6,) ``[f; mu]`` (N, N·m, sensor axes) that a payload exerts on the sensor."""
    gs = _gravity_in_sensor(R_sensor, g)
    f = mass * gs
    return jnp.concatenate([f, jnp.cross(center_of_gravity, f)])


def identify_payload(R_sensors, wrenches, g: float = STANDARD_GRAVITY) -> PayloadEstimate:
    """Estimate mass and centre of gravity from N readings.

    Args:
      R_sensors: (N, 3, 3) sensor orientations in the base frame.
      wrenches: (N, 6) readings ``[f; mu]`` (N, N·m), sensor axes, bias already removed.

    At least two orientations whose gravity directions differ are needed to observe all of
    ``r``; ``condition`` tells how well the poses excite the parameters.
    """
    A = jax.vmap(lambda R: payload_regressor(R, g))(R_sensors).reshape(-1, 4)
    b = wrenches.reshape(-1)
    theta, *_ = jnp.linalg.lstsq(A, b)
    mass = theta[0]
    cog = theta[1:] / jnp.where(jnp.abs(mass) > 1e-12, mass, 1.0)
    residual = A @ theta - b
    s = jnp.linalg.svd(A, compute_uv=False)
    return PayloadEstimate(
        mass=mass,
        center_of_gravity=cog,
        residual_rms=jnp.sqrt(jnp.mean(residual**2)),
        condition=s[0] / jnp.maximum(s[-1], 1e-300),
    )


def payload_estimates_vs_count(R_sensors, wrenches, counts, g: float = STANDARD_GRAVITY):
    """Estimates using the first ``k`` readings for each ``k`` in ``counts`` (Python ints).

    Returns a list of :class:`PayloadEstimate`, one per count (the source reports the estimates
    against the number of configurations used).
    """
    return [identify_payload(R_sensors[:k], wrenches[:k], g) for k in counts]


def compensate_payload(R_sensor, wrench, estimate: PayloadEstimate, g: float = STANDARD_GRAVITY):
    """Remove the identified payload's weight from a reading (6,) -> contact wrench (6,)."""
    return wrench - payload_wrench(R_sensor, estimate.mass, estimate.center_of_gravity, g)


# --------------------------------------------------------------------------- camera (SPEC §5)

PLATE_ROWS, PLATE_COLS = 6, 9  # symmetric circle grid drilled in the PVC plate
PLATE_PITCH = 0.0288  # m
PLATE_HOLE_DIAMETER = 0.008  # m


def circle_grid_points(rows: int = PLATE_ROWS, cols: int = PLATE_COLS, pitch: float = PLATE_PITCH):
    """(rows * cols, 3) m hole centres in the plate frame (z = 0), row-major, OpenCV's order for
    ``findCirclesGrid(..., (cols, rows), CALIB_CB_SYMMETRIC_GRID)``."""
    i, j = jnp.meshgrid(jnp.arange(rows), jnp.arange(cols), indexing="ij")
    return jnp.stack([j.ravel() * pitch, i.ravel() * pitch, jnp.zeros(rows * cols)], -1).astype(float)


def render_calibration_plate(camera, T_cam_plate, key=None, *, rows: int = PLATE_ROWS, cols: int = PLATE_COLS,
                             pitch: float = PLATE_PITCH, hole_diameter: float = PLATE_HOLE_DIAMETER,
                             t_plate: float = 25.0, t_source: float = 60.0, t_background: float = 22.0,
                             margin: float = 1.5, supersample: int = 3, noise_std: float = 0.1):
    """Synthetic thermal image (H, W) degC of the calibration plate in front of a heat source.

    The PVC plate (``t_plate``) spans the grid plus ``margin`` pitches; through its holes the
    camera sees the heat source (``t_source``); around the plate the background. Each pixel
    averages ``supersample^2`` rays (the sensor's pixel integration, which gives the sub-pixel
    blob edges the circle-grid detector relies on), plus white noise ``noise_std`` degC.

    Args:
      camera: :class:`diffcell.vision.camera.Camera`; T_cam_plate: (4, 4) plate pose in the
        camera frame (m).
    """
    from diffcell.vision.camera import to_normalized

    H, W, n = camera.height, camera.width, supersample
    off = (jnp.arange(n) + 0.5) / n - 0.5
    v = jnp.broadcast_to((jnp.arange(H)[:, None] + off[None, :]).reshape(H, n, 1, 1), (H, n, W, n))
    u = jnp.broadcast_to((jnp.arange(W)[:, None] + off[None, :]).reshape(1, 1, W, n), (H, n, W, n))
    xy = to_normalized(camera, jnp.stack([u, v], -1).astype(float))
    d = jnp.concatenate([xy, jnp.ones_like(xy[..., :1])], -1)
    R, t = T_cam_plate[:3, :3], T_cam_plate[:3, 3]
    # plate plane z_p = 0: ray s d with (s d - t) . R[:, 2] = 0
    nrm = R[:, 2]
    den = d @ nrm
    s = jnp.where(jnp.abs(den) > 1e-12, (t @ nrm) / jnp.where(jnp.abs(den) > 1e-12, den, 1.0), -1.0)
    p = (s[..., None] * d - t) @ R  # plate coordinates
    hit = s > 0
    lo, hi_x, hi_y = -margin * pitch, (cols - 1 + margin) * pitch, (rows - 1 + margin) * pitch
    on_plate = hit & (p[..., 0] >= lo) & (p[..., 0] <= hi_x) & (p[..., 1] >= lo) & (p[..., 1] <= hi_y)
    gi = jnp.clip(jnp.round(p[..., 1] / pitch), 0, rows - 1)
    gj = jnp.clip(jnp.round(p[..., 0] / pitch), 0, cols - 1)
    rho2 = (p[..., 0] - gj * pitch) ** 2 + (p[..., 1] - gi * pitch) ** 2
    hole = rho2 <= (0.5 * hole_diameter) ** 2
    T = jnp.where(on_plate, jnp.where(hole, t_source, t_plate), t_background).mean(axis=(1, 3))
    if key is not None:
        T = T + noise_std * jax.random.normal(key, T.shape, T.dtype)
    return T


def detect_circle_grid(temperature, t_range=(15.0, 70.0), rows: int = PLATE_ROWS, cols: int = PLATE_COLS):
    """Hole centres (rows * cols, 2) px in one plate image, or None when the grid is not found.

    SPEC §4.4's chain for the plate: grey level, histogram (Otsu) threshold, *inverted* binary
    image (the hot holes become the dark blobs that OpenCV's blob detector looks for), then
    ``cv2.findCirclesGrid`` with the symmetric-grid flag on that binary image.
    """
    import cv2
    import numpy as np

    from diffcell.vision.image import binarize, otsu_threshold, to_grey

    grey = to_grey(jnp.asarray(temperature), *t_range)
    binary = np.asarray(binarize(grey, otsu_threshold(grey), inverted=True), np.uint8) * 255
    # the thermal imager's holes are small (~6-10 px across at 0.5 m): accept blobs from 4 px^2
    params = cv2.SimpleBlobDetector_Params()
    params.minArea, params.maxArea = 4.0, 5000.0
    params.minCircularity = 0.5
    params.filterByConvexity = False  # a pixelated 8 px disc is not convex to OpenCV's 0.95
    params.filterByInertia = False
    detector = cv2.SimpleBlobDetector_create(params)
    found, centers = cv2.findCirclesGrid(binary, (cols, rows), flags=cv2.CALIB_CB_SYMMETRIC_GRID,
                                         blobDetector=detector)
    return centers.reshape(-1, 2) if found else None


def calibrate_intrinsics(images, image_size, t_range=(15.0, 70.0), rows: int = PLATE_ROWS,
                         cols: int = PLATE_COLS, pitch: float = PLATE_PITCH):
    """Intrinsics from plate snapshots with OpenCV (``findCirclesGrid`` + ``calibrateCamera``).

    Args:
      images: sequence of (H, W) thermal images degC; image_size: ``(width, height)`` px.
    Returns:
      dict with ``K`` (3, 3), ``dist`` (5,) (k1, k2, p1, p2, k3), ``rms`` px reprojection error,
      ``found`` (bool per image), and per used image ``rvecs``, ``tvecs`` (the plate pose in the
      camera frame, OpenCV's Rodrigues vector and m).
    Raises:
      ValueError when fewer than 3 images show the whole grid.
    """
    import cv2
    import numpy as np

    obj = np.asarray(circle_grid_points(rows, cols, pitch), np.float32)
    img_pts, found = [], []
    for im in images:
        c = detect_circle_grid(im, t_range, rows, cols)
        found.append(c is not None)
        if c is not None:
            img_pts.append(c.astype(np.float32))
    if len(img_pts) < 3:
        raise ValueError(f"the circle grid was found in {len(img_pts)} of {len(found)} images; need at least 3")
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera([obj] * len(img_pts), img_pts, tuple(image_size), None, None)
    return {"K": K, "dist": dist.ravel(), "rms": float(rms), "found": found,
            "rvecs": [r.ravel() for r in rvecs], "tvecs": [t.ravel() for t in tvecs]}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ObjectCalibration:
    """Object pose in the base: ``p_b = origin + R p_o``; ``quaternion`` (4,) w first, unit;
    ``rotation`` (3, 3); ``origin`` (3,) m; ``residual_rms`` m."""

    quaternion: jax.Array
    rotation: jax.Array
    origin: jax.Array
    residual_rms: jax.Array


def _quat_to_matrix(q):
    w, x, y, z = q
    return jnp.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def object_calibration(points_object, points_base) -> ObjectCalibration:
    """Object calibration (SPEC §5): minimise ``sum |p_i^b - (o + R p_i^o)|^2`` over ``o`` and a
    unit quaternion ``R``.

    Solved exactly with Horn's closed form (1987): with centred points, the optimal quaternion is
    the eigenvector of the largest eigenvalue of the symmetric 4 x 4 matrix built from the 3 x 3
    cross-covariance, and ``o = c_b - R c_o``. Needs >= 3 non-collinear points (the source touches
    7 holes; SPEC's "4 points suffice" counts the 7 unknowns against 3 equations per point).

    Args:
      points_object: (N, 3) m in the object frame; points_base: (N, 3) m measured in the base.
    """
    po, pb = jnp.asarray(points_object), jnp.asarray(points_base)
    co, cb = po.mean(0), pb.mean(0)
    S = (po - co).T @ (pb - cb)
    Sxx, Sxy, Sxz = S[0]
    Syx, Syy, Syz = S[1]
    Szx, Szy, Szz = S[2]
    N = jnp.array([
        [Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx],
        [Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz],
        [Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy],
        [Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz]])
    _, vec = jnp.linalg.eigh(N)
    q = vec[:, -1]
    q = q * jnp.where(q[0] < 0, -1.0, 1.0)
    R = _quat_to_matrix(q)
    o = cb - R @ co
    res = pb - (o + po @ R.T)
    return ObjectCalibration(q, R, o, jnp.sqrt(jnp.mean(jnp.sum(res**2, -1))))


def rotation_mean(Rs):
    """Least-squares mean (3, 3) of rotations (N, 3, 3): the rotation closest in Frobenius norm
    to their sum (projection onto SO(3) by SVD), i.e. ``argmin_R sum |R - R_i|_F^2``."""
    U, _, Vt = jnp.linalg.svd(jnp.sum(Rs, 0))
    D = jnp.diag(jnp.array([1.0, 1.0, jnp.linalg.det(U @ Vt)]))
    return U @ D @ Vt


def hand_eye_least_squares(T_base_ee, T_base_object, T_object_cam):
    """Eye-in-hand camera transform ``T_c^e`` (4, 4) from N snapshots (SPEC §5).

    Each snapshot i gives ``T_c^e = (T_e^b(q_i))^-1 T_o^b T_ci^o``; the least-squares solution
    over all snapshots is the mean translation and the :func:`rotation_mean` of the rotations.

    Args:
      T_base_ee: (N, 4, 4) flange poses in the base (forward kinematics at the snapshots);
      T_base_object: (4, 4) the object (plate) pose in the base (object calibration);
      T_object_cam: (N, 4, 4) camera poses in the object frame (inverse of the plate poses that
        the intrinsic calibration or ``solvePnP`` returns).
    Returns:
      ``(T_c^e (4, 4), per-snapshot residuals (N, 2): translation m, rotation rad)``.
    """
    from diffcell.spatial import invert_transform

    Ti = jax.vmap(lambda Te, Tc: invert_transform(Te) @ T_base_object @ Tc)(T_base_ee, T_object_cam)
    R = rotation_mean(Ti[:, :3, :3])
    t = Ti[:, :3, 3].mean(0)
    T = jnp.eye(4, dtype=R.dtype).at[:3, :3].set(R).at[:3, 3].set(t)
    dt = jnp.linalg.norm(Ti[:, :3, 3] - t, axis=-1)
    cos = jnp.clip((jnp.einsum("nij,ij->n", Ti[:, :3, :3], R) - 1.0) / 2.0, -1.0, 1.0)
    return T, jnp.stack([dt, jnp.arccos(cos)], -1)
