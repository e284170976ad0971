"""Problem validation and Result serialisation."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.optim import Problem, Result


def test_bounds_validation():
    cost = lambda x: jnp.sum(x, -1)  # noqa: E731
    with pytest.raises(ValueError, match="lower < upper"):
        Problem(cost, [0.0, 1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="finite"):
        Problem(cost, [0.0, -np.inf], [1.0, 1.0])
    with pytest.raises(ValueError, match="different shapes"):
        Problem(cost, [0.0, 0.0], [1.0])
    with pytest.raises(ValueError, match="outside the bounds"):
        Problem(cost, [0.0], [1.0], x0=[2.0])
    with pytest.raises(ValueError, match="names"):
        Problem(cost, [0.0], [1.0], names=("a", "b"))
    with pytest.raises(ValueError, match="cost .* or objectives"):
        Problem(None, [0.0], [1.0])


def test_from_single_and_helpers():
    p = Problem.from_single(lambda x: jnp.sum(x**2), [-1.0, -1.0], [1.0, 1.0],
                            constraints_one=lambda x: jnp.array([x[0] - 0.5]),
                            names=("a", "b"))
    x = jnp.array([[0.0, 0.0], [1.0, 0.5], [0.2, jnp.nan]])
    np.testing.assert_allclose(p.evaluate(x)[:2], [0.0, 1.25])
    assert p.evaluate(x)[2] == np.inf  # NaN cost ranks last
    np.testing.assert_allclose(p.violation(x)[:2], [0.0, 0.5])
    np.testing.assert_array_equal(p.is_feasible(x[:2]), [True, False])
    assert p.dim == 2 and p.variable_names() == ("a", "b")


def test_result_to_dict_is_json():
    r = Result(x=np.array([1.0, 2.0]), f=np.inf,
               history={"best": np.array([3.0, np.nan]), "evaluations": np.array([10, 20])},
               evaluations=20, wall_time_s=0.5, termination="stall", method="ga",
               extra={"pareto_f": np.ones((2, 2)), "note": "x"})
    d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert d["f"] is None and d["history"]["best"] == [3.0, None]
    back = Result.from_dict(d)
    np.testing.assert_array_equal(back.x, r.x)
    assert np.isnan(back.history["best"][1]) and back.termination == "stall"
