"""Sweep core: run identity, batching groups, batched and sharded GA runs equal to single runs;
and, next to the sweep tests whose compiled programs they reuse, the MJX re-evaluation against
the analytic one and the SciPy baselines' batch of the shared evaluation."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from diffcell.jobs.sweep_runs import RunSpec, SweepExecution, batch_groups, canonical, markdown_table, run_id

REPO = Path(__file__).resolve().parents[2]


def _spec(**kw):
    base = dict(geometry="sg4", case="I", k1=0.1, k2=100.0, method="ga", seed=0,
                options=canonical({"generations": 5}), model=canonical({"dt": 0.1}))
    return RunSpec(**{**base, **kw})


def test_run_ids_name_everything_that_shapes_a_result():
    a = _spec()
    assert run_id(a) == run_id(_spec()) and a.id.startswith("sg4-caseI-k1_0.1-k2_100-ga-seed0-")
    changed = [_spec(k2=10.0), _spec(seed=1), _spec(options=canonical({"generations": 6})),
               _spec(model=canonical({"dt": 0.05})), _spec(case="II"), _spec(method="sqp")]
    assert len({a.id, *(s.id for s in changed)}) == 1 + len(changed)
    assert _spec(study="comparison").id == a.id  # which study asked for a run does not matter


def test_ga_runs_differing_in_weights_seeds_and_cases_share_a_batch():
    specs = [_spec(k2=100.0), _spec(k2=10.0), _spec(seed=3), _spec(case="II"),
             _spec(method="sqp"), _spec(method="sqp", seed=1),
             _spec(options=canonical({"generations": 6})),
             _spec(model=canonical({"dt": 0.05})), _spec(model=canonical({"dt": 0.05}), case="II")]
    groups = batch_groups(specs)
    # the case is a traced argument: cases share a program; other model settings do not
    assert [len(g) for g in groups] == [4, 1, 1, 1, 2]
    assert groups[0] == specs[:4]


def _two_objectives(x, k1, k2):  # two objectives, one constraint (x_0 <= 0.5), a weighted cost
    import jax.numpy as jnp

    F = jnp.stack([jnp.sum((x - 1) ** 2, -1), jnp.sum((x + 1) ** 2, -1)], -1)
    return F, x[:, :1] - 0.5, k1 * F[:, 0] + k2 * F[:, 1]


_BOX = (-np.ones(3), np.ones(3), np.zeros(3))
_NSGA2_RUNS = ([1.0, 2.0], [0.1, 0.5], [0, 1])  # k1, k2, seeds


@pytest.fixture(scope="module")
def nsga2_batch():
    """Two NSGA-II runs as one batched program, compiled once for the two tests below."""
    from diffcell.optim.nsga2 import NSGA2Settings
    from diffcell.jobs.sweep_runs import batched_nsga2

    s = NSGA2Settings(population=12, generations=6)
    return s, batched_nsga2(_two_objectives, *_BOX, s, *_NSGA2_RUNS)[0]


def test_nsga2_runs_of_a_family_share_a_batch_equal_to_single_runs(nsga2_batch):
    from diffcell.optim import Problem, minimize

    pareto = [_spec(method="nsga2", case=c) for c in ("I", "II")]
    assert [len(g) for g in batch_groups(pareto + [_spec()])] == [2, 1]

    s, out = nsga2_batch
    # the second row (its own weights and seed) against the same run alone through minimize;
    # both rows against their unbatched programs: test_per_run_layout_equals_the_batched_program
    i, k1, k2, seed = 1, 2.0, 0.5, 1

    def fused(x):
        F, g, c = _two_objectives(x, k1, k2)
        return {"objectives": F, "constraints": g, "cost": c}

    alone = minimize(Problem(None, *_BOX[:2], x0=_BOX[2], fused=fused), "nsga2", seed, settings=s)
    np.testing.assert_allclose(out.population[i], alone.extra["population"], rtol=1e-12)
    np.testing.assert_allclose(out.objectives[i], alone.extra["population_objectives"], rtol=1e-12)


def test_per_run_layout_equals_the_batched_program(nsga2_batch):
    """The CPU layout (one unbatched program called run after run) against the vmapped batch:
    the same GA and NSGA-II runs, so the same optima, counts and histories."""
    import jax.numpy as jnp

    from diffcell.optim import GASettings
    from diffcell.jobs.sweep_runs import batched_ga, batched_nsga2, ga_layout

    def model(x, k1, k2):  # weighted cost with one constraint, x_0 <= 0.5
        f = k1 * jnp.sum((x - 1) ** 2, -1) + k2 * jnp.sum((x + 1) ** 2, -1)
        return f, x[:, :1] - 0.5

    s = GASettings(population=20, generations=40, stall_generations=3).resolve(3)
    box = (-np.ones(3), np.ones(3), np.zeros(3))
    k1, k2, seeds = [1.0, 2.0, 0.5], [0.1, 0.1, 0.3], [0, 2, 5]
    batched, _, _ = batched_ga(model, *box, s, k1, k2, seeds)
    per_run, _, t_all = batched_ga(model, *box, s, k1, k2, seeds, layout="per_run")
    assert len(set(batched["generations"].tolist())) > 1  # runs stop at different generations
    for name in ("x", "f", "violation", "evaluations", "termination", "generations", "best"):
        np.testing.assert_allclose(per_run[name], batched[name], rtol=1e-12, err_msg=name)
    assert per_run["run_seconds"].shape == (3,) and t_all == pytest.approx(per_run["run_seconds"].sum())

    n, a = nsga2_batch  # the batched program of the test above
    b, _, _ = batched_nsga2(_two_objectives, *_BOX, n, *_NSGA2_RUNS, layout="per_run")
    np.testing.assert_allclose(b.population, a.population, rtol=1e-12)
    np.testing.assert_allclose(b.objectives, a.objectives, rtol=1e-12)

    assert ga_layout("batched") == "batched" and ga_layout() == "engine"
    with pytest.raises(ValueError, match="GA layout must be one of engine, batched, per_run"):
        ga_layout("vmap")
    with pytest.raises(ValueError, match="GA layout must be one of"):
        SweepExecution(ga_layout="vmap")
    with pytest.raises(ValueError, match="workers must be a positive integer"):
        SweepExecution(workers=0)


def test_execution_choices_follow_the_platform_only_where_asked():
    """The choices are explicit: the defaults are a CPU's, ``recommended(platform)`` gives
    another platform's, and a config's nulls are the platform's while its values win."""
    from diffcell.config import ExecutionSection

    assert SweepExecution.recommended("cpu") == SweepExecution()
    gpu = SweepExecution.recommended("gpu")
    assert (gpu.evaluation_rows, gpu.evaluation_layout, gpu.reevaluate_layout, gpu.local_solves) == (
        1024, "shared", "mujoco", "lockstep")
    assert gpu.ga_layout == "engine" and gpu.workers is None
    section = ExecutionSection(local_solves="sequential", evaluation_rows=64)
    mixed = section.sweep_execution("gpu")
    assert (mixed.local_solves, mixed.evaluation_rows, mixed.evaluation_layout) == ("sequential", 64, "shared")
    assert ExecutionSection().sweep_execution("cpu") == SweepExecution()
    with pytest.raises(ValueError, match="local_solves must be one of sequential, lockstep, host_threads"):
        SweepExecution(local_solves="auto")
    with pytest.raises(ValueError, match="evaluation layout must be one of fused, shared"):
        SweepExecution.recommended("gpu", evaluation_layout="auto")


def test_markdown_table_cells():
    text = markdown_table([{"a": 1.23456, "b": None, "c": True}, {"a": 1e-7, "b": "x", "c": False}])
    assert text.splitlines()[0] == "| a | b | c |"
    assert "| 1.2346 | — | yes |" in text and "| 1e-07 | x | no |" in text


_SHARDED = textwrap.dedent("""
    import json, jax, jax.numpy as jnp, numpy as np
    jax.config.update("jax_enable_x64", True)
    from diffcell.optim import GASettings
    from diffcell.jobs.sweep_runs import batched_ga
    assert len(jax.local_devices()) == 4

    def model(x, k1, k2):  # weighted cost with one constraint, x_0 <= 0.5
        f = k1 * jnp.sum((x - 1) ** 2, -1) + k2 * jnp.sum((x + 1) ** 2, -1)
        return f, x[:, :1] - 0.5

    s = GASettings(population=20, generations=60, stall_generations=60).resolve(3)
    box = (-np.ones(3), np.ones(3), np.zeros(3))
    k1, k2, seeds = [1.0, 1.0, 2.0, 0.5, 1.0], [0.1, 0.2, 0.1, 0.0, 0.3], [0, 1, 2, 3, 4]
    sharded, _, _ = batched_ga(model, *box, s, k1, k2, seeds, n_devices=4)
    one_device, _, _ = batched_ga(model, *box, s, k1, k2, seeds, n_devices=1)
    # run 2 alone, padded to its group's batch size as a resumed sweep runs it: the program
    # compiled for one_device, its numbers those of the full batch bit for bit
    alone, _, _ = batched_ga(model, *box, s, k1[2:3], k2[2:3], seeds[2:3], n_devices=1, batch=5)
    same = lambda a, b: bool(np.array_equal(a, b, equal_nan=True))
    print(json.dumps({"sharded_vs_one": all(same(sharded[k], one_device[k]) for k in sharded),
                      "batch_vs_alone": all(same(sharded[k][2], alone[k][0]) for k in sharded),
                      "x": sharded["x"].tolist(), "f": sharded["f"].tolist(), "k1": k1, "k2": k2,
                      "violation": sharded["violation"].tolist(),
                      "evaluations": sharded["evaluations"].tolist()}))
""")


def test_sharded_batch_equals_one_device_and_single_runs():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, "-c", _SHARDED], capture_output=True, text=True, env=env,
                       timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["sharded_vs_one"] and out["batch_vs_alone"]
    x = np.asarray(out["x"])
    assert np.all(np.abs(x) <= 1) and np.all(x[:, 0] <= 0.5 + 1e-9)  # bounds and constraint
    assert max(out["violation"]) <= 1e-6 and min(out["evaluations"]) >= 20
    # each run reaches the optimum of ITS weights (the weights are traced per run and reach
    # the cost the GA ranks): x_j* = (k1 - k2) / (k1 + k2), x_0* clipped at the constraint;
    # the runs' optimal costs differ by >= 0.28, the GA gets within 0.01 of its own
    k1, k2 = np.asarray(out["k1"]), np.asarray(out["k2"])
    opt = np.repeat(((k1 - k2) / (k1 + k2))[:, None], 3, axis=1)
    opt[:, 0] = np.minimum(opt[:, 0], 0.5)
    f_opt = k1 * np.sum((opt - 1) ** 2, -1) + k2 * np.sum((opt + 1) ** 2, -1)
    np.testing.assert_allclose(out["f"], f_opt, atol=0.01)
    np.testing.assert_allclose(x, opt, atol=0.08)


@pytest.mark.parametrize("override, message", [
    ("geometries=[gd26]", "use method two_stage_ga"),
    ("methods=[two_stage_ga]", "needs geometry gd26"),
    ("ga={generatons: 3}", "key 'ga': unknown setting(s) ['generatons']"),
    ("ga={population: 1}", "population must be >= 2"),
    ("k2=[100, 100]", "key 'k2': lists a value twice"),
    ("cases=[III]", "cases[0]"),
    ("options={sqp: {maxiter: 3}}", "key 'options.sqp': unknown option(s) ['maxiter']"),
    ("options={bfgs: {}}", "key 'options.bfgs': unknown method"),
    ("model={dt: 0.5}", "model.dt"),
    ("model={leg_length_range: [0.7, 0.45]}", "inverted"),
    ("two_stage={inner: {generations: -1}}", "key 'two_stage.inner': GASettings: generations"),
    ("comparison={methods: [ga, ga]}", "key 'comparison.methods': lists a value twice"),
    ("pareto={geometries: [gd26]}", "use method two_stage_ga"),
    ("name=a/b", "name"),
    ("seeds=[]", "seeds"),
    ("bogus=1", "unknown key"),
])
def test_bad_sweep_configs_give_clear_errors(tmp_path, override, message):
    from diffcell.config import ConfigError, SweepConfig, load_config

    with pytest.raises(ConfigError) as info:
        load_config(REPO / "configs" / "sweeps" / "smoke.yaml", SweepConfig, [override])
    text = str(info.value)
    assert message in text and "(top level)" not in text, text
    # where the key came from: the --set, not the file (a check across keys names the file)
    cross = override.startswith("geometries=")
    assert (f"--set {override!r}" in text) != cross and ("smoke.yaml" in text) == cross, text


def test_shipped_sweep_and_optimize_configs_validate():
    from diffcell.config import OptimizeConfig, SweepConfig, load_config
    from diffcell.jobs.sweep import optimize_specs, sweep_specs

    thesis = load_config(REPO / "configs" / "sweeps" / "thesis.yaml", SweepConfig)
    specs = sweep_specs(thesis)
    grid = [s for s in specs if s.study == "grid"]
    assert len(grid) == 5 * 2 * 2 and {s.geometry for s in grid} == {"sg4", "sg8", "oa12", "gd26u", "msp6"}
    assert {s.k2 for s in grid} == {100.0, 10.0} and {s.k1 for s in grid} == {0.1}
    # the comparison's GA is the grid's SG4 run (its cap cannot bind): run once, in both tables
    from diffcell.jobs.sweep import studies

    by_study = studies(thesis, {s.id: {"method": s.method, "geometry": s.geometry} for s in specs})
    assert [r["method"] for r in by_study["comparison"]] == ["ga", "sqp", "multistart", "global_search"]
    assert {r["geometry"] for r in by_study["gd_comparison"]} == {"gd26", "gd26u"}
    assert sum(s.study == "comparison" for s in specs) == 3
    assert any(s.method == "two_stage_ga" and s.geometry == "gd26" for s in specs)
    assert len({s.id for s in specs}) == len(specs)
    one = load_config(REPO / "configs" / "optimize" / "sg4_case_I.yaml", OptimizeConfig)
    assert len(optimize_specs(one)) == 1


def test_deferred_other_evaluator_completes_records_and_resumes(monkeypatch):
    """Off the CPU the MJX re-evaluation of every optimum is deferred to one call at the end:
    records come first without ``other_evaluator``, then again with it -- the same numbers as
    the per-group re-evaluation -- and a sweep stopped in between completes them on resume
    without optimising again."""
    import diffcell.jobs.sweep_runs as sweep

    model = canonical({"dt": 0.1, "n_slices": 16})
    specs = [_spec(k2=100.0, model=model, options=canonical({"generations": 2, "population": 12})),
             _spec(k2=10.0, case="II", model=model, options=canonical({"generations": 2, "population": 12})),
             _spec(geometry="msp6", model=model, options=canonical({"generations": 2, "population": 12}))]
    # The deferred call's rows: 3 instead of 32 (no call here has more designs; each padded
    # MJX row costs ~1 CPU-second).
    monkeypatch.setattr(sweep, "OTHER_EVALUATOR_CHUNK", 3)
    one = SweepExecution(workers=1, reevaluate_layout="per_design")  # the MJX program
    now = {s.id: r for s, r in sweep.run_sweep(specs, reevaluate_other=True, execution=one)}
    assert all(r["other_evaluator"]["evaluator"] == "mjx" for r in now.values())
    # the default: the same model stepped by MuJoCo's C engine, per run as it finishes (not
    # deferred), the numbers to the constraint solver's tolerance
    c_engine = {s.id: r for s, r in sweep.run_sweep(specs, reevaluate_other=True,
                                                    execution=SweepExecution(workers=1))}
    assert len(c_engine) == 3
    for i, r in c_engine.items():
        a, b = r["other_evaluator"], now[i]["other_evaluator"]
        assert a["evaluator"] == "mjx" and a["feasible"] == b["feasible"]
        np.testing.assert_allclose([a[f] for f in ("F", "W1", "max_force_positioning", "V_W")],
                                   [b[f] for f in ("F", "W1", "max_force_positioning", "V_W")],
                                   rtol=1e-5)
        assert r["variables"] == now[i]["variables"]

    calls = []
    complete = sweep._complete_other_evaluator
    monkeypatch.setattr(sweep, "_complete_other_evaluator",
                        lambda p, e: calls.append(len(p)) or complete(p, e))
    chunked = SweepExecution(workers=1, reevaluate_layout="chunked")
    yielded = list(sweep.run_sweep(specs, reevaluate_other=True, execution=chunked))
    assert len(yielded) == 6 and calls == [3]  # every optimum of every family in one call
    first, last = ({s.id: r for s, r in part} for part in (yielded[:3], yielded[3:]))
    assert all("other_evaluator" not in r for r in first.values())
    def same_as_per_group(rec, spec):
        a, b = rec["other_evaluator"], now[spec.id]["other_evaluator"]
        assert a["evaluator"] == "mjx" and a["feasible"] == b["feasible"]
        np.testing.assert_allclose([a[f] for f in ("F", "W1", "max_force_manufacturing")],
                                   [b[f] for f in ("F", "W1", "max_force_manufacturing")],
                                   rtol=2e-8)  # 3-row MJX calls against one design a call: round-off
        assert rec["variables"] == now[spec.id]["variables"]

    for s in specs:
        same_as_per_group(last[s.id], s)
        assert first[s.id]["variables"] == now[s.id]["variables"]

    # "host" (the default next to an accelerator): each group's re-evaluation starts as the
    # group finishes, in the background; the records are yielded twice all the same, with the
    # per-group re-evaluation's numbers
    calls.clear()
    hosted = list(sweep.run_sweep(specs, reevaluate_other=True,
                                  execution=SweepExecution(workers=2, reevaluate_layout="host")))
    assert sorted(calls) == [1, 1, 1]  # one call per run as the engine finishes it
    assert all("other_evaluator" not in r for _, r in hosted[:3])
    for s, r in hosted[3:]:
        same_as_per_group(r, s)

    monkeypatch.setattr(sweep, "_optimise_group", lambda *a: pytest.fail("a stored run ran again"))
    monkeypatch.setattr(sweep, "_engine_runs", lambda *a: pytest.fail("a stored run ran again"))
    resumed = list(sweep.run_sweep(specs, done=first, reevaluate_other=True, execution=chunked))
    assert [s.id for s, _ in resumed] == [s.id for s in specs]
    assert all(r["other_evaluator"] == last[s.id]["other_evaluator"] for s, r in resumed)


def test_mjx_evaluator_agrees_with_the_analytic_models():
    """The MJX forward simulation (the source's SimMechanics route) as the problem's evaluator:
    same workspace and kinematics, leg forces within the MJX model's measured 1e-3 agreement.

    (A test of the hexapod problem's re-evaluation, here rather than in test_hexapod_problem.py
    so that it reuses the MJX programs (~45 CPU-seconds each to compile) that the test above
    compiled for these settings: the single-design program on the default device, and the
    same program on the host's CPU device, which the host layout compiles again; and the
    analytic shared program.)"""
    from diffcell.hexapod.geometry import geometry
    from diffcell.hexapod.problem import reevaluate

    FAST = dict(dt=0.1, n_slices=16)  # the model of the sweep above
    g = geometry("sg4")
    # two regular designs (the box centre, th_b = th, is architecturally singular: the analytic
    # forces are clipped there, the simulation's are not)
    X = np.stack([g.x0, g.lower + 0.3 * (g.upper - g.lower)])
    ana = reevaluate("sg4", X, ["I", "II"], 0.1, [100.0, 10.0], evaluation="shared", **FAST)
    assert ana["feasible"].all()
    X3 = np.concatenate([X, g.lower + 0.6 * (g.upper - g.lower)[None]])
    sim = reevaluate("sg4", X3, ["I", "II", "I"], 0.1, [100.0, 10.0, 10.0], evaluator="mjx",
                     layout="per_design", **FAST)
    np.testing.assert_array_equal(sim["V_W"][:2], ana["V_W"])
    np.testing.assert_allclose(sim["W1"][:2], ana["W1"], rtol=3e-3)
    np.testing.assert_allclose(sim["max_force_positioning"][:2], ana["max_force_positioning"], rtol=1e-2)
    np.testing.assert_array_equal(sim["feasible"][:2], ana["feasible"])
    # the host layout (a GPU machine's CPU cores, a thread per design) runs the same
    # single-design program: the same numbers, bit for bit, whatever the threads' order
    host = reevaluate("sg4", X3, ["I", "II", "I"], 0.1, [100.0, 10.0, 10.0], evaluator="mjx",
                      layout="host", **FAST)
    for f in sim:
        np.testing.assert_array_equal(host[f], sim[f])
    # MuJoCo's C engine on the same model, step for step (layout "mujoco"): the MJX numbers to
    # the constraint solver's tolerance, the kinematic ones from the analytic evaluation
    c_engine = reevaluate("sg4", X3, ["I", "II", "I"], 0.1, [100.0, 10.0, 10.0], evaluator="mjx",
                          layout="mujoco", evaluation="shared", **FAST)
    for f in ("F", "W1", "max_force_positioning", "max_force_manufacturing"):
        np.testing.assert_allclose(c_engine[f], sim[f], rtol=1e-5, atol=1e-6)
    for f in ("V_W", "min_leg_margin", "min_inverse_condition"):
        np.testing.assert_allclose(c_engine[f], sim[f], rtol=1e-10)
    np.testing.assert_array_equal(c_engine["feasible"], sim["feasible"])
    with pytest.raises(ValueError, match="re-evaluation layout must be one of"):
        reevaluate("sg4", X, "I", 0.1, 100.0, layout="gpu", **FAST)


def test_warm_baseline_batch_compiles_the_program_the_baseline_then_uses(monkeypatch):
    """Off the CPU the sweep compiles the SciPy baselines' batched evaluation in a thread while
    their lane compiles the lockstep program: the warm-up must hit the very program (shape,
    dtype, cached problem) the baseline calls, or it is wasted work."""
    import diffcell.jobs.sweep_runs as sweep
    from diffcell.optim.baselines import local_functions
    from diffcell.hexapod.problem import hexapod_problem

    fused = SweepExecution(evaluation_layout="fused")  # a batch program, as off the CPU
    model = canonical({"dt": 0.1, "n_slices": 16})
    spec = _spec(method="sqp", model=model, options=canonical({"local_solves": "lockstep",
                                                              "max_evaluations": 3}))
    # a CPU's default (sequential solves, the shared evaluation): no warm-up
    assert sweep._warm_baseline_batches([_spec(method="sqp", model=model)], SweepExecution())() is None
    sweep._warm_baseline_batches([spec], fused)()
    problem = hexapod_problem("sg4", "I", 0.1, 100.0, evaluation="fused", dt=0.1, n_slices=16)
    batch = local_functions(problem).batch
    assert batch._cache_size() == 1
    raw = sweep.run_one(spec, fused)
    assert raw["extra"]["local_solves"] == "lockstep" and raw["evaluations"] == 3
    assert batch._cache_size() == 1  # the run compiled no second batch program


def test_baselines_batch_of_the_shared_evaluation_is_the_fused_batch():
    """With the shared evaluation the SciPy baselines' batched calls of a hexapod problem go through the shared
    program (a host evaluation, any number of rows): the fused batch's numbers, cost,
    violation and largest constraint. (Here for the fused batch that the test above compiled
    and the shared program of the sweep tests.)"""
    from diffcell.hexapod.geometry import geometry
    from diffcell.optim import baselines
    from diffcell.hexapod.problem import hexapod_problem

    g = geometry("sg4")
    X = g.lower + (g.upper - g.lower) * np.random.default_rng(5).random((23, g.dim))
    host = baselines.local_functions(hexapod_problem("sg4", "I", 0.1, 100.0, evaluation="shared",
                                                     dt=0.1, n_slices=16))
    assert host.batch_rows is None
    program = baselines.local_functions(hexapod_problem("sg4", "I", 0.1, 100.0, evaluation="fused",
                                                        dt=0.1, n_slices=16))
    assert program.batch_rows == baselines.BATCH_CHUNK
    for a, b in zip(baselines._batch_eval(host, X), baselines._batch_eval(program, X)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert program.batch._cache_size() == 1  # the test above's program, not another


def test_run_identity_covers_precision_and_version_and_stale_results_are_named(tmp_path):
    """A run's id hashes every setting its result depends on, precision and package version
    included: a stored result of other settings is never reused, and the sweep says which
    setting differs. A result file that is not this run's record is set aside and redone."""
    import dataclasses
    import json
    from types import SimpleNamespace

    from diffcell.cli import _stale_notes, _stored_records
    from diffcell.jobs.sweep import stale_runs

    f64 = _spec(context=canonical({"float64": True, "diffcell": "0.1.0"}))
    f32 = dataclasses.replace(f64, context=canonical({"float64": False, "diffcell": "0.1.0"}))
    newer = dataclasses.replace(f64, context=canonical({"float64": True, "diffcell": "0.2.0"}))
    assert len({f64.id, f32.id, newer.id}) == 3

    def stored(spec):
        return {"geometry": spec.geometry, "case": spec.case, "k1": spec.k1, "k2": spec.k2,
                "method": spec.method, "seed": spec.seed, "options": spec.options_dict(),
                "model": spec.model_dict(), "context": json.loads(spec.context), "run_id": spec.id}

    assert stale_runs({f64.id: stored(f64)}, [f64]) == []
    assert stale_runs({f64.id: stored(f64)}, [f32]) == [f"{f64.id}: float64 differ"]
    assert stale_runs({f64.id: stored(f64)}, [newer]) == [f"{f64.id}: diffcell differ"]
    other_opts = dataclasses.replace(f64, options=canonical({"generations": 9}))
    assert stale_runs({f64.id: stored(f64)}, [other_opts]) == [f"{f64.id}: options differ"]

    run = SimpleNamespace(path=tmp_path)
    good, broken = f64, dataclasses.replace(f64, seed=7)
    for spec, text in ((good, json.dumps(stored(good))), (broken, '{"run_id": "trunc')):
        (tmp_path / "runs" / spec.id).mkdir(parents=True)
        (tmp_path / "runs" / spec.id / "result.json").write_text(text)
    assert set(_stored_records(run, [good, broken], "runs")) == {good.id}  # counting: no change
    assert (tmp_path / "runs" / broken.id / "result.json").exists()
    notes = []
    assert set(_stored_records(run, [good, broken], "runs", notes)) == {good.id}
    assert len(notes) == 1 and broken.id in notes[0] and "set aside" in notes[0]
    assert (tmp_path / "runs" / broken.id / "result.json.corrupt").exists()
    assert not (tmp_path / "runs" / broken.id / "result.json").exists()
    lines = _stale_notes(run, [f32], "runs")
    assert "not reused" in lines[0] and lines[1] == f"{good.id}: float64 differ"
