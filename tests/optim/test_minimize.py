"""minimize(): one entry point, clear errors."""

import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.optim import METHODS, Problem, minimize

SMALL = {
    "ga": dict(population=20, generations=40, stall_generations=10),
    "adam": dict(starts=4, steps=100),
    "lbfgs": dict(starts=2, steps=50),
    "sqp": {},
    "multistart": dict(n_points=3),
    "global_search": dict(trial_points=200),
    "cma_es": dict(generations=60),
    "de": dict(generations=40),
    "pso": dict(generations=40),
}


def _bowl(x):
    return jnp.sum((x - jnp.array([0.25, -0.5])) ** 2, axis=-1)


BOWL = Problem(_bowl, -np.ones(2), np.ones(2), name="bowl")


@pytest.mark.parametrize("method", sorted(SMALL))
def test_dispatch(method):
    res = minimize(BOWL, method, 0, **SMALL[method])
    np.testing.assert_allclose(res.x, [0.25, -0.5], atol=5e-2)
    assert res.evaluations > 0 and res.wall_time_s > 0
    assert res.method in (method, "CMA_ES", "DifferentialEvolution", "PSO")


def test_nsga2_dispatch():
    problem = Problem(None, np.zeros(3), np.ones(3), name="two-objectives",
                      objectives=lambda x: jnp.stack([x[:, 0], 1.0 - x[:, 0] + x[:, 1]], -1))
    res = minimize(problem, "nsga2", 0, population=20, generations=10)
    assert res.extra["pareto_f"].shape[1] == 2


def test_methods_listed():
    assert set(SMALL) | {"nsga2", "two_stage_ga"} == set(METHODS)


def test_errors():
    with pytest.raises(ValueError, match=r"unknown method 'simplex'; valid methods: \['ga'"):
        minimize(BOWL, "simplex")
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['populaton'\] for method 'ga'"):
        minimize(BOWL, "ga", populaton=10)
    with pytest.raises(ValueError, match="valid options"):
        minimize(BOWL, "adam", optimizer="lbfgs")
    with pytest.raises(ValueError, match="objectives"):
        minimize(BOWL, "nsga2")
    with pytest.raises(ValueError, match="Problem"):
        minimize(_bowl, "ga")
