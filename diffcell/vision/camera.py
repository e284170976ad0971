"""Pinhole (frontal) camera model and projection (SPEC §4.3).

``X = x_c / z_c, Y = y_c / z_c`` are *normalised* image coordinates; pixels are
``u = fx X + cx, v = fy Y + cy``. The camera frame has z along the optical axis, x to the right
and y down the image (OpenCV convention). Two cameras are defined:

* :func:`pi450` -- the Optris PI450 thermal imager as calibrated in the source, 382 x 288 px;
* :func:`sim_camera` -- the simulation camera, f = 800, cx = cy = 512, 1024 x 1024 px.

Points behind (or too close to) the camera have no projection; :func:`project` clamps the depth
at ``min_depth`` so that no NaN or inf appears, and returns a ``valid`` mask that callers must
use (documented safe behaviour instead of NaN).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

__all__ = [
    "Camera",
    "pi450",
    "sim_camera",
    "MIN_DEPTH",
    "world_to_camera",
    "project",
    "to_pixels",
    "to_normalized",
    "in_image",
]

MIN_DEPTH = 1e-3  # m; depths below this are treated as "behind the camera"


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics. ``fx, fy, cx, cy`` in pixels (scalars); ``width, height`` (static) px."""

    fx: jax.Array
    fy: jax.Array
    cx: jax.Array
    cy: jax.Array
    width: int = dataclasses.field(metadata={"static": True}, default=382)
    height: int = dataclasses.field(metadata={"static": True}, default=288)

    @property
    def K(self) -> jax.Array:
        """(3, 3) intrinsic matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        z = jnp.zeros_like(self.fx)
        return jnp.array([[self.fx, z, self.cx], [z, self.fy, self.cy], [z, z, z + 1.0]])


def pi450() -> Camera:
    """Optris PI450 thermal imager, calibrated intrinsics of the source: 382 x 288 px."""
    return Camera(jnp.asarray(619.0495), jnp.asarray(619.0495), jnp.asarray(191.5), jnp.asarray(143.5),
                  width=382, height=288)


def sim_camera() -> Camera:
    """The source's simulation camera: f = 800 px, cx = cy = 512 px, 1024 x 1024 px."""
    return Camera(jnp.asarray(800.0), jnp.asarray(800.0), jnp.asarray(512.0), jnp.asarray(512.0),
                  width=1024, height=1024)


def world_to_camera(T_wc, p_w):
    """Points (..., 3) m in the world -> camera frame, given the camera pose ``T_wc`` (4, 4)."""
    R, t = T_wc[:3, :3], T_wc[:3, 3]
    return (jnp.asarray(p_w) - t) @ R


def project(p_c, min_depth: float = MIN_DEPTH):
    """Normalised projection of camera-frame points.

    Args:
      p_c: (..., 3) m, camera frame.
    Returns:
      ``(xy, z, valid)``: normalised coordinates (..., 2), depth (...,) m (clamped at
      ``min_depth``), and (...,) bool, False for points behind or too close to the camera.
    """
    p_c = jnp.asarray(p_c)
    z = p_c[..., 2]
    valid = z > min_depth
    zs = jnp.maximum(z, min_depth)
    return p_c[..., :2] / zs[..., None], zs, valid


def to_pixels(camera: Camera, xy):
    """Normalised (..., 2) -> pixel (..., 2) coordinates."""
    xy = jnp.asarray(xy)
    return jnp.stack([camera.fx * xy[..., 0] + camera.cx, camera.fy * xy[..., 1] + camera.cy], -1)


def to_normalized(camera: Camera, uv):
    """Pixel (..., 2) -> normalised (..., 2) coordinates."""
    uv = jnp.asarray(uv)
    return jnp.stack([(uv[..., 0] - camera.cx) / camera.fx, (uv[..., 1] - camera.cy) / camera.fy], -1)


def in_image(camera: Camera, uv, margin: float = 0.0):
    """(...,) bool: pixel coordinates (..., 2) lie inside the image (shrunk by ``margin`` px).

    Pixel centres are at integer coordinates; the image spans ``[-0.5, width - 0.5]``.
    """
    uv = jnp.asarray(uv)
    return ((uv[..., 0] >= -0.5 + margin) & (uv[..., 0] <= camera.width - 0.5 - margin)
            & (uv[..., 1] >= -0.5 + margin) & (uv[..., 1] <= camera.height - 0.5 - margin))
