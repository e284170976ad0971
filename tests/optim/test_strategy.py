"""The ask/tell strategies (GA, NSGA2) and the runner: the same runs as the pure compiled loops
(``ga_run``, ``nsga2_run``, an independent program), host-driven loops equal to ``run``,
compiled programs reused across budgets, stall windows and rebuilt problems, early stopping
off with one setting, and clear errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from optim_benchmarks import rastrigin

from diffcell.optim import GA, NSGA2, Evaluation, GASettings, NSGA2Settings, Problem, evaluate, ga, run
from diffcell.optim.ga import ga_run
from diffcell.optim.nsga2 import nsga2_run
from diffcell.optim import strategy as st


def _same_output(ref, out):
    """The same run: draws, counts and designs; floats to round-off (the costs of two
    programs, and the sums of the history's means, may differ in the last bit)."""
    for name in ref._fields:
        for a, b in zip(jax.tree_util.tree_leaves(getattr(ref, name)),
                        jax.tree_util.tree_leaves(getattr(out, name))):
            a, b = np.asarray(a), np.asarray(b)
            if np.issubdtype(a.dtype, np.integer):
                np.testing.assert_array_equal(a, b, err_msg=name)
            else:
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=name)


def _rastrigin_one(x):
    """Rastrigin of ONE design, for Problem.from_single: the runs of the first two tests share
    its batched function, hence their compiled programs."""
    return rastrigin(x[None])[0]


@pytest.mark.parametrize("which", ["rastrigin", "g06"])
def test_run_of_the_ga_strategy_is_ga_run(rastrigin_box, g06, which):
    """Same key and settings: the same run as the pure GA loop, bit for bit."""
    if which == "rastrigin":
        _, lo, hi = rastrigin_box
        problem = Problem.from_single(_rastrigin_one, lo, hi, name="rastrigin4")
        cost, cons = problem.cost, None
    else:
        problem, cost, cons, lo, hi = g06, g06.cost, g06.constraints, g06.lower, g06.upper
    settings = GASettings(population=30, generations=40, stall_generations=5)
    x0 = problem.x0
    ref = jax.jit(lambda k: ga_run(cost, lo, hi, k, x0, settings, cons))(jax.random.PRNGKey(4))
    strategy = GA(settings)
    res = run(strategy, problem, 4)
    np.testing.assert_array_equal(res.x, np.asarray(ref.best_x))
    assert res.f == float(ref.best_f) and res.evaluations == int(ref.evaluations)
    assert res.extra["generations"] == int(ref.generations)
    # and ask/tell driven from the host: the same run again
    state = strategy.init(4, problem)
    while not strategy.done(state):
        x, state = strategy.ask(state)
        state = strategy.tell(state, x, evaluate(problem, x))
    _same_output(ref, strategy.output(state))
    if which == "g06":
        assert res.feasible  # feasibility first: a short run already ends inside the crescent


def test_a_changed_budget_stall_window_or_rebuilt_problem_reuses_the_program():
    # the structural settings and the single-design function of the first test's Rastrigin
    # run: its program (this test asks for no new one, so the first run compiles none either)
    lo, hi = -5.12 * np.ones(4), 5.12 * np.ones(4)
    p1 = Problem.from_single(_rastrigin_one, lo, hi)
    first = run(GA(GASettings(population=30, generations=40)), p1, 0)
    n_programs = len(st._RUNNERS)
    p2 = Problem.from_single(_rastrigin_one, lo, hi)  # a new Problem object, the same function
    again = run(GA(GASettings(population=30, generations=40)), p2, 0)
    budget = run(GA(GASettings(population=30, generations=40, max_evaluations=149,
                               stall_generations=None)), p2, 0)
    window = run(GA(GASettings(population=30, generations=40, stall_generations=7,
                               tolerance=1e-3)), p2, 0)
    assert len(st._RUNNERS) == n_programs
    assert again.extra["compile_time_s"] == budget.extra["compile_time_s"] == 0.0
    np.testing.assert_array_equal(again.x, first.x)
    # the budget holds (never exceeded; 30 + 3 x 30 = 120 fits, a fourth generation would not)
    assert budget.termination == "max_evaluations" and budget.evaluations == 120
    # the traced window is the one used: the same as a program compiled with it as a constant
    ref = ga_run(rastrigin, lo, hi, jax.random.PRNGKey(0), None,
                 GASettings(population=30, generations=40, stall_generations=7, tolerance=1e-3))
    assert window.evaluations == int(ref.evaluations) and window.f == float(ref.best_f)


def test_early_stopping_off_with_one_setting():
    lo, hi = -5.12 * np.ones(2), 5.12 * np.ones(2)
    problem = Problem(rastrigin, lo, hi)
    on = ga(problem, 1, population=20, generations=60, stall_generations=5)
    off = ga(problem, 1, population=20, generations=60, stall_generations=None)
    assert on.termination == "stall" and on.extra["generations"] < 60
    assert off.termination == "max_generations" and off.extra["generations"] == 60
    assert off.evaluations == 20 + 60 * 20
    assert off.f <= on.f  # the same run, only longer: best-ever cost cannot be worse


def test_ga_settings_and_keywords_have_one_meaning():
    problem = Problem(rastrigin, -np.ones(2), np.ones(2))
    # the keyword wins over the settings' field, the settings' other fields stay: the run of
    # the test above (population 20, 60 generations), whose program it reuses
    a = ga(problem, 0, GASettings(population=20, generations=5), generations=60)
    assert a.extra["settings"]["generations"] == 60 and a.extra["settings"]["population"] == 20
    with pytest.raises(ValueError, match="unknown setting"):
        ga(problem, 0, populaton=12)
    with pytest.raises(ValueError, match="smaller than the initial population"):
        GA(GASettings(population=20, max_evaluations=10)).init(0, problem)
    with pytest.raises(ValueError, match="needs Evaluation.cost"):
        # init and ask as for g06 in the first test (2 variables, an x0): their programs
        with_x0 = Problem(rastrigin, -np.ones(2), np.ones(2), x0=np.zeros(2))
        s = GA(GASettings(population=30, generations=40)); state = s.init(0, with_x0)  # noqa: E702
        x, state = s.ask(state)
        s.tell(state, x, Evaluation(constraints=jnp.zeros((x.shape[0], 1))))


def _zdt1(x):
    f1 = x[:, 0]
    g = 1.0 + 9.0 * jnp.mean(x[:, 1:], axis=-1)
    return jnp.stack([f1, g * (1.0 - jnp.sqrt(f1 / g))], axis=-1)


def test_nsga2_strategy_is_nsga2_run_and_finds_the_zdt1_front():
    """ZDT1's Pareto front is f2 = 1 - sqrt(f1) (g = 1): an analytic truth."""
    problem = Problem(None, np.zeros(5), np.ones(5), objectives=_zdt1, name="zdt1")
    settings = NSGA2Settings(population=40, generations=60)
    ref = jax.jit(lambda k: nsga2_run(_zdt1, problem.lower, problem.upper, k, None,
                                      settings))(jax.random.PRNGKey(2))
    res = run(NSGA2(settings), problem, 2)
    np.testing.assert_array_equal(res.extra["population"], np.asarray(ref.population))
    assert res.evaluations == 40 * 61
    f1, f2 = res.extra["pareto_f"].T
    assert np.max(np.abs(f2 - (1.0 - np.sqrt(f1)))) < 0.15
    assert np.ptp(f1) > 0.5  # spread along the front
    # host-driven: the same population
    s = NSGA2(settings)
    state = s.init(2, problem)
    while not s.done(state):
        x, state = s.ask(state)
        state = s.tell(state, x, evaluate(problem, x, s.needs(problem)))
    np.testing.assert_allclose(np.asarray(s.output(state).population), res.extra["population"],
                               rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="needs problem.objectives"):
        NSGA2().init(0, Problem(rastrigin, -np.ones(2), np.ones(2)))
