"""Image features and their interaction matrices (SPEC §4.3-4.4).

Conventions: normalised image coordinates ``(X, Y)`` (see :mod:`diffcell.vision.camera`); the
camera's kinematic screw ``v_c = [v; omega]`` (6,) is expressed in the camera frame (m/s, rad/s);
an interaction matrix ``L`` gives ``s' = L v_c`` for a static scene.

* moments of an image: :func:`image_moments`, :func:`central_moments`, :func:`orientation`;
* points: :func:`point_interaction` (SPEC's closed form), stacked by :func:`points_interaction`;
* segments ``[xbar, ybar, L, alpha]``: :func:`segment_features`, :func:`segment_interaction`
  (chain rule through the two endpoints' matrices);
* ellipses ``s = [s1..s5]`` of ``X^2 + s1 Y^2 - 2 s2 XY + 2 s3 X + 2 s4 Y + s5 = 0``, the image of
  a 3-D circle: :func:`circle_ellipse` (exact conic projection) and
  :func:`circle_interaction`. The ellipse matrix is obtained by differentiating the exact
  projection with JAX (SPEC allows "derive it or differentiate the projection"): the circle's
  centre and normal move as ``p' = -v - omega x p``, ``n' = -omega x n`` in the camera frame, and
  ``jax.jacfwd`` at zero screw gives ``L`` (5, 6). It depends on the supporting plane, i.e. on
  SPEC's ``(alpha, beta, gamma)`` through the circle's centre and normal
  (:func:`plane_inverse_depth`). Rank 5 in general, 3 for a fronto-parallel centred circle;
* FOV features (mean and variance of k points) and their Jacobians :func:`mean_variance`,
  :func:`mean_variance_jacobian`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = [
    "image_moments",
    "central_moments",
    "centroid",
    "orientation",
    "point_interaction",
    "points_interaction",
    "segment_features",
    "segment_interaction",
    "circle_ellipse",
    "circle_interaction",
    "circle_points",
    "plane_inverse_depth",
    "mean_variance",
    "mean_variance_jacobian",
]


def image_moments(image, order: int = 3):
    """Raw moments ``m_ij = sum I(X, Y) X^i Y^j`` for ``i + j <= order`` as a dict ``{(i, j): m}``.

    ``X`` is the column and ``Y`` the row index (pixels), as ``cv2.moments``.
    """
    img = jnp.asarray(image, jnp.result_type(float))
    H, W = img.shape
    X = jnp.arange(W, dtype=img.dtype)
    Y = jnp.arange(H, dtype=img.dtype)
    out = {}
    for i in range(order + 1):
        for j in range(order + 1 - i):
            out[(i, j)] = (Y[:, None] ** j * img * X[None, :] ** i).sum()
    return out


def centroid(m):
    """``(m10 / m00, m01 / m00)`` from raw moments; (0, 0) for an empty image."""
    m00 = jnp.where(m[(0, 0)] != 0, m[(0, 0)], 1.0)
    return m[(1, 0)] / m00, m[(0, 1)] / m00


def central_moments(m):
    """Central moments ``mu_ij`` (i + j = 2, 3) from raw moments up to order 3 (dict)."""
    xc, yc = centroid(m)
    mu = {
        (2, 0): m[(2, 0)] - xc * m[(1, 0)],
        (1, 1): m[(1, 1)] - xc * m[(0, 1)],
        (0, 2): m[(0, 2)] - yc * m[(0, 1)],
        (3, 0): m[(3, 0)] - 3 * xc * m[(2, 0)] + 2 * xc**2 * m[(1, 0)],
        (2, 1): m[(2, 1)] - 2 * xc * m[(1, 1)] - yc * m[(2, 0)] + 2 * xc**2 * m[(0, 1)],
        (1, 2): m[(1, 2)] - 2 * yc * m[(1, 1)] - xc * m[(0, 2)] + 2 * yc**2 * m[(1, 0)],
        (0, 3): m[(0, 3)] - 3 * yc * m[(0, 2)] + 2 * yc**2 * m[(0, 1)],
    }
    return mu


def orientation(mu):
    """Blob orientation ``0.5 atan2(2 mu11, mu20 - mu02)`` (rad)."""
    return 0.5 * jnp.arctan2(2 * mu[(1, 1)], mu[(2, 0)] - mu[(0, 2)])


def point_interaction(xy, Z):
    """Interaction matrix (2, 6) of a normalised point ``xy`` (2,) at depth ``Z`` (m) (SPEC §4.3)."""
    X, Y = xy[0], xy[1]
    iz = 1.0 / Z
    z = jnp.zeros_like(X)
    return jnp.array([[-iz, z, X * iz, X * Y, -(1 + X * X), Y],
                      [z, -iz, Y * iz, 1 + Y * Y, -X * Y, -X]])


def points_interaction(xy, Z):
    """Stacked interaction matrix (2k, 6) of k points ``xy`` (k, 2) at depths ``Z`` (k,)."""
    return jax.vmap(point_interaction)(xy, Z).reshape(-1, 6)


def segment_features(p1, p2):
    """Segment ``[xbar, ybar, L, alpha]`` (4,) from two endpoints (2,) each.

    ``L`` is the length and ``alpha = atan2(dy, dx)`` the direction; ``alpha`` is undefined for
    coincident endpoints (its derivative then is the safe-norm limit, finite).
    """
    d = p2 - p1
    L = jnp.sqrt(d @ d + 1e-30)
    return jnp.array([0.5 * (p1[0] + p2[0]), 0.5 * (p1[1] + p2[1]), L, jnp.arctan2(d[1], d[0])])


def segment_interaction(p1, p2, Z1, Z2):
    """Segment interaction matrix (4, 6): ``d s / d [p1, p2]`` (4, 4) times the endpoints' (4, 6)."""
    D = jax.jacfwd(lambda q: segment_features(q[:2], q[2:]))(jnp.concatenate([p1, p2]))
    return D @ jnp.concatenate([point_interaction(p1, Z1), point_interaction(p2, Z2)], 0)


def _plane_basis(n):
    """Two unit vectors spanning the plane orthogonal to unit ``n`` (3,)."""
    helper = jnp.where(jnp.abs(n[0]) < 0.9, jnp.array([1.0, 0.0, 0.0], n.dtype), jnp.array([0.0, 1.0, 0.0], n.dtype))
    u = jnp.cross(n, helper)
    u = u / jnp.linalg.norm(u)
    return u, jnp.cross(n, u)


def circle_ellipse(center, normal, radius):
    """Image conic (5,) of a 3-D circle, exactly, in normalised coordinates.

    Args:
      center: (3,) m, circle centre in the camera frame; normal: (3,) its plane's normal (any
        length); radius: m. The camera centre must not lie on the circle's plane.
    The plane points ``c + a u + b v`` map to image points ``~ [u v c] [a, b, 1]``; the plane conic
    ``diag(1, 1, -r^2)`` maps to ``C = H^-T diag(1, 1, -r^2) H^-1``, normalised so ``C00 = 1``.
    """
    n = normal / jnp.linalg.norm(normal)
    u, v = _plane_basis(n)
    H = jnp.stack([u, v, center], axis=1)
    Hinv = jnp.linalg.inv(H)
    Cp = jnp.diag(jnp.array([1.0, 1.0, -radius**2], dtype=H.dtype))
    C = Hinv.T @ Cp @ Hinv
    return jnp.array([C[1, 1], -C[0, 1], C[0, 2], C[1, 2], C[2, 2]]) / C[0, 0]


def circle_interaction(center, normal, radius):
    """Interaction matrix (5, 6) of the ellipse features of a static 3-D circle (camera frame)."""

    def moved(screw):
        v, w = screw[:3], screw[3:]
        return circle_ellipse(center - v - jnp.cross(w, center), normal - jnp.cross(w, normal), radius)

    return jax.jacfwd(moved)(jnp.zeros(6, dtype=jnp.result_type(center, float)))


def circle_points(center, normal, radius, count: int, phase: float = 0.0, reference=None):
    """(count, 3) points evenly spaced on a 3-D circle.

    The first point lies along ``reference`` projected onto the plane (default: the plane basis'
    first vector), rotated by ``phase`` rad about ``normal``.
    """
    n = normal / jnp.linalg.norm(normal)
    if reference is None:
        u, v = _plane_basis(n)
    else:
        u = reference - (reference @ n) * n
        u = u / jnp.linalg.norm(u)
        v = jnp.cross(n, u)
    t = phase + 2 * jnp.pi * jnp.arange(count) / count
    return center + radius * (jnp.cos(t)[:, None] * u + jnp.sin(t)[:, None] * v)


def plane_inverse_depth(normal, point):
    """SPEC's plane parameters ``(alpha, beta, gamma)`` (3,) with ``1/Z = alpha X + beta Y + gamma``
    for the plane through ``point`` with ``normal`` (camera frame): ``aX+bY+cZ+d = 0``,
    ``alpha = -a/d`` etc. Undefined for a plane through the camera centre (d = 0)."""
    d = -normal @ point
    return -normal / d


def mean_variance(xy):
    """FOV features of k points (k, 2): mean ``s_m`` (2,) and variance ``s_v`` (2,) (SPEC §4.4)."""
    m = xy.mean(0)
    return m, ((xy - m) ** 2).mean(0)


def mean_variance_jacobian(xy):
    """(4, 2k) Jacobian of ``[s_m; s_v]`` w.r.t. the stacked points ``[x1, y1, ..., xk, yk]``.

    ``J_m = (1/k) [I2 ... I2]``, ``J_v = (2/k) [[x_1 - x_m, 0, ...], [0, y_1 - y_m, ...]]``
    (singular when the points are collinear).
    """
    k = xy.shape[0]
    m = xy.mean(0)
    Jm = jnp.tile(jnp.eye(2, dtype=xy.dtype), (1, k)) / k
    d = (xy - m).reshape(-1)
    Jv = (2.0 / k) * jnp.stack([d * jnp.tile(jnp.array([1.0, 0.0], xy.dtype), k),
                                d * jnp.tile(jnp.array([0.0, 1.0], xy.dtype), k)])
    return jnp.concatenate([Jm, Jv], 0)
