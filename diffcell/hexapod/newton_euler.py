"""Closed-form Newton–Euler inverse dynamics of the hexapod, written for throughput.

The same rigid-body model as :mod:`diffcell.hexapod.dynamics` (platform + payload, six
chassis, six shafts, universal joints at ``a_i`` with the leg spin they impose), derived by
hand instead of by automatic differentiation, so that a design evaluation is a few hundred
fused element-wise operations per sample instead of nested ``jvp``/``vjp`` passes over small
matrix products and a batched LU solve. Tests check it against the Lagrangian and Kane routes
of :mod:`diffcell.hexapod.dynamics` (they agree to round-off).

Why written by hand: on a GPU the autodiff routes spend their time in tiny (3x3, 6x6) dot
products and solver calls that XLA cannot fuse, each of which reads and writes the whole
design batch from memory. Here every vector is a tuple of three arrays and every 6x6 solve is an
unrolled Householder QR, so XLA fuses a whole sample into one loop over designs.

Derivation (virtual power with the platform twist ``[v, omega]`` as generalised speeds):

* leg ``i``: ``d = b - a``, ``l = |d|``, ``u = d / l``; ``u' = P b' / l`` with
  ``P = I - u u^T``; ``u'' = (b'' - 2 l' u' - l'' u) / l``. Chassis centre of mass
  ``a + d_c u``, shaft centre of mass ``b - d_s u``.
* leg angular velocity through the universal joint ``R0 Rx(t1) Ry(t2)``:
  ``omega_L = u x u' + sigma u`` with the spin ``sigma = t1' sin t2 = kappa . u'`` (``kappa``
  from the hinge angles, perpendicular to ``u``). Both leg bodies are axisymmetric about ``u``,
  so their angular momentum is ``I_t (u x u') + I_a sigma u`` and its rate
  ``M = I_t (u x u'') + I_a (sigma' u + sigma u')``.
* the leg's inertia and weight seen at ``b_i`` (its partial velocities w.r.t. ``b'``):
  ``f_i = F_s + P (d_c F_c - d_s F_s) / l + ((M x u) + (M . u) kappa) / l`` with
  ``F = m (acc + g e_z)``.
* platform about the platform-frame origin, then ``J^T tau = Q - Q_ext`` with the geometric
  Jacobian rows ``[u_i, r_i x u_i]``, ``r_i = R b~_i``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from diffcell.hexapod.bodies import HexapodBodies
from diffcell.spatial import xyz_rate_matrix, xyz_to_matrix

__all__ = ["platform_motion", "leg_forces_and_lengths", "solve_householder", "singular_values_jacobi",
           "inverse_condition_numbers"]

GRAVITY = 9.81  # m/s^2 (same as diffcell.hexapod.dynamics.GRAVITY)


# Vectors are tuples (x, y, z) of equally broadcastable arrays: every operation is element-wise.
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _add(*vs):
    return tuple(sum(c) for c in zip(*vs))


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


def _matvec(M, v):
    """``M v`` with ``M`` a 3x3 nested tuple (rows) of arrays."""
    return tuple(M[r][0] * v[0] + M[r][1] * v[1] + M[r][2] * v[2] for r in range(3))


def _tmatvec(M, v):
    """``M^T v``."""
    return tuple(M[0][c] * v[0] + M[1][c] * v[1] + M[2][c] * v[2] for c in range(3))


def _rows(M):
    """(..., 3, 3) array -> nested tuple of (...) arrays."""
    return tuple(tuple(M[..., r, c] for c in range(3)) for r in range(3))


def _split(x):
    return (x[..., 0], x[..., 1], x[..., 2])


def platform_motion(pose, velocity, acceleration):
    """Rotation, position and twist rates of the platform: the per-sample quantities every
    design shares.

    Args:
      pose, velocity, acceleration: (S, 6) pose ``[p, phi, theta, psi]`` and its rates.

    Returns:
      dict with ``R`` (S, 3, 3), ``p``, ``v``, ``a`` (S, 3) m, m/s, m/s^2 and ``omega``,
      ``alpha`` (S, 3) rad/s, rad/s^2 (base axes).
    """
    def one(x, xd, xdd):
        T, Td = jax.jvp(xyz_rate_matrix, (x[3:],), (xd[3:],))
        return {"R": xyz_to_matrix(x[3:]), "p": x[:3], "v": xd[:3], "a": xdd[:3],
                "omega": T @ xd[3:], "alpha": T @ xdd[3:] + Td @ xd[3:]}

    return jax.vmap(one)(pose, velocity, acceleration)


def solve_householder(M, rhs, unroll: bool = True):
    """Solve ``M x = rhs`` for a small square system by Householder QR, element-wise.

    Args:
      M: n x n nested lists (rows) of equally shaped arrays. rhs: n arrays.
      unroll: ``True`` (default): every scalar operation written out (a straight-line
        program of ~n^3 / 3 multiply-adds, which XLA fuses with the rest of the sample);
        ``False``: the n reflections and the back substitution are ``lax.fori_loop``
        iterations over the stacked (n, n, ...) matrix, with one-hot masks instead of indexing
        (still element-wise over the batch). Same arithmetic up to the order of the sums.
        Measured on the 2-core CPU (SG4 leg forces along case I at dt = 0.02 s, 57 designs,
        CPU seconds): the rolled solve compiles in 3.2 s instead of 5.0 s but runs in 45 ms
        instead of 27 ms per batch; a sweep's GA runs ~50 generations per program, so the
        unrolled one is the better trade there (and keeps the sample in one fused kernel on a
        GPU).

    Returns:
      list of n arrays. No pivoting is needed for stability (QR); a singular ``M`` gives
      non-finite entries, which callers flag.
    """
    if unroll:
        return _solve_householder_implicit(M, rhs)
    n = len(rhs)
    Mx = jnp.stack([jnp.stack(list(row)) for row in M])  # (n, n, ...)
    b = jnp.stack(list(rhs))  # (n, ...)
    tail = (1,) * (b.ndim - 1)
    idx = jnp.arange(n)

    def mask(m):  # (n,) bool -> (n, 1, ...), broadcasting against (n, ...)
        return m.reshape((n,) + tail)

    def pick(x, m):  # the entry of x (n, ...) where the one-hot m is set -> (...)
        return jnp.sum(jnp.where(m, x, 0.0), axis=0)

    def reflect(k, carry):
        Mx, b, diag = carry
        ek, below, right = mask(idx == k), mask(idx >= k), mask(idx > k)
        col = jnp.sum(jnp.where(ek[None], Mx, 0.0), axis=1)  # column k, (n, ...)
        x = jnp.where(below, col, 0.0)
        x0 = pick(col, ek)
        norm = jnp.sqrt(jnp.sum(x * x, axis=0))
        alpha = jnp.where(x0 >= 0, -norm, norm)
        v = x - jnp.where(ek, alpha, 0.0)
        vv = norm * (norm + jnp.abs(x0)) * 2.0
        beta = jnp.where(vv > 0, 2.0 / jnp.where(vv > 0, vv, 1.0), 0.0)
        s = beta * jnp.sum(v[:, None] * Mx, axis=0)  # (n, ...) per column
        Mx = Mx - v[:, None] * jnp.where(right, s, 0.0)[None]  # columns j > k only
        b = b - (beta * jnp.sum(v * b, axis=0)) * v
        return Mx, b, jnp.where(ek, alpha, diag)

    Mx, b, diag = jax.lax.fori_loop(0, n, reflect, (Mx, b, jnp.zeros_like(b)))

    def substitute(i, out):
        k = n - 1 - i
        ek, right = mask(idx == k), mask(idx > k)
        row = jnp.sum(jnp.where(ek[:, None], Mx, 0.0), axis=0)  # row k, (n, ...)
        acc = pick(b, ek) - jnp.sum(jnp.where(right, row * out, 0.0), axis=0)
        return jnp.where(ek, acc / pick(diag, ek), out)

    out = jax.lax.fori_loop(0, n, substitute, jnp.zeros_like(b))
    return [out[i] for i in range(n)]


def _solve_householder_implicit(M, rhs):
    """The unrolled solve, differentiated implicitly (``lax.custom_linear_solve``): the JVP is
    ``x' = M^-1 (rhs' - M' x)`` and the VJP solves with ``M^T`` (a second unrolled QR), instead
    of differentiating through every scalar step of the factorisation. The same values (bit for
    bit) and gradients equal to 2e-14 relative; why: SG4's cost at the thesis sampling
    (``bench/implicit_solve.py``, 2-core CPU, float64) compiles its value and gradient in 0.71
    of the time and runs it in 0.86, and its forward-mode gradient runs 11x faster."""
    n = len(rhs)
    M = [list(row) for row in M]
    MT = [[M[j][i] for j in range(n)] for i in range(n)]

    def matvec(x):
        return [sum(M[i][j] * x[j] for j in range(n)) for i in range(n)]

    return jax.lax.custom_linear_solve(
        matvec, list(rhs), solve=lambda _, b: _solve_householder_unrolled(M, b),
        transpose_solve=lambda _, b: _solve_householder_unrolled(MT, b))


def _solve_householder_unrolled(M, rhs):
    """:func:`solve_householder` with every scalar operation written out."""
    n = len(rhs)
    M = [list(row) for row in M]
    b = list(rhs)
    diag = []
    for k in range(n):
        x = [M[r][k] for r in range(k, n)]
        norm = jnp.sqrt(sum(xi * xi for xi in x))
        alpha = jnp.where(x[0] >= 0, -norm, norm)
        v = [x[0] - alpha] + x[1:]
        vv = norm * (norm + jnp.abs(x[0])) * 2.0
        beta = jnp.where(vv > 0, 2.0 / jnp.where(vv > 0, vv, 1.0), 0.0)
        for j in range(k + 1, n):
            s = beta * sum(v[i] * M[k + i][j] for i in range(n - k))
            for i in range(n - k):
                M[k + i][j] = M[k + i][j] - s * v[i]
        s = beta * sum(v[i] * b[k + i] for i in range(n - k))
        for i in range(n - k):
            b[k + i] = b[k + i] - s * v[i]
        diag.append(alpha)
    out = [None] * n
    for k in reversed(range(n)):
        acc = b[k] - sum(M[k][j] * out[j] for j in range(k + 1, n))
        out[k] = acc / diag[k]
    return out


def leg_forces_and_lengths(A, B, bodies: HexapodBodies, R0, motion, force, force_point,
                           gravity: float = GRAVITY):
    """Leg forces and leg lengths along samples of a pose trajectory.

    Args:
      A, B: (6, 3) base / top joint centres (m). bodies: mass properties.
      R0: (6, 3, 3) universal-joint home frames (:func:`diffcell.hexapod.bodies.leg_home_frames`).
      motion: :func:`platform_motion` of the samples (leading axis S).
      force: (S, 3) external force (N, base axes) at ``force_point`` (3,) (platform frame, m).

    Returns:
      ``(tau, lengths)``: (S, 6) N leg forces (positive pushing the platform away from the
      base) and (S, 6) m leg lengths.
    """
    col = lambda x: x[:, None]  # per-sample (S,) -> (S, 1), broadcasts against legs (6,)
    Rs = _rows(motion["R"])
    Rc = tuple(tuple(col(e) for e in row) for row in Rs)
    p, v, acc = (tuple(col(e) for e in _split(motion[k])) for k in ("p", "v", "a"))
    w, al = (tuple(col(e) for e in _split(motion[k])) for k in ("omega", "alpha"))
    a, bt = _split(A), _split(B)
    R0m = _rows(R0)  # entries (6,)
    ez_g = (0.0, 0.0, gravity)

    r = _matvec(Rc, bt)  # (S, 6) each
    b = _add(p, r)
    d = _sub(b, a)
    l = jnp.sqrt(_dot(d, d))
    inv_l = 1.0 / l
    u = _scale(inv_l, d)
    bd = _add(v, _cross(w, r))
    bdd = _add(acc, _cross(al, r), _cross(w, _cross(w, r)))
    ld = _dot(u, bd)
    ud = _scale(inv_l, _sub(bd, _scale(ld, u)))
    ldd = _dot(ud, bd) + _dot(u, bdd)
    udd = _scale(inv_l, _sub(_sub(bdd, _scale(2.0 * ld, ud)), _scale(ldd, u)))

    # Spin through the universal joint, in home-frame coordinates w = R0^T u.
    wv, wd, wdd = _tmatvec(R0m, u), _tmatvec(R0m, ud), _tmatvec(R0m, udd)
    rho = wv[1] * wv[1] + wv[2] * wv[2]
    f = wv[0] / rho
    cross_rate = wv[1] * wd[2] - wv[2] * wd[1]
    sigma = f * cross_rate
    f_dot = wd[0] / rho - 2.0 * wv[0] * (wv[1] * wd[1] + wv[2] * wd[2]) / (rho * rho)
    sigma_dot = f_dot * cross_rate + f * (wv[1] * wdd[2] - wv[2] * wdd[1])
    zero = jnp.zeros_like(f)
    kappa = _matvec(R0m, (zero, -f * wv[2], f * wv[1]))

    m_c, m_s = bodies.chassis_mass, bodies.shaft_mass
    d_c, d_s = bodies.chassis_com, bodies.shaft_com
    I_t = bodies.chassis_inertia[0] + bodies.shaft_inertia[0]
    I_a = bodies.chassis_inertia[2] + bodies.shaft_inertia[2]
    F_c = _scale(m_c, _add(_scale(d_c, udd), ez_g))
    F_s = _scale(m_s, _add(_sub(bdd, _scale(d_s, udd)), ez_g))
    M = _add(_scale(I_t, _cross(u, udd)), _scale(I_a, _add(_scale(sigma_dot, u), _scale(sigma, ud))))
    lever = _sub(_scale(d_c, F_c), _scale(d_s, F_s))
    lever = _sub(lever, _scale(_dot(u, lever), u))
    rot = _add(_cross(M, u), _scale(_dot(M, u), kappa))
    f_leg = _add(F_s, _scale(inv_l, _add(lever, rot)))  # (S, 6)

    # Platform (top plate + payload) about the platform-frame origin.
    m_p = bodies.platform_mass
    r_cp = _matvec(Rc, _split(bodies.platform_com))
    a_cp = _add(acc, _cross(al, r_cp), _cross(w, _cross(w, r_cp)))
    F_p = _scale(m_p, _add(a_cp, ez_g))
    Ip = _rows(bodies.platform_inertia)
    I_w = lambda vec: _matvec(Rc, _matvec(Ip, _tmatvec(Rc, vec)))
    M_p = _add(I_w(al), _cross(w, I_w(w)))
    r_e = _matvec(Rc, _split(force_point))
    f_e = tuple(col(e) for e in _split(force))
    sum_legs = lambda x: jnp.sum(x, axis=-1)
    Q_v = _sub(_add(_squeeze(F_p), tuple(sum_legs(c) for c in f_leg)), _squeeze(f_e))
    Q_w = _add(_squeeze(_add(_cross(r_cp, F_p), M_p)), tuple(sum_legs(c) for c in _cross(r, f_leg)))
    Q_w = _sub(Q_w, _squeeze(_cross(r_e, f_e)))

    # J^T tau = Q: column i of J^T is [u_i, r_i x u_i].
    ru = _cross(r, u)
    JT = [[u[k][:, i] for i in range(6)] for k in range(3)] + [[ru[k][:, i] for i in range(6)] for k in range(3)]
    tau = solve_householder(JT, list(Q_v) + list(Q_w))
    return jnp.stack(tau, axis=-1), l


def _squeeze(vec):
    return tuple(c[:, 0] if c.ndim == 2 else c for c in vec)



def singular_values_jacobi(M, sweeps: int = 6):
    """Singular values of a small matrix by one-sided (Hestenes) Jacobi rotations, unrolled.

    Args:
      M: m x n nested lists (rows) of equally shaped arrays. sweeps: cyclic sweeps over the
        n (n - 1) / 2 column pairs (static; convergence is quadratic, 6 reach float64 round-off
        for the hexapod Jacobians, which are well inside 6x6).

    Returns:
      list of n arrays, the singular values in no particular order.

    Why by hand: a batched ``jnp.linalg.svd`` of 6x6 matrices is a solver call per batch that
    XLA cannot fuse with the rest of the evaluation; rotations of columns are element-wise.
    """
    n = len(M[0])
    cols = [[row[j] for row in M] for j in range(n)]

    def sweep(_, cols):  # one cyclic sweep; a loop over sweeps keeps the traced program small
        cols = [list(c) for c in cols]
        for p in range(n - 1):
            for q in range(p + 1, n):
                a = sum(x * x for x in cols[p])
                b = sum(x * x for x in cols[q])
                g = sum(x * y for x, y in zip(cols[p], cols[q]))
                small = jnp.abs(g) <= 1e-30 * (a + b) + 1e-300
                zeta = (b - a) / (2.0 * jnp.where(small, 1.0, g))
                t = jnp.where(zeta >= 0, 1.0, -1.0) / (jnp.abs(zeta) + jnp.sqrt(1.0 + zeta * zeta))
                t = jnp.where(small, 0.0, t)
                c = 1.0 / jnp.sqrt(1.0 + t * t)
                s = c * t
                cp, cq = cols[p], cols[q]
                cols[p] = [c * x - s * y for x, y in zip(cp, cq)]
                cols[q] = [s * x + c * y for x, y in zip(cp, cq)]
        return cols

    cols = jax.lax.fori_loop(0, sweeps, sweep, cols)
    return [jnp.sqrt(sum(x * x for x in col)) for col in cols]


def inverse_condition_numbers(A, B, poses, sweeps: int = 4):
    """``sigma_min / sigma_max`` (S,) of the geometric Jacobian at poses (S, 6), element-wise
    (same numbers as :func:`diffcell.hexapod.kinematics.inverse_condition_number`)."""
    R = jax.vmap(xyz_to_matrix)(poses[:, 3:])
    Rc = tuple(tuple(e[:, None] for e in row) for row in _rows(R))
    p = tuple(e[:, None] for e in _split(poses[:, :3]))
    r = _matvec(Rc, _split(B))
    d = _sub(_add(p, r), _split(A))
    u = _scale(1.0 / jnp.sqrt(_dot(d, d)), d)
    ru = _cross(r, u)
    J = [[u[k][:, i] for k in range(3)] + [ru[k][:, i] for k in range(3)] for i in range(6)]
    s = singular_values_jacobi(J, sweeps)
    s_min = s[0]
    s_max = s[0]
    for x in s[1:]:
        s_min, s_max = jnp.minimum(s_min, x), jnp.maximum(s_max, x)
    return s_min / s_max
