import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.hexapod.cases import case_study, compress_case
from diffcell.hexapod.design import evaluate
from diffcell.hexapod.geometry import LEG_LENGTH_RANGE, geometry
from diffcell.hexapod.kinematics import leg_lengths
from diffcell.hexapod.workspace import workspace_volume

CASE = case_study("II", dt=0.1)
# Every evaluation here uses these slices and the default leg range (static arguments of the
# cost's jit, which sees only the (6, 3) joints, so any family shares it): the cost is compiled
# once for the eager evaluations and once for the batch with its gradients.
N_SLICES = 16


def _leaves_finite(ev):
    return all(np.all(np.isfinite(np.asarray(x, float))) for x in jax.tree_util.tree_leaves(ev))


def test_cost_is_the_weighted_sum_and_initial_design_is_feasible():
    g = geometry("sg4")
    ev = evaluate(g, g.x0, CASE, k1=0.1, k2=100.0, n_slices=N_SLICES)
    assert bool(ev.feasible)
    np.testing.assert_allclose(ev.F, 0.1 * ev.W1 + 100.0 * ev.W2, rtol=1e-12)
    np.testing.assert_allclose(ev.W2, -ev.V_W)
    A, B = g.build(jnp.asarray(g.x0))
    volume = jax.jit(workspace_volume, static_argnames="n_slices")  # a small compile, not op-by-op
    np.testing.assert_allclose(ev.V_W, volume(A, B, 0.45, 0.70, n_slices=N_SLICES), rtol=1e-12)
    assert ev.max_force_manufacturing > ev.max_force_positioning > 0


def test_batched_equals_one_by_one_and_gradients_are_finite(rng):
    g = geometry("msp6")
    P = rng.uniform(g.lower, g.upper, size=(3, g.dim))
    f = lambda p: evaluate(g, p, CASE, n_slices=N_SLICES)

    def cost(p):
        ev = f(p)
        return ev.F, ev.max_force_manufacturing

    # One program for the batch and its gradients: vmap of value_and_grad (reverse mode, as the
    # gradient-based optimisers use it), with the compared numbers as its auxiliary output (what
    # else the cost computes, e.g. the conditioning, is left out of the program).
    (F, max_force_manufacturing), grads = jax.jit(jax.vmap(jax.value_and_grad(cost, has_aux=True)))(jnp.asarray(P))
    for i in range(3):
        one = f(jnp.asarray(P[i]))  # the cost's own jit, outside any vmap
        np.testing.assert_allclose(F[i], one.F, rtol=1e-10)
        np.testing.assert_allclose(max_force_manufacturing[i], one.max_force_manufacturing, rtol=1e-10)
    grads = np.asarray(grads)
    assert np.all(np.isfinite(grads)) and np.all(np.any(grads != 0, axis=1))
    # and one entry against central differences of the one-by-one cost
    h = 1e-6
    e = np.zeros(g.dim)
    e[1] = h
    fd = (float(f(jnp.asarray(P[0] + e)).F) - float(f(jnp.asarray(P[0] - e)).F)) / (2 * h)
    np.testing.assert_allclose(grads[0, 1], fd, rtol=1e-6)


def test_out_of_bounds_and_singular_designs_are_flagged_not_nan():
    g = geometry("sg4")
    outside = np.array(g.x0)
    outside[2] = 0.5  # rho_b above its 0.35 m bound
    ev = evaluate(g, outside, CASE, n_slices=N_SLICES)
    assert not bool(ev.in_bounds) and not bool(ev.feasible) and _leaves_finite(ev)
    # All six top joints on one point (rho = 0): a singular Stewart platform.
    singular = np.array(g.x0)
    singular[3] = 0.0
    ev = evaluate(g, singular, CASE, n_slices=N_SLICES)
    assert not bool(ev.away_from_singularity) and not bool(ev.feasible) and _leaves_finite(ev)


def test_leg_range_violation_is_flagged():
    # The widest base allowed (rho_b = 0.35 m, in bounds) needs legs longer than l_max = 0.70 m at
    # the end of the stroke. (A leg_range other than the default, a static argument, is evaluated
    # in tests/optim/test_hexapod_problem.py::test_cost_constraints_and_objectives_match_the_evaluator_and_kinematics.)
    g = geometry("sg4")
    wide = np.array(g.x0)
    wide[2] = g.upper[2]
    ev = evaluate(g, wide, CASE, n_slices=N_SLICES)
    assert bool(ev.in_bounds) and not bool(ev.legs_in_range) and ev.min_leg_margin < 0 and not bool(ev.feasible)
    # the margin is the smallest distance of a leg length from the range along the case
    A, B = g.build(jnp.asarray(wide))
    lengths = np.asarray(jax.jit(jax.vmap(lambda x: leg_lengths(A, B, x)))(CASE.pose))
    l_min, l_max = LEG_LENGTH_RANGE
    np.testing.assert_allclose(ev.min_leg_margin, min((lengths - l_min).min(), (l_max - lengths).min()), rtol=1e-10)


def test_compressed_case_and_every_route_give_the_same_evaluation(rng):
    """(Moved here from test_newton_euler.py: its Newton-Euler evaluation is the eager cost of
    the tests above, compiled once.)"""
    small = compress_case(CASE)
    # The 51 samples of the 5 s move all differ; the hold (t = 5.1 .. 5.9 s) and the thrust
    # (t = 6.0 .. 7.9 s) are one sample each; t = 8 s, the force off again, is its own.
    np.testing.assert_array_equal(np.asarray(small.weight), [1.0] * 51 + [9.0, 20.0, 1.0])
    np.testing.assert_allclose(np.asarray(small.t)[51:], [5.1, 6.0, 8.0], atol=1e-12)
    np.testing.assert_allclose(float(small.samples), CASE.t.shape[0])
    g = geometry("sg4")
    p = jnp.asarray(rng.uniform(g.lower, g.upper))
    # Two programs that differ in every knob, each of which changes only the speed: the Kane route
    # on the case passed as a traced argument (which cannot be compressed: it is evaluated as it
    # is), in time chunks of 32 (the last one padded) and slice batches of 5 (not a divisor of
    # n_slices); and the default Newton-Euler route on the compressed case, all samples at once,
    # slice batches of 8 (the cost's own jit, as the tests above call it).
    full = jax.jit(lambda c: evaluate(g, p, c, n_slices=N_SLICES, method="kane", time_chunk=32, slice_batch=5))(CASE)
    ev = evaluate(g, p, CASE, n_slices=N_SLICES)
    for field in ("F", "W1", "V_W", "max_force_positioning", "max_force_manufacturing",
                  "min_leg_margin", "min_inverse_condition"):
        np.testing.assert_allclose(getattr(ev, field), getattr(full, field), rtol=1e-9, err_msg=field)
    assert bool(ev.feasible) == bool(full.feasible)
