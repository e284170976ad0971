"""Two-stage GA: inner bounds that depend on the outer variables."""

import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.optim import Problem, minimize, two_stage_ga


def inner_bounds(outer):
    """b in [-a, a] for the outer variable a: (B, 1) -> ((B, 1), (B, 1))."""
    a = outer[:, :1]
    return -a, a


def cost(outer, inner):
    """(a - 2)^2 + (b - 2.5)^2 with |b| <= a: the bound is active at the optimum, so
    a = b = 2.25, f = 0.125. Any inner design evaluated outside its dependent bounds would
    score -1e6 and win, so the optimum found also proves the bounds held everywhere."""
    a, b = outer[:, 0], inner[:, 0]
    outside = jnp.abs(b) > a + 1e-12
    return jnp.where(outside, -1e6, (a - 2.0) ** 2 + (b - 2.5) ** 2)


# The settings of the runs below: one compiled program per inner_map (``"vmap"``, the
# default, is shared by the first and the last test).
SETTINGS = dict(outer_settings=dict(generations=40, stall_generations=8),
                inner_settings=dict(population=12, generations=25, stall_generations=4))


def test_two_stage_ga_dependent_bounds():
    res = two_stage_ga(np.array([1.0]), np.array([3.0]), inner_bounds, cost, 0, **SETTINGS)
    assert res.f >= 0.125 - 1e-12
    assert res.f < 0.125 + 2e-3
    np.testing.assert_allclose(res.x, [2.25, 2.25], atol=4e-2)
    assert abs(res.extra["inner_x"][0]) <= res.extra["outer_x"][0]
    assert res.evaluations > res.extra["outer_evaluations"] > 0
    assert res.method == "two_stage_ga"


def test_minimize_two_stage_dispatch_and_errors():
    problem = Problem(lambda x: cost(x[:, :1], x[:, 1:]), np.array([1.0, -3.0]),
                      np.array([3.0, 3.0]))
    with pytest.raises(ValueError, match="n_outer"):
        minimize(problem, "two_stage_ga")
    with pytest.raises(ValueError, match="valid options"):
        minimize(problem, "two_stage_ga", n_outer=1, inner_bounds_fn=inner_bounds, bogus=1)


def test_two_stage_is_one_program():
    """The inner GA runs vmapped inside the outer loop: the cost is traced once (its single
    call site; no output-shape passes), whatever the generation counts, and always on the
    inner population (one batched call per inner generation)."""
    import jax

    from diffcell.optim import GASettings, two_stage_ga_run

    traces = []

    def traced_cost(outer, inner):
        traces.append((outer.shape, inner.shape))
        return cost(outer, inner)

    counts = []
    for generations in (3, 30):
        traces.clear()
        jaxpr = jax.make_jaxpr(lambda key: two_stage_ga_run(
            traced_cost, np.array([1.0]), np.array([3.0]), inner_bounds, key,
            GASettings.thesis(generations=generations).resolve(1),
            GASettings.thesis(population=10, generations=generations)))(jax.random.PRNGKey(0))
        counts.append(len(traces))
        assert [e.primitive.name for e in jaxpr.jaxpr.eqns].count("while") == 1
    assert counts[0] == counts[1] == 1
    assert set(traces) == {((9, 1), (9, 1))}  # 10 inner designs - 1 elite, per outer design


def test_inner_gas_one_after_another_equal_side_by_side():
    """``inner_map="map"`` (a CPU's choice: each inner GA to its own stop) against ``"vmap"``
    (side by side, finished ones masked): the same inner GAs, so the same run."""
    kw = SETTINGS
    a = two_stage_ga(np.array([1.0]), np.array([3.0]), inner_bounds, cost, 3, inner_map="map", **kw)
    b = two_stage_ga(np.array([1.0]), np.array([3.0]), inner_bounds, cost, 3, inner_map="vmap", **kw)
    assert (a.extra["inner_map"], b.extra["inner_map"]) == ("map", "vmap")
    np.testing.assert_array_equal(a.x, b.x)
    assert a.f == b.f and a.evaluations == b.evaluations
    np.testing.assert_array_equal(a.history["best"], b.history["best"])
    with pytest.raises(ValueError, match="inner_map must be None, 'vmap', 'map' or 'host_loop'"):
        two_stage_ga(np.array([1.0]), np.array([3.0]), inner_bounds, cost, 3, inner_map="pmap", **kw)
