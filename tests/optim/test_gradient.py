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
