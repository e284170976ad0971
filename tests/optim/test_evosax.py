"""evosax strategies through the Problem interface."""

import jax.numpy as jnp
import numpy as np
import pytest
from optim_benchmarks import DISK_X

from diffcell.optim import Evosax, Problem, evaluate, evosax_minimize, run
from diffcell.optim.evosax_strategies import resolve_strategy


def test_cma_es_sphere_and_rosenbrock(sphere, rosenbrock2):
    res = evosax_minimize(sphere, 0, strategy="CMA_ES", generations=150)
    np.testing.assert_allclose(res.x, 0.3, atol=1e-6)
    assert res.evaluations == res.extra["population"] * 150
    res = evosax_minimize(rosenbrock2, 0, strategy="CMA_ES", generations=300)
    np.testing.assert_allclose(res.x, 1.0, atol=1e-4)
    assert res.method == "CMA_ES"


@pytest.mark.parametrize("strategy", ["de", "pso"])
def test_population_strategies_sphere(sphere, strategy):
    res = evosax_minimize(sphere, 0, strategy=strategy, generations=150)
    np.testing.assert_allclose(res.x, 0.3, atol=1e-4)
    # population-based: the evaluated initial population counts
    assert res.evaluations == res.extra["population"] * 151


def test_bounds_and_constraints():
    lo, hi = np.array([0.0, 0.0]), np.array([1.0, 2.0])

    def honeypot(x):  # any evaluation outside the box would win with -1e9
        outside = jnp.any((x < lo) | (x > hi), axis=-1)
        return jnp.where(outside, -1e9, jnp.sum((x - jnp.array([1.5, -1.0])) ** 2, axis=-1))

    res = evosax_minimize(Problem(honeypot, lo, hi), 0, strategy="CMA_ES", generations=100)
    assert res.f >= 0.0
    np.testing.assert_allclose(res.x, [1.0, 0.0], atol=1e-6)  # the projection of the optimum
    disk = Problem(lambda x: x[:, 0] + x[:, 1], -2 * np.ones(2), 2 * np.ones(2),
                   constraints=lambda x: (x[:, 0] ** 2 + x[:, 1] ** 2 - 1.0)[:, None])
    res = evosax_minimize(disk, 0, strategy="CMA_ES", generations=200)
    assert res.feasible
    np.testing.assert_allclose(res.x, DISK_X, atol=5e-3)


def test_deterministic_and_errors(sphere):
    a = evosax_minimize(sphere, 3, strategy="CMA_ES", generations=150)
    b = evosax_minimize(sphere, 3, strategy="CMA_ES", generations=150)
    np.testing.assert_array_equal(a.history["best"], b.history["best"])
    with pytest.raises(ValueError, match="unknown evosax strategy"):
        evosax_minimize(sphere, 0, strategy="NotAStrategy")
    with pytest.raises(ValueError, match="params have no field"):
        evosax_minimize(sphere, 0, strategy="CMA_ES", params={"bogus": 1.0})
    assert resolve_strategy("de")[0] == "DifferentialEvolution"


@pytest.mark.parametrize("name, population_based", [("CMA_ES", False), ("de", True)])
def test_evosax_as_ask_tell_host_driven_equals_the_runner(name, population_based):
    """The strategy driven from the host (its own evaluation each step) gives the runner's
    draws, counts and designs; the budget: P a generation, plus the initial population of a
    population-based strategy; the best is feasible and never worse than any told design."""
    disk = Problem(lambda x: x[:, 0] + x[:, 1], -2 * np.ones(2), 2 * np.ones(2),
                   constraints=lambda x: (x[:, 0] ** 2 + x[:, 1] ** 2 - 1.0)[:, None])
    strategy = Evosax(name, generations=12)
    state = strategy.init(1, disk)
    told = []
    while not bool(strategy.done(state)):
        x, state = strategy.ask(state)
        ev = evaluate(disk, x, strategy.needs(disk))
        told.append((np.asarray(ev.cost), np.asarray(ev.constraints)[:, 0]))
        state = strategy.tell(state, x, ev)
    host = strategy.result(state)
    ref = run(strategy, disk, 1)
    P = host.extra["population"]
    assert len(told) == 12 + population_based
    assert host.evaluations == ref.evaluations == P * (12 + population_based)
    np.testing.assert_allclose(host.x, ref.x, rtol=1e-12)
    np.testing.assert_allclose(host.history["best"], ref.history["best"], rtol=1e-12)
    feasible_costs = np.concatenate([f[g <= 1e-6] for f, g in told])
    assert host.feasible and host.f <= feasible_costs.min() + 1e-12
    with pytest.raises(ValueError, match="costs of shape"):
        strategy.tell(state, x, ev._replace(cost=ev.cost[:1]))
