import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.hexapod import geometry as geo


def test_sg4_initial_design_reproduces_the_spec_table_up_to_leg_numbering():
    g = geo.geometry("sg4")
    A, B = (np.asarray(x) for x in g.build(jnp.asarray(g.x0)))
    b_base = B + geo.INITIAL_POSE[:3]
    assert np.allclose(A[:, 2], 0.040) and np.allclose(b_base[:, 2], 0.494)
    # Match legs as (a, b) pairs: numbering may differ, pairing may not.
    table = np.concatenate([geo.INITIAL_A_XY, geo.INITIAL_B_XY], axis=1)
    ours = np.concatenate([A[:, :2], b_base[:, :2]], axis=1)
    for row in table:
        assert np.min(np.max(np.abs(ours - row), axis=1)) < 1.5e-4  # table rounded to 0.1 mm


@pytest.mark.parametrize("name", ["sg8", "oa12"])
def test_families_that_express_the_initial_design_start_there(name):
    g0 = geo.geometry("sg4")
    A0, B0 = g0.build(jnp.asarray(g0.x0))
    g = geo.geometry(name)
    A, B = g.build(jnp.asarray(g.x0))
    key = lambda M: np.round(np.asarray(M), 9).tolist()
    pairs0 = sorted(zip(key(A0), key(B0)))
    pairs = sorted(zip(key(A), key(B)))
    np.testing.assert_allclose(np.array(pairs, dtype=object).tolist(), np.array(pairs0, dtype=object).tolist())


@pytest.mark.parametrize("name", geo.FAMILIES)
def test_x0_in_bounds_and_joint_heights(name):
    g = geo.geometry(name)
    assert bool(g.in_bounds(g.x0))
    A, B = g.build(jnp.asarray(g.x0))
    np.testing.assert_allclose(A[:, 2], geo.BASE_JOINT_Z)
    np.testing.assert_allclose(B[:, 2], geo.TOP_JOINT_Z)
    assert g.lower.shape == g.upper.shape == g.x0.shape == (g.dim,)
    assert np.all(g.lower < g.upper)


def test_mirror_symmetry_of_sg8_and_oa12(rng):
    for name in ("sg8", "oa12"):
        g = geo.geometry(name)
        p = rng.uniform(g.lower, g.upper)
        A, B = (np.asarray(x) for x in g.build(jnp.asarray(p)))
        for i, j in ((0, 5), (1, 4), (2, 3)):
            np.testing.assert_allclose(A[j, :2], A[i, :2] * [-1, 1], atol=1e-14)
            np.testing.assert_allclose(B[j, :2], B[i, :2] * [-1, 1], atol=1e-14)


def test_gd26_joints_lie_on_their_triangles(rng):
    g = geo.geometry("gd26u")
    for _ in range(5):
        u = rng.uniform(g.lower, g.upper)
        A, B = (np.asarray(x)[:, :2] for x in g.build(jnp.asarray(u)))
        for pts, L in ((A, u[0]), (B, u[1])):
            h = L * np.sqrt(3) / 4
            verts = np.array([[L / 2, h], [-L / 2, h], [0, -h]])
            for p in pts:  # on an edge: distances to the two ends sum to the side length
                on_edge = [abs(np.linalg.norm(p - verts[i]) + np.linalg.norm(p - verts[j]) - L) < 1e-12
                           for i, j in ((0, 1), (1, 2), (2, 0))]
                assert any(on_edge)
        p8 = np.asarray(geo.gd26_from_unit(jnp.asarray(u)))
        assert bool(geo.geometry("gd26").in_bounds(p8))
        np.testing.assert_allclose(geo.gd26_to_unit(jnp.asarray(p8)), u, atol=1e-12)


def test_gd26_dependent_bounds_and_clear_errors():
    g = geo.geometry("gd26")
    p = g.x0.copy()
    p[2] = p[0] / 2  # a_x2 at the vertex: violates a_x2 <= l_b/2 - pB_b
    assert not bool(g.in_bounds(p))
    with pytest.raises(ValueError, match="a_x2"):
        g.check(p)
    with pytest.raises(ValueError, match="expected 8"):
        g.check(p[:3])
    with pytest.raises(ValueError, match="finite"):
        g.check(np.full(8, np.nan))
    with pytest.raises(ValueError, match="unknown hexapod geometry"):
        geo.geometry("sg5")


def test_msp6_circles(rng):
    g = geo.geometry("msp6")
    p = rng.uniform(g.lower, g.upper)
    A, B = (np.asarray(x)[:, :2] for x in g.build(jnp.asarray(p)))
    np.testing.assert_allclose(np.linalg.norm(A[:3], axis=1), p[2])
    np.testing.assert_allclose(np.linalg.norm(A[3:], axis=1), p[3])
    np.testing.assert_allclose(np.linalg.norm(B[:3], axis=1), p[4])
    np.testing.assert_allclose(np.linalg.norm(B[3:], axis=1), p[5])
    np.testing.assert_allclose(np.arctan2(B[0, 1], B[0, 0]), -p[0])
    np.testing.assert_allclose(np.arctan2(B[3, 1], B[3, 0]), p[1])


def test_build_is_vmappable(rng):
    g = geo.geometry("oa12")
    P = rng.uniform(g.lower, g.upper, size=(7, g.dim))
    A, B = jax.vmap(g.build)(jnp.asarray(P))
    assert A.shape == (7, 6, 3)
    np.testing.assert_allclose(A[3], g.build(jnp.asarray(P[3]))[0])
