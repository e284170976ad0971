"""Positional workspace (SPEC §2.2): exact slice areas and volume against independent truths.

The references here share no code with ``diffcell.hexapod.workspace``: a scan-line
integration (exact chord lengths along many lines x = const, trapezoid across them), plain
2-D and 3-D grid counts, leg lengths from ``diffcell.hexapod.kinematics`` and closed forms
(annulus, lens, hemispherical shell).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.hexapod import geometry as geo
from diffcell.hexapod import workspace as ws
from diffcell.hexapod.kinematics import leg_lengths

L_MIN, L_MAX = geo.LEG_LENGTH_RANGE

# Compiled once and shared by the tests (eager dispatch of these op-heavy functions is slow).
volume = jax.jit(ws.workspace_volume, static_argnames=("n_slices",))
volume_grid = jax.jit(ws.workspace_volume_grid, static_argnames=("resolution",))
slice_area = jax.jit(ws.slice_area)
slice_areas = jax.jit(ws.slice_areas)
z_range = jax.jit(ws.workspace_z_range)
inside = jax.jit(ws.inside_workspace)
# The volume's gradient, at the default 64 slices (so that its finite differences and the
# one-by-one volumes of the vmap test share the forward program of the other tests), all slices
# side by side (slice_batch=0, a knob that changes only the speed: the program has no loop and
# compiles ~40 % faster; reverse mode through the default lax.map of slice batches is
# differentiated in tests/hexapod/test_design.py::test_batched_equals_one_by_one_and_gradients_are_finite).
grad_volume = jax.jit(jax.grad(lambda A, B, lmin, lmax: ws.workspace_volume(A, B, lmin, lmax, slice_batch=0),
                               argnums=(0, 1)))
grad_slice = jax.jit(jax.grad(ws.slice_area, argnums=(0, 1, 2, 3, 4)))
# Every grid count uses this resolution (one compile per rotation/bounds variant); its error, a
# cell count's, is ~1e-3 relative for the SPEC designs (workspace_volume_grid), well inside the
# 1e-2 the tests allow.
GRID_RES = 128


# ----------------------------------------------------------------------------- references

def _centres(A, B, angles=None):
    R = np.eye(3)
    if angles is not None:
        phi, th, psi = angles
        cx, sx, cy, sy, cz, sz = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
        Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        R = Rx @ Ry @ Rz
    return np.asarray(A, float) - np.asarray(B, float) @ R.T


def scanline_area(c, z, l_min=L_MIN, l_max=L_MAX, n_lines=40001):
    """Slice area by lines x = const: on each line the set allowed by all annuli is found
    exactly (breakpoints sorted, elementary pieces tested at their midpoints), its length is
    integrated across x with the trapezoid rule."""
    if z <= c[:, 2].max():
        return 0.0
    dz = z - c[:, 2]
    ro2, ri2 = l_max**2 - dz**2, l_min**2 - dz**2
    if np.any(ro2 <= 0):
        return 0.0
    ro = np.sqrt(ro2)
    x_lo, x_hi = np.max(c[:, 0] - ro), np.min(c[:, 0] + ro)
    if x_hi <= x_lo:
        return 0.0
    x = np.linspace(x_lo, x_hi, n_lines)
    dx2 = (x[:, None] - c[None, :, 0]) ** 2
    yo = np.sqrt(np.clip(ro2 - dx2, 0, None))
    yi = np.sqrt(np.clip(ri2 - dx2, 0, None))
    cy = c[None, :, 1]
    br = np.sort(np.concatenate([cy - yo, cy + yo, cy - yi, cy + yi], axis=1), axis=1)
    mid = 0.5 * (br[:, 1:] + br[:, :-1])
    dy = mid[..., None] - cy[:, None, :]
    ok = np.all((np.abs(dy) <= yo[:, None, :]) & (np.abs(dy) >= yi[:, None, :]), axis=2)
    length = np.sum(np.where(ok, br[:, 1:] - br[:, :-1], 0.0), axis=1)
    return float(np.trapezoid(length, x))


def grid_area(c, z, l_min=L_MIN, l_max=L_MAX, n=1200):
    """Slice area by counting cell centres of an n x n grid."""
    lo, hi = c[:, :2].max(0) - l_max, c[:, :2].min(0) + l_max
    xs = lo[0] + (hi[0] - lo[0]) * (np.arange(n) + 0.5) / n
    ys = lo[1] + (hi[1] - lo[1]) * (np.arange(n) + 0.5) / n
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    ok = np.ones_like(X, bool)
    for ci in c:
        d2 = (X - ci[0]) ** 2 + (Y - ci[1]) ** 2 + (z - ci[2]) ** 2
        ok &= (d2 >= l_min**2) & (d2 <= l_max**2)
    return ok.sum() * (hi[0] - lo[0]) * (hi[1] - lo[1]) / n**2


def _designs():
    """(label, A, B): the SPEC initial design, the x0 of the families that cannot express it,
    and random in-bounds designs of every family."""
    rng = np.random.default_rng(7)
    out = []
    for name in ("sg4", "gd26", "msp6"):
        g = geo.geometry(name)
        out.append((f"{name}-x0", *g.build(jnp.asarray(g.x0))))
    for name in ("sg4", "sg8", "oa12", "gd26u", "msp6"):
        g = geo.geometry(name)
        for k in range(2):
            x = g.lower + (g.upper - g.lower) * rng.random(g.dim)
            out.append((f"{name}-rand{k}", *g.build(jnp.asarray(x))))
    return out


DESIGNS = _designs()
ZS = (0.07, 0.25, 0.42, 0.50, 0.52, 0.60, 0.70)


# ----------------------------------------------------------------------------- slice area

# The x0 designs and the first random design of each family (the numpy scan line costs ~0.1 s a
# height; the second random designs add no other family or kind of design).
SCANLINE_DESIGNS = DESIGNS[:3] + DESIGNS[3::2]


@pytest.mark.parametrize("label,A,B", SCANLINE_DESIGNS, ids=[d[0] for d in SCANLINE_DESIGNS])
def test_slice_area_matches_scanline_integration(label, A, B):
    c = _centres(A, B)
    exact = np.asarray(slice_areas(A, B, jnp.asarray(ZS), L_MIN, L_MAX))
    ref = np.array([scanline_area(c, z) for z in ZS])
    assert np.any(ref > 1e-3)  # the heights do cut the workspace
    np.testing.assert_allclose(exact, ref, rtol=2e-5, atol=2e-7)


@pytest.mark.parametrize("label,A,B", DESIGNS[:4], ids=[d[0] for d in DESIGNS[:4]])
def test_slice_area_matches_plain_grid_count(label, A, B):
    c = _centres(A, B)
    for z in (0.30, 0.51, 0.65):
        ref = grid_area(c, z)
        # a cell-centre count is off by at most the cells the boundary crosses, in practice far less
        assert abs(float(slice_area(A, B, z, L_MIN, L_MAX)) - ref) < 2e-4 + 1e-3 * ref


def test_slice_area_with_rotation_matches_scanline():
    angles = np.deg2rad([8.0, -3.0, -1.0])  # case study I's final orientation
    for label, A, B in DESIGNS[:2] + DESIGNS[5:6]:
        c = _centres(A, B, angles)
        for z in (0.2, 0.48, 0.53, 0.62):
            got = float(slice_area(A, B, z, L_MIN, L_MAX, rotation=jnp.asarray(angles)))
            assert got == pytest.approx(scanline_area(c, z), rel=2e-5, abs=2e-7), (label, z)


def test_single_annulus_when_all_legs_are_co_centred():
    A = jnp.tile(jnp.array([0.1, -0.05, 0.04]), (6, 1))
    B = jnp.tile(jnp.array([0.02, 0.03, -0.0185]), (6, 1))
    cz = 0.04 + 0.0185
    for dz in (0.01, 0.3, 0.449):  # inner circle present
        assert float(slice_area(A, B, cz + dz, L_MIN, L_MAX)) == pytest.approx(
            np.pi * ((L_MAX**2 - dz**2) - (L_MIN**2 - dz**2)), rel=1e-12)
    for dz in (0.451, 0.6, 0.69):  # above l_min: a disc
        assert float(slice_area(A, B, cz + dz, L_MIN, L_MAX)) == pytest.approx(
            np.pi * (L_MAX**2 - dz**2), rel=1e-12)
    assert float(slice_area(A, B, cz + 0.71, L_MIN, L_MAX)) == 0.0  # out of reach
    assert float(slice_area(A, B, cz - 0.2, L_MIN, L_MAX)) == 0.0  # lower half excluded


def test_lens_of_two_leg_groups():
    """Legs 0-2 share one shell, legs 3-5 another: above l_min the slice is a lens."""
    c1, c2 = np.array([0.0, 0.0]), np.array([0.15, 0.05])
    A = jnp.array([[*c1, 0.04]] * 3 + [[*c2, 0.04]] * 3)
    B = jnp.zeros((6, 3)).at[:, 2].set(-0.0185)
    d = np.linalg.norm(c2 - c1)
    for dz in (0.5, 0.6, 0.68):
        r = np.sqrt(L_MAX**2 - dz**2)
        lens = 2 * r * r * np.arccos(d / (2 * r)) - 0.5 * d * np.sqrt(4 * r * r - d * d)
        assert float(slice_area(A, B, 0.0585 + dz, L_MIN, L_MAX)) == pytest.approx(lens, rel=1e-12)
    # below l_min the holes cut it: against the scan line
    z = 0.0585 + 0.3
    assert float(slice_area(A, B, z, L_MIN, L_MAX)) == pytest.approx(
        scanline_area(_centres(A, B), z), rel=2e-5)


def test_partly_duplicated_legs_and_disjoint_annuli():
    label, A, B = DESIGNS[5]
    A2, B2 = A.at[3].set(A[0]), B.at[3].set(B[0])  # leg 3 duplicates leg 0
    c = _centres(A2, B2)
    for z in (0.3, 0.5, 0.6):
        assert float(slice_area(A2, B2, z, L_MIN, L_MAX)) == pytest.approx(scanline_area(c, z), rel=2e-5)
    # one leg's shell moved far away: the annuli do not all meet
    A3 = A.at[2, 0].add(2.0)
    assert float(slice_area(A3, B, 0.5, L_MIN, L_MAX)) == 0.0
    assert float(volume(A3, B, L_MIN, L_MAX)) == 0.0


def test_six_circles_through_one_point():
    """SG4 is symmetric: all six shell centres lie at one radius from the axis, so at one height
    all six inner circles pass through the origin (a six-fold vertex of the boundary)."""
    label, A, B = DESIGNS[0]
    c = _centres(A, B)
    rho = np.linalg.norm(c[:, :2], axis=1)
    assert np.ptp(rho) < 1e-12
    z = float(c[0, 2] + np.sqrt(L_MIN**2 - rho[0] ** 2))  # a Python float, as elsewhere: one jit cache key
    ref = scanline_area(c, z)
    assert float(slice_area(A, B, z, L_MIN, L_MAX)) == pytest.approx(ref, rel=2e-5)
    a32 = slice_area(A.astype(jnp.float32), B.astype(jnp.float32), jnp.float32(z), L_MIN, L_MAX)
    assert float(a32) == pytest.approx(ref, rel=2e-5)


# ----------------------------------------------------------------------------- volume

volume_from = jax.jit(ws.workspace_volume, static_argnames=("n_slices", "floor"))
volume_grid_from = jax.jit(ws.workspace_volume_grid, static_argnames=("resolution", "floor"))


def test_hemispherical_shell_volume_when_all_legs_are_co_centred():
    """With the shells' centre plane as the floor, co-centred legs leave the upper half of one
    spherical shell."""
    A = jnp.tile(jnp.array([0.1, -0.05, 0.04]), (6, 1))
    B = jnp.tile(jnp.array([0.02, 0.03, -0.0185]), (6, 1))
    exact = 2.0 / 3.0 * np.pi * (L_MAX**3 - L_MIN**3)
    # The slice area is piecewise polynomial in z here and the panels end at its break, so the
    # quadrature is exact at any n_slices.
    assert float(volume_from(A, B, L_MIN, L_MAX, floor="shell_centres")) == pytest.approx(exact, rel=1e-10)
    assert float(volume_grid_from(A, B, L_MIN, L_MAX, resolution=GRID_RES, floor="shell_centres")) == (
        pytest.approx(exact, rel=1e-2))


def test_base_plane_floor_adds_the_slab_below_the_shell_centres():
    """Co-centred legs: the base-plane floor adds the shell's band between the base plane and
    its centre, pi (l_max^2 - l_min^2) h (closed form); the grid count (inside_workspace only)
    agrees; below the floor no slice has area."""
    A = jnp.tile(jnp.array([0.1, -0.05, 0.04]), (6, 1))
    B = jnp.tile(jnp.array([0.02, 0.03, -0.0185]), (6, 1))
    h = 0.04 + 0.0185
    exact = 2.0 / 3.0 * np.pi * (L_MAX**3 - L_MIN**3) + np.pi * (L_MAX**2 - L_MIN**2) * h
    assert float(volume_from(A, B, L_MIN, L_MAX, floor="base_plane")) == pytest.approx(exact, rel=1e-10)
    assert float(volume_grid_from(A, B, L_MIN, L_MAX, resolution=GRID_RES, floor="base_plane")) == (
        pytest.approx(exact, rel=1e-2))
    annulus = np.pi * (L_MAX**2 - L_MIN**2)
    areas = ws.slice_areas(A, B, jnp.array([-0.01, 0.01, h + 0.01]), L_MIN, L_MAX, floor="base_plane")
    np.testing.assert_allclose(np.asarray(areas), [0.0, annulus, annulus], rtol=1e-12)
    c = jnp.array([0.08, -0.08, h])
    below, above = c + jnp.array([L_MIN + 0.01, 0.0, -h - 1e-3]), c + jnp.array([L_MIN + 0.01, 0.0, -h + 1e-3])
    assert [bool(ws.inside_workspace(A, B, p, L_MIN, L_MAX, floor="base_plane")) for p in (below, above)] == [False, True]
    assert not bool(ws.inside_workspace(A, B, above, L_MIN, L_MAX, floor="shell_centres"))  # under the centres
    with pytest.raises(ValueError, match="workspace floor must be one of shell_centres, base_plane"):
        ws.workspace_volume(A, B, L_MIN, L_MAX, floor="ground")


def test_base_plane_floor_gives_the_thesis_volume_of_the_initial_design():
    """The thesis's V_W of the SPEC initial design, 0.20086 m^3, is counted from the base plane:
    within 0.5 % with that floor, 5 % low with the shell centres' plane; the grid count
    agrees with the slices."""
    label, A, B = DESIGNS[0]
    assert label == "sg4-x0"
    v = float(volume_from(A, B, L_MIN, L_MAX, floor="base_plane"))
    assert v == pytest.approx(0.20086, rel=5e-3)
    assert float(volume_grid_from(A, B, L_MIN, L_MAX, resolution=GRID_RES, floor="base_plane")) == (
        pytest.approx(v, rel=1e-2))
    assert float(volume_from(A, B, L_MIN, L_MAX, floor="shell_centres")) < 0.96 * 0.20086
    assert ws.DEFAULT_FLOOR == "base_plane" and float(volume(A, B, L_MIN, L_MAX)) == pytest.approx(
        float(volume_from(A, B, L_MIN, L_MAX, floor="base_plane")), rel=1e-12)   # the default


@pytest.mark.parametrize("idx", [0, 2, 9], ids=[DESIGNS[i][0] for i in (0, 2, 9)])
def test_volume_matches_grid_count(idx):
    label, A, B = DESIGNS[idx]
    v = float(volume(A, B, L_MIN, L_MAX))
    g = float(volume_grid(A, B, L_MIN, L_MAX, resolution=GRID_RES))
    assert v > 0.01
    assert v == pytest.approx(g, rel=1e-2)


def test_volume_with_rotation_matches_grid_count():
    label, A, B = DESIGNS[0]
    rot = jnp.deg2rad(jnp.array([8.0, -3.0, -1.0]))
    v = float(volume(A, B, L_MIN, L_MAX, rotation=rot))
    g = float(volume_grid(A, B, L_MIN, L_MAX, rotation=rot, resolution=GRID_RES))
    assert v == pytest.approx(g, rel=1e-2)
    assert v != pytest.approx(float(volume(A, B, L_MIN, L_MAX)), rel=1e-3)


def test_volume_quadrature_converges_with_n_slices():
    """Against the composite midpoint rule on 24 000 slices over the same range (error
    ~1e-6 here): the panels at the cusps make 64 slices enough for a few 1e-4 (worst on
    designs whose workspace bottom is a small pocket, e.g. GD2+6's x0) and 128 for 3e-5."""
    area = jax.jit(lambda A, B, zs: slice_areas(A, B, zs, L_MIN, L_MAX))
    for label, A, B in (DESIGNS[0], DESIGNS[1]):
        z_lo, z_hi = (float(v) for v in z_range(A, B, L_MIN, L_MAX))
        m = 24000
        zs = z_lo + (z_hi - z_lo) * (np.arange(m) + 0.5) / m
        ref = sum(float(area(A, B, jnp.asarray(chunk)).sum()) for chunk in np.split(zs, 8)) * (z_hi - z_lo) / m
        # 64 slices: the default, called as the other tests call it (an explicit n_slices=64 is
        # another jit cache key: another compile of the same program)
        vols = (volume(A, B, L_MIN, L_MAX), volume(A, B, L_MIN, L_MAX, n_slices=128))
        errs = [abs(float(v) / ref - 1) for v in vols]
        assert errs[0] < 5e-4 and errs[1] < 3e-5, (label, errs)


def test_z_range_brackets_the_workspace():
    for label, A, B in DESIGNS[:3]:
        z_lo, z_hi = (float(v) for v in z_range(A, B, L_MIN, L_MAX))
        c = _centres(A, B)
        assert z_lo == 0.0  # the base plane
        assert float(ws.workspace_z_range(A, B, L_MIN, L_MAX, floor="shell_centres")[0]) == (
            pytest.approx(c[:, 2].max()))
        assert z_hi <= c[:, 2].min() + L_MAX + 1e-12
        lo, hi = c[:, :2].max(0) - L_MAX, c[:, :2].min(0) + L_MAX
        xy = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 401), np.linspace(lo[1], hi[1], 401)), -1).reshape(-1, 2)
        def inside_at(z):
            p = np.concatenate([xy, np.full((len(xy), 1), z)], 1)
            return np.asarray(inside(A, B, jnp.asarray(p), L_MIN, L_MAX)).any()
        assert not inside_at(z_hi + 1e-4)
        assert inside_at(z_hi - 3e-3)  # the top is a point: a little below it there is room


def test_empty_workspace_is_zero_with_finite_gradient():
    label, A, B = DESIGNS[0]
    assert float(volume(A, B, 0.05, 0.06)) == 0.0  # legs far too short to meet
    gA, gB = grad_volume(A, B, 0.05, 0.06)
    assert np.all(np.isfinite(gA)) and np.all(np.isfinite(gB))
    z_lo, z_hi = z_range(A, B, 0.05, 0.06)
    assert float(z_hi) == float(z_lo)
    assert float(volume_grid(A, B, 0.05, 0.06, resolution=GRID_RES)) == 0.0


# ----------------------------------------------------------------------------- API

def test_inside_workspace_agrees_with_leg_lengths():
    label, A, B = DESIGNS[3]
    rng = np.random.default_rng(0)
    p = rng.uniform([-0.35, -0.35, -0.1], [0.35, 0.35, 0.8], size=(2000, 3))
    rot = np.deg2rad([5.0, -4.0, 10.0])
    lengths_at = jax.jit(jax.vmap(lambda q, angles: leg_lengths(A, B, jnp.concatenate([q, angles])), in_axes=(0, None)))
    for angles in (np.zeros(3), rot):
        lengths = lengths_at(jnp.asarray(p), jnp.asarray(angles))
        c = _centres(A, B, angles)
        expect = np.all((lengths >= L_MIN) & (lengths <= L_MAX), axis=1) & (p[:, 2] >= 0.0)
        got = inside(A, B, jnp.asarray(p), L_MIN, L_MAX, rotation=jnp.asarray(angles))
        assert got.shape == (2000,)
        assert 100 < expect.sum() < 1900
        np.testing.assert_array_equal(np.asarray(got), expect)
        above_centres = ws.inside_workspace(A, B, jnp.asarray(p), L_MIN, L_MAX, rotation=jnp.asarray(angles),
                                            floor="shell_centres")
        np.testing.assert_array_equal(np.asarray(above_centres), expect & (p[:, 2] > c[:, 2].max()))
    # a (3, 3) rotation matrix is accepted too
    from diffcell.spatial import xyz_to_matrix
    np.testing.assert_array_equal(
        np.asarray(inside(A, B, jnp.asarray(p), L_MIN, L_MAX, rotation=xyz_to_matrix(jnp.asarray(rot)))),
        np.asarray(inside(A, B, jnp.asarray(p), L_MIN, L_MAX, rotation=jnp.asarray(rot))))


def test_grid_bounds_argument():
    label, A, B = DESIGNS[0]
    auto = float(volume_grid(A, B, L_MIN, L_MAX, resolution=GRID_RES))
    box = (jnp.array([-0.8, -0.8, 0.0]), jnp.array([0.8, 0.8, 0.8]))  # from the base plane
    given = float(volume_grid(A, B, L_MIN, L_MAX, resolution=GRID_RES, bounds=box))
    assert given == pytest.approx(auto, rel=3e-2)


def test_vmap_and_jit_match_one_by_one():
    g = geo.geometry("sg8")
    rng = np.random.default_rng(3)
    X = jnp.asarray(g.lower + (g.upper - g.lower) * rng.random((5, g.dim)))
    A, B = jax.vmap(g.build)(X)
    zs = jnp.linspace(0.1, 0.7, 7)
    # one batched program for both (the default 64 slices: the one-by-one volumes are the
    # program of the other tests)
    batched, areas = jax.jit(jax.vmap(lambda A, B: (volume(A, B, L_MIN, L_MAX), slice_areas(A, B, zs, L_MIN, L_MAX))))(A, B)
    single = np.array([float(volume(A[i], B[i], L_MIN, L_MAX)) for i in range(5)])
    np.testing.assert_allclose(np.asarray(batched), single, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(areas[2]), [float(slice_area(A[2], B[2], float(z), L_MIN, L_MAX)) for z in zs],
                               rtol=1e-12)  # (Python-float heights, as in the other tests: the same compiled program)


def test_gradients_match_finite_differences():
    label, A, B = DESIGNS[7]  # a random OA12 design: no symmetry
    f = lambda A, B: volume(A, B, L_MIN, L_MAX)
    gA, gB = grad_volume(A, B, L_MIN, L_MAX)
    assert np.all(np.isfinite(gA)) and np.all(np.isfinite(gB)) and np.abs(gA).max() > 1e-2
    h = 1e-6
    for M, g, which in ((A, gA, 0), (B, gB, 1)):
        for i, j in ((0, 0), (2, 1), (4, 0), (5, 1)):
            E = jnp.zeros((6, 3)).at[i, j].set(h)
            args_p = (A + E, B) if which == 0 else (A, B + E)
            args_m = (A - E, B) if which == 0 else (A, B - E)
            fd = (float(f(*args_p)) - float(f(*args_m))) / (2 * h)
            assert float(g[i, j]) == pytest.approx(fd, rel=1e-3, abs=1e-5), (which, i, j)
    # the slice area's gradient too, including the height and the leg range
    fs = lambda A, z, lmin, lmax: slice_area(A, B, z, lmin, lmax)
    z0 = 0.47
    grads = grad_slice(A, B, z0, L_MIN, L_MAX)
    grads = (grads[0], grads[2], grads[3], grads[4])
    fd_z = (float(fs(A, z0 + h, L_MIN, L_MAX)) - float(fs(A, z0 - h, L_MIN, L_MAX))) / (2 * h)
    fd_lmin = (float(fs(A, z0, L_MIN + h, L_MAX)) - float(fs(A, z0, L_MIN - h, L_MAX))) / (2 * h)
    fd_lmax = (float(fs(A, z0, L_MIN, L_MAX + h)) - float(fs(A, z0, L_MIN, L_MAX - h))) / (2 * h)
    assert float(grads[1]) == pytest.approx(fd_z, rel=1e-4)
    assert float(grads[2]) == pytest.approx(fd_lmin, rel=1e-4)
    assert float(grads[3]) == pytest.approx(fd_lmax, rel=1e-4)


def test_gradients_finite_at_degenerate_designs():
    label, A, B = DESIGNS[0]
    co = (jnp.tile(A[:1], (6, 1)), jnp.tile(B[:1], (6, 1)))
    dup = (A.at[3].set(A[0]), B.at[3].set(B[0]))
    for A_, B_ in ((A, B), co, dup):
        assert all(np.all(np.isfinite(g)) for g in grad_volume(A_, B_, L_MIN, L_MAX))
        for z in (-0.1, 0.0585, 0.3, 0.5085, 0.75, 0.9):
            assert all(np.all(np.isfinite(g)) for g in grad_slice(A_, B_, z, L_MIN, L_MAX))


def test_float32():
    label, A, B = DESIGNS[0]
    v64 = float(volume(A, B, L_MIN, L_MAX))
    v32 = volume(A.astype(jnp.float32), B.astype(jnp.float32), L_MIN, L_MAX)
    assert v32.dtype == jnp.float32
    assert float(v32) == pytest.approx(v64, rel=1e-5)
    a32 = slice_areas(A.astype(jnp.float32), B.astype(jnp.float32), jnp.asarray(ZS, jnp.float32), L_MIN, L_MAX)
    np.testing.assert_allclose(np.asarray(a32, float), np.asarray(slice_areas(A, B, jnp.asarray(ZS), L_MIN, L_MAX)),
                               rtol=1e-5, atol=1e-6)


def test_rotation_argument_validated():
    label, A, B = DESIGNS[0]
    with pytest.raises(ValueError):
        slice_area(A, B, 0.5, L_MIN, L_MAX, rotation=jnp.zeros(4))
