"""Positional (constant-orientation) workspace of a hexapod (SPEC §2.2): exact slice areas
by Gosselin's boundary-arc method, the workspace volume, and a grid-count cross-check.

With the platform held at a fixed orientation ``R`` the leg ``i`` has length
``l_i = ||p + R b~_i - a_i|| = ||p - c_i||`` with ``c_i = a_i - R b~_i``; the leg range
``l_min <= l_i <= l_max`` confines the platform position ``p`` (the platform-frame origin in the
base frame) to a spherical shell about ``c_i``, and the positional workspace is the
intersection of the six shells.

**The floor.** The shells are symmetric about the horizontal planes of their centres, so
their intersection also has a mirrored part *below* the base joints (the platform hanging under
its base, legs pointing down), which no hexapod can reach. Every function here takes a
``floor`` (:data:`WORKSPACE_FLOORS`) and keeps only the positions above it:

* ``"base_plane"`` (:data:`DEFAULT_FLOOR`): ``p_z >= 0``, the platform-frame origin on or above
  the base frame's plane. The thesis's volumes are counted so: the SG4 initial design's V_W is
  0.2009 m^3 with it (the thesis: 0.20086 m^3), 0.1899 m^3 with ``shell_centres`` (tested).
* ``"shell_centres"``: ``p_z > z_lo = max_i c_i,z``, the platform above all
  its base joints relative to its top joints. With ``R = I`` every ``c_i,z = a_z - b~_z``
  (0.0585 m for the SPEC families) and this is exactly the upper half of the shells:
  ``base_plane``'s volume less the slab between the base plane and the shells' centres.

A horizontal slice at height ``z`` is the intersection of six annuli in the plane: leg ``i``
contributes an outer circle of radius ``sqrt(l_max^2 - (z - c_i,z)^2)`` and, while
``|z - c_i,z| < l_min``, an inner circle of radius ``sqrt(l_min^2 - (z - c_i,z)^2)``. Its area
is computed exactly with Green's theorem, ``area = 1/2 oint (x dy - y dx)`` along the boundary,
which consists of circular arcs (Gosselin 1990, "Determination of the workspace of 6-DOF
parallel manipulators", ASME J. Mech. Des. 112): each of the 12 circles is cut where it crosses
the circles of the other legs, the pieces that satisfy every other leg's constraints are the
boundary, and they are integrated counter-clockwise (outer circles: the region is inside) or
clockwise (inner circles: the region is outside). Rather than sorting the cuts and testing arc
midpoints, the integral over a circle's boundary pieces is written as a sum over the pieces'
end points, and an end point counts when it lies inside every other leg's interval on that
circle (``_slice_area_centred``): the same result without the sort (which took 60 % of the
time on CPU). Legs with the same shell centre (co-centred legs) are deduplicated, so that their equal
circles count once.

The volume integrates the slice areas over ``z`` with Gauss–Legendre quadrature on panels whose
ends are the places where the area is not smooth and that can be located in closed form (see
:func:`workspace_volume`); :func:`workspace_volume_grid` counts grid cells, independently of any
of this, as a cross-check.

All functions are pure JAX with fixed shapes (no Python loops over designs): ``jit``, ``vmap``
over designs and ``grad`` with respect to ``A``, ``B`` (and the leg range) work, and gradients
are finite everywhere (safe square roots, safe ``atan2``, double-``where``). The slice area is
differentiable almost everywhere in the design (not where circles become tangent or coincide).
Works in float32 (the GPU default; slice areas agree with float64 to ~1e-6 relative) and
float64.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.spatial import xyz_to_matrix

__all__ = [
    "shell_centres",
    "inside_workspace",
    "workspace_z_range",
    "slice_area",
    "slice_areas",
    "workspace_volume",
    "workspace_volume_grid",
    "COINCIDENT_TOL",
    "WORKSPACE_FLOORS",
    "DEFAULT_FLOOR",
    "checked_floor",
]

WORKSPACE_FLOORS = ("shell_centres", "base_plane")
"""The workspace's lower bounds a function here takes (``floor``; module docstring)."""

DEFAULT_FLOOR = "base_plane"
"""The floor every function, evaluation, model and config takes when none is named: the thesis's."""


def checked_floor(floor: str, what: str = "workspace floor") -> str:
    """``floor`` if it is one of :data:`WORKSPACE_FLOORS`; a ValueError naming ``what`` otherwise."""
    if floor not in WORKSPACE_FLOORS:
        raise ValueError(f"{what} must be one of {', '.join(WORKSPACE_FLOORS)}, got {floor!r}")
    return floor


def _floor_height(c, floor: str):
    """The lowest platform height ``floor`` allows, m (``c`` the (6, 3) shell centres)."""
    if checked_floor(floor) == "shell_centres":
        return jnp.max(c[:, 2])
    return jnp.zeros((), c.dtype)

COINCIDENT_TOL = 1e-6
"""Relative tolerance (times ``l_max``) under which two legs' shell centres count as the same
(the legs are deduplicated), and under which two circles of a slice count as the same circle
(centres within ``COINCIDENT_TOL * l_max``, squared radii within ``COINCIDENT_TOL * l_max^2``).
Far above float32 rounding of the centres, far below any area that matters: the error it can
introduce is about ``perimeter x COINCIDENT_TOL x l_max``, ~1e-6 m^2."""

# ------------------------------------------------------------------ static index tables
# Circles k = 0..11: k < 6 is the outer circle of leg k, k >= 6 the inner circle of leg k - 6.
_IS_INNER = np.arange(12) >= 6
# For each circle k, the ten circles of the other legs (a circle never meets its partner: they
# are concentric with different radii): the outer circles of legs k+1 .. k+5 (mod 6), then their
# inner circles. Built with rolls rather than a gather (see _others).
_OTHER_CIRCLES = np.array([[kind * 6 + (k % 6 + s) % 6 for kind in (0, 1) for s in range(1, 6)]
                           for k in range(12)])  # (12, 10)
_PAIRS = np.array(list(itertools.combinations(range(6), 2)))  # (15, 2)
_TRIPLES = np.array(list(itertools.combinations(range(6), 3)))  # (20, 3)
# Endpoints on a circle: the starts (first 10) and then the ends of its 10 intervals.
_END_SIGN = np.where(np.arange(20) < 10, -1.0, 1.0)
_END_IS_START = (np.arange(20) < 10)[:, None]  # (20, 1)
_END_SRC_FIRST = (np.arange(20) % 10)[:, None] <= np.arange(10)[None, :]  # (20, 10): source <= interval


def _others(x):
    """Per-circle values x (12, ...) -> the values of each circle's ten others (12, 10, ...),
    in :data:`_OTHER_CIRCLES` order. Rolls and concatenations instead of ``x[_OTHER_CIRCLES]``:
    under ``vmap`` a gather there made XLA transpose the batch and ran ~4x slower on CPU."""
    x2 = x.reshape((2, 6) + x.shape[1:])  # (kind, leg, ...)
    o = jnp.stack([jnp.roll(x2, -s, axis=1) for s in range(1, 6)], axis=2)  # (kind, leg, 5, ...)
    o = jnp.moveaxis(o, 0, 1).reshape((6, 10) + x.shape[1:])  # (leg, 10, ...)
    return jnp.concatenate([o, o], axis=0)


def _safe_sqrt(x):
    """sqrt(max(x, 0)) with a finite (zero) gradient at and below 0."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def _rotation_matrix(rotation, dtype):
    """``None`` (identity), XYZ Euler angles (3,) rad, or a (3, 3) matrix -> (3, 3)."""
    if rotation is None:
        return jnp.eye(3, dtype=dtype)
    rotation = jnp.asarray(rotation, dtype=dtype)
    if rotation.shape == (3, 3):
        return rotation
    if rotation.shape == (3,):
        return xyz_to_matrix(rotation)
    raise ValueError(f"rotation must be None, XYZ Euler angles (3,) or a matrix (3, 3), got shape {rotation.shape}")


def _dtype(*xs):
    return jnp.result_type(*[jnp.asarray(x) for x in xs], float)


def shell_centres(A, B, rotation=None):
    """Centres ``c_i = a_i - R b~_i`` (6, 3) m of the legs' spherical shells.

    Args:
      A: (6, 3) base joints, base frame, m. B: (6, 3) top joints, platform frame, m.
      rotation: platform orientation: ``None`` (identity), XYZ Euler angles ``(phi, theta, psi)``
        (3,) rad (``R = Rx(phi) Ry(theta) Rz(psi)``), or a rotation matrix (3, 3).
    """
    dt = _dtype(A, B)
    A, B = jnp.asarray(A, dt), jnp.asarray(B, dt)
    R = _rotation_matrix(rotation, dt)
    return A - B @ R.T


def inside_workspace(A, B, positions, l_min, l_max, rotation=None, floor=DEFAULT_FLOOR):
    """Whether platform positions lie in the positional workspace above ``floor``.

    Args:
      A, B, rotation: as :func:`shell_centres`. positions: (..., 3) platform-frame origins in the
        base frame, m. l_min, l_max: leg length range, m. floor: :data:`WORKSPACE_FLOORS`.

    Returns:
      bool (...,): every leg length in ``[l_min, l_max]`` and the position above the floor
      (``p_z > max_i c_i,z``, or ``p_z >= 0`` for ``"base_plane"``).
    """
    c = shell_centres(A, B, rotation)
    p = jnp.asarray(positions, c.dtype)
    d2 = jnp.sum((p[..., None, :] - c) ** 2, axis=-1)  # (..., 6)
    ok = jnp.all((d2 >= l_min**2) & (d2 <= l_max**2), axis=-1)
    above = (p[..., 2] > jnp.max(c[:, 2])) if floor == "shell_centres" else (
        p[..., 2] >= _floor_height(c, floor))
    return ok & above


# ------------------------------------------------------------------ z range

def _highest_point_of_balls(c, radius):
    """Highest z of the intersection of the balls ``|p - c_i| <= radius`` (c (6, 3)); ``-inf``
    when the intersection is empty.

    The highest point of an intersection of balls has one, two or three active spheres (generic
    position; more only in degenerate cases, where the point is still one of these candidates):
    the top of one sphere, the highest point of the circle where two spheres meet, or one of
    the two points where three spheres meet. The maximum of ``z`` over the candidates that lie
    in every ball is therefore the exact top. 6 + 15 + 40 candidates, fixed shapes.
    """
    dt = c.dtype
    r2 = radius**2
    ez = jnp.array([0.0, 0.0, 1.0], dt)
    # one sphere: its top
    cand1 = c + radius * ez
    # two spheres: the highest point of their intersection circle
    ci, cj = c[_PAIRS[:, 0]], c[_PAIRS[:, 1]]
    dv = cj - ci
    d2 = jnp.sum(dv * dv, -1)
    ok_d = d2 > (COINCIDENT_TOL * radius) ** 2
    n = dv / jnp.sqrt(jnp.where(ok_d, d2, 1.0))[:, None]
    h2 = r2 - d2 / 4  # equal radii: the circle's centre is the midpoint
    up = ez - n[:, 2:3] * n  # vertical direction projected onto the circle's plane
    up_n2 = jnp.sum(up * up, -1)
    ok_up = up_n2 > 1e-12  # else the pair is one above the other: the circle is horizontal
    up = jnp.where(ok_up[:, None], up / jnp.sqrt(jnp.where(ok_up, up_n2, 1.0))[:, None], 0.0)
    cand2 = 0.5 * (ci + cj) + _safe_sqrt(h2)[:, None] * up
    ok2 = ok_d & (h2 >= 0)
    # three spheres: trilateration, both solutions
    p0, p1, p2 = c[_TRIPLES[:, 0]], c[_TRIPLES[:, 1]], c[_TRIPLES[:, 2]]
    u, v = p1 - p0, p2 - p0
    w = jnp.cross(u, v)
    w2 = jnp.sum(w * w, -1)
    uu, vv = jnp.sum(u * u, -1), jnp.sum(v * v, -1)
    ok_w = w2 > 1e-10 * uu * vv  # not (nearly) collinear: those meet in a circle or not at all
    w2s = jnp.where(ok_w, w2, 1.0)
    # point in the plane of the centres equidistant from all three (circumcentre)
    cc = p0 + (jnp.cross(w, u) * vv[:, None] + jnp.cross(v, w) * uu[:, None]) / (2 * w2s[:, None])
    q2 = r2 - jnp.sum((cc - p0) ** 2, -1)
    off = _safe_sqrt(q2)[:, None] * w / jnp.sqrt(w2s)[:, None]
    cand3 = jnp.concatenate([cc + off, cc - off])
    ok3 = jnp.tile(ok_w & (q2 >= 0), 2)
    cand = jnp.concatenate([cand1, cand2, cand3])  # (61, 3)
    ok = jnp.concatenate([jnp.ones(6, bool), ok2, ok3])
    inside = jnp.all(jnp.sum((cand[:, None, :] - c) ** 2, -1) <= r2 * (1 + 1e-6), axis=-1)
    return jnp.max(jnp.where(ok & inside, cand[:, 2], -jnp.inf))


def workspace_z_range(A, B, l_min, l_max, rotation=None, floor=DEFAULT_FLOOR):
    """Height range ``(z_lo, z_hi)`` (m) that contains the workspace above ``floor``.

    ``z_lo`` is the floor's height (``max_i c_i,z`` for ``"shell_centres"``, 0 for
    ``"base_plane"``). ``z_hi`` is the highest point of the
    intersection of the six outer balls ``|p - c_i| <= l_max`` (exact; never above
    ``min_i c_i,z + l_max``); the inner spheres are ignored there, so ``z_hi`` can only be an
    over-estimate, and only when an inner sphere bounds the top. Empty workspace: ``z_hi = z_lo``.
    """
    c = shell_centres(A, B, rotation)
    del l_min  # the inner spheres do not enter (see above)
    z_lo = _floor_height(c, floor)
    z_top = _highest_point_of_balls(c, jnp.asarray(l_max, c.dtype))
    z_hi = jnp.clip(z_top, z_lo, jnp.min(c[:, 2]) + l_max)
    return z_lo, jnp.maximum(z_hi, z_lo)


# ------------------------------------------------------------------ exact slice area

def _slice_area_centred(cxy, dz, active, l_min, l_max):
    """Area of the intersection of the annuli of one slice (Green's theorem on its arcs).

    Args:
      cxy: (6, 2) annulus centres, m (best centred near the region: the Green integral's
        translation-dependent terms then stay small, which matters in float32).
      dz: (6,) height of the slice above each shell centre, m.
      active: (6,) bool, False for a leg whose shell duplicates a lower-indexed leg's.
      l_min, l_max: leg length range, m.

    How: on circle k (centre c, radius r, angle t counter-clockwise) each circle j of another
    leg allows one interval of angles: inside outer circle j, ``[phi - alpha, phi + alpha]``
    (``phi`` the direction of centre j, ``alpha`` the half-angle of the chord the circles
    share); outside inner circle j, the complement; when the circles do not meet, the whole
    circle or nothing. Circle k's share of the boundary is the intersection F of its ten
    intervals, and

        int_F 1/2 (x dy - y dx) = 1/2 int_F (r^2 + r (c_x cos t + c_y sin t)) dt
                                = 1/2 [sum_ends G(t) - sum_starts G(t) + 2 pi r^2 w],
        G(t) = r^2 t + r (c_x sin t - c_y cos t),

    where the starts and ends of F are the intervals' starts and ends that lie in every other
    interval (closed), and ``w = 1`` when F runs across the cut at t = -pi (angles live in
    [-pi, pi)), i.e. when every interval is the full circle or crosses the cut. No sorting:
    20 endpoints x 10 interval tests per circle. Membership compares the same floating-point
    angles both ways (the sign of ``(t - lo) (hi - t)``), so nearly equal endpoints are
    ordered consistently and exactly one of them counts; exact ties (several circles through
    one point, which symmetric designs have at isolated heights) are broken by index, and an
    end meeting a start counts both, which cancel. Duplicated legs (``active``) are removed
    beforehand. An outer circle equal to an
    inner one (co-centred in the plane, at the one height where their radii agree) bounds a
    sliver of zero area: each gives the other the empty interval.
    """
    dt = cxy.dtype
    two_pi = 2.0 * jnp.pi
    tol_c2 = (COINCIDENT_TOL * l_max) ** 2
    tol_r2 = COINCIDENT_TOL * l_max**2
    ro2 = l_max**2 - dz**2
    ri2 = jnp.maximum(l_min**2 - dz**2, 0.0)  # 0: no inner circle at this height
    r2 = jnp.concatenate([jnp.maximum(ro2, 0.0), ri2])  # (12,)
    r = _safe_sqrt(r2)
    valid = (r2 > 0) & jnp.concatenate([active, active])  # circles that exist (and count)
    cc = jnp.concatenate([cxy, cxy])  # (12, 2)
    sign = jnp.asarray(np.where(_IS_INNER, -1.0, 1.0), dt)  # inner circles run clockwise

    # ---- circle k (rows) against the 10 circles j of the other legs (columns): (12, 10)
    oc = _OTHER_CIRCLES
    D = _others(cc) - cc[:, None, :]  # from centre k to centre j
    d2 = jnp.sum(D * D, -1)
    rk2, rj2 = r2[:, None], _others(r2)
    rk, rj = r[:, None], _others(r)
    vk, vj = valid[:, None], _others(valid)
    j_inner = jnp.asarray(_IS_INNER[oc])
    apart = d2 > tol_c2
    meet = vk & vj & apart & ((rk - rj) ** 2 < d2) & (d2 < (rk + rj) ** 2)
    k_in_j = (rj >= rk) & (d2 <= (rj - rk) ** 2)  # circle k inside disc j (when not meeting)
    # the constraint "inside outer j" / "outside inner j" holds on all of circle k:
    full = jnp.where(j_inner, ~vj | ~k_in_j, ~vj | k_in_j)
    coincident = vk & vj & ~apart & (jnp.abs(rk2 - rj2) <= tol_r2)
    same_kind = j_inner == jnp.asarray(_IS_INNER)[:, None]
    higher = jnp.asarray(oc > np.arange(12)[:, None])
    full = jnp.where(coincident, same_kind & higher, full) & ~meet

    # The two points where circles k and j cross, from a formula symmetric in (k, j), so that
    # circle j's computation of the same vertex gives the same point (to rounding): the
    # contour then closes exactly. Angles from independent arc-cosines on each circle do not
    # close it near tangency (an angle error ~ eps / alpha), and the gap is an area error of
    # |vertex| x gap, ~1e-4 relative in float32.
    d2s = jnp.where(apart, d2, 1.0)
    mid = 0.5 * (cc[:, None, :] + _others(cc)) + (0.5 * (rk2 - rj2) / d2s)[..., None] * D
    h2 = ((rk + rj) ** 2 - d2) * (d2 - (rk - rj) ** 2) / (4.0 * d2s)  # half chord squared
    h_n = (_safe_sqrt(jnp.where(meet, h2, 0.0)) / jnp.sqrt(d2s))[..., None] * jnp.stack(
        [-D[..., 1], D[..., 0]], axis=-1)  # half chord along the left normal of k -> j
    left, right = mid + h_n, mid - h_n  # at phi + alpha and phi - alpha on circle k
    # inside outer j: from right to left (counter-clockwise); outside inner j: left to right
    jin = j_inner[..., None]
    start = jnp.where(jin, left, right)
    end = jnp.where(jin, right, left)

    def angle(v):  # angle of v about centre k, in [-pi, pi); finite gradient when not meeting
        rel = v - cc[:, None, :]
        x = jnp.where(meet, rel[..., 0], 1.0)
        y = jnp.where(meet, rel[..., 1], 0.0)
        t = jnp.arctan2(y, x)
        return jnp.where(t >= jnp.pi, t - 2.0 * jnp.pi, t)

    lo, hi = angle(start), angle(end)
    crossing = lo > hi  # the interval runs across the cut at -pi

    # ---- which endpoints lie in every interval of circle k: (12, 20 endpoints, 10 intervals)
    # t in [lo, hi] (not crossing) or in [lo, pi) u [-pi, hi] (crossing) <=>
    # flip (t - lo) (hi - t) >= 0 with flip = -1 when crossing. Circles that do not meet get a
    # constant interval: full [-4, 4], empty [4, 5]. Exact ties (product 0: an endpoint on
    # another interval's end, e.g. several circles through one point of a symmetric design, or
    # on its own): a start on a start or an end on an end counts only for the lower-indexed
    # interval, so that one of them is counted; an end on a start counts (both do; they cancel).
    L = jnp.where(meet, lo, jnp.where(full, -4.0, 4.0))[:, None, :]
    H = jnp.where(meet, hi, jnp.where(full, 4.0, 5.0))[:, None, :]
    flip = jnp.where(meet & crossing, -1.0, 1.0).astype(dt)[:, None, :]
    P = jnp.concatenate([lo, hi], axis=1)[:, :, None]  # (12, 20, 1)
    prod = flip * (P - L) * (H - P)
    is_start, src_first = jnp.asarray(_END_IS_START), jnp.asarray(_END_SRC_FIRST)
    tie_ok = jnp.where(P == L, ~is_start | src_first, True) & jnp.where(P == H, is_start | src_first, True)
    inside = (prod > 0) | ((prod == 0) & tie_ok)
    counted = jnp.all(inside, axis=2) & jnp.concatenate([meet, meet], axis=1)  # (12, 20)
    w = jnp.all(full | (meet & crossing), axis=1) & valid  # (12,)

    # G = r^2 t + r (c_x sin t - c_y cos t) = r^2 t + c x V at the endpoint V
    end_sign = jnp.asarray(_END_SIGN, dt)
    V = jnp.concatenate([start, end], axis=1)  # (12, 20, 2)
    theta = jnp.sum(jnp.where(counted, end_sign * P[..., 0], 0.0), axis=1) + two_pi * w
    cross = cc[:, None, 0] * V[..., 1] - cc[:, None, 1] * V[..., 0]
    chord = jnp.sum(jnp.where(counted, end_sign * cross, 0.0), axis=1)
    area = 0.5 * jnp.sum(jnp.where(valid, sign * (r2 * theta + chord), 0.0))
    feasible = jnp.all(ro2 > 0)  # every leg reaches this height
    return jnp.where(feasible, jnp.maximum(area, 0.0), 0.0)


def _prepare(c, l_max):
    """Per-design slice data from the shell centres c (6, 3): planar centres shifted to their
    mean (6, 2), centre heights (6,), and which legs are not duplicates of a lower-indexed one
    (two legs with the same shell centre give identical annuli at every height)."""
    cxy = c[:, :2] - jnp.mean(c[:, :2], axis=0)
    dup = jnp.sum((c[:, None, :] - c[None, :, :]) ** 2, -1) <= (COINCIDENT_TOL * l_max) ** 2
    active = ~jnp.any(dup & jnp.asarray(np.tri(6, k=-1, dtype=bool)), axis=1)
    return cxy, c[:, 2], active


def _slice_area_prepared(prep, z, l_min, l_max, floor=DEFAULT_FLOOR):
    cxy, cz, active = prep
    area = _slice_area_centred(cxy, z - cz, active, l_min, l_max)
    above = (z > jnp.max(cz)) if floor == "shell_centres" else (z >= 0.0)
    return jnp.where(above, area, 0.0)


def slice_area(A, B, z, l_min, l_max, rotation=None, floor=DEFAULT_FLOOR):
    """Exact area (m^2) of the workspace slice at height ``z`` (m), a scalar.

    The slice is the intersection of six annuli (module docstring); it is empty (area 0) below
    the floor (``z <= max_i c_i,z`` for ``"shell_centres"``, ``z < 0`` for ``"base_plane"``)
    or when some leg cannot reach the height.

    Args:
      A, B, rotation: as :func:`shell_centres`. z: () slice height, base frame, m.
      l_min, l_max: leg length range, m. floor: :data:`WORKSPACE_FLOORS`.
    """
    c = shell_centres(A, B, rotation)
    _floor_height(c, floor)  # checked
    return _slice_area_prepared(_prepare(c, l_max), jnp.asarray(z, c.dtype), l_min, l_max, floor)


def slice_areas(A, B, zs, l_min, l_max, rotation=None, floor=DEFAULT_FLOOR):
    """Slice areas (n,) m^2 at heights ``zs`` (n,) m (e.g. to plot area against height)."""
    c = shell_centres(A, B, rotation)
    _floor_height(c, floor)  # checked
    zs = jnp.asarray(zs, c.dtype)
    prep = _prepare(c, l_max)
    return jax.vmap(lambda z: _slice_area_prepared(prep, z, l_min, l_max, floor))(zs)


# ------------------------------------------------------------------ volume

def _gauss_legendre01(n):
    """Gauss-Legendre nodes and weights on [0, 1] (numpy, n static)."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def _volume_nodes(c, z_lo, z_hi, l_min, n_slices, uniform_height):
    """Quadrature heights and weights (n_slices,) for the integral of the slice area over z.

    Why these panels: the slice area is continuous but not smooth where an inner circle
    vanishes (``z = c_i,z + l_min``): just below that height the holes' union shrinks like their
    radius ``sqrt(l_min^2 - (z - c_i,z)^2)``, so the area has a square-root cusp there (the
    sharp peak of the area-height curve), which caps any quadrature across it at a slow
    algebraic rate. The panels end at those heights, and the panel below them is mapped with
    ``z = z_p - L u^2`` (Gauss-Legendre in ``u``), which turns the square-root term into a smooth
    one. Above them the area is smooth up to the top (where it vanishes). Left are only the
    weaker, isolated events where two circles become tangent, ``(z - z_t)^(3/2)`` terms.

    ``uniform_height`` (static): all ``c_i,z`` equal (zero orientation and the same joint
    heights, as in every SPEC family) -> two panels ``[z_lo, z_p]``, ``[z_p, z_hi]``, half the
    nodes each. Otherwise the six cusps spread over ``[min, max] (c_i,z) + l_min`` and a third
    panel covers that band (a quarter, a quarter and half the nodes).
    """
    dt = c.dtype
    def clip(z):
        return jnp.clip(z, z_lo, z_hi)
    if uniform_height:
        z_p = clip(jnp.mean(c[:, 2]) + l_min)
        edges, counts = [z_lo, z_p, z_hi], [n_slices // 2, n_slices - n_slices // 2]
    else:
        z_a, z_b = clip(jnp.min(c[:, 2]) + l_min), clip(jnp.max(c[:, 2]) + l_min)
        n1 = max(n_slices // 4, 1)
        edges, counts = [z_lo, z_a, z_b, z_hi], [n1, n1, n_slices - 2 * n1]
    zs, ws = [], []
    for i, (n, a, b) in enumerate(zip(counts, edges[:-1], edges[1:])):
        if n <= 0:
            continue
        u, w = (jnp.asarray(v, dt) for v in _gauss_legendre01(n))
        length = b - a
        if i == 0:  # cluster at the cusp b
            zs.append(b - length * u**2)
            ws.append(w * 2.0 * length * u)
        else:
            zs.append(a + length * u)
            ws.append(w * length)
    return jnp.concatenate(zs), jnp.concatenate(ws)


def workspace_volume(A, B, l_min, l_max, rotation=None, n_slices=64, slice_batch=8,
                     floor=DEFAULT_FLOOR):
    """Volume (m^3) of the positional workspace above ``floor``: exact slice areas integrated
    over z.

    The height range is :func:`workspace_z_range` (the floor up to the exact top of the
    outer balls' intersection, so no node is wasted above the workspace and the area's
    vanishing at the top is a panel end rather than an interior kink); the quadrature is
    Gauss-Legendre on panels that end where the area has its square-root cusps, with a
    quadratic map on the panel below them (see ``_volume_nodes`` for why). Measured (float64)
    against the same rule at 1024 slices for the SPEC families' initial designs and 10 random
    in-bounds designs: at ``n_slices = 64`` relative errors of 1e-6 to 1e-5 for designs with a
    large workspace (SG4 x0: 3e-6) and up to 4e-4 for ones whose workspace is a small pocket
    (the area's onset from zero at the pocket's bottom is not located in closed form); at 32
    slices up to 2e-3, at 128 slices below 3e-5.

    Args:
      A, B, rotation: as :func:`shell_centres`. l_min, l_max: leg length range, m.
      n_slices: number of slices (static). ``rotation=None`` uses two panels, any given
        rotation three (the legs' cusps then sit at different heights).
      slice_batch: slices computed side by side (static; 0: all; default 8). A speed/memory knob that
        does not change the result: under ``vmap`` over many designs a smaller value keeps each
        step's intermediates small enough for the GPU's cache.
      floor: :data:`WORKSPACE_FLOORS` (static). With ``"base_plane"`` the slab between the
        base plane and the shells' highest centre gets a panel of its own (``max(2, n_slices
        // 8)`` more nodes; the area is smooth there, a function of ``(z - c_i,z)^2``), and the
        nodes above it are those of ``"shell_centres"``: the two volumes differ by the slab's
        integral alone.

    Returns:
      () volume, m^3; 0 for an empty workspace.
    """
    if n_slices < 2:
        raise ValueError(f"n_slices must be at least 2, got {n_slices}")
    c = shell_centres(A, B, rotation)
    _floor_height(c, floor)  # checked
    # the panels above the shells' centres are the same for both floors (the slab below them
    # gets its own panel)
    z_lo, z_hi = workspace_z_range(A, B, l_min, l_max, rotation, floor="shell_centres")
    if floor == "base_plane":  # centres below the base plane: the floor cuts the upper part
        z_lo = jnp.maximum(z_lo, 0.0)
        z_hi = jnp.maximum(z_hi, z_lo)
    zs, ws = _volume_nodes(c, z_lo, z_hi, l_min, n_slices, uniform_height=rotation is None)
    if floor == "base_plane":
        u, w = (jnp.asarray(v, c.dtype) for v in _gauss_legendre01(max(2, n_slices // 8)))
        slab = jnp.maximum(jnp.max(c[:, 2]), 0.0)  # its height; 0 when the centres are below the floor
        zs = jnp.concatenate([zs, z_lo - slab + slab * u])
        ws = jnp.concatenate([ws, w * slab])
    prep = _prepare(c, l_max)
    area = lambda z: _slice_area_prepared(prep, z, l_min, l_max, floor)  # noqa: E731
    if slice_batch <= 0 or slice_batch >= n_slices:
        areas = jax.vmap(area)(zs)
    else:
        areas = jax.lax.map(area, zs, batch_size=slice_batch)
    return jnp.sum(ws * areas)


def workspace_volume_grid(A, B, l_min, l_max, rotation=None, resolution=48, bounds=None,
                          floor=DEFAULT_FLOOR):
    """Workspace volume (m^3) by counting grid-cell centres inside all shells (a cross-check).

    Independent of the slice machinery: only :func:`inside_workspace` at the centres of
    ``resolution^3`` cells (``resolution`` static) of the box ``bounds = (lower (3,), upper (3,))``
    m if given, else the intersection of the outer balls' bounding boxes, from the floor's
    height (``floor``, :data:`WORKSPACE_FLOORS`) up to ``min_i c_i,z + l_max``. One z-layer at a time
    (``lax.map``): resolution 128 holds ~128^2 x 6 distances at once. Its error is that of a
    cell count, ~1e-3 relative at resolution 128 for the SPEC designs; not differentiable.
    """
    c = shell_centres(A, B, rotation)
    dt = c.dtype
    if bounds is None:
        lo = jnp.max(c, axis=0) - l_max
        hi = jnp.min(c, axis=0) + l_max
        lo = lo.at[2].set(_floor_height(c, floor))
    else:
        lo, hi = (jnp.asarray(b, dt) for b in bounds)
    hi = jnp.maximum(hi, lo)
    n = resolution
    h = (hi - lo) / n
    centres = lo[:, None] + h[:, None] * (jnp.arange(n, dtype=dt) + 0.5)  # (3, n)
    X, Y = jnp.meshgrid(centres[0], centres[1], indexing="ij")
    xy = jnp.stack([X.ravel(), Y.ravel()], -1)  # (n^2, 2)

    def layer(z):
        p = jnp.concatenate([xy, jnp.full((xy.shape[0], 1), z, dt)], axis=1)
        return jnp.sum(inside_workspace(A, B, p, l_min, l_max, rotation, floor))

    counts = jax.lax.map(layer, centres[2])
    return jnp.sum(counts).astype(dt) * jnp.prod(h)
