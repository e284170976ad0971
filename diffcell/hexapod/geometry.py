"""The five hexapod geometry families (SPEC §2.1): design variables, bounds, and
``build(params) -> (A, B)``.

``A`` (6, 3) are the base (universal) joint centres in the base frame, ``B`` (6, 3) the top
(spherical) joint centres in the platform frame, in metres; leg ``i`` joins ``A[i]`` to
``B[i]``. ``A[:, 2] = 0.040`` and ``B[:, 2] = -0.0185`` for every family.

Angles are radians and lengths metres inside; the SPEC's degree/millimetre tables are
converted here, once. ``build`` is a pure JAX function: ``jax.vmap(g.build)(params)`` builds a
batch of designs.

Families: ``"sg4"``, ``"sg8"``, ``"oa12"``, ``"gd26"`` (bounds of the edge points depend on the
triangle sides; see :meth:`Geometry.bounds`), ``"gd26u"`` (the same family reparameterised with
every variable in a fixed box: each edge coordinate becomes its fraction ``t in [0, 1]`` between
its side-dependent bounds) and ``"msp6"``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "BASE_JOINT_Z",
    "TOP_JOINT_Z",
    "LEG_LENGTH_RANGE",
    "INITIAL_POSE",
    "INITIAL_A_XY",
    "INITIAL_B_XY",
    "Geometry",
    "geometry",
    "FAMILIES",
]

BASE_JOINT_Z = 0.040  # m, base frame
TOP_JOINT_Z = -0.0185  # m, platform frame
LEG_LENGTH_RANGE = (0.45, 0.70)  # m
INITIAL_POSE = np.array([0.0, 0.0, 0.5125, 0.0, 0.0, 0.0])  # m, rad (XYZ Euler)

# SPEC §2.1 table of the initial design (m): base joints, and top joints in the base frame
# at the initial pose (z = 0.494), rounded to 0.1 mm by the source.
INITIAL_A_XY = np.array([[-0.0850, -0.1472], [-0.1700, 0.0], [-0.0850, 0.1472],
                         [0.0850, 0.1472], [0.1700, 0.0], [0.0850, -0.1472]])
INITIAL_B_XY = np.array([[-0.0418, -0.0498], [-0.0640, -0.0113], [-0.0222, 0.0611],
                         [0.0222, 0.0611], [0.0640, -0.0113], [0.0418, -0.0498]])

_D = math.pi / 180.0
SQ3 = math.sqrt(3.0)


@dataclasses.dataclass(frozen=True, eq=False)
class Geometry:
    """A hexapod geometry family.

    Attributes:
      name: family key.
      names: design-variable names (k,).
      lower, upper: (k,) fixed bounds (SI: m, rad). For ``gd26`` the edge-point entries are the
        loosest bounds over all admissible sides; the tight ones are ``bounds(params)``.
      x0: (k,) initial design: the SPEC's initial hexapod where the family can express it,
        else the centre of the bounds (GD2+6: sides at their centres, edge points a quarter of
        the way between their bounds, since the midpoint layout is architecturally singular).
      build: ``params (k,) -> (A (6, 3), B (6, 3))``.
      bounds: ``params (k,) -> (lower (k,), upper (k,))``, the bounds that apply to this design
        (equal to ``lower, upper`` except for ``gd26``).
    """

    name: str
    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    x0: np.ndarray
    build: Callable
    bounds: Callable
    expresses_initial_design: bool

    @property
    def dim(self) -> int:
        return len(self.names)

    def in_bounds(self, params, tol: float = 1e-12):
        """True where ``params`` (..., k) satisfies this design's (possibly dependent) bounds."""
        params = jnp.asarray(params)
        lo, hi = jnp.vectorize(self.bounds, signature="(k)->(k),(k)")(params)
        return jnp.all((params >= lo - tol) & (params <= hi + tol), axis=-1)

    def check(self, params) -> None:
        """Raise ``ValueError`` naming the variables of ``params`` (k,) outside their bounds."""
        p = np.asarray(params, dtype=float)
        if p.shape != (self.dim,):
            raise ValueError(f"{self.name}: expected {self.dim} design variables {self.names}, got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError(f"{self.name}: design variables must be finite, got {p.tolist()}")
        lo, hi = (np.asarray(b) for b in self.bounds(jnp.asarray(p)))
        bad = [f"{n}={v:.6g} not in [{l:.6g}, {h:.6g}]"
               for n, v, l, h in zip(self.names, p, lo, hi) if not (l - 1e-12 <= v <= h + 1e-12)]
        if bad:
            raise ValueError(f"{self.name}: design outside its bounds: " + "; ".join(bad))


def _fixed_bounds(lower, upper):
    lo, hi = jnp.asarray(lower), jnp.asarray(upper)
    return lambda params: (lo.astype(jnp.result_type(params, float)), hi.astype(jnp.result_type(params, float)))


def _stack_joints(xy, z):
    xy = jnp.asarray(xy)
    return jnp.concatenate([xy, jnp.full(xy.shape[:-1] + (1,), z, xy.dtype)], axis=-1)


def _polar(angles, radius):
    return jnp.stack([radius * jnp.cos(angles), radius * jnp.sin(angles)], axis=-1)


def _mirror_y(xy3):
    """Joints 1-3 (3, 2) -> joints 1-6 with 4-6 mirrored about the y axis (4<-3, 5<-2, 6<-1)."""
    mirrored = xy3[::-1] * jnp.array([-1.0, 1.0])
    return jnp.concatenate([xy3, mirrored], axis=0)


# --------------------------------------------------------------------------- SG4

def _sg4_angles(t):
    return jnp.stack([math.pi / 2 - t, -math.pi / 6 + t, -math.pi / 6 - t,
                      -5 * math.pi / 6 + t, -5 * math.pi / 6 - t, math.pi / 2 + t])


def _sg4_build(p):
    th_b, th, rho_b, rho = p[0], p[1], p[2], p[3]
    A = _stack_joints(_polar(_sg4_angles(th_b), rho_b), BASE_JOINT_Z)
    B = _stack_joints(_polar(_sg4_angles(th), rho), TOP_JOINT_Z)
    return A, B


# --------------------------------------------------------------------------- SG8

def _sg8_build(p):
    ta, tb, rho_b, rho = p[0:3], p[3:6], p[6], p[7]
    a3 = _polar(ta, rho_b)
    b3 = _polar(tb, rho)
    return _stack_joints(_mirror_y(a3), BASE_JOINT_Z), _stack_joints(_mirror_y(b3), TOP_JOINT_Z)


# --------------------------------------------------------------------------- OA12

def _oa12_build(p):
    a3 = p[0:6].reshape(3, 2)
    b3 = p[6:12].reshape(3, 2)
    return _stack_joints(_mirror_y(a3), BASE_JOINT_Z), _stack_joints(_mirror_y(b3), TOP_JOINT_Z)


# --------------------------------------------------------------------------- GD2+6

GD_PB_BASE = 0.04  # m, pB_b
GD_PB_TOP = 0.03  # m, pB


def _gd26_edge_bounds(l_b, l):
    """Side-dependent bounds of (a_x2, a_x4, a_x6, b_x1, b_x3, b_x5) (SPEC §2.1)."""
    c60, s30 = math.cos(math.pi / 3), math.sin(math.pi / 6)
    lo = jnp.stack([-l_b / 2 + GD_PB_BASE, -l_b / 2 + GD_PB_BASE * c60, GD_PB_BASE * s30 + 0 * l_b,
                    GD_PB_TOP * s30 + 0 * l, -l / 2 + GD_PB_TOP, -l / 2 + GD_PB_TOP * c60])
    hi = jnp.stack([l_b / 2 - GD_PB_BASE, -GD_PB_BASE * s30 + 0 * l_b, l_b / 2 - GD_PB_BASE * c60,
                    l / 2 - GD_PB_TOP * c60, l / 2 - GD_PB_TOP, -GD_PB_TOP * s30 + 0 * l])
    return lo, hi


GD_X0_FRACTION = 0.25  # where x0 puts each edge point between its bounds (see _make)
GD_SIDES_LOWER = np.array([0.30, 0.20])
GD_SIDES_UPPER = np.array([0.70, 0.44])


def _gd26_bounds(p):
    lo_e, hi_e = _gd26_edge_bounds(p[0], p[1])
    dt = jnp.result_type(p, float)
    lo = jnp.concatenate([jnp.asarray(GD_SIDES_LOWER, dt), lo_e.astype(dt)])
    hi = jnp.concatenate([jnp.asarray(GD_SIDES_UPPER, dt), hi_e.astype(dt)])
    return lo, hi


def _gd26_build(p):
    l_b, l, ax2, ax4, ax6, bx1, bx3, bx5 = (p[i] for i in range(8))
    hb, ht = l_b * SQ3 / 4, l * SQ3 / 4
    A_xy = jnp.stack([
        jnp.stack([l_b / 2, hb]),
        jnp.stack([ax2, hb]),
        jnp.stack([-l_b / 2, hb]),
        jnp.stack([ax4, -SQ3 * (l_b / 4 + ax4)]),
        jnp.stack([0.0 * l_b, -hb]),
        jnp.stack([ax6, SQ3 * (ax6 - l_b / 4)]),
    ])
    B_xy = jnp.stack([
        jnp.stack([bx1, SQ3 * (bx1 - l / 4)]),
        jnp.stack([l / 2, ht]),
        jnp.stack([bx3, ht]),
        jnp.stack([-l / 2, ht]),
        jnp.stack([bx5, -SQ3 * (l / 4 + bx5)]),
        jnp.stack([0.0 * l, -ht]),
    ])
    return _stack_joints(A_xy, BASE_JOINT_Z), _stack_joints(B_xy, TOP_JOINT_Z)


def _gd26u_to_gd26(p):
    lo_e, hi_e = _gd26_edge_bounds(p[0], p[1])
    return jnp.concatenate([p[:2], lo_e + p[2:] * (hi_e - lo_e)])


def gd26_to_unit(params):
    """GD2+6 design (8,) -> its fixed-bounds reparameterisation (8,) (edge fractions in [0, 1])."""
    lo_e, hi_e = _gd26_edge_bounds(params[0], params[1])
    return jnp.concatenate([params[:2], (params[2:] - lo_e) / (hi_e - lo_e)])


def gd26_from_unit(params):
    """Inverse of :func:`gd26_to_unit`."""
    return _gd26u_to_gd26(params)


# --------------------------------------------------------------------------- MSP6

def _msp6_build(p):
    beta, gamma, rbe, rbi, re, ri = (p[i] for i in range(6))
    base_angles = jnp.array([0.0, 2 * math.pi / 3, 4 * math.pi / 3], dtype=jnp.result_type(p, float))
    A_xy = jnp.concatenate([_polar(base_angles, rbe), _polar(base_angles, rbi)])
    B_xy = jnp.concatenate([_polar(base_angles - beta, re), _polar(base_angles + gamma, ri)])
    return _stack_joints(A_xy, BASE_JOINT_Z), _stack_joints(B_xy, TOP_JOINT_Z)


# --------------------------------------------------------------------------- registry

def _make():
    fams = {}
    sg4_lo = np.array([11 * _D, 17 * _D, 0.15, 0.06])
    sg4_hi = np.array([49 * _D, 43 * _D, 0.35, 0.22])
    # The SPEC's initial hexapod: base joints at 60-degree spacing (th_b = 30 deg) on 0.17 m,
    # top joints pairing 10 deg from them (th = 20 deg) on 0.065 m.
    fams["sg4"] = Geometry("sg4", ("th_b", "th", "rho_b", "rho"), sg4_lo, sg4_hi,
                           np.array([30 * _D, 20 * _D, 0.17, 0.065]), _sg4_build,
                           _fixed_bounds(sg4_lo, sg4_hi), True)
    tBb, tB = 11 * _D, 8 * _D  # assumed (SPEC: source table garbled)
    sg8_lo = np.array([-90 * _D + tBb, -30 * _D + tBb, 30 * _D + tBb,
                       -90 * _D + tB, -30 * _D + tB, 30 * _D + tB, 0.15, 0.06])
    sg8_hi = np.array([-30 * _D - tBb, 30 * _D - tBb, 90 * _D - tBb,
                       -30 * _D - tB, 30 * _D - tB, 90 * _D - tB, 0.35, 0.22])
    fams["sg8"] = Geometry("sg8", ("th_a1", "th_a2", "th_a3", "th_b1", "th_b2", "th_b3", "rho_b", "rho"),
                           sg8_lo, sg8_hi,
                           np.array([-60 * _D, 0.0, 60 * _D, -50 * _D, -10 * _D, 70 * _D, 0.17, 0.065]),
                           _sg8_build, _fixed_bounds(sg8_lo, sg8_hi), True)
    oa_lo = np.array([0.005, -0.3472, 0.07, -0.10, 0.005, 0.1072,
                      0.0018, -0.2198, 0.024, -0.0363, 0.0022, 0.0511])
    oa_hi = np.array([0.245, -0.1072, 0.35, 0.10, 0.245, 0.3472,
                      0.1818, -0.0398, 0.22, 0.0487, 0.1722, 0.2111])
    # Initial design in OA12 variables: joints 1-3 of the exact initial hexapod (right half).
    A0, B0 = _sg8_build(jnp.asarray(fams["sg8"].x0))
    oa_x0 = np.concatenate([np.asarray(A0)[:3, :2].ravel(), np.asarray(B0)[:3, :2].ravel()])
    fams["oa12"] = Geometry("oa12", ("a_x1", "a_y1", "a_x2", "a_y2", "a_x3", "a_y3",
                                     "b_x1", "b_y1", "b_x2", "b_y2", "b_x3", "b_y3"),
                            oa_lo, oa_hi, oa_x0, _oa12_build, _fixed_bounds(oa_lo, oa_hi), True)
    # GD2+6: loosest edge bounds over the admissible sides for the fixed box.
    lo_small, hi_small = (np.asarray(x) for x in _gd26_edge_bounds(GD_SIDES_LOWER[0], GD_SIDES_LOWER[1]))
    lo_big, hi_big = (np.asarray(x) for x in _gd26_edge_bounds(GD_SIDES_UPPER[0], GD_SIDES_UPPER[1]))
    gd_lo = np.concatenate([GD_SIDES_LOWER, np.minimum(lo_small, lo_big)])
    gd_hi = np.concatenate([GD_SIDES_UPPER, np.maximum(hi_small, hi_big)])
    sides0 = 0.5 * (GD_SIDES_LOWER + GD_SIDES_UPPER)
    lo0, hi0 = (np.asarray(x) for x in _gd26_edge_bounds(sides0[0], sides0[1]))
    # Not the box centre: with every edge point near its edge's midpoint a Griffis-Duffy
    # platform is architecturally singular (singular at every pose), a useless start.
    gd_x0 = np.concatenate([sides0, lo0 + GD_X0_FRACTION * (hi0 - lo0)])
    names = ("l_b", "l", "a_x2", "a_x4", "a_x6", "b_x1", "b_x3", "b_x5")
    fams["gd26"] = Geometry("gd26", names, gd_lo, gd_hi, gd_x0, _gd26_build, _gd26_bounds, False)
    u_lo = np.concatenate([GD_SIDES_LOWER, np.zeros(6)])
    u_hi = np.concatenate([GD_SIDES_UPPER, np.ones(6)])
    fams["gd26u"] = Geometry("gd26u", ("l_b", "l", "t_a2", "t_a4", "t_a6", "t_b1", "t_b3", "t_b5"),
                             u_lo, u_hi, np.concatenate([sides0, np.full(6, GD_X0_FRACTION)]),
                             lambda p: _gd26_build(_gd26u_to_gd26(p)), _fixed_bounds(u_lo, u_hi), False)
    msp_lo = np.array([0.0, 0.0, 0.24, 0.05, 0.16, 0.05])
    msp_hi = np.array([60 * _D, 60 * _D, 0.35, 0.18, 0.22, 0.12])
    fams["msp6"] = Geometry("msp6", ("beta", "gamma", "rho_bext", "rho_bint", "rho_ext", "rho_int"),
                            msp_lo, msp_hi, 0.5 * (msp_lo + msp_hi), _msp6_build,
                            _fixed_bounds(msp_lo, msp_hi), False)
    return fams


_FAMILIES = _make()
FAMILIES = tuple(_FAMILIES)


def geometry(name: str) -> Geometry:
    """The geometry family ``name`` (one of :data:`FAMILIES`)."""
    try:
        return _FAMILIES[name]
    except KeyError:
        raise ValueError(f"unknown hexapod geometry {name!r}: expected one of {', '.join(FAMILIES)}") from None
