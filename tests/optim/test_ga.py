"""GA against known optima, bounds, determinism, termination rules and compiled structure."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from optim_benchmarks import DISK_X, G06_F, rastrigin

from diffcell.optim import GASettings, Problem, ga, ga_run
from diffcell.optim.ga import rank_order, reflect_into_box


def test_rastrigin_global_minimum_for_every_key(rastrigin_box):
    # four variables (rastrigin_box's): two, the other case this test had, run the same code
    # and are the easier case
    cost, lo, hi = rastrigin_box
    k = 4
    settings = GASettings(population=200, generations=300, stall_generations=30)
    run = jax.jit(jax.vmap(lambda key: ga_run(cost, lo[:k], hi[:k], key, None, settings)))
    out = run(jax.random.split(jax.random.PRNGKey(0), 4))
    assert np.all(np.asarray(out.best_f) < 1e-5)
    np.testing.assert_allclose(np.asarray(out.best_x), 0.0, atol=1e-3)


# The Rosenbrock runs below (population 30) share ONE compiled program:
# the same cost function, structural settings and shapes; stall window, budget and x0 are
# values in the state. keep_population for test_x0_in_initial_population.
ROSENBROCK_RUN = dict(population=30, generations=300, stall_generations=30, keep_population=True)


def test_rosenbrock(rosenbrock2):
    res = ga(rosenbrock2, 0, **ROSENBROCK_RUN)
    np.testing.assert_allclose(res.x, 1.0, atol=2e-2)
    assert res.f < 1e-3 and res.feasible
    assert res.termination in ("stall", "max_generations")
    assert res.evaluations == res.history["evaluations"][-1] > 0
    json.dumps(res.to_dict())


def test_constrained_disk(disk):
    """min x + y on the unit disk: -sqrt(2) at (-1, -1)/sqrt(2). The cost is flat to first
    order along the circle, so x is looser than f."""
    res = ga(disk, 0, generations=200, stall_generations=30)
    assert res.feasible
    assert res.extra["best_violation"] <= 1e-6
    assert abs(res.f + np.sqrt(2.0)) < 1e-3
    np.testing.assert_allclose(res.x, DISK_X, atol=3e-2)


def test_constrained_g06(g06):
    """g06's feasible set is a thin crescent: feasibility-first ranking must find it, with
    the source's operators (MATLAB's adaptive feasible mutation refines the corner) and with
    the defaults, whose answer is feasible at exactly zero violation and says so."""
    res = ga(g06, 0, GASettings.thesis(population=100, generations=300, stall_generations=30))
    assert res.feasible
    assert abs(res.f - G06_F) / abs(G06_F) < 5e-3
    default = ga(g06, 0, max_evaluations=20_000)
    assert default.feasible and default.extra["best_violation"] == 0.0
    assert default.extra["constraint_tolerance"] == 0.0
    assert default.extra["dtype"] == str(jnp.zeros(1).dtype)
    # at 20 000 evaluations, the medians of bench/pymoo_suite.py: pymoo's GA 2.5 %, DE 0.2 %,
    # these defaults 6e-6 %; this bound only guards against a GA that no longer converges
    assert abs(default.f - G06_F) / abs(G06_F) < 5e-2


def _honeypot(lo, hi):
    """Sphere whose cost outside the box is hugely negative: any out-of-box evaluation
    would win the run, so a non-negative result proves none happened."""
    def cost(x):
        outside = jnp.any((x < lo) | (x > hi), axis=-1)
        return jnp.where(outside, -1e9, jnp.sum((x - hi) ** 2, axis=-1))  # optimum on a bound
    return cost


@pytest.mark.parametrize("crossover,mutation,selection", [
    ("sbx_de", "polynomial", "tournament"),
    ("de", "gaussian", "tournament"),
    ("intermediate", "adaptfeasible", "stochastic_uniform"),
    ("heuristic", "gaussian", "tournament"),
    ("blend", "adaptfeasible", "stochastic_uniform"),
])
def test_bounds_never_violated(crossover, mutation, selection):
    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 10.0])
    problem = Problem(_honeypot(lo, hi), lo, hi)
    res = ga(problem, 1, population=30, generations=40, stall_generations=40,
             crossover=crossover, mutation=mutation, selection=selection,
             mutation_scale=2.0 if mutation == "gaussian" else 0.25, keep_population=True)
    pops = res.history["population"]
    assert pops.shape == (res.generations + 1, 30, 3)
    assert np.all(pops >= lo) and np.all(pops <= hi)
    assert res.f >= 0.0
    assert res.f < 0.05  # the optimum sits on the upper bound, reachable


def _midpoint(u, p1, p2, better_is_1, lower, upper):
    """A user's crossover: the parents' midpoint (in the box whenever the parents are)."""
    return 0.5 * (p1 + p2)


class _Unhashable:
    """An operator a compiled program cannot be keyed on."""

    __hash__ = None

    def __call__(self, u, p1, p2, better_is_1, lower, upper):
        return p1


def test_operators_passed_in_are_the_named_ones_and_custom_ones_plug_in():
    """Operators are small callables: the named settings resolve to them (the same run bit for
    bit as passing the objects), and a function of the documented signature plugs in."""
    from diffcell.optim.ga import (AdaptFeasibleMutation, BlendCrossover, PolynomialMutation,
                                   SBXDifferentialCrossover, StochasticUniformSelection,
                                   TournamentSelection)

    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 10.0])
    problem = Problem(_honeypot(lo, hi), lo, hi)
    run = dict(population=30, generations=40, stall_generations=40, keep_population=True)
    thesis_ops = dict(mutation="adaptfeasible", selection="stochastic_uniform",
                      reproduction="split", survival="elitist")
    named = ga(problem, 1, crossover="blend", **thesis_ops, **run)  # the test above's program
    passed = ga(problem, 1, crossover=BlendCrossover(0.5),
                **{**thesis_ops, "mutation": AdaptFeasibleMutation(),
                   "selection": StochasticUniformSelection()}, **run)
    np.testing.assert_array_equal(passed.x, named.x)
    np.testing.assert_array_equal(passed.history["best"], named.history["best"])
    assert GASettings(crossover="blend", crossover_ratio=0.3).operators()[1] == BlendCrossover(0.3)
    assert GASettings().operators() == (TournamentSelection(2),
                                        SBXDifferentialCrossover(15.0, 0.5, 0.7, 0.5, True),
                                        PolynomialMutation(20.0, None))
    custom = ga(problem, 1, crossover=_midpoint, **thesis_ops, **run)
    pops = custom.history["population"]
    assert np.all(pops >= lo) and np.all(pops <= hi) and custom.f >= 0.0
    assert not np.array_equal(custom.history["best"], named.history["best"])
    with pytest.raises(ValueError, match="selection must be one of .* or an operator"):
        GASettings(selection=_midpoint)  # a selection needs draws(n_parents)
    with pytest.raises(ValueError, match="must be hashable"):
        GASettings(crossover=_Unhashable())


def test_deterministic_for_a_key(rosenbrock2):
    a = ga(rosenbrock2, 7, **ROSENBROCK_RUN)
    b = ga(rosenbrock2, 7, **ROSENBROCK_RUN)
    c = ga(rosenbrock2, 8, **ROSENBROCK_RUN)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.history["best"], b.history["best"])
    assert a.evaluations == b.evaluations
    assert not np.array_equal(a.x, c.x)


def test_stall_when_the_best_does_not_improve(rosenbrock2):
    # x0 at the optimum (f = 0): the best cost never changes, as on a flat function (the
    # Rosenbrock program of the tests above)
    problem = Problem(rosenbrock2.cost, rosenbrock2.lower, rosenbrock2.upper, x0=np.ones(2))
    res = ga(problem, 0, **{**ROSENBROCK_RUN, "stall_generations": 2})
    assert res.termination == "stall"
    assert res.generations == 2
    assert res.history["best"].shape == (3,)


def test_evaluation_budget_respected_exactly(rosenbrock2):
    res = ga(rosenbrock2, 0, **{**ROSENBROCK_RUN, "stall_generations": None}, max_evaluations=500)
    per_generation = 30  # plus survival: every parent competes with 30 new children
    assert res.termination == "max_evaluations"
    assert res.evaluations == 30 + res.generations * per_generation
    assert res.evaluations <= 500 < res.evaluations + per_generation
    assert res.history["evaluations"][-1] == res.evaluations
    np.testing.assert_array_equal(np.diff(res.history["evaluations"]), per_generation)
    with pytest.raises(ValueError, match="smaller than the initial population"):
        ga(rosenbrock2, 0, max_evaluations=10)


def test_x0_in_initial_population(rosenbrock2):
    x0 = np.array([1.0, 1.0])  # the optimum, f = 0: nothing can replace it as the best design
    problem = Problem(rosenbrock2.cost, rosenbrock2.lower, rosenbrock2.upper, x0=x0)
    res = ga(problem, 0, **ROSENBROCK_RUN)
    np.testing.assert_array_equal(res.history["population"][0][0], x0)
    np.testing.assert_array_equal(res.x, x0)
    assert res.f == 0.0


def test_vmap_over_keys_equals_separate_runs_and_over_a_cost_parameter():
    lo, hi = -2.0 * np.ones(2), 2.0 * np.ones(2)
    settings = GASettings(population=20, generations=60, stall_generations=10)

    def run(key, centre):
        return ga_run(lambda x: jnp.sum((x - centre) ** 2, axis=-1), lo, hi, key, None, settings)

    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    centres = jnp.array([[0.5, -0.5], [1.0, 1.5], [-1.2, 0.3]])
    batched = jax.jit(jax.vmap(run))(keys, centres)
    single = jax.jit(run)
    for i in range(3):
        one = single(keys[i], centres[i])
        np.testing.assert_allclose(np.asarray(batched.best_x[i]), np.asarray(one.best_x),
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(batched.history["best"][i]),
                                   np.asarray(one.history["best"]), rtol=1e-12, atol=1e-12)
        assert int(batched.evaluations[i]) == int(one.evaluations)
        assert int(batched.termination[i]) == int(one.termination)
    np.testing.assert_allclose(np.asarray(batched.best_x), np.asarray(centres), atol=1e-2)


def test_whole_run_is_one_compiled_program():
    """The cost is traced once whatever the number of generations (no
    Python loop over generations), and the program has a single while loop at top level
    holding the only call site of the cost."""
    traces = []

    def cost(x):
        traces.append(x.shape)
        return jnp.sum(x**2, axis=-1)

    lo, hi = -np.ones(2), np.ones(2)
    counts = []
    for generations in (3, 40):
        traces.clear()
        settings = GASettings.thesis(population=20, generations=generations)
        jaxpr = jax.make_jaxpr(lambda key: ga_run(cost, lo, hi, key, None, settings))(
            jax.random.PRNGKey(0))
        counts.append(len(traces))
        top = [eqn.primitive.name for eqn in jaxpr.jaxpr.eqns]
        assert top.count("while") == 1
    # once, inside the loop body (no output-shape pass: a plain cost has no aux output)
    assert counts == [1, 1]
    assert all(shape == (19, 2) for shape in traces)  # always the children's batch (1 elite)


def test_rank_order_follows_debs_rules():
    f = jnp.array([5.0, 1.0, 3.0, -10.0, jnp.nan, 2.0])
    v = jnp.array([0.0, 0.0, 0.0, 2.0, 0.0, 0.5])
    # feasible by cost (NaN last among feasible), then infeasible by violation
    np.testing.assert_array_equal(np.asarray(rank_order(f, v)), [1, 2, 0, 4, 5, 3])


def test_reflect_into_box_matches_mirror_images(rng):
    lo, hi = np.array([0.0, -1.0]), np.array([1.0, 3.0])
    x = rng.uniform(-20, 20, size=(500, 2))
    y = np.asarray(reflect_into_box(jnp.asarray(x), lo, hi))
    assert np.all(y >= lo) and np.all(y <= hi)
    inside = (x >= lo) & (x <= hi)
    np.testing.assert_allclose(y[inside], x[inside])
    # a point just beyond a face comes back mirrored
    np.testing.assert_allclose(np.asarray(reflect_into_box(jnp.array([1.25, 3.5]), lo, hi)),
                               [0.75, 2.5])


def test_settings_errors():
    with pytest.raises(ValueError, match="crossover must be one of"):
        GASettings(crossover="one-point")
    with pytest.raises(ValueError, match="elite_fraction"):
        GASettings(elite_fraction=1.5)
    problem = Problem(None, -np.ones(2), np.ones(2), objectives=lambda x: x)
    with pytest.raises(ValueError, match="nsga2"):
        ga(problem, 0)
    assert rastrigin(jnp.zeros((1, 3)))[0] == 0.0


def test_differential_crossover_against_its_definition():
    """DE/best/1/bin by hand: with rate 1 every variable is ``best + w (x_r1 - x_r2)``
    (reflected into the box), with rate 0 exactly one variable (the forced one) is."""
    from diffcell.optim.ga import DifferentialCrossover

    pop = jnp.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [2.0, 1.0, -1.0], [-1.0, 0.5, 0.5]])
    lo, hi = -10.0 * jnp.ones(3), 10.0 * jnp.ones(3)
    targets, second = jnp.array([3, 1]), jnp.array([0, 0])
    # uniforms: r1 = 1, r2 = 2 (u * 4 floored), forced variable 2 (u * 3), then the mask
    u = jnp.array([[0.3, 0.6, 0.9, 0.0, 0.0, 0.0], [0.3, 0.6, 0.9, 0.99, 0.99, 0.99]])
    full = DifferentialCrossover(weight=0.5, rate=1.0)(u, pop, targets, second, lo, hi)
    np.testing.assert_allclose(full, np.tile(0.5 * (pop[1] - pop[2]), (2, 1)))  # best = pop[0] = 0
    none = DifferentialCrossover(weight=0.5, rate=0.0)(u, pop, targets, second, lo, hi)
    expected = np.asarray(pop[targets]).copy()
    expected[:, 2] = 0.5 * (3.0 - (-1.0))
    np.testing.assert_allclose(none, expected)
    with pytest.raises(ValueError, match="base must be"):
        DifferentialCrossover(base="random")


def test_thesis_settings_are_the_sources_and_the_sweep_runs_them():
    from diffcell.jobs.sweep_runs import RunSpec, ga_settings_of  # noqa: F401

    t = GASettings.thesis()
    assert (t.population, t.generations, t.stall_generations, t.tolerance) == (None, 50, 2, 1e-6)
    assert (t.crossover, t.mutation, t.selection) == ("intermediate", "adaptfeasible",
                                                      "stochastic_uniform")
    assert (t.survival, t.reproduction, t.elite_fraction, t.crossover_fraction) == (
        "elitist", "split", 0.05, 0.8)
    assert t.resolve(6).population == 90 and t.counts(6) == (90, 5, 68, 17)
    assert GASettings.thesis(generations=7).generations == 7
    assert GASettings().resolve(4).generations == 400  # MATLAB's 100 x variables


def test_dtype_is_a_setting_and_the_result_records_it():
    problem = Problem(lambda x: jnp.sum(x ** 2, axis=-1), -np.ones(2), np.ones(2))
    res = ga(problem, 0, population=10, generations=3, dtype="float32")
    assert res.extra["dtype"] == "float32" and res.extra["constraint_tolerance"] == 0.0
    assert ga(problem, 0, population=10, generations=3).extra["dtype"] == "float64"  # x64 on
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(ValueError, match="needs JAX's 64-bit mode"):
            ga(problem, 0, population=10, generations=3, dtype="float64")
    finally:
        jax.config.update("jax_enable_x64", True)
    with pytest.raises(ValueError, match="dtype must be"):
        GASettings(dtype="float16")
