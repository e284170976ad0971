"""Sweeps over hexapod design problems: a grid of runs, batched, sharded, resumable.

A sweep is a list of :class:`RunSpec` (geometry, case, k1, k2, method, seed and the method's
options). :func:`run_sweep` runs the specs that are not done yet and yields one finished record
per run as soon as it exists, so the caller (the CLI, the only writer) can store it at once: a
kill loses at most the runs in flight, and a rerun that skips the stored runs ends with the same
results (every run's PRNG key is ``PRNGKey(seed)``; nothing depends on which runs share a batch).

Layout (:func:`ga_layout`, an explicit choice of :class:`SweepExecution`): by default
(``"engine"``) every GA and NSGA-II run with the analytic evaluator advances together,
generation by generation (:func:`diffcell.jobs.engine.advance_together`): each generation's
designs of every run -- every family, case and weighting -- go through ONE call of the
evaluation program that all families share (:class:`diffcell.hexapod.problem.
SharedDesignEvaluation`, blocks of :attr:`SweepExecution.evaluation_rows` rows), compiled once
per sweep; each run's GA or NSGA-II logic is its strategy's own small programs
(:class:`diffcell.optim.GA`, :class:`diffcell.optim.NSGA2`), compiled once per family. Runs with
the MJX evaluator, and the other layouts, run per batch group: GA runs that differ only in
``case``, ``k1``, ``k2`` and ``seed`` have the same shapes (the case is a traced argument, every
case padded to one length, :func:`~diffcell.hexapod.problem.case_arguments`) and share ONE
compiled ``while_loop`` program, called run after run (``"per_run"``) or vmapped over the runs
and sharded over the devices with :func:`jax.shard_map` (``"batched"``; the batch is padded to a
multiple of the device count with copies of its last run, whose results are dropped). Other
methods run one after another through :func:`diffcell.optim.minimize`.

Re-evaluation with the other evaluator (``reevaluate_other``): on a CPU per group as it finishes;
elsewhere in the background on the host's cores as each group finishes (or, with the
``chunked`` layout, in ONE batched call over every optimum once all groups are done), the
records yielded twice (see :func:`run_sweep`).

Timing fields of a record: ``wall_time_s`` is, in the engine, the time from the engine's start
to the run's last generation (compilation included); with ``per_run`` the run's own time after
compilation; with ``batched`` its share of its batch program (the batch time divided by the runs
in it). ``batch_wall_time_s`` is the whole group's (the engine: as ``wall_time_s``),
``compile_time_s`` the compilation where it is timed apart (0 when cached or in the engine).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import time
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.optim.ga import GASettings, TERMINATION_CODES, ga_run
from diffcell.hexapod.problem import (REPORT_FIELDS, SHARED_ROWS, HexapodModel, evaluation_layout, gd26_inner_bounds,
                      hexapod_model, hexapod_problem, host_build, joints_of, reevaluate,
                      reevaluate_joints, reevaluate_layout)
from diffcell.optim.minimize import minimize
from diffcell.optim.nsga2 import NSGA2Output, NSGA2Settings, nsga2_result, nsga2_run
from diffcell.optim.result import to_jsonable

__all__ = ["RunSpec", "SweepExecution", "run_id", "batch_groups", "batched_ga", "ga_layout", "LAYOUTS", "run_sweep",
           "run_one", "record_fields", "RESULT_FIELDS", "default_workers", "summary_rows", "comparison_rows", "markdown_table"]

# result.json fields every run writes (issue 4), in this order; more follow them.
RESULT_FIELDS = ("geometry", "case", "k1", "k2", "method", "seed", "variables", "A", "B", "F", "W1",
                 "V_W", "max_force_positioning", "max_force_manufacturing", "evaluations",
                 "wall_time_s", "termination")


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run of a sweep.

    Attributes:
      geometry, case: family and case study names. k1, k2: cost weights.
      method: optimiser (``"ga"``, ``"two_stage_ga"``, ``"nsga2"``, ``"sqp"``, ...).
      seed: PRNG seed (the run's key is ``PRNGKey(seed)``).
      options: JSON text of the method's options (GASettings fields for ``ga``; ``outer`` /
        ``inner`` for ``two_stage_ga``; :func:`minimize` keywords otherwise).
      model: JSON text of :func:`~diffcell.hexapod.problem.hexapod_model`'s keyword arguments.
      study: which part of the sweep asked for it (``"grid"``, ``"comparison"``, ...); several
        studies may share one run.
      context: JSON text of the other settings a result depends on: the precision
        (``float64``) and the package version that computed it.
    """

    geometry: str
    case: str
    k1: float
    k2: float
    method: str
    seed: int
    options: str = "{}"
    model: str = "{}"
    study: str = "grid"
    context: str = "{}"

    @property
    def id(self) -> str:
        return run_id(self)

    def options_dict(self) -> dict:
        return json.loads(self.options)

    def model_dict(self) -> dict:
        d = json.loads(self.model)
        if "leg_range" in d:
            d["leg_range"] = tuple(d["leg_range"])
        return d


def canonical(obj) -> str:
    """Sorted, compact JSON: the text that identifies options and model settings."""
    return json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"))


def run_id(spec: RunSpec) -> str:
    """Directory name of a run: readable fields plus a hash of everything that shapes its result
    (options, model settings, precision, package version: :attr:`RunSpec.context`), so a
    changed setting never reuses a stale result."""
    digest = hashlib.sha256(canonical([spec.geometry, spec.case, spec.k1, spec.k2, spec.method,
                                       spec.seed, spec.options, spec.model, spec.context]
                                      ).encode()).hexdigest()[:8]
    return (f"{spec.geometry}-case{spec.case}-k1_{spec.k1:g}-k2_{spec.k2:g}-{spec.method}"
            f"-seed{spec.seed}-{digest}")


BATCHED = ("ga", "nsga2")  # methods whose runs of one family share one compiled program


def batch_groups(specs: Sequence[RunSpec]) -> list[list[RunSpec]]:
    """Group specs that can share one compiled program: GA runs, or NSGA-II runs, of the same
    geometry, options and model settings (they differ in case, k1, k2, seed). Every other run
    is its own group. Order: first appearance."""
    groups: dict[Any, list[RunSpec]] = {}
    for s in specs:
        key = (s.method, s.geometry, s.options, s.model) if s.method in BATCHED else (s.id,)
        groups.setdefault(key, []).append(s)
    return list(groups.values())


# --------------------------------------------------------------------------- running


def _ga_options(spec: RunSpec) -> dict:
    """A GA spec's :class:`GASettings` fields (its options less ``hybrid``, the polish), on
    top of :meth:`GASettings.thesis`: a sweep's ``ga`` section changes the source's settings."""
    return {k: v for k, v in spec.options_dict().items() if k != "hybrid"}


def ga_settings_of(spec: RunSpec) -> GASettings:
    """The :class:`GASettings` of a GA spec: :meth:`GASettings.thesis` with its options."""
    return GASettings.thesis(**_ga_options(spec))


def _ga_settings(spec: RunSpec, k: int) -> GASettings:
    return ga_settings_of(spec).resolve(k)


_PROGRAMS: dict = {}


def batched_ga(evaluate: Callable, lower, upper, x0, settings: GASettings, k1, k2, seeds,
               n_devices: int = 1, batch: int | None = None,
               case_args=None, layout: str = "batched") -> tuple[dict, float, float]:
    """Run one GA per ``(k1[i], k2[i], seeds[i])`` as ONE compiled program: :func:`ga_run`
    vmapped over the runs and, with ``n_devices > 1``, sharded over the local devices
    (:func:`jax.shard_map`; each device runs its slice of the runs independently).

    Args:
      evaluate: ``(x (B, k), k1 (), k2 ()) -> (f (B,), g (B, m))``, cost and constraints from
        one model evaluation; with ``case_args``, ``(x, k1, k2, case_args_i)``.
      lower, upper, x0: (k,) bounds and initial design. settings: :class:`GASettings`.
      k1, k2, seeds: (N,) weights and integer seeds (the run's key is ``PRNGKey(seed)``).
      batch: rows of the program (default N); the runs are padded to ``batch`` rounded up to
        a multiple of ``n_devices`` with copies of the last run, whose results are dropped.
      case_args: optional pytree with leading axis N: each run's data passed to ``evaluate``
        (the sweep passes each run's case, :func:`~diffcell.hexapod.problem.case_arguments`).
      layout: ``"batched"`` (the runs vmapped in one program, as above) or ``"per_run"`` (one
        compiled single-run program called once per run; see :func:`ga_layout`). ``batch``
        and ``n_devices`` apply to ``"batched"`` only.

    Returns:
      ``(outputs, compile_seconds, run_seconds)``: ``outputs`` a dict of (N, ...) NumPy arrays
      (``x``, ``f``, ``violation``, ``evaluations``, ``termination``, ``generations``,
      ``best``, ``mean``, ``history_evaluations``; with ``"per_run"`` also ``run_seconds``,
      each run's own time). ``run_seconds`` is the time of all runs.
    """
    def row(evaluate_run, key, lower, upper, x0):
        return _ga_fields(ga_run(None, lower, upper, key, x0, settings,
                                 cost_and_constraints=evaluate_run))

    return _batched_runs(("ga", settings), row, evaluate, lower, upper, x0, k1, k2, seeds,
                         n_devices, batch, case_args, layout)


def _ga_fields(out) -> dict:
    """The fields of a :class:`~diffcell.optim.ga.GAOutput` a sweep keeps, by its names."""
    return {"x": out.best_x, "f": out.best_f, "violation": out.best_violation,
            "evaluations": out.evaluations, "termination": out.termination,
            "generations": out.generations, "best": out.history["best"],
            "mean": out.history["mean"], "history_evaluations": out.history["evaluations"]}


def batched_nsga2(evaluate: Callable, lower, upper, x0, settings: NSGA2Settings, k1, k2, seeds,
                  n_devices: int = 1, batch: int | None = None,
                  case_args=None, layout: str = "batched") -> tuple[NSGA2Output, float, float]:
    """Run one NSGA-II per ``(k1[i], k2[i], seeds[i])`` (and case, ``case_args``) as ONE
    compiled program, like :func:`batched_ga` (``layout`` likewise); ``evaluate(x, k1, k2[,
    case_args_i]) -> (objectives (B, 2), constraints (B, m), cost (B,))``. Returns
    ``(NSGA2Output with a leading axis N (NumPy), compile_seconds, run_seconds)``."""
    def row(evaluate_run, key, lower, upper, x0):
        return nsga2_run(None, lower, upper, key, x0, settings,
                         objectives_and_constraints=evaluate_run)._asdict()

    out, t_compile, t_run = _batched_runs(("nsga2", settings), row, evaluate, lower, upper, x0,
                                          k1, k2, seeds, n_devices, batch, case_args, layout)
    out.pop("run_seconds", None)
    return NSGA2Output(**out), t_compile, t_run


LAYOUTS = ("engine", "batched", "per_run")


def ga_layout(layout: str = "engine") -> str:
    """How a sweep runs its GA and NSGA-II runs, checked: ``"engine"``, ``"batched"`` or
    ``"per_run"``.

    * ``"engine"`` (the default, on every backend): every GA and NSGA-II run of the sweep
      with the analytic evaluator advances together, generation by generation
      (:func:`diffcell.jobs.engine.advance_together`), each generation's designs of every
      run in ONE call of the evaluation program that every family shares
      (:class:`diffcell.hexapod.problem.SharedDesignEvaluation`, blocks of
      :attr:`SweepExecution.evaluation_rows` rows). Runs with the MJX evaluator go
      ``"per_run"``.
    * ``"batched"``: a group's runs vmapped in one compiled ``while_loop`` program each, sharded
      over :attr:`SweepExecution.n_devices` devices.
    * ``"per_run"``: one compiled single-run ``while_loop`` program per group, called run after
      run.

    The layouts give the same optima up to round-off where their evaluation programs differ.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"GA layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    return layout


@dataclasses.dataclass(frozen=True)
class SweepExecution:
    """Every execution choice of :func:`run_sweep`, in one place: choices of speed, not of a
    result's meaning (the layouts give the same optima, to round-off where their programs
    differ; docs/optim.md lists the records that move). Nothing here is read from the
    environment or follows the backend by itself: the defaults suit a CPU, and
    :meth:`recommended` gives each platform's choices (what ``diffcell sweep`` uses).

    Attributes:
      workers: lanes optimised concurrently, in threads (``None``: :func:`default_workers`;
        1: one after another in the caller's thread).
      ga_layout: GA and NSGA-II runs, :func:`ga_layout` (default ``"engine"``).
      evaluation_rows: rows of one call of the shared evaluation program in the ``"engine"``
        layout (:class:`~diffcell.hexapod.problem.SharedDesignEvaluation`): a CPU wants
        :data:`~diffcell.hexapod.problem.SHARED_ROWS` (its blocks go to a thread per core), a
        GPU one call a step.
      evaluation_layout: the analytic evaluation of the two-stage GA, the SciPy baselines and
        the analytic re-evaluation, :func:`~diffcell.hexapod.problem.evaluation_layout`
        (``"shared"``, every platform: the one program every family shares, driven from the
        host in blocks of ``evaluation_rows``).
      reevaluate_layout: the re-evaluation of optima with the MJX evaluator,
        :func:`~diffcell.hexapod.problem.reevaluate_layout` (default ``"mujoco"``: its model
        stepped by MuJoCo's C engine on the host's cores, every platform).
      local_solves: the SciPy baselines' evaluations, :func:`~diffcell.optim.baselines.
        local_solves_mode`, where a run's options do not set ``local_solves``.
      n_devices: local devices to shard batched GA runs over (``None``: all).
      polish_gradients: the gradients of the extended GA's hybrid SLSQP polish,
        :data:`~diffcell.optim.baselines.GRADIENTS` (default ``"central_differences"``: each
        SLSQP evaluation is one call of the shared program, which every family and case
        shares, so the polishes compile nothing; ``"autodiff"`` compiles three programs per
        family and case).
      polish_solves: how the polishes' evaluations run, :data:`POLISH_SOLVES` (``"threads"``:
        two polishes at a time, each with its own calls, what a compute-bound CPU wants;
        ``"lockstep"``: every polish in flight answered by one call a round, what a
        latency-bound GPU wants).
    """

    workers: int | None = None
    ga_layout: str = "engine"
    evaluation_rows: int = SHARED_ROWS
    evaluation_layout: str = "shared"
    reevaluate_layout: str = "mujoco"
    local_solves: str = "sequential"
    n_devices: int | None = None
    polish_gradients: str = "central_differences"
    polish_solves: str = "threads"

    def __post_init__(self):
        from diffcell.optim.baselines import GRADIENTS, local_solves_mode
        from diffcell.optim.problem import checked_choice

        if self.workers is not None and int(self.workers) < 1:
            raise ValueError(f"workers must be a positive integer or None, got {self.workers!r}")
        if self.n_devices is not None and int(self.n_devices) < 1:
            raise ValueError(f"n_devices must be a positive integer or None, got {self.n_devices!r}")
        ga_layout(self.ga_layout)
        if int(self.evaluation_rows) < 1:
            raise ValueError(f"evaluation_rows must be a positive integer, got {self.evaluation_rows!r}")
        evaluation_layout(self.evaluation_layout)
        reevaluate_layout(self.reevaluate_layout)
        local_solves_mode(self.local_solves)
        checked_choice(self.polish_gradients, GRADIENTS, "polish_gradients")
        checked_choice(self.polish_solves, POLISH_SOLVES, "polish_solves")

    @classmethod
    def recommended(cls, platform: str, **choices) -> "SweepExecution":
        """The choices for devices of ``platform`` (``"cpu"``, ``"gpu"``, ``"tpu"``: e.g.
        ``jax.default_backend()``, passed by the caller), with ``choices`` (any attribute;
        ``None`` values are left to the platform) on top.

        On a CPU the defaults above: compilation dominates a cold sweep there, so the hexapod
        evaluation is compiled once (``shared``) and driven from the host in
        :data:`~diffcell.hexapod.problem.SHARED_ROWS`-row blocks, and single designs are
        evaluated one per call. Elsewhere one call a generation (1024 rows: the thesis sweep's
        GA runs ask ~1 100 designs a step over two cases; the host-driven evaluations use the
        same program and blocks: a program of their own per problem costs more tracing and
        compiling than its host round trips save), and the SciPy baselines' local solves side by side through one
        32-row device program (``lockstep``): single designs are latency-bound on a GPU, and
        SLSQP asks for one design at a time. (``host_threads``, the solves on the host's CPU
        cores, was slower on one H200 with 16 cores: BENCHMARKS.md), and the extended GA's polishes
        in lockstep (``polish_solves``: one shared call a round for all of them). Everywhere the MJX re-evaluation steps MuJoCo's C engine on
        the host (``mujoco``): thousands of sequential 1 ms steps are latency-bound on a GPU
        and slow to compile for XLA's CPU backend."""
        base = ({} if platform == "cpu" else
                dict(evaluation_rows=1024, local_solves="lockstep", polish_solves="lockstep"))
        base.update({k: v for k, v in choices.items() if v is not None})
        return cls(**base)


def _program_key(tag, evaluate, no_case: bool, lower, data_shapes, *layout) -> tuple:
    """What identifies a compiled GA / NSGA-II program: method and settings (``tag``), model,
    layout (rows, devices or ``"per_run"``), shapes and dtypes of the data, the x64 flag."""
    return (tag, evaluate, no_case, *layout, lower.shape, jax.tree_util.tree_structure(data_shapes),
            tuple(jax.tree_util.tree_leaves(data_shapes)), jax.config.jax_enable_x64)


def _one_run(row: Callable, evaluate_with: Callable) -> Callable:
    """One run of ``row`` with its weights, key and data as arguments."""
    def one(k1, k2, key, data, lower, upper, x0):
        return row(lambda x: evaluate_with(x, k1, k2, data), key, lower, upper, x0)

    return one


def _batched_runs(tag, row: Callable, evaluate: Callable, lower, upper, x0, k1, k2, seeds,
                  n_devices: int, batch: int | None, case_args,
                  layout: str = "batched") -> tuple[dict, float, float]:
    """The shared machinery of :func:`batched_ga` and :func:`batched_nsga2`: ``row(evaluate_run,
    key, lower, upper, x0) -> dict`` (one run, ``evaluate_run(x)`` its model) vmapped over the
    runs, sharded over ``n_devices``, compiled once per ``tag``, function and shapes; with
    ``layout="per_run"`` compiled unbatched and called once per run."""
    if layout not in ("batched", "per_run"):
        raise ValueError(f"layout must be 'batched' or 'per_run', got {layout!r}")
    if layout == "per_run":
        return _per_run(tag, row, evaluate, lower, upper, x0, k1, k2, seeds, case_args)
    n_runs = len(seeds)
    n = -(-max(batch or n_runs, n_runs) // n_devices) * n_devices
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64)  # float32 unless x64 is on
    lower, upper, x0 = (jnp.asarray(a, dtype) for a in (lower, upper, x0))
    pad = lambda v: list(v) + [v[-1]] * (n - n_runs)  # noqa: E731
    if case_args is None:
        data, evaluate_with = jnp.zeros((n,), dtype), lambda x, k1, k2, _: evaluate(x, k1, k2)  # noqa: E731
    else:
        data = jax.tree_util.tree_map(
            lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], n - n_runs, axis=0)]), case_args)
        evaluate_with = evaluate
    data_shapes = jax.tree_util.tree_map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), data)
    key = _program_key(tag, evaluate, case_args is None, lower, data_shapes, n, n_devices)
    t_compile = 0.0
    if key not in _PROGRAMS:
        batched = jax.vmap(_one_run(row, evaluate_with), in_axes=(0, 0, 0, 0, None, None, None))
        if n_devices > 1:
            from jax.sharding import Mesh, PartitionSpec as P

            mesh = Mesh(np.asarray(jax.local_devices()[:n_devices]), ("runs",))
            # check_vma off: the GA carries loop state that is device-invariant in one branch of
            # a cond and varying in the other; every device runs independent rows anyway.
            batched = jax.shard_map(batched, mesh=mesh, in_specs=(P("runs"), P("runs"), P("runs"),
                                                                  P("runs"), P(), P(), P()),
                                    out_specs=P("runs"), check_vma=False)
        args = (jax.ShapeDtypeStruct((n,), dtype), jax.ShapeDtypeStruct((n,), dtype),
                jax.ShapeDtypeStruct((n, 2), jnp.uint32), data_shapes, lower, upper, x0)
        t0 = time.perf_counter()
        _PROGRAMS[key] = jax.jit(batched).lower(*args).compile()
        t_compile = time.perf_counter() - t0
    exe = _PROGRAMS[key]
    keys = jnp.stack([jax.random.PRNGKey(int(s)) for s in pad(list(seeds))])
    t0 = time.perf_counter()
    out = jax.block_until_ready(exe(jnp.asarray(pad(list(k1)), dtype), jnp.asarray(pad(list(k2)), dtype),
                                    keys, data, lower, upper, x0))
    t_run = time.perf_counter() - t0
    return ({k: None if v is None else jax.tree_util.tree_map(lambda a: np.asarray(a)[:n_runs], v)
             for k, v in out.items()}, t_compile, t_run)


def _per_run(tag, row: Callable, evaluate: Callable, lower, upper, x0, k1, k2, seeds,
             case_args) -> tuple[dict, float, float]:
    """:func:`_batched_runs` with ``layout="per_run"``: ``row`` compiled once, unbatched (the
    weights, key and case data are arguments), and called run after run; the outputs are
    stacked as the batched program gives them, plus ``run_seconds`` (N,)."""
    n_runs = len(seeds)
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64)  # float32 unless x64 is on
    lower, upper, x0 = (jnp.asarray(a, dtype) for a in (lower, upper, x0))
    if case_args is None:
        datas = [jnp.zeros((), dtype)] * n_runs
        evaluate_with = lambda x, k1, k2, _: evaluate(x, k1, k2)  # noqa: E731
    else:
        datas = [jax.tree_util.tree_map(lambda a: a[i], case_args) for i in range(n_runs)]
        evaluate_with = evaluate
    shapes = jax.tree_util.tree_map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), datas[0])
    key = _program_key(tag, evaluate, case_args is None, lower, shapes, "per_run")
    t_compile = 0.0
    if key not in _PROGRAMS:
        scalar = jax.ShapeDtypeStruct((), dtype)
        t0 = time.perf_counter()
        key_shape = jax.ShapeDtypeStruct((2,), jnp.uint32)
        _PROGRAMS[key] = jax.jit(_one_run(row, evaluate_with)).lower(
            scalar, scalar, key_shape, shapes, lower, upper, x0).compile()
        t_compile = time.perf_counter() - t0
    exe = _PROGRAMS[key]
    outs, seconds = [], []
    for i in range(n_runs):
        t0 = time.perf_counter()
        out = jax.block_until_ready(exe(jnp.asarray(k1[i], dtype), jnp.asarray(k2[i], dtype),
                                        jax.random.PRNGKey(int(seeds[i])), datas[i], lower, upper, x0))
        seconds.append(time.perf_counter() - t0)
        outs.append(jax.tree_util.tree_map(np.asarray, out))
    stacked = {k: None if outs[0][k] is None else
               jax.tree_util.tree_map(lambda *a: np.stack(a), *[o[k] for o in outs]) for k in outs[0]}
    stacked["run_seconds"] = np.asarray(seconds)
    return stacked, t_compile, float(sum(seconds))


@functools.lru_cache(maxsize=64)
def _cost_and_constraints(model: HexapodModel) -> Callable:
    def evaluate(x, k1, k2):
        out = model.evaluate(x, k1, k2)
        return out["F"], out["constraints"]

    return evaluate


@functools.lru_cache(maxsize=64)
def _cost_and_constraints_case(evaluate_case: Callable) -> Callable:
    def evaluate(x, k1, k2, case_args):
        out = evaluate_case(x, k1, k2, case_args)
        return out["F"], out["constraints"]

    return evaluate


@functools.lru_cache(maxsize=64)
def _objectives_constraints_cost_case(evaluate_case: Callable) -> Callable:
    def evaluate(x, k1, k2, case_args):
        out = evaluate_case(x, k1, k2, case_args)
        return out["objectives"], out["constraints"], out["F"]

    return evaluate


@functools.lru_cache(maxsize=64)
def _objectives_constraints_cost(model: HexapodModel) -> Callable:
    def evaluate(x, k1, k2):
        out = model.evaluate(x, k1, k2)
        return out["objectives"], out["constraints"], out["F"]

    return evaluate


def _group_evaluator(specs: Sequence[RunSpec], model, with_case, without_case):
    """(evaluate, case_args) of a group: with a traced case study every run gets its own case
    arguments (stacked, one program: ``with_case(model.evaluate_case)``); otherwise
    ``without_case(model)`` and no case arguments."""
    if model.evaluate_case is None:
        return without_case(model), None
    per_run = [hexapod_model(s.geometry, s.case, **s.model_dict()).case_args for s in specs]
    return with_case(model.evaluate_case), jax.tree_util.tree_map(lambda *a: jnp.stack(a), *per_run)


def _group_layout(model: HexapodModel, execution: SweepExecution) -> str:
    """The layout of a GA / NSGA-II group of ``model`` outside the engine: ``"per_run"`` for
    the ``"engine"`` layout (its groups with the MJX evaluator), else the layout asked for."""
    layout = ga_layout(execution.ga_layout)
    return "per_run" if layout == "engine" else layout


def _in_engine(spec: RunSpec, execution: SweepExecution) -> bool:
    """Whether ``spec`` runs in the sweep engine: a GA or NSGA-II run with the analytic
    evaluator in the ``"engine"`` layout."""
    return (execution.ga_layout == "engine" and spec.method in BATCHED
            and spec.model_dict().get("evaluator", "analytic") == "analytic")


def _engine_runs(specs: Sequence[RunSpec], execution: SweepExecution):
    """Yield ``([spec], [raw])`` as each of ``specs`` (GA and NSGA-II runs, analytic) finishes,
    all of them advanced together through one shared evaluation
    (:func:`diffcell.jobs.engine.advance_together`)."""
    from diffcell.hexapod.problem import DesignRequest, SharedDesignEvaluation
    from diffcell.jobs.engine import EngineRun, advance_together, warm_up

    from diffcell.optim.strategy import GA, NSGA2

    from concurrent.futures import ThreadPoolExecutor

    def build(s: RunSpec) -> EngineRun:
        model = hexapod_model(s.geometry, s.case, **s.model_dict())
        problem = hexapod_problem(s.geometry, s.case, s.k1, s.k2, evaluation="fused", **s.model_dict())
        key = jax.random.PRNGKey(int(s.seed))
        if s.method == "ga":
            strategy = GA(_ga_settings(s, model.geometry.dim))
        else:
            strategy = NSGA2(NSGA2Settings(**s.options_dict()))
        return EngineRun(strategy, strategy.init(key, problem),
                         DesignRequest(model, s.k1, s.k2, objectives=s.method == "nsga2"))

    evaluation = SharedDesignEvaluation(rows=int(execution.evaluation_rows))
    runs: list = [None] * len(specs)
    # Runs of one kind (method, settings, family, case, model) share every program: the
    # first of each kind is built and takes a discarded step in a thread of its own, so
    # the kinds' programs compile in parallel rather than in the first step, one by one.
    kinds: dict = {}
    for i, s in enumerate(specs):
        kinds.setdefault((s.method, s.options, s.geometry, s.case, s.model), []).append(i)

    def build_kind(members):
        runs[members[0]] = build(specs[members[0]])
        warm_up(runs[members[0]], evaluation)
        for i in members[1:]:
            runs[i] = build(specs[i])

    workers = default_workers() if execution.workers is None else int(execution.workers)
    with ThreadPoolExecutor(max(1, workers)) as pool:
        list(pool.map(build_kind, kinds.values()))
    for i, state, seconds in advance_together(runs, evaluation):
        s, strategy = specs[i], runs[i].strategy
        if s.method == "ga":
            out = jax.tree_util.tree_map(np.asarray, strategy.output(state))
            settings = strategy.settings
            gens = int(out.generations)
            raw = {
                "x": out.best_x, "evaluations": int(out.evaluations),
                "termination": TERMINATION_CODES[int(out.termination)],
                "optimizer_f": float(out.best_f),
                "optimizer_feasible": bool(out.best_violation <= settings.constraint_tolerance),
                "history": {k: np.asarray(out.history[k])[:gens + 1] for k in ("best", "mean", "evaluations")},
                "wall_time_s": seconds, "extra": {"generations": gens}}
        else:
            raw = _raw_from_result(s, strategy.result(state, None, run_time_s=seconds, wall_time_s=seconds))
        raw.update(batch_wall_time_s=seconds, compile_time_s=0.0, batch_size=len(specs), devices=1)
        raw["extra"]["layout"] = "engine"
        yield [s], [raw]


def _run_nsga2_group(specs: Sequence[RunSpec], n_devices: int, batch: int,
                     execution: SweepExecution) -> list[dict]:
    """Run a group of NSGA-II specs (one family, options and model settings; any cases,
    weights, seeds) as one batched program (:func:`batched_nsga2`); one raw output per spec,
    as :func:`run_one` gives for a single run."""
    s0 = specs[0]
    model = hexapod_model(s0.geometry, s0.case, **s0.model_dict())
    g = model.geometry
    settings = NSGA2Settings(**s0.options_dict())
    evaluate, case_args = _group_evaluator(specs, model, _objectives_constraints_cost_case,
                                           _objectives_constraints_cost)
    layout = _group_layout(model, execution)
    out, t_compile, t_batch = batched_nsga2(
        evaluate, g.lower, g.upper, g.x0, settings, [s.k1 for s in specs],
        [s.k2 for s in specs], [s.seed for s in specs], n_devices, batch, case_args, layout)
    per_run = layout == "per_run"
    raws = []
    for i, s in enumerate(specs):
        one = jax.tree_util.tree_map(lambda a: a[i], out)  # with its costs: no problem needed
        res = nsga2_result(one, settings, None, t_compile, t_batch / len(specs), t_batch)
        raw = _raw_from_result(s, res)
        raw.update(batch_wall_time_s=t_batch, batch_size=1 if per_run else len(specs),
                   devices=1 if per_run else n_devices)
        raw["extra"]["layout"] = layout
        raws.append(raw)
    return raws


def _run_ga_group(specs: Sequence[RunSpec], n_devices: int, batch: int,
                  execution: SweepExecution) -> list[dict]:
    """Run a group of GA specs as one (sharded) batched program of ``batch`` rows (padded);
    one raw output per spec."""
    s0 = specs[0]
    model = hexapod_model(s0.geometry, s0.case, **s0.model_dict())
    g = model.geometry
    settings = _ga_settings(s0, g.dim)
    layout = _group_layout(model, execution)
    evaluate, case_args = _group_evaluator(specs, model, _cost_and_constraints_case,
                                           _cost_and_constraints)
    out, t_compile, t_batch = batched_ga(
        evaluate, g.lower, g.upper, g.x0, settings, [s.k1 for s in specs],
        [s.k2 for s in specs], [s.seed for s in specs], n_devices, batch, case_args, layout)
    per_run = layout == "per_run"
    raws = []
    for i, s in enumerate(specs):
        gens = int(out["generations"][i])
        raws.append({
            "x": out["x"][i], "evaluations": int(out["evaluations"][i]),
            "termination": TERMINATION_CODES[int(out["termination"][i])],
            "optimizer_f": float(out["f"][i]),
            "optimizer_feasible": bool(out["violation"][i] <= settings.constraint_tolerance),
            "history": {"best": out["best"][i][:gens + 1], "mean": out["mean"][i][:gens + 1],
                        "evaluations": out["history_evaluations"][i][:gens + 1]},
            "wall_time_s": float(out["run_seconds"][i]) if per_run else t_batch / len(specs),
            "batch_wall_time_s": t_batch, "compile_time_s": t_compile,
            "batch_size": 1 if per_run else len(specs), "devices": 1 if per_run else n_devices,
            "extra": {"generations": gens, "layout": layout},
        })
    return raws


def run_one(spec: RunSpec, execution: SweepExecution | None = None) -> dict:
    """Run a single spec through :func:`minimize`; its raw output (x, counts, history...)."""
    opts = spec.options_dict()
    execution = execution or SweepExecution()
    model_opts = dict(spec.model_dict(), evaluation=execution.evaluation_layout,
                      shared_rows=execution.evaluation_rows)
    if spec.method == "two_stage_ga":
        problem = hexapod_problem("gd26", spec.case, spec.k1, spec.k2, **model_opts)
        opts = {"outer_settings": opts.get("outer") or None, "inner_settings": opts.get("inner") or None}
        res = minimize(problem, "two_stage_ga", key=spec.seed, n_outer=2,
                       inner_bounds_fn=gd26_inner_bounds, **opts)
    else:
        problem = hexapod_problem(spec.geometry, spec.case, spec.k1, spec.k2, **model_opts)
        if spec.method == "ga":
            res = minimize(problem, "ga", key=spec.seed, settings=ga_settings_of(spec))
        else:
            if spec.method in BASELINES:
                opts.setdefault("local_solves", execution.local_solves)
            res = minimize(problem, spec.method, key=spec.seed, **opts)
    return _raw_from_result(spec, res)


def _raw_from_result(spec: RunSpec, res) -> dict:
    """A run's raw output (x, counts, history, timing, extra) from its :class:`Result`."""
    extra = {k: v for k, v in res.extra.items()
             if k in ("generations", "outer_evaluations", "outer_x", "inner_x", "selection",
                      "constraint_evaluations", "message", "local_solves", "n_local",
                      "n_local_solves", "solve_rounds", "speculative_evaluations")}
    if spec.method == "nsga2":
        extra["pareto_x"] = res.extra["pareto_x"]
        extra["pareto_W1"] = res.extra["pareto_f"][:, 0]
        extra["pareto_V_W"] = -res.extra["pareto_f"][:, 1]
    return {
        "x": res.x, "evaluations": res.evaluations, "termination": res.termination,
        "optimizer_f": res.f, "optimizer_feasible": res.feasible,
        "history": {k: res.history[k] for k in ("best", "mean", "evaluations") if k in res.history},
        "wall_time_s": res.extra.get("run_time_s", res.wall_time_s),
        "batch_wall_time_s": res.wall_time_s, "compile_time_s": res.extra.get("compile_time_s", 0.0),
        "batch_size": 1, "devices": 1, "extra": extra,
    }


def _polished(spec: RunSpec, raw: dict, execution: SweepExecution, rounds=None) -> dict:
    """``raw`` after the hybrid polish its spec's options ask for (``hybrid``: the keywords of
    :func:`~diffcell.optim.hybrid_polish`), else ``raw`` itself. The polish's SLSQP runs on the
    run's own problem through the sweep's evaluation layout (with ``rounds``: its evaluations
    answered together with the other polishes', :func:`_polish_rounds`); ``x``,
    ``optimizer_f``/``_feasible`` and ``evaluations`` become the polished run's, and
    ``extra["hybrid"]`` says what the polish did."""
    hybrid = spec.options_dict().get("hybrid")
    if not hybrid or spec.method != "ga" or "hybrid" in raw["extra"]:
        return raw
    from diffcell.hexapod.problem import DesignRequest
    from diffcell.optim import Result, hybrid_polish

    problem = hexapod_problem(spec.geometry, spec.case, spec.k1, spec.k2,
                              evaluation=execution.evaluation_layout,
                              shared_rows=execution.evaluation_rows, **spec.model_dict())
    token = None
    if rounds is not None:
        request = DesignRequest(hexapod_model(spec.geometry, spec.case, **spec.model_dict()), spec.k1, spec.k2)
        token = rounds.join()
        problem = dataclasses.replace(problem, host_cost_and_constraints=(
            lambda X: rounds.request(token, (request, np.asarray(X, np.float64)))))
    start = Result(x=raw["x"], f=raw["optimizer_f"], history={}, evaluations=raw["evaluations"],
                   wall_time_s=raw["wall_time_s"], termination=raw["termination"], method="ga",
                   feasible=raw["optimizer_feasible"])
    tol = ga_settings_of(spec).constraint_tolerance
    try:
        res = hybrid_polish(problem, start, constraint_tolerance=tol, local_solves=execution.local_solves,
                            gradients=execution.polish_gradients, **hybrid)
    finally:
        if token is not None:
            rounds.leave(token)
    info = dict(res.extra["hybrid"], x_before=np.asarray(res.extra["hybrid"]["x_before"]).tolist())
    return {**raw, "x": res.x, "optimizer_f": res.f, "optimizer_feasible": res.feasible,
            "evaluations": res.evaluations, "wall_time_s": res.wall_time_s,
            "extra": {**raw["extra"], "hybrid": info}}


def _polish_rounds(rows: int):
    """The polishes' evaluations side by side (``polish_solves="lockstep"``), a
    :class:`~diffcell.optim.baselines.Rounds` whose payloads are ``(DesignRequest, x (n, k))``:
    once every polish that has joined has one pending, ONE call of the shared evaluation
    (:class:`~diffcell.hexapod.problem.SharedDesignEvaluation`, every family and case together)
    answers them all with ``(f (n,), g (n, m))``. Why: SLSQP asks for a few rows at a time, and
    on a GPU a call costs the same for 25 rows as for 1 000; a row's numbers do not depend on the
    other rows of its call, so a polish's result is that of the polish alone."""
    from diffcell.hexapod.problem import SharedDesignEvaluation
    from diffcell.optim.baselines import Rounds

    evaluation = SharedDesignEvaluation(rows=rows)

    def answer(payloads):
        return [(np.asarray(e.cost, np.float64), np.asarray(e.constraints, np.float64))
                for e in evaluation(payloads)]

    return Rounds(answer)


POLISH_SOLVES = ("threads", "lockstep")
POLISH_THREADS = 2  # polishes side by side (each mostly waits on the shared program, GIL released)


def _polish_as_they_come(results: Iterator, execution: SweepExecution) -> Iterator:
    """The engine's ``(specs, raws)`` as they finish, each polished (:func:`_polished`) in a
    thread while the engine goes on (:attr:`SweepExecution.polish_solves`: ``"threads"``, two
    polishes at a time, each with its own calls; ``"lockstep"``, every polish in flight, their
    calls answered together by :func:`_polish_rounds`); yielded as the polishes end (a run
    without ``hybrid`` at once). Why: a polish is a host-driven SLSQP of a few hundred shared
    calls; in the engine's lane it would stall every other run's generation."""
    import concurrent.futures as cf

    lockstep = execution.polish_solves == "lockstep"
    rounds = _polish_rounds(int(execution.evaluation_rows)) if lockstep else None
    # lockstep: a thread per polish, so that every polish in flight joins each round
    with cf.ThreadPoolExecutor(64 if lockstep else POLISH_THREADS, thread_name_prefix="sweep-polish") as pool:
        pending: set = set()
        for specs, raws in results:
            if not any(s.options_dict().get("hybrid") for s in specs):
                yield specs, raws
            else:
                pending.add(pool.submit(lambda sp=specs, rw=raws: (
                    sp, [_polished(s, r, execution, rounds) for s, r in zip(sp, rw)])))
            done = {f for f in pending if f.done()}
            for f in done:
                yield f.result()
            pending -= done
        for f in cf.as_completed(pending):
            yield f.result()


def record_fields(spec: RunSpec, raw: dict, metrics: dict, other: dict | None) -> dict:
    """The result.json of a finished run: :data:`RESULT_FIELDS` first (SI units), then
    feasibility, the other evaluator's numbers, history and timing details."""
    model = hexapod_model(spec.geometry if spec.method != "two_stage_ga" else "gd26", spec.case,
                          **spec.model_dict())
    g = model.geometry
    x = np.asarray(raw["x"], float)
    A, B, _ = (np.asarray(a, float)[0] for a in host_build(g.name)(jnp.asarray(x[None])))
    rec = {
        "geometry": g.name, "case": spec.case, "k1": spec.k1, "k2": spec.k2, "method": spec.method,
        "seed": spec.seed, "variables": {n: float(v) for n, v in zip(g.names, x)},
        "A": A.tolist(), "B": B.tolist(),
        "F": float(metrics["F"]), "W1": float(metrics["W1"]), "V_W": float(metrics["V_W"]),
        "max_force_positioning": float(metrics["max_force_positioning"]),
        "max_force_manufacturing": float(metrics["max_force_manufacturing"]),
        "evaluations": int(raw["evaluations"]), "wall_time_s": float(raw["wall_time_s"]),
        "termination": raw["termination"],
        "W2": float(metrics["W2"]), "feasible": bool(metrics["feasible"]),
        "min_leg_margin": float(metrics["min_leg_margin"]),
        "min_inverse_condition": float(metrics["min_inverse_condition"]),
        "evaluator": model.evaluator, "run_id": spec.id, "study": spec.study,
        "options": spec.options_dict(), "model": spec.model_dict(),
        "context": json.loads(spec.context),
        "optimizer_f": raw["optimizer_f"], "optimizer_feasible": raw["optimizer_feasible"],
        "batch_wall_time_s": raw["batch_wall_time_s"], "compile_time_s": raw["compile_time_s"],
        "batch_size": raw["batch_size"], "devices": raw["devices"],
        "history": raw["history"], "extra": raw["extra"],
    }
    if other is not None:
        rec["other_evaluator"] = other
    return to_jsonable(rec)


def _metrics(group: Sequence[RunSpec], X, evaluator: str | None = None,
             execution: SweepExecution | None = None) -> list[dict]:
    """:data:`REPORT_FIELDS` of the group's optima ``X`` (N, k), every case and weighting in
    one batched call (per :data:`~diffcell.hexapod.problem.REEVALUATE_CHUNK` designs; on a CPU
    one design per call, :func:`~diffcell.hexapod.problem.reevaluate_layout`)."""
    s0 = group[0]
    opts = s0.model_dict()
    if evaluator is not None:
        opts["evaluator"] = evaluator
    geometry = "gd26" if s0.method == "two_stage_ga" else s0.geometry
    tag = {} if evaluator is None else {"evaluator": evaluator}
    execution = execution or SweepExecution()
    res = reevaluate(geometry, np.asarray(X), [s.case for s in group], [s.k1 for s in group],
                     [s.k2 for s in group], layout=execution.reevaluate_layout,
                     evaluation=execution.evaluation_layout,
                     shared_rows=execution.evaluation_rows, **opts)
    return [{**tag, **{f: res[f][i] for f in REPORT_FIELDS}} for i in range(len(group))]


OTHER_EVALUATOR_CHUNK = 32  # rows of the one deferred re-evaluation call (the thesis sweep: 26)


def _other(evaluator: str) -> str:
    return "mjx" if evaluator == "analytic" else "analytic"


def _complete_other_evaluator(pending: Sequence[tuple[RunSpec, dict]],
                              execution: SweepExecution) -> list[tuple[RunSpec, dict]]:
    """Add ``other_evaluator`` to finished records in as few calls as the designs fill: every
    family's optima through the joints pseudo-family together (``reevaluate_joints``), in calls
    of :data:`OTHER_EVALUATOR_CHUNK` rows, per distinct model setting. The sweep defers these
    re-evaluations to its end where one call costs what one design does (a GPU: the MJX
    evaluator's 1 ms steps are latency-bound, ~8 s a call whatever its rows)."""
    by_model: dict = {}
    for spec, rec in pending:
        by_model.setdefault(spec.model, []).append((spec, rec))
    done = []
    for items in by_model.values():
        opts = items[0][0].model_dict()
        opts["evaluator"] = _other(opts.get("evaluator", "analytic"))
        J, inb = [], []
        for spec, rec in items:
            g = hexapod_model(rec["geometry"], spec.case, **spec.model_dict()).geometry
            j, b = joints_of(g.name, np.asarray([rec["variables"][n] for n in g.names], float)[None])
            J.append(j[0])
            inb.append(b[0])
        res = reevaluate_joints(np.stack(J), np.asarray(inb), [s.case for s, _ in items],
                                [s.k1 for s, _ in items], [s.k2 for s, _ in items],
                                chunk=OTHER_EVALUATOR_CHUNK, layout=execution.reevaluate_layout,
                                evaluation=execution.evaluation_layout,
                                shared_rows=execution.evaluation_rows, **opts)
        for i, (spec, rec) in enumerate(items):
            other = {"evaluator": opts["evaluator"], **{f: res[f][i] for f in REPORT_FIELDS}}
            done.append((spec, {**rec, "other_evaluator": to_jsonable(other)}))
    return done


def _in_background(name: str, jobs: Sequence[Callable[[], Any]]) -> Callable[[], None]:
    """Run ``jobs`` one after another in a daemon thread (the sweep's warm-ups); returns a
    function that waits for them. A job's error is dropped: the warm-ups only compile ahead,
    and the real call raises the same error with the sweep's context."""
    import threading

    def run():
        for job in jobs:
            try:
                job()
            except Exception:
                pass

    thread = threading.Thread(target=run, name=name, daemon=True)
    thread.start()
    return thread.join


def _warm_other_evaluator(specs: Sequence[RunSpec], execution: SweepExecution) -> Callable[[], None]:
    """Compile the deferred re-evaluation programs (:func:`_complete_other_evaluator`) while
    the optimisers run: one re-evaluation of each model setting's first design (its family's
    ``x0``), in a daemon thread. Returns a function that waits for it. Why: deferred to the
    end, the program's compilation would be the last thing the sweep waits for (the MJX
    evaluator: tens of seconds), when it can overlap the optimisers' compilation instead. Its
    numbers are thrown away."""
    firsts: dict = {}
    for s in specs:
        firsts.setdefault(s.model, s)

    def warm(spec):
        opts = spec.model_dict()
        opts["evaluator"] = _other(opts.get("evaluator", "analytic"))
        g = hexapod_model("gd26" if spec.method == "two_stage_ga" else spec.geometry,
                          spec.case, **spec.model_dict()).geometry
        J, inb = joints_of(g.name, np.asarray(g.x0, float)[None])
        reevaluate_joints(J, inb, [spec.case], [spec.k1], [spec.k2],
                          chunk=OTHER_EVALUATOR_CHUNK, layout=execution.reevaluate_layout,
                          evaluation=execution.evaluation_layout,
                          shared_rows=execution.evaluation_rows, **opts)

    return _in_background("sweep-warm-reevaluation",
                          [functools.partial(warm, spec) for spec in firsts.values()])


BASELINES = ("sqp", "multistart", "global_search")


def _warm_baseline_batches(specs: Sequence[RunSpec], execution: SweepExecution) -> Callable[[], None]:
    """In lockstep mode (a GPU's choice) compile the SciPy baselines' batched evaluation
    (``baselines.local_functions(problem).batch``) in a daemon thread while their lane
    compiles the lockstep program: the baselines' lane (:func:`_lane`) would otherwise compile
    the two one after the other on the sweep's longest path. Returns a function that waits
    for the thread."""
    from diffcell.optim.baselines import BATCH_CHUNK, local_functions, local_solves_mode

    problems = {}
    for s in specs:
        if s.method in BASELINES and local_solves_mode(
                s.options_dict().get("local_solves", execution.local_solves)) == "lockstep":
            key = (s.geometry, s.case, s.k1, s.k2, s.model)
            if key not in problems:  # built here, before the lanes: they share the cached one
                problems[key] = hexapod_problem(s.geometry, s.case, s.k1, s.k2,
                                                evaluation=execution.evaluation_layout,
                                                shared_rows=execution.evaluation_rows,
                                                **s.model_dict())
    if not problems:
        return lambda: None
    fns = {key: local_functions(p) for key, p in problems.items()}  # shared, as above
    # a host evaluation (batch_rows None: the shared program on a CPU) has nothing to warm here
    batches = {key: f.batch for key, f in fns.items() if f.batch_rows is not None}
    if not batches:
        return lambda: None
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64)  # float32 unless x64 is on

    def warm(key):
        problem = problems[key]
        x = problem.x0 if problem.x0 is not None else problem.lower
        X = np.repeat(np.asarray(x, float)[None], BATCH_CHUNK, axis=0)
        jax.block_until_ready(batches[key](jnp.asarray(X, dtype)))

    return _in_background("sweep-warm-baselines", [functools.partial(warm, k) for k in batches])


def _optimise_group(group: Sequence[RunSpec], n_dev: int, batch: int,
                    execution: SweepExecution) -> list[dict]:
    """The raw outputs of one batch group (one compiled program, or one :func:`run_one`)."""
    if group[0].method == "ga":
        return _run_ga_group(group, n_dev, batch, execution)
    if group[0].method == "nsga2":
        return _run_nsga2_group(group, n_dev, batch, execution)
    return [run_one(group[0], execution)]


def _lane(group: Sequence[RunSpec]):
    """Every group is its own lane, the SciPy baselines too: JAX compiles a program that two
    threads ask for at once only once (the other waits), so the baselines that share
    ``baselines.local_functions`` of one problem lose nothing by running side by side."""
    return ("own", group[0].id)


def default_workers() -> int:
    """Concurrent lanes of :func:`run_sweep` by default: the host's cores, at most 4
    (compilation is one thread per program; the thesis sweep has five lanes: the engine's
    GA and NSGA-II runs, SQP, MultiStart, GlobalSearch and the two-stage GA; the calling
    thread re-evaluates)."""
    import os

    return max(1, min(4, os.cpu_count() or 1))


def run_sweep(specs: Sequence[RunSpec], done: Iterable[str] = (), *, reevaluate_other: bool = False,
              progress: Callable[[str, int, int], None] | None = None,
              execution: SweepExecution | None = None) -> Iterator[tuple[RunSpec, dict]]:
    """Run the specs whose id is not in ``done``; yield ``(spec, record)`` per finished run.

    Args:
      specs: the sweep's runs (ids unique).
      done: ids already stored (skipped), or a mapping id -> stored record: then stored
        records that lack ``other_evaluator`` (a sweep stopped before its deferred
        re-evaluation, below) get it, and are yielded again.
      reevaluate_other: also evaluate each optimum with the other evaluator (analytic <-> MJX);
        the record's ``other_evaluator`` holds its numbers. On a CPU each group's records
        carry them when first yielded. Elsewhere (:func:`~diffcell.hexapod.problem.
        reevaluate_layout` ``"chunked"`` or ``"host"``) the records are yielded first without
        them, and once every group has finished they are yielded a second time, complete
        (its program compiled meanwhile by :func:`_warm_other_evaluator`). With ``chunked``
        they come from ONE re-evaluation of all optima at the end
        (:func:`_complete_other_evaluator`): the MJX evaluator on a GPU costs ~8 s a call,
        whatever its rows. With ``host`` (the default next to an accelerator) each group's
        re-evaluation runs on the host's cores in the background as the group finishes, while
        the other groups go on. A caller stores every yielded record (the second replaces the
        first).
      progress: ``progress("runs", finished, total)`` after each run (skipped ones count).
      execution: the execution choices (:class:`SweepExecution`: concurrent groups, layouts,
        devices); default ``SweepExecution()``.

    Why threads: on a CPU most of a cold sweep is XLA compilation, one thread per program, and
    JAX releases the GIL while it compiles and runs; groups in separate lanes (:func:`_lane`)
    compile and run side by side, and this thread re-evaluates finished groups meanwhile. Every
    group is deterministic and independent of the others (own program, own PRNG keys), so the
    records are the same as one after another; only the order in which groups finish changes
    (records are yielded as their group finishes; ``wall_time_s`` and ``compile_time_s`` are
    then measured under the other lanes' load).
    """
    import os
    import queue
    import threading
    from concurrent.futures import ThreadPoolExecutor

    execution = execution or SweepExecution()
    stored = dict(done) if isinstance(done, Mapping) else {}
    done = set(done)
    layout = reevaluate_layout(execution.reevaluate_layout) if reevaluate_other else None
    defer = reevaluate_other and layout not in ("per_design", "mujoco")
    # On the host's cores (layout "host") a group's re-evaluation does not wait for the GPU's
    # other work: it starts in the background as the group finishes, so that only the last
    # group's is left when the optimisers are done (the records are still yielded twice).
    early = (ThreadPoolExecutor(min(4, os.cpu_count() or 1), thread_name_prefix="sweep-reevaluate")
             if defer and layout == "host" else None)
    early_groups: list = []
    # stored runs without the other evaluator's numbers: completed at the end
    incomplete = [(s, stored[s.id]) for s in specs
                  if reevaluate_other and s.id in stored and stored[s.id].get("other_evaluator") is None]
    deferred: list = list(incomplete)
    total = len(specs)
    finished = sum(1 for s in specs if s.id in done)
    report = (lambda *a: progress(*a)) if progress else (lambda *a: None)
    report("runs", finished, total)
    n_dev = len(jax.local_devices()) if execution.n_devices is None else int(execution.n_devices)
    # A group's batch size is that of the whole group, done runs included: a resumed sweep
    # runs the same program shapes as an uninterrupted one, so its numbers are the same.
    full = {tuple(sorted(s.id for s in g)): len(g) for g in batch_groups(specs)}
    size = {i: n for ids, n in full.items() for i in ids}
    todo_specs = [s for s in specs if s.id not in done]
    engine_specs = [s for s in todo_specs if _in_engine(s, execution)]
    groups = batch_groups([s for s in todo_specs if not _in_engine(s, execution)])
    # The models (and their case arrays) are built here once, before any thread asks for them:
    # cached objects are then shared, so are the programs keyed on them.
    for s in todo_specs:
        hexapod_model("gd26" if s.method == "two_stage_ga" else s.geometry, s.case, **s.model_dict())
    # Jobs: generators of (group, raws), one lane each or shared (_lane); the engine's runs
    # are one job, yielding each run as it finishes.
    jobs = ([(("engine",), lambda: _polish_as_they_come(_engine_runs(engine_specs, execution), execution))]
            if engine_specs else [])
    jobs += [(_lane(g), functools.partial(_group_job, g, n_dev, size[g[0].id], execution)) for g in groups]
    n_items = len(engine_specs) + len(groups)

    def finish(group, raws):
        raws = [_polished(s, raw, execution) for s, raw in zip(group, raws)]
        X = np.stack([np.asarray(r["x"], float) for r in raws])
        metrics = _metrics(group, X, execution=execution)
        others = [None] * len(group)
        if reevaluate_other and not defer:
            current = json.loads(group[0].model).get("evaluator", "analytic")
            others = _metrics(group, X, _other(current), execution)
        out = [(s, record_fields(s, raw, m, o)) for s, raw, m, o in zip(group, raws, metrics, others)]
        if early is not None:
            early_groups.append(early.submit(lambda: (wait_warm(), _complete_other_evaluator(out, execution))[1]))
        elif defer:
            deferred.extend(out)
        return out

    wait_warm = (_warm_other_evaluator(todo_specs, execution) if defer and todo_specs
                 else (lambda: None))
    _warm_baseline_batches(todo_specs, execution)

    def complete():
        wait_warm()
        if deferred:
            yield from _complete_other_evaluator(deferred, execution)
        if early is not None:
            for future in early_groups:
                yield from future.result()

    n_workers = default_workers() if execution.workers is None else int(execution.workers)
    if n_workers == 1 or len(jobs) <= 1:
        try:
            for _, job in jobs:
                for group, raws in job():
                    for s, rec in finish(group, raws):
                        finished += 1
                        yield s, rec
                        report("runs", finished, total)
            yield from complete()
        finally:
            if early is not None:
                early.shutdown(wait=False, cancel_futures=True)
        return

    lanes: dict[Any, list] = {}
    cost: dict[Any, float] = {}
    for lane, job in jobs:
        lanes.setdefault(lane, []).append(job)
    for g in groups:
        cost[_lane(g)] = cost.get(_lane(g), 0) + _COST.get(g[0].method, 1)
    cost[("engine",)] = ENGINE_COST
    # Longest lanes first, so that the short GA groups fill the gaps at the end.
    todo: queue.Queue = queue.Queue()
    for lane in sorted(lanes, key=lambda lane: -cost.get(lane, 1)):
        todo.put(lanes[lane])
    results: queue.Queue = queue.Queue()
    stop = threading.Event()

    def worker():
        while not stop.is_set():
            try:
                lane = todo.get_nowait()
            except queue.Empty:
                return
            for job in lane:
                if stop.is_set():
                    return
                try:
                    for group, raws in job():
                        results.put((group, raws, None))
                        if stop.is_set():
                            return
                except BaseException as exc:  # re-raised in the caller's thread
                    results.put((None, None, exc))
                    return

    # Daemon threads: an interrupted sweep exits without waiting for the groups in flight
    # (their results would be lost anyway; stored runs are complete files).
    for i in range(min(n_workers, len(lanes))):
        threading.Thread(target=worker, name=f"sweep-lane-{i}", daemon=True).start()
    try:
        for _ in range(n_items):
            group, raws, exc = results.get()
            if exc is not None:
                raise exc
            for s, rec in finish(group, raws):
                finished += 1
                yield s, rec
                report("runs", finished, total)
        yield from complete()
    finally:
        stop.set()
        if early is not None:
            early.shutdown(wait=False, cancel_futures=True)


def _group_job(group: Sequence[RunSpec], n_dev: int, batch: int,
               execution: SweepExecution) -> Iterator[tuple[Sequence[RunSpec], list[dict]]]:
    """A batch group as a job of :func:`run_sweep`: its one ``(group, raws)``."""
    yield group, _optimise_group(group, n_dev, batch, execution)


# Rough cost of a group by method (seconds of the thesis sweep's runs on the 2-core CPU, warm
# cache), to start the longest lanes first; the engine's lane counts ENGINE_COST.
_COST = {"multistart": 34, "global_search": 16, "two_stage_ga": 10, "sqp": 7, "ga": 1, "nsga2": 2}
ENGINE_COST = 30


# --------------------------------------------------------------------------- tables


def protocol(record: dict) -> str:
    """Which protocol a record's run followed: ``"thesis"`` (the source's GA settings, no
    polish: the grid, the comparisons), ``"extended"`` (the extended GA: longer stall window,
    hybrid SLSQP polish), or the method's name for the other optimisers."""
    if record["method"] != "ga":
        return record["method"]
    return "extended" if (record.get("options") or {}).get("hybrid") else "thesis"


def summary_rows(records: Sequence[dict]) -> list[dict]:
    """Rows of the source's results table per run: maximum positioning force, maximum
    manufacturing force (N), V_W (here in litres for reading, 1 L = 1e-3 m^3), F; and, where
    re-evaluated, the other evaluator's forces and F."""
    rows = []
    for r in records:
        row = {"geometry": r["geometry"], "case": r["case"], "k1": r["k1"], "k2": r["k2"],
               "method": r["method"], "protocol": protocol(r), "seed": r["seed"],
               "max_force_positioning_N": r["max_force_positioning"],
               "max_force_manufacturing_N": r["max_force_manufacturing"],
               "V_W_L": None if r["V_W"] is None else r["V_W"] * 1e3, "F": r["F"], "W1_N": r["W1"],
               "feasible": r["feasible"], "evaluations": r["evaluations"],
               "wall_time_s": r["wall_time_s"], "termination": r["termination"]}
        o = r.get("other_evaluator")
        if o:
            tag = o["evaluator"]
            row.update({f"{tag}_max_force_positioning_N": o["max_force_positioning"],
                        f"{tag}_max_force_manufacturing_N": o["max_force_manufacturing"],
                        f"{tag}_F": o["F"]})
        rows.append(row)
    return rows


def comparison_rows(records: Sequence[dict]) -> list[dict]:
    """SPEC §2.3's comparison: final F and function-evaluation counts per method."""
    return [{"method": r["method"], "geometry": r["geometry"], "case": r["case"], "k1": r["k1"],
             "k2": r["k2"], "F": r["F"], "evaluations": r["evaluations"], "feasible": r["feasible"],
             "V_W_L": None if r["V_W"] is None else r["V_W"] * 1e3,
             "max_force_positioning_N": r["max_force_positioning"],
             "wall_time_s": r["wall_time_s"], "termination": r["termination"]} for r in records]


def _cell(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
            return f"{v:.4g}"
        return f"{v:.4f}" if abs(v) < 10 else f"{v:.2f}"
    return str(v)


def markdown_table(rows: Sequence[dict], columns: Sequence[str] | None = None) -> str:
    """A GitHub Markdown table of ``rows`` (dicts), in the order of ``columns`` (default: the
    first row's keys); missing cells print as an em dash."""
    if not rows:
        return "(no runs)\n"
    columns = list(columns or rows[0].keys())
    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_cell(r.get(c)) for c in columns) + " |")
    return "\n".join(lines) + "\n"
