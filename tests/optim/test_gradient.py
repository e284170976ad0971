"""Gradient multistart (optax Adam and L-BFGS on sigmoid-bounded variables)."""

import numpy as np
import pytest
from optim_benchmarks import DISK_X, G06_F, G06_X

from diffcell.optim import Problem, multistart


def test_lbfgs_rosenbrock(rosenbrock4):
    res = multistart(rosenbrock4, 0, starts=8, steps=300, optimizer="lbfgs")
    np.testing.assert_allclose(res.x, 1.0, atol=1e-6)
    assert res.f < 1e-10
    assert res.method == "lbfgs"
    per_start = res.extra["evaluations_per_start"]
    assert res.evaluations == per_start.sum() > 8
    # a linesearch evaluation at least once per iteration, plus the final point
    assert np.all(per_start >= res.extra["iterations"] + 1)


def test_adam_rastrigin_with_many_starts(rastrigin_box):
    cost, lo, hi = rastrigin_box
    problem = Problem(cost, lo[:2], hi[:2])
    res = multistart(problem, 0, starts=512, steps=200, optimizer="adam")
    assert res.f < 1e-6
    np.testing.assert_allclose(res.x, 0.0, atol=1e-4)
    assert res.evaluations == 512 * 201  # Adam: one value-and-gradient per step, plus the end
    assert np.all(res.x >= lo[:2]) and np.all(res.x <= hi[:2])


@pytest.mark.parametrize("optimizer", ["adam", "lbfgs"])
def test_constrained_disk_by_penalty(disk, optimizer):
    res = multistart(disk, 0, starts=16, steps=300, optimizer=optimizer)
    assert res.feasible
    assert abs(res.f + np.sqrt(2.0)) < 1e-4
    np.testing.assert_allclose(res.x, DISK_X, atol=1e-2)


def test_lbfgs_g06(g06):
    res = multistart(g06, 0, starts=16, steps=300, optimizer="lbfgs")
    assert res.feasible
    assert abs(res.f - G06_F) / abs(G06_F) < 1e-3
    np.testing.assert_allclose(res.x, G06_X, atol=1e-2)


def test_x0_is_a_start_and_deterministic(rosenbrock2):
    a = multistart(rosenbrock2, 1, starts=4, steps=50, optimizer="adam")
    b = multistart(rosenbrock2, 1, starts=4, steps=50, optimizer="adam")
    c = multistart(rosenbrock2, 2, starts=4, steps=50, optimizer="adam")
    np.testing.assert_allclose(a.extra["starts_x"][0], rosenbrock2.x0, rtol=1e-6)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.extra["starts_x"][1:], c.extra["starts_x"][1:])
    assert a.history["best"].shape == a.history["evaluations"].shape


def test_bad_optimizer(sphere):
    with pytest.raises(ValueError, match="optimizer must be one of"):
        multistart(sphere, 0, optimizer="sgd")


def test_adam_strategy_is_the_multistart(disk, rastrigin_box):
    """The Adam multistart as an ask/tell strategy (the penalised loss's gradient by the chain
    rule from the told cost gradient and constraint Jacobian): the compiled multistart's run,
    to round-off without constraints, start by start for most starts with the stiff penalty;
    and one step driven from the host by hand."""
    import jax

    from diffcell.optim import GradientMultistart, GradientSettings, evaluate, run

    settings = GradientSettings(starts=16, steps=300, optimizer="adam")
    ref = multistart(disk, 0, settings=settings)  # the program of the test above
    res = run(GradientMultistart(settings), disk, 0)
    # the penalty's ramp to 1e6 is stiff: round-off between the two gradients' operation
    # orders grows along a few starts' paths; most starts end on the same design, and both
    # runs reach the optimum
    same = np.max(np.abs(res.extra["x"] - ref.extra["x"]), axis=-1) < 1e-9
    assert same.sum() >= 10, same
    assert res.feasible and ref.feasible and abs(res.f + np.sqrt(2.0)) < 1e-4
    assert res.evaluations == ref.evaluations
    np.testing.assert_array_equal(res.extra["iterations"], ref.extra["iterations"])
    cost, lo, hi = rastrigin_box
    plain = Problem(cost, lo[:2], hi[:2])
    small = GradientSettings(starts=8, steps=40)
    a, b = run(GradientMultistart(small), plain, 3), multistart(plain, 3, settings=small)
    np.testing.assert_allclose(a.extra["x"], b.extra["x"], rtol=1e-9, atol=1e-12)
    assert a.evaluations == b.evaluations == 8 * 41
    # ask/tell by hand: the told gradient moves every start downhill along -grad
    strategy = GradientMultistart(small)
    state = strategy.init(jax.random.PRNGKey(3), plain)
    x, state = strategy.ask(state)
    ev = evaluate(plain, x, strategy.needs(plain))
    assert ev.cost_gradient.shape == x.shape
    moved, _ = strategy.ask(strategy.tell(state, x, ev))
    assert np.all(np.sum((np.asarray(moved) - np.asarray(x)) * np.asarray(ev.cost_gradient), -1) < 0)
    with pytest.raises(ValueError, match="L-BFGS"):
        GradientMultistart(GradientSettings(optimizer="lbfgs"))
