"""The shared analytic evaluation (the sweep engine's, and a CPU's choice for host-driven code):
ONE compiled program of the joints pseudo-family for every family, called from the host; and
the strategies driven from the host around an evaluation of their own (what the engine does).
Checked against the fused evaluation (the evaluator traced into the caller's program) and
against ``ga_run`` / ``nsga2_run``."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffcell.hexapod.geometry import geometry
from diffcell.hexapod import problem as hx
from diffcell.jobs import sweep_runs as sw
from diffcell.optim import GA, NSGA2, Evaluation, Problem
from diffcell.optim.ga import GASettings, ga_run

FAST = dict(dt=0.1, n_slices=16)


@functools.lru_cache(maxsize=None)
def _fused_program(model):
    """The fused evaluation of ``model`` (weights traced), one jitted function per model: the
    tests below evaluate on the first test's shape, so they reuse its compiled program."""
    return jax.jit(model.evaluate)


def _designs(name, n, seed=0):
    g = geometry(name)
    return g.lower + (g.upper - g.lower) * np.random.default_rng(seed).random((n, g.dim))


def test_shared_evaluation_gives_the_fused_cost_constraints_and_report():
    # One family and case (this test had msp6 on case II too): the shared program is the
    # joints pseudo-family's, whatever the family. The shared evaluation against the fused one
    # elsewhere: of case I as the SciPy baselines' batch (test_sweep.py::test_baselines_batch_
    # of_the_shared_evaluation_is_the_fused_batch), of gd26u through a GA
    # (test_ga_strategy_on_the_design_problem_is_the_host_driven_ga, below); msp6's GA and
    # re-evaluations through it: test_sweep.py::test_deferred_other_evaluator_completes_
    # records_and_resumes.
    family, case = "sg4", "II"
    model = hx.hexapod_model(family, case, **FAST)
    X = _designs(family, 23)  # not a multiple of the 19-row blocks
    fused = _fused_program(model)(jnp.asarray(X), 0.1, 10.0)
    for rows in (hx.SHARED_ROWS, 64):  # a CPU's blocks, and one block padded (a GPU's choice)
        F, g = hx.shared_cost_and_constraints(model, 0.1, 10.0, model.case_args, rows=rows)(X)
        np.testing.assert_allclose(F, fused["F"], rtol=1e-12)
        np.testing.assert_allclose(g, fused["constraints"], rtol=1e-12, atol=1e-12)
    host = hx.hexapod_problem(family, case, 0.1, 10.0, evaluation="shared", shared_rows=64,
                              **FAST).host_cost_and_constraints
    np.testing.assert_allclose(host(X)[0], fused["F"], rtol=1e-12)
    with pytest.raises(ValueError, match="shared_rows must be a whole number >= 1, got 0"):
        hx.hexapod_problem(family, case, 0.1, 10.0, evaluation="shared", shared_rows=0, **FAST)
    rec = hx.reevaluate(family, X, case, 0.1, 10.0, evaluation="shared", shared_rows=64, **FAST)
    ref = hx.reevaluate(family, X, case, 0.1, 10.0, evaluation="fused", **FAST)
    for f in hx.REPORT_FIELDS:
        np.testing.assert_allclose(np.asarray(rec[f], float), np.asarray(ref[f], float),
                                   rtol=1e-12, atol=1e-12, err_msg=f)
        np.testing.assert_allclose(np.asarray(rec[f], float), np.asarray(fused[f], float),
                                   rtol=1e-12, atol=1e-12, err_msg=f)


def test_the_workspace_floor_is_a_model_option_of_the_evaluation():
    """``workspace_floor`` (default ``"base_plane"``) reaches the evaluation (here through the shared program
    and the re-evaluation, which use the fused evaluation's ``evaluate``): V_W is the workspace
    module's base-plane volume of each design (an independent call), at least the
    shell-centre one (x0's by the slab), and F follows it."""
    from diffcell.hexapod import workspace as ws

    family, case = "sg4", "I"
    X = np.concatenate([np.asarray(geometry(family).x0)[None], _designs(family, 2, seed=2)])
    base = hx.reevaluate(family, X, case, 0.1, 100.0, evaluation="shared", **FAST)  # the default
    centres = hx.reevaluate(family, X, case, 0.1, 100.0, evaluation="shared",
                            workspace_floor="shell_centres", **FAST)
    volume = jax.jit(ws.workspace_volume, static_argnames=("n_slices", "floor"))
    lo, hi = hx.LEG_LENGTH_RANGE
    for i, x in enumerate(X):
        A, B = geometry(family).build(jnp.asarray(x))
        v = float(volume(A, B, lo, hi, n_slices=FAST["n_slices"], floor="base_plane"))
        assert float(base["V_W"][i]) == pytest.approx(v, rel=1e-12)
    V, V_c = np.asarray(base["V_W"]), np.asarray(centres["V_W"])
    assert np.all(V >= V_c - 1e-12) and V[0] > 1.03 * V_c[0]  # x0's workspace reaches the slab
    np.testing.assert_allclose(base["F"] - centres["F"], -100.0 * (V - V_c), rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="workspace_floor must be one of shell_centres, base_plane"):
        hx.hexapod_model(family, case, workspace_floor="ground", **FAST)


def test_a_designs_numbers_do_not_depend_on_the_other_rows_of_its_block():
    # the runner of these settings (n_slices 16, the default leg range and singularity
    # threshold) that every model of them holds: its program is the first test's
    runner = hx.hexapod_model("sg8", "II", **FAST).joints_runner
    assert runner is hx.shared_joints_runner(16, (0.45, 0.70), 1e-3, hx.WORKOBJECT)
    J, _ = hx.joints_of("sg8", _designs("sg8", hx.SHARED_ROWS + 5, seed=2))
    case_args = hx.case_arguments("II", 0.1)
    together = runner(J, 0.1, 100.0, case_args)
    for i in (0, hx.SHARED_ROWS - 1, hx.SHARED_ROWS + 4):
        alone = runner(J[i:i + 1], 0.1, 100.0, case_args)
        for t, a in zip(together, alone):
            assert t[i] == a[0]
    # per-row weights: a row with its own (k1, k2) as if evaluated alone with them
    k2 = np.linspace(1.0, 100.0, J.shape[0])
    mixed = runner(J, 0.1, k2, case_args)
    assert mixed[0][3] == runner(J[3:4], 0.1, k2[3], case_args)[0][0]


def _host_driven(strategy, problem, key, host):
    """``strategy`` run to its end from the host, each ``ask``'s designs evaluated by the host
    function ``host(x NumPy) -> Evaluation`` (the engine's loop for one run); the final state."""
    state = strategy.init(key, problem)
    while not bool(strategy.done(state)):
        x, state = strategy.ask(state)
        state = strategy.tell(state, x, host(np.asarray(x)))
    return state


def _constrained_rastrigin(x):
    f = jnp.sum(x**2 - 10 * jnp.cos(2 * jnp.pi * x), -1) + 10 * x.shape[-1]
    return f, jnp.stack([1.0 - x[:, 0] - x[:, 1]], -1)  # x0 + x1 >= 1


def test_ga_driven_from_the_host_is_ga_run_with_the_evaluation_on_the_host():
    lo, hi = -5.12 * np.ones(3), 5.12 * np.ones(3)
    settings = GASettings.thesis(population=30, generations=25, stall_generations=100)
    x0 = np.array([2.0, 2.0, 2.0])
    ref = jax.jit(lambda k: ga_run(None, lo, hi, k, x0, settings,
                                   cost_and_constraints=_constrained_rastrigin))(jax.random.PRNGKey(1))
    calls = []

    def on_host(X):
        calls.append(X.shape)
        f, g = (np.asarray(v) for v in jax.jit(_constrained_rastrigin)(X))
        return Evaluation(cost=f, constraints=g)

    box = Problem(None, lo, hi, x0=x0, fused=lambda x: dict(zip(("cost", "constraints"),
                                                                _constrained_rastrigin(x))))
    strategy = GA(settings)
    out = strategy.output(_host_driven(strategy, box, jax.random.PRNGKey(1), on_host))
    # the same run: the same draws, counts and designs (the costs of two programs may differ
    # in the last bit, the sums of the history's means too)
    for name in ref._fields:
        for a, b in zip(jax.tree_util.tree_leaves(getattr(ref, name)),
                        jax.tree_util.tree_leaves(getattr(out, name))):
            if np.issubdtype(np.asarray(a).dtype, np.integer):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
            else:
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12,
                                           err_msg=name)
    assert int(out.generations) == 25 and out.best_violation <= 0
    assert len(calls) == int(out.generations) + 2  # the initial population in two chunks
    assert {s[0] for s in calls} == {28}  # 30 - ceil(0.05 * 30) children a call
    # an evaluation that does not fit the designs asked for: a clear error, not a broadcast
    state = strategy.init(jax.random.PRNGKey(1), box)
    x, state = strategy.ask(state)
    with pytest.raises(ValueError, match="GA.tell: costs of shape \\(29,\\) for 28 designs"):
        strategy.tell(state, x, Evaluation(cost=np.zeros(29), constraints=np.zeros((28, 1))))
    with pytest.raises(ValueError, match="constraints of shape \\(28,\\) for 28 designs"):
        strategy.tell(state, x, Evaluation(cost=np.zeros(28), constraints=np.zeros(28)))


def test_engine_runs_together_equal_each_alone_and_the_fused_optimum():
    """The sweep engine (layout ``engine``): GA runs of both cases and an NSGA-II run advanced
    together give, each, what the run advanced alone gives, bit for bit (so a resumed sweep,
    with fewer runs, matches); the GA's best cost is the fused evaluation's at its optimum, and
    the record's re-evaluation through the shared program gives it bit for bit. Another block
    size of the shared program moves the numbers by round-off only."""
    ga = dict(k1=0.1, k2=100.0, method="ga", options=sw.canonical({"population": 20, "generations": 4}),
              model=sw.canonical(FAST))
    specs = [sw.RunSpec(geometry="sg4", case=c, seed=s, **ga) for c, s in (("II", 3), ("I", 4), ("II", 5))]
    specs.append(sw.RunSpec(geometry="sg4", case="I", k1=0.1, k2=100.0, method="nsga2", seed=1,
                            options=sw.canonical({"population": 12, "generations": 3}),
                            model=sw.canonical(FAST)))
    execution = sw.SweepExecution()
    together = {group[0].id: raws[0] for group, raws in sw._engine_runs(specs, execution)}
    assert set(together) == {s.id for s in specs}
    for spec in (specs[0], specs[3]):
        (_, (alone,)), = list(sw._engine_runs([spec], execution))
        np.testing.assert_array_equal(alone["x"], together[spec.id]["x"])
        assert alone["evaluations"] == together[spec.id]["evaluations"]
        assert alone["extra"]["layout"] == "engine"
    np.testing.assert_array_equal(together[specs[3].id]["extra"]["pareto_x"],
                                  alone["extra"]["pareto_x"])
    raw = together[specs[0].id]
    model = hx.hexapod_model("sg4", "II", **FAST)  # the first test's
    x = raw["x"]
    fused = float(_fused_program(model)(jnp.asarray(np.repeat(x[None], 23, 0)), 0.1, 100.0)["F"][0])
    np.testing.assert_allclose(raw["optimizer_f"], fused, rtol=1e-12)
    rec = hx.reevaluate("sg4", x[None], "II", 0.1, 100.0, evaluation="shared", **FAST)
    assert rec["F"][0] == raw["optimizer_f"]
    assert raw["evaluations"] == int(raw["history"]["evaluations"][-1])
    (_, (other_raw,)), = list(sw._engine_runs(specs[:1], sw.SweepExecution(evaluation_rows=7)))
    np.testing.assert_allclose(other_raw["optimizer_f"], raw["optimizer_f"], rtol=1e-9)


def test_evaluation_and_ga_layout_choices_and_errors():
    assert hx.evaluation_layout("fused") == "fused"
    assert hx.evaluation_layout("shared") == "shared"
    assert hx.evaluation_layout() == "fused"  # whatever the backend: the sweep chooses
    assert sw.ga_layout() == "engine" and sw.ga_layout("batched") == "batched"
    with pytest.raises(ValueError, match="evaluation layout must be one of fused, shared"):
        hx.evaluation_layout("both")
    # the problem carries the host evaluation only where its builder asks for the shared one
    assert hx.hexapod_problem("sg4", "I", evaluation="shared", **FAST).host_cost_and_constraints
    assert hx.hexapod_problem("sg4", "I", evaluation="fused", **FAST).host_cost_and_constraints is None
    analytic = hx.hexapod_model("sg4", "I", **FAST)
    mjx = dataclasses.replace(analytic, evaluator="mjx", joints_runner=None)  # as the MJX model's
    with pytest.raises(ValueError, match="needs the analytic evaluator"):
        hx.shared_cost_and_constraints(mjx, 0.1, 100.0, mjx.case_args)


def test_nsga2_driven_from_the_host_is_nsga2_run_with_the_evaluation_on_the_host():
    from diffcell.optim.nsga2 import NSGA2Settings, nsga2_run

    def two(x):
        F = jnp.stack([jnp.sum((x - 1) ** 2, -1), jnp.sum((x + 1) ** 2, -1)], -1)
        return F, x[:, :1] - 0.5, 0.3 * F[:, 0] + F[:, 1]

    lo, hi = -2 * np.ones(3), 2 * np.ones(3)
    n = NSGA2Settings(population=12, generations=6)
    ref = jax.jit(lambda k: nsga2_run(None, lo, hi, k, np.zeros(3), n, None, two))(jax.random.PRNGKey(4))

    def on_host(X):
        F, g, c = (np.asarray(v) for v in jax.jit(two)(X))
        return Evaluation(cost=c, constraints=g, objectives=F)

    box = Problem(None, lo, hi, x0=np.zeros(3),
                  fused=lambda x: dict(zip(("objectives", "constraints", "cost"), two(x))))
    strategy = NSGA2(n)
    out = strategy.output(_host_driven(strategy, box, jax.random.PRNGKey(4), on_host))
    for name in ref._fields:
        for a, b in zip(jax.tree_util.tree_leaves(getattr(ref, name)),
                        jax.tree_util.tree_leaves(getattr(out, name))):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12,
                                       err_msg=name)
    state = strategy.init(jax.random.PRNGKey(4), box)
    x, state = strategy.ask(state)
    with pytest.raises(ValueError, match="NSGA2.tell: objectives of shape \\(12,\\) for 12 designs"):
        strategy.tell(state, x, Evaluation(cost=np.zeros(12), constraints=np.zeros((12, 1)),
                                           objectives=np.zeros(12)))


def _bounded_inner(outer):
    """Inner box [0, a] x [0, a + 0.1] x [0, 0.4] of the outer design (a, b)."""
    a = outer[:, :1]
    hi = jnp.concatenate([a, a + 0.1, jnp.full_like(a, 0.4)], axis=1)
    return jnp.zeros_like(hi), hi


def _two_stage_cost(xo, xi):
    """A multimodal inner cost, an active inner constraint and an outer one."""
    f = jnp.sum((xi - 0.3) ** 2, -1) + jnp.sum((xo - 0.5) ** 2, -1) + 0.2 * jnp.sin(9 * xi[:, 0])
    return f, jnp.stack([xi[:, 0] + xi[:, 1] - 0.6, xo[:, 0] - 0.9], -1)


def test_two_stage_host_loop_is_the_fused_two_stage_ga():
    """The two-stage GA driven from the host (inner GAs side by side, only the running ones'
    designs evaluated, one host call per inner generation) against the fused program
    (``inner_map="map"``): the same draws, counts, designs and history."""
    from diffcell.optim.ga import two_stage_ga

    calls = []
    cost = jax.jit(_two_stage_cost)

    def on_host(xo, xi):
        n = xo.shape[0]
        calls.append(n)
        # one compiled shape: the rows padded to the largest call's (11 inner GAs x 9 children)
        pad = lambda a: np.concatenate([a, np.repeat(a[-1:], 99 - n, axis=0)])  # noqa: E731
        return tuple(np.asarray(v)[:n] for v in cost(pad(xo), pad(xi)))

    kw = dict(outer_settings=dict(population=12, generations=8, stall_generations=3),
              inner_settings=dict(population=10, generations=6, stall_generations=2),
              outer_x0=np.array([0.7, 0.2]))
    lo, hi = np.array([0.1, 0.1]), np.array([1.0, 1.0])
    ref = two_stage_ga(lo, hi, _bounded_inner, None, 3, cost_and_constraints=_two_stage_cost,
                       inner_map="map", **kw)
    out = two_stage_ga(lo, hi, _bounded_inner, None, 3, host_cost_and_constraints=on_host, **kw)
    assert (ref.extra["inner_map"], out.extra["inner_map"]) == ("map", "host_loop")
    np.testing.assert_allclose(out.x, ref.x, rtol=1e-12)
    assert out.evaluations == ref.evaluations and out.termination == ref.termination
    assert out.extra["outer_evaluations"] == ref.extra["outer_evaluations"]
    np.testing.assert_allclose(out.history["best"], ref.history["best"], rtol=1e-12)
    np.testing.assert_array_equal(out.history["evaluations"], ref.history["evaluations"])
    assert out.feasible and ref.feasible
    # every design evaluated is a counted one: no padding rows, no finished inner GA
    assert sum(calls) == out.evaluations
    # the initial outer population (12 = one chunk of 11 children + 1): its first inner
    # generation evaluates 11 inner GAs x 9 children, then the second chunk's single GA
    assert calls[0] == 11 * 9
    with pytest.raises(ValueError, match="needs host_cost_and_constraints"):
        two_stage_ga(lo, hi, _bounded_inner, None, 3, cost_and_constraints=_two_stage_cost,
                     inner_map="host_loop", **kw)
    with pytest.raises(ValueError, match="expected \\(99,\\) and \\(99, m\\)"):
        two_stage_ga(lo, hi, _bounded_inner, None, 3, **kw,
                     host_cost_and_constraints=lambda a, b: (np.zeros(len(a)), np.zeros(len(a))))

    # the two GAs composed as a strategy over a joint Problem (outer, inner), driven by the
    # engine's loop (ask the running inner GAs' joint designs, tell their evaluation): the run
    from diffcell.optim import TwoStageGA

    joint = Problem(None, np.array([0.1, 0.1, 0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0, 1.1, 0.4]),
                    x0=np.array([0.7, 0.2, 0.0, 0.0, 0.0]),
                    fused=lambda x: dict(zip(("cost", "constraints"), _two_stage_cost(x[:, :2], x[:, 2:]))))
    strategy = TwoStageGA(GASettings.thesis(**kw["outer_settings"]),
                          GASettings.thesis(**kw["inner_settings"]),
                          _bounded_inner, 2)

    def joint_on_host(X):
        f, g = on_host(X[:, :2], X[:, 2:])
        return Evaluation(cost=f, constraints=g)

    best, inner_x, _ = strategy.output(_host_driven(strategy, joint, 3, joint_on_host))
    np.testing.assert_array_equal(np.concatenate([best.best_x, inner_x]), out.x)
    assert int(best.evaluations) == out.evaluations
    with pytest.raises(ValueError, match="n_outer must be in"):
        TwoStageGA(GASettings(), None, _bounded_inner, 5).init(0, joint)


def test_gd26_two_stage_and_single_stage_ga_are_both_feasible():
    """GD2+6 by the source's two-stage GA (on a CPU driven from the host around the shared
    program) and by a single-stage GA on gd26u (the evaluation traced into its program)."""
    from diffcell.hexapod.geometry import gd26_to_unit
    from diffcell.optim import minimize
    from diffcell.hexapod.problem import gd26_inner_bounds, hexapod_problem, reevaluate

    two = minimize(hexapod_problem("gd26", "I", evaluation="shared", **FAST), "two_stage_ga", key=0, n_outer=2,
                   inner_bounds_fn=gd26_inner_bounds,
                   outer_settings=dict(population=6, generations=2),
                   inner_settings=dict(population=8, generations=2))
    one = minimize(hexapod_problem("gd26u", "I", evaluation="shared", **FAST), "ga", key=0, population=12,
                   generations=3)
    assert two.feasible and one.feasible
    geometry("gd26").check(two.x)  # inside the side-dependent bounds
    # both are GD2+6 designs: the single-stage optimum maps back into gd26 and both
    # re-evaluate feasible (legs in range, away from singularity) with their costs
    r_two = reevaluate("gd26", two.x[None], "I", 0.1, 100.0, evaluation="shared", **FAST)
    r_one = reevaluate("gd26u", one.x[None], "I", 0.1, 100.0, evaluation="shared", **FAST)
    assert r_two["feasible"][0] and r_one["feasible"][0]
    np.testing.assert_allclose([r_two["F"][0], r_one["F"][0]], [two.f, one.f], rtol=1e-9)
    # the two-stage GA goes through the shared program, as the re-evaluation does: its
    # optimum's F is the re-evaluation's bit for bit (the shared F against the fused one for
    # a GD2+6 design: the next test, gd26u)
    assert two.extra["inner_map"] == "host_loop"
    assert r_two["F"][0] == two.f
    np.testing.assert_allclose(gd26_to_unit(jnp.asarray(two.x))[:2], two.x[:2])
    assert two.evaluations > two.extra["outer_evaluations"]


def test_ga_strategy_on_the_design_problem_is_the_host_driven_ga():
    """The hexapod problem (fused cost and constraints) through the strategy runner (ONE
    compiled loop with the evaluation traced into it) against the GA driven from the host
    around the shared evaluation (ask/tell, checked against ``ga_run`` above; another program
    for the evaluation): the same run. (Here rather than in
    test_strategy.py, and on gd26u: the runner's program is the single-stage GA's of the test
    above, the shared evaluation the program of this module; neither is compiled again.)"""
    from diffcell.optim import GA, run
    from diffcell.hexapod.problem import hexapod_problem

    problem = hexapod_problem("gd26u", "I", evaluation="shared", **FAST)
    settings = GASettings(population=12, generations=3)
    res = run(GA(settings), problem, 0)
    host = problem.host_cost_and_constraints
    ref = GA(settings).output(_host_driven(GA(settings), problem, jax.random.PRNGKey(0),
                                           lambda X: Evaluation(*host(X))))
    np.testing.assert_allclose(res.x, ref.best_x, rtol=1e-12)
    np.testing.assert_allclose(res.f, float(ref.best_f), rtol=1e-12)
    assert res.evaluations == int(ref.evaluations)
    assert res.extra["generations"] == int(ref.generations)
