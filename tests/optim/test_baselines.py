"""SQP / MultiStart / GlobalSearch baselines (SciPy SLSQP with JAX gradients)."""

import numpy as np
from optim_benchmarks import CAMEL_MIN, DISK_X, G06_F, G06_X

from diffcell.optim import global_search, multistart_sqp, sqp


def test_sqp_rosenbrock(rosenbrock2):
    res = sqp(rosenbrock2)  # from x0 = (-1.2, 1)
    assert res.termination == "converged"
    np.testing.assert_allclose(res.x, 1.0, atol=1e-3)
    assert 0 < res.evaluations <= 3000


def test_sqp_constrained(disk, g06):
    res = sqp(disk, x0=np.array([0.5, 0.2]))
    assert res.feasible and res.termination == "converged"
    assert abs(res.f + np.sqrt(2.0)) < 1e-6  # ftol = 1e-6; x is flat to first order
    np.testing.assert_allclose(res.x, DISK_X, atol=1e-3)
    res = sqp(g06)  # from x0 = (20, 5)
    assert res.feasible
    np.testing.assert_allclose(res.x, G06_X, atol=1e-5)
    assert abs(res.f - G06_F) < 1e-3
    assert res.extra["constraint_evaluations"] > 0


def test_sqp_evaluation_cap(rosenbrock2):
    res = sqp(rosenbrock2, max_evaluations=10)
    assert res.evaluations == 10
    assert res.termination == "max_evaluations"
    assert res.f <= 24.2 + 1e-9  # never worse than x0's cost: the best evaluated design


def test_multistart_sqp_camel(camel):
    res = multistart_sqp(camel, 0, n_points=30)
    assert abs(res.f - CAMEL_MIN) < 1e-6
    local = res.extra["local_solutions"]
    assert len(local) == 30
    assert res.evaluations == sum(r["evaluations"] for r in local) > 30
    assert res.history["evaluations"][-1] == res.evaluations


def test_multistart_sqp_includes_x0(rosenbrock2):
    res = multistart_sqp(rosenbrock2, 0, n_points=3)
    np.testing.assert_array_equal(res.extra["local_solutions"][0]["start"], rosenbrock2.x0)
    np.testing.assert_allclose(res.x, 1.0, atol=1e-3)


def test_global_search(camel, g06):
    res = global_search(camel, 0, trial_points=10000, stage_one_points=20)
    assert abs(res.f - CAMEL_MIN) < 1e-6
    n_local = res.extra["n_local_solves"]
    assert n_local >= 2
    assert res.evaluations == 10000 + res.extra["local_evaluations"]
    res = global_search(g06, 0, trial_points=2000, stage_one_points=20)
    assert res.feasible and abs(res.f - G06_F) < 1e-2
