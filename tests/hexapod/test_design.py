import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.hexapod.cases import case_study
from diffcell.hexapod.design import evaluate
from diffcell.hexapod.geometry import geometry
from diffcell.hexapod.workspace import workspace_volume

CASE = case_study("II", dt=0.1)


def _leaves_finite(ev):
    return all(np.all(np.isfinite(np.asarray(x, float))) for x in jax.tree_util.tree_leaves(ev))


def test_cost_is_the_weighted_sum_and_initial_design_is_feasible():
    g = geometry("sg4")
    ev = evaluate(g, g.x0, CASE, k1=0.1, k2=100.0, n_slices=32)
    assert bool(ev.feasible)
    np.testing.assert_allclose(ev.F, 0.1 * ev.W1 + 100.0 * ev.W2, rtol=1e-12)
    np.testing.assert_allclose(ev.W2, -ev.V_W)
    A, B = g.build(jnp.asarray(g.x0))
    np.testing.assert_allclose(ev.V_W, workspace_volume(A, B, 0.45, 0.70, n_slices=32), rtol=1e-12)
    assert ev.max_force_manufacturing > ev.max_force_positioning > 0


def test_batched_equals_one_by_one_and_gradients_are_finite(rng):
    g = geometry("msp6")
    P = rng.uniform(g.lower, g.upper, size=(3, g.dim))
    f = lambda p: evaluate(g, p, CASE, n_slices=24)
    batch = jax.jit(jax.vmap(f))(jnp.asarray(P))
    f_one = jax.jit(f)
    for i in range(3):
        one = f_one(jnp.asarray(P[i]))
        np.testing.assert_allclose(batch.F[i], one.F, rtol=1e-10)
        np.testing.assert_allclose(batch.max_force_manufacturing[i], one.max_force_manufacturing, rtol=1e-10)
    grad = jax.jit(jax.grad(lambda p: f(p).F))(jnp.asarray(P[0]))
    assert np.all(np.isfinite(np.asarray(grad))) and np.any(np.asarray(grad) != 0)


def test_out_of_bounds_and_singular_designs_are_flagged_not_nan():
    g = geometry("sg4")
    outside = np.array(g.x0)
    outside[2] = 0.5  # rho_b above its 0.35 m bound
    ev = evaluate(g, outside, CASE, n_slices=16)
    assert not bool(ev.in_bounds) and not bool(ev.feasible) and _leaves_finite(ev)
    # All six top joints on one point (rho = 0): a singular Stewart platform.
    singular = np.array(g.x0)
    singular[3] = 0.0
    ev = evaluate(g, singular, CASE, n_slices=16)
    assert not bool(ev.away_from_singularity) and not bool(ev.feasible) and _leaves_finite(ev)


def test_leg_range_violation_is_flagged():
    g = geometry("sg4")
    ev = evaluate(g, g.x0, CASE, leg_range=(0.45, 0.55), n_slices=16)
    assert not bool(ev.legs_in_range) and ev.min_leg_margin < 0 and not bool(ev.feasible)
