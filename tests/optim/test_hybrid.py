"""The hybrid polish (MATLAB ga's HybridFcn): SLSQP from a global optimiser's best design.

Truths: the analytic optimum of a constrained problem (the polish reaches it from a GA's
design, inside the bounds and the constraints), Deb's rules (a polish never returns a worse
design than its start), and the evaluation bookkeeping (the sum of both runs')."""

import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.optim import Problem, Result, ga, hybrid_polish, minimize


X_STAR, F_STAR = np.array([1.4, 0.6]), 0.52


def _disc_problem():
    """min (x - 2)^2 + (y - 1)^2  s.t.  x + y <= 2, box [0, 3] x [0.6, 3]: the optimum
    (1.4, 0.6), f = 0.52, has the constraint and the bound y >= 0.6 active (KKT multipliers
    1.2 and 0.4)."""
    return Problem.from_single(lambda x: (x[0] - 2.0) ** 2 + (x[1] - 1.0) ** 2, [0.0, 0.6], [3.0, 3.0],
                               constraints_one=lambda x: jnp.atleast_1d(x[0] + x[1] - 2.0))


def test_the_polish_reaches_the_constrained_optimum_inside_the_box():
    p = _disc_problem()
    start = ga(p, 0, population=12, generations=3)
    polished = hybrid_polish(p, start, max_evaluations=60)
    x = polished.x
    assert np.all(x >= p.lower) and np.all(x <= p.upper)
    assert x.sum() - 2.0 <= 0.0                                 # at zero violation, exactly
    np.testing.assert_allclose(x, X_STAR, atol=1e-5)
    assert polished.f == pytest.approx(F_STAR, abs=1e-6)
    assert polished.f <= start.f and polished.feasible
    info = polished.extra["hybrid"]
    assert info["improved"] and info["f_before"] == start.f
    assert polished.evaluations == start.evaluations + info["evaluations"] > start.evaluations


def test_the_polish_keeps_a_start_that_the_local_solve_cannot_beat():
    """At the optimum already, SLSQP can only match it: the start stays (Deb's rules), and the
    design stays feasible."""
    p = _disc_problem()
    start = Result(x=X_STAR, f=F_STAR, history={}, evaluations=5, wall_time_s=0.0,
                   termination="stall", method="ga", feasible=True)
    polished = hybrid_polish(p, start, max_evaluations=20)
    assert polished.f <= start.f + 1e-12 and polished.feasible
    # an infeasible start is replaced by a feasible local optimum
    bad = Result(x=np.array([2.0, 1.0]), f=0.0, history={}, evaluations=5, wall_time_s=0.0,
                 termination="stall", method="ga", feasible=False)
    fixed = hybrid_polish(p, bad, max_evaluations=60)
    assert fixed.feasible and fixed.extra["hybrid"]["improved"]
    assert fixed.f == pytest.approx(F_STAR, abs=1e-5)


def test_minimize_takes_hybrid_and_rejects_what_it_cannot_polish():
    p = _disc_problem()
    res = minimize(p, "ga", 0, hybrid={"max_evaluations": 60}, population=12, generations=3)
    assert res.method == "ga" and res.extra["hybrid"]["method"] == "sqp"
    assert res.f == pytest.approx(F_STAR, abs=1e-5)
    with pytest.raises(ValueError, match="hybrid method must be one of sqp"):
        minimize(p, "ga", 0, hybrid="fminsearch", population=12, generations=1)
    with pytest.raises(ValueError, match="unknown option"):
        minimize(p, "ga", 0, hybrid={"budget": 3}, population=12, generations=1)
    with pytest.raises(ValueError, match="max_evaluations must be a positive integer"):
        minimize(p, "ga", 0, hybrid={"max_evaluations": 0}, population=12, generations=1)


def test_central_differences_give_the_autodiff_polish():
    """The polish with central-difference gradients (one batched call per SLSQP evaluation)
    reaches the same optimum as with JAX's, and counts 2 k + 1 designs per call."""
    from diffcell.optim.baselines import difference_functions

    p = _disc_problem()
    fns = difference_functions(p)
    x = np.array([0.7, 1.9])
    f, grad = fns.value_and_grad(x)
    np.testing.assert_allclose(grad, [2 * (0.7 - 2.0), 2 * (1.9 - 1.0)], rtol=1e-7)   # analytic
    np.testing.assert_allclose(fns.constraints_jac(x), [[1.0, 1.0]], rtol=1e-7)
    start = ga(p, 0, population=12, generations=3)
    fd = hybrid_polish(p, start, max_evaluations=60, gradients="central_differences")
    ad = hybrid_polish(p, start, max_evaluations=60)
    np.testing.assert_allclose(fd.x, X_STAR, atol=1e-5)
    assert fd.f == pytest.approx(ad.f, abs=1e-8)
    h = fd.extra["hybrid"]
    assert (h["evaluations"] - h["restore_evaluations"]) % (2 * p.dim + 1) == 0
    with pytest.raises(ValueError, match="gradients must be one of autodiff, central_differences"):
        hybrid_polish(p, start, gradients="secant")


def test_a_design_inside_the_tolerance_but_outside_the_constraints_is_moved_onto_them():
    """SLSQP may end a hair outside an active constraint (within ``constraint_tolerance``): the
    polish then returns the nearest point towards the start with exactly zero violation."""
    from diffcell.optim.hybrid import _strictly_feasible

    p = _disc_problem()
    outside = X_STAR + 1e-9                                   # x + y - 2 = 2e-9 > 0
    local = Result(x=outside, f=float(np.sum((outside - [2.0, 1.0]) ** 2)), history={},
                   evaluations=3, wall_time_s=0.0, termination="converged", method="sqp",
                   feasible=True, extra={"violation": 2e-9})
    fixed, n = _strictly_feasible(p, local, np.array([1.0, 0.7]))
    assert n > 0 and fixed.feasible and fixed.extra["violation"] == 0.0
    assert fixed.x.sum() - 2.0 <= 0.0 and np.linalg.norm(fixed.x - outside) < 1e-6
    assert fixed.f == pytest.approx(F_STAR, abs=1e-5)
