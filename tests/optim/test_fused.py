"""Problem.fused: cost, constraints and objectives from ONE model evaluation per batch."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.optim import GASettings, Problem, ga_run, minimize, nsga2_run
from diffcell.optim.ga import problem_fused_cost_constraints


def _model(x):
    """A 'model' whose three outputs share one pass: the disk problem of the GA tests."""
    r2 = jnp.sum(x ** 2, axis=-1)
    return {"cost": jnp.sum((x - 1.5) ** 2, axis=-1), "constraints": (r2 - 1.0)[:, None],
            "objectives": jnp.stack([r2, jnp.sum((x - 1.0) ** 2, axis=-1)], axis=-1)}


def test_fused_fills_the_fields_and_agrees_with_separate_functions():
    p = Problem(None, -2 * np.ones(2), 2 * np.ones(2), fused=_model, name="fused-disk")
    sep = Problem(lambda x: _model(x)["cost"], -2 * np.ones(2), 2 * np.ones(2),
                  constraints=lambda x: _model(x)["constraints"], name="separate-disk")
    x = jnp.asarray(np.random.default_rng(0).uniform(-2, 2, (5, 2)))
    np.testing.assert_array_equal(p.evaluate(x), sep.evaluate(x))
    np.testing.assert_array_equal(p.violation(x), sep.violation(x))
    assert p.evaluator("cost", "constraints") is p.evaluator("cost", "constraints")
    a = minimize(p, "ga", key=3, generations=40, stall_generations=10)
    b = minimize(sep, "ga", key=3, generations=40, stall_generations=10)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.f == b.f and a.feasible and a.evaluations == b.evaluations
    # feasible (inside the unit disk) and no better than the true optimum, the disk's point
    # nearest (1.5, 1.5): f* = 2 (1.5 - 1/sqrt2)^2
    assert np.linalg.norm(a.x) <= 1 + 1e-6
    assert a.f >= 2 * (1.5 - 2 ** -0.5) ** 2 - 1e-9


def test_ga_and_nsga2_call_the_fused_model_once_per_batch():
    calls = []

    def counted(x):
        calls.append(x.shape)
        return _model(x)

    p = Problem(None, -2 * np.ones(2), 2 * np.ones(2), fused=counted)
    calls.clear()
    both = problem_fused_cost_constraints(p)
    settings = GASettings.thesis(population=10, generations=7)
    jaxpr = jax.make_jaxpr(lambda k: ga_run(None, p.lower, p.upper, k, None, settings,
                                            cost_and_constraints=both))(jax.random.PRNGKey(0))
    # the single call site inside the loop (no output-shape pass); none per quantity
    assert len(calls) == 1 and set(calls) == {(9, 2)}
    assert [e.primitive.name for e in jaxpr.jaxpr.eqns].count("while") == 1
    calls.clear()
    objs = p.evaluator("objectives", "constraints")
    jax.make_jaxpr(lambda k: nsga2_run(None, p.lower, p.upper, k, None,
                                       objectives_and_constraints=objs))(jax.random.PRNGKey(0))
    assert len(calls) == 2


def test_bad_fused_outputs_are_rejected():
    with pytest.raises(ValueError, match="keys among"):
        Problem(None, [0.0], [1.0], fused=lambda x: {"price": x[:, 0]})
    with pytest.raises(ValueError, match="callable"):
        Problem(None, [0.0], [1.0], fused=3)
