"""Optimisers as ask/tell strategies over explicit state, and one runner.

A *strategy* is a small frozen object (its settings) with five methods, after evosax's
``Strategy`` and optax's ``GradientTransformation``:

* ``init(key, problem) -> state``: the first state; the problem's bounds and initial designs
  go into it (arrays), its functions do not;
* ``ask(state) -> (x, state)``: the designs to evaluate next, ``x (B, k)``;
* ``tell(state, x, evaluation) -> state``: their :class:`Evaluation` taken in;
* ``done(state) -> bool array``: whether the run has stopped;
* ``result(state) -> Result``: the run as a :class:`~diffcell.optim.Result` (host side).

State is a pytree (a registered dataclass of arrays); ``ask``, ``tell`` and ``done`` are pure,
``jit``-compiled and traceable, so a whole run is one ``lax.while_loop`` (:func:`run`), many
runs are a ``vmap`` away, and a host can drive many runs against one shared evaluation::

    strategy = GA(GASettings(generations=30))
    state = strategy.init(jax.random.PRNGKey(0), problem)
    while not strategy.done(state):
        x, state = strategy.ask(state)
        state = strategy.tell(state, x, evaluate(problem, x, strategy.needs(problem)))
    result = strategy.result(state)

Compiled programs depend only on the strategy's *structural* settings (population, generations,
operators) and the shapes of the state: the stopping settings (budget, stall window,
tolerance) are values in the state, so changing them, or building a new :class:`Problem` from
the same functions, reuses every compiled program.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .problem import Problem, sanitize_cost, total_violation
from .result import Result

__all__ = ["Evaluation", "evaluate", "GA", "GAState", "NSGA2", "NSGA2State", "run"]


class Evaluation(NamedTuple):
    """What ``tell`` takes for a batch of ``B`` designs (any field may be ``None``).

    Attributes:
      cost: (B,) costs to minimise (NaN counts as +inf).
      constraints: (B, m) constraint values, feasible where ``<= 0``.
      objectives: (B, n_obj) objectives of multi-objective strategies.
      cost_gradient: (B, k) ``d cost / d x`` of gradient strategies (:class:`~diffcell.optim.
        gradient.GradientMultistart`).
      constraints_jacobian: (B, m, k) ``d constraints / d x``.
    """

    cost: Any = None
    constraints: Any = None
    objectives: Any = None
    cost_gradient: Any = None
    constraints_jacobian: Any = None


@functools.lru_cache(maxsize=64)
def _cost_gradient(cost: Callable) -> Callable:
    """``x (B, k) -> d cost / d x (B, k)`` (reverse mode, per design), one per cost function."""
    return jax.vmap(jax.grad(lambda x: cost(x[None])[0]))


@functools.lru_cache(maxsize=64)
def _constraints_jacobian(constraints: Callable) -> Callable:
    """``x (B, k) -> d g / d x (B, m, k)`` (forward mode: few variables), one per function."""
    return jax.vmap(jax.jacfwd(lambda x: constraints(x[None])[0]))


_DERIVED = {"cost_gradient": ("cost", _cost_gradient),
            "constraints_jacobian": ("constraints", _constraints_jacobian)}


def _field_function(problem: Problem, field: str):
    if field in _DERIVED:
        base, derive = _DERIVED[field]
        fn = getattr(problem, base)
        return None if fn is None else derive(fn)
    return getattr(problem, field)


def _functions(problem: Problem, fields: tuple[str, ...]) -> tuple:
    """A hashable description of how ``problem`` gives ``fields``: its ``fused`` function when
    that gives them all (one model call), else the separate functions (the derivatives by
    JAX's autodiff of the problem's cost and constraints). Two problems built from the same
    functions get equal descriptions, hence the same compiled programs."""
    if problem.fused is not None and set(fields) <= set(problem._fused_fields):
        return ("fused", problem.fused, fields)
    return ("separate", tuple(_field_function(problem, f) for f in fields), fields)


def _evaluation_of(functions: tuple, x) -> Evaluation:
    kind, fn, fields = functions
    if kind == "fused":
        out = fn(x)
        values = {f: out[f] for f in fields}
    else:
        values = {f: g(x) for f, g in zip(fields, fn)}
    return Evaluation(**values)


def _check_rows(what: str, x, cost=None, constraints=None, objectives=None) -> None:
    """A clear error when an evaluation does not fit the ``B`` designs it was asked for: costs
    ``(B,)``, constraints ``(B, m)``, objectives ``(B, n_obj)``."""
    n = x.shape[0]
    for name, value, ndim in (("costs", cost, 1), ("constraints", constraints, 2),
                              ("objectives", objectives, 2)):
        if value is not None and (jnp.ndim(value) != ndim or jnp.shape(value)[0] != n):
            want = f"({n},)" if ndim == 1 else f"({n}, m)"
            raise ValueError(f"{what}: {name} of shape {tuple(jnp.shape(value))} for {n} designs; "
                             f"expected {want}")


def evaluate(problem: Problem, x, fields: tuple[str, ...] = ("cost", "constraints")) -> Evaluation:
    """The :class:`Evaluation` of designs ``x (B, k)``: the requested quantities of ``problem``
    from one call of its ``fused`` function when it gives them all. Quantities the problem
    lacks are ``None``."""
    fields = tuple(f for f in fields if _field_function(problem, f) is not None)
    return _evaluation_of(_functions(problem, fields), x)


def float_dtype(dtype: str | None = None):
    """The float dtype of a run: ``dtype`` (``"float32"`` | ``"float64"``), or JAX's default
    float for ``None`` (float32 unless ``jax_enable_x64`` is on). Raises ValueError for
    float64 while x64 is off (JAX would silently compute in float32)."""
    if dtype is None:
        return jax.dtypes.canonicalize_dtype(jnp.float64)
    if dtype == "float64" and not jax.config.jax_enable_x64:
        raise ValueError("dtype='float64' needs JAX's 64-bit mode: call "
                         "jax.config.update('jax_enable_x64', True) before any JAX work")
    if dtype not in ("float32", "float64"):
        raise ValueError(f"dtype must be 'float32', 'float64' or None, got {dtype!r}")
    return jnp.dtype(dtype)


def _box(problem: Problem, x0, dtype: str | None = None):
    dtype = float_dtype(dtype)
    x0 = problem.x0 if x0 is None else np.asarray(x0, np.float64)
    return (jnp.asarray(problem.lower, dtype), jnp.asarray(problem.upper, dtype),
            None if x0 is None else jnp.atleast_2d(jnp.asarray(x0, dtype)))


# ---------------------------------------------------------------------------------------------
# GA
# ---------------------------------------------------------------------------------------------


@functools.partial(jax.tree_util.register_dataclass, data_fields=["loop", "lower", "upper", "key", "x0"],
                   meta_fields=[])
@dataclasses.dataclass(frozen=True)
class GAState:
    """State of a :class:`GA` run (a pytree).

    Attributes:
      loop: the GA's loop state (population ranked best first, best design, mutation step,
        history, evaluation count, termination code, stopping settings).
      lower, upper: (k,) the box. key: the run's PRNG key. x0: (n, k) initial designs or None.
    """

    loop: dict
    lower: jax.Array
    upper: jax.Array
    key: jax.Array
    x0: jax.Array | None


def _ga_steps_of(settings, state: GAState):
    from .ga import _NoAux, _ga_steps

    return _ga_steps(_NoAux, state.lower, state.upper, state.key, state.x0, settings)


@functools.partial(jax.jit, static_argnums=0)
def _ga_init(settings, lower, upper, key, x0, stopping):
    from .ga import _NoAux, _ga_steps

    loop = _ga_steps(_NoAux, lower, upper, key, x0, settings, stopping=stopping).init
    return GAState(loop=loop, lower=lower, upper=upper, key=key, x0=x0)


@functools.partial(jax.jit, static_argnums=0)
def _ga_ask(settings, state: GAState):
    loop, kids, _ = _ga_steps_of(settings, state).propose(state.loop)
    return kids, dataclasses.replace(state, loop=loop)


@functools.partial(jax.jit, static_argnums=0)
def _ga_tell(settings, state: GAState, x, cost, constraints):
    f = sanitize_cost(cost).astype(state.lower.dtype)
    v = (jnp.zeros_like(f) if constraints is None
         else total_violation(constraints).astype(f.dtype))
    loop = _ga_steps_of(settings, state).absorb(state.loop, x, f, v, None,
                                                jnp.ones(x.shape[:1], jnp.int32))
    return dataclasses.replace(state, loop=loop)


@dataclasses.dataclass(frozen=True)
class GA:
    """The GA of :mod:`diffcell.optim.ga` (Deb's real-coded GA by default, MATLAB ``ga``'s
    scheme with :meth:`~diffcell.optim.GASettings.thesis`; Deb's feasibility rules) as an
    ask/tell strategy. ``ask`` gives the next ``population - elites`` children (during the
    first ``ceil(population / children)`` asks, the initial population in chunks of that
    size, its last chunk padded with copies of its first design: padding rows are not
    counted and change nothing); ``tell`` takes their cost and, when the problem has them,
    constraints.

    Attributes:
      settings: :class:`~diffcell.optim.GASettings` (``population=None`` resolves to 15 k,
        ``generations=None`` to 100 k, at ``init``).
    """

    settings: Any = None

    def __post_init__(self):
        from .ga import GASettings

        s = self.settings
        object.__setattr__(self, "settings", GASettings() if s is None else
                           GASettings(**s) if isinstance(s, dict) else s)

    def needs(self, problem: Problem) -> tuple[str, ...]:
        """The quantities ``tell`` takes for ``problem``."""
        if problem.cost is None:
            raise ValueError(f"GA needs a scalar cost; problem {problem.name!r} has only "
                             "objectives (use NSGA2)")
        return ("cost", "constraints") if problem.constraints is not None else ("cost",)

    def _structural(self, k: int):
        return self.settings.resolve(k).structural()

    def init(self, key, problem: Problem, x0=None) -> GAState:
        """The first state for ``problem`` (``x0``: (k,) or (n, k) initial designs overriding
        ``problem.x0``). Raises ValueError for a budget below the initial population."""
        from .ga import as_key

        self.needs(problem)
        settings = self.settings.resolve(problem.dim)
        if settings.max_evaluations is not None and settings.max_evaluations < settings.population:
            raise ValueError(f"max_evaluations={settings.max_evaluations} is smaller than the "
                             f"initial population ({settings.population} evaluations)")
        lower, upper, x0 = _box(problem, x0, settings.dtype)
        return _ga_init(settings.structural(), lower, upper, as_key(key), x0,
                        settings.stopping(lower.dtype))

    def ask(self, state: GAState):
        """``(x (B, k), state)``: the designs to evaluate next."""
        return _ga_ask(self._structural(state.lower.shape[-1]), state)

    def tell(self, state: GAState, x, evaluation: Evaluation) -> GAState:
        """``state`` with the evaluation of ``x`` (as ``ask`` gave it) taken in."""
        if evaluation.cost is None:
            raise ValueError("GA.tell needs Evaluation.cost")
        cost = jnp.asarray(evaluation.cost)
        _check_rows("GA.tell", x, cost=cost, constraints=evaluation.constraints)
        return _ga_tell(self._structural(state.lower.shape[-1]), state, x, cost,
                        evaluation.constraints)

    def done(self, state: GAState):
        """() bool: the run has stopped (generations, stall or budget)."""
        return state.loop["term"] != 0

    def result(self, state: GAState, *, compile_time_s: float = 0.0, run_time_s: float = 0.0,
               wall_time_s: float = 0.0) -> Result:
        """The run as a :class:`Result` (``history`` rows 0..generations; ``extra``: the final
        population ranked, its costs and violations, the settings, timings)."""
        from .ga import TERMINATION_CODES, _history_numpy

        settings = self.settings.resolve(state.lower.shape[-1])
        out = jax.tree_util.tree_map(np.asarray, _ga_finish(self._structural(state.lower.shape[-1]), state))
        gens = int(out.generations)
        return Result(
            x=out.best_x, f=float(out.best_f), history=_history_numpy(out.history, gens + 1),
            evaluations=int(out.evaluations), wall_time_s=wall_time_s,
            termination=TERMINATION_CODES.get(int(out.termination), "running"), method="ga",
            feasible=bool(out.best_violation <= settings.constraint_tolerance),
            extra={
                "generations": gens,
                "best_violation": float(out.best_violation),
                "population": out.population,
                "population_f": out.population_f,
                "population_violation": out.population_violation,
                "settings": dataclasses.asdict(settings),
                "dtype": str(state.lower.dtype),
                "constraint_tolerance": settings.constraint_tolerance,
                "compile_time_s": compile_time_s,
                "run_time_s": run_time_s,
            },
        )

    def output(self, state: GAState):
        """The run's :class:`~diffcell.optim.GAOutput` (arrays; traceable)."""
        return _ga_finish(self._structural(state.lower.shape[-1]), state)


@functools.partial(jax.jit, static_argnums=0)
def _ga_finish(settings, state: GAState):
    return _ga_steps_of(settings, state).finish(state.loop).out


# ---------------------------------------------------------------------------------------------
# NSGA-II
# ---------------------------------------------------------------------------------------------


@functools.partial(jax.tree_util.register_dataclass,
                   data_fields=["loop", "iteration", "has_cost", "lower", "upper", "key", "x0"],
                   meta_fields=["n_objectives"])
@dataclasses.dataclass(frozen=True)
class NSGA2State:
    """State of an :class:`NSGA2` run (a pytree).

    Attributes:
      loop: population, objectives, violations, carried costs, ranks, crowding, key, history.
      iteration: () int, 0 before the initial population is told, then generations + 1.
      has_cost: () bool, the evaluations told carried a scalar cost.
      lower, upper, key, x0: as :class:`GAState`. n_objectives: objectives per design.
    """

    loop: tuple
    iteration: jax.Array
    has_cost: jax.Array
    lower: jax.Array
    upper: jax.Array
    key: jax.Array
    x0: jax.Array | None
    n_objectives: int


def _nsga2_steps_of(settings, state: NSGA2State):
    from .nsga2 import _nsga2_steps

    return _nsga2_steps(state.lower, state.upper, state.key, state.x0, settings, state.n_objectives)


@functools.partial(jax.jit, static_argnums=(0, 5))
def _nsga2_init(settings, lower, upper, key, x0, n_objectives):
    from .nsga2 import _nsga2_steps

    loop = _nsga2_steps(lower, upper, key, x0, settings, n_objectives).init
    return NSGA2State(loop=loop, iteration=jnp.asarray(0, jnp.int32),
                      has_cost=jnp.asarray(False), lower=lower, upper=upper, key=key, x0=x0,
                      n_objectives=n_objectives)


@functools.partial(jax.jit, static_argnums=0)
def _nsga2_ask(settings, state: NSGA2State):
    loop, kids = _nsga2_steps_of(settings, state).propose(state.iteration, state.loop)
    return kids, dataclasses.replace(state, loop=loop)


@functools.partial(jax.jit, static_argnums=0)
def _nsga2_tell(settings, state: NSGA2State, x, objectives, constraints, cost):
    dtype = state.lower.dtype
    F = jnp.where(jnp.isnan(objectives), jnp.inf, objectives).astype(dtype)
    v = (jnp.zeros(x.shape[0], dtype) if constraints is None
         else total_violation(constraints).astype(dtype))
    c = jnp.zeros(x.shape[0], dtype) if cost is None else sanitize_cost(cost).astype(dtype)
    loop = _nsga2_steps_of(settings, state).absorb(state.iteration, state.loop, x, F, v, c)
    return dataclasses.replace(state, loop=loop, iteration=state.iteration + 1,
                               has_cost=jnp.asarray(cost is not None))


@dataclasses.dataclass(frozen=True)
class NSGA2:
    """NSGA-II (:mod:`diffcell.optim.nsga2`) as an ask/tell strategy: each ``ask`` gives
    ``population`` designs (the initial population first), ``tell`` takes their objectives,
    constraints when the problem has them, and optionally a scalar cost carried with each
    design (the front's representative design is then the one of least cost).

    Attributes:
      settings: :class:`~diffcell.optim.NSGA2Settings`.
    """

    settings: Any = None

    def __post_init__(self):
        from .nsga2 import NSGA2Settings

        s = self.settings
        object.__setattr__(self, "settings", NSGA2Settings() if s is None else
                           NSGA2Settings(**s) if isinstance(s, dict) else s)

    def needs(self, problem: Problem) -> tuple[str, ...]:
        """The quantities ``tell`` takes for ``problem``: objectives, constraints when it has
        them, and its cost when one fused evaluation gives it with the objectives."""
        if problem.objectives is None:
            raise ValueError(f"NSGA2 needs problem.objectives (x (B, k) -> (B, n_obj)); problem "
                             f"{problem.name!r} has none")
        fields = ["objectives"]
        fused = set(problem._fused_fields)
        if problem.constraints is not None:
            fields.append("constraints")
        if problem.cost is not None and set(fields) | {"cost"} <= fused:
            fields.append("cost")
        return tuple(fields)

    def init(self, key, problem: Problem, x0=None) -> NSGA2State:
        """The first state for ``problem`` (``x0`` as :meth:`GA.init`)."""
        from .ga import as_key

        self.needs(problem)
        lower, upper, x0 = _box(problem, x0, self.settings.dtype)
        probe = jax.ShapeDtypeStruct((1, problem.dim), lower.dtype)
        n_obj = int(jax.eval_shape(problem.objectives, probe).shape[-1])
        return _nsga2_init(self.settings, lower, upper, as_key(key), x0, n_obj)

    def ask(self, state: NSGA2State):
        """``(x (population, k), state)``."""
        return _nsga2_ask(self.settings, state)

    def tell(self, state: NSGA2State, x, evaluation: Evaluation) -> NSGA2State:
        """``state`` with the evaluation of ``x`` taken in (objectives required)."""
        if evaluation.objectives is None:
            raise ValueError("NSGA2.tell needs Evaluation.objectives")
        _check_rows("NSGA2.tell", x, cost=evaluation.cost, constraints=evaluation.constraints,
                    objectives=evaluation.objectives)
        return _nsga2_tell(self.settings, state, x, jnp.asarray(evaluation.objectives),
                           evaluation.constraints, evaluation.cost)

    def done(self, state: NSGA2State):
        """() bool: every generation has been told."""
        return state.iteration > int(self.settings.generations)

    def output(self, state: NSGA2State):
        """The run's :class:`~diffcell.optim.nsga2.NSGA2Output` (its ``cost`` the carried
        costs; use :meth:`result` for a :class:`Result`)."""
        return _nsga2_steps_of(self.settings, state).finish(state.loop, True)

    def result(self, state: NSGA2State, problem: Problem | None = None, *,
               compile_time_s: float = 0.0, run_time_s: float = 0.0,
               wall_time_s: float = 0.0) -> Result:
        """The run as a :class:`Result` (see :func:`diffcell.optim.nsga2`): the first front
        in ``extra["pareto_x"]``, ``extra["pareto_f"]``; ``problem`` evaluates the front's
        costs when the run carried none and the problem has a cost (counted)."""
        from .nsga2 import nsga2_result

        out = jax.tree_util.tree_map(np.asarray, self.output(state))
        if not bool(state.has_cost):
            out = out._replace(cost=None)
        return nsga2_result(out, self.settings, problem, compile_time_s, run_time_s, wall_time_s)


# ---------------------------------------------------------------------------------------------
# The runner
# ---------------------------------------------------------------------------------------------

_RUNNERS: dict = {}


def _structural(strategy, state):
    """The strategy with only what shapes its programs (GA: stopping settings blanked)."""
    if isinstance(strategy, GA):
        return GA(strategy._structural(state.lower.shape[-1]))
    return strategy


def _runner(strategy, functions: tuple, state):
    """The compiled whole-run program of ``strategy`` (structural) with the evaluation
    ``functions`` for states shaped like ``state``; ``(executable, compile seconds)``."""
    leaves, treedef = jax.tree_util.tree_flatten(state)
    key = (strategy, functions, treedef, tuple((a.shape, str(a.dtype)) for a in leaves),
           jax.config.jax_enable_x64)
    if key in _RUNNERS:
        return _RUNNERS[key], 0.0

    def whole_run(state):
        def body(state):
            x, state = strategy.ask(state)
            return strategy.tell(state, x, _evaluation_of(functions, x))

        return jax.lax.while_loop(lambda s: ~strategy.done(s), body, state)

    t0 = time.perf_counter()
    exe = jax.jit(whole_run).lower(state).compile()
    if len(_RUNNERS) > 64:  # bounded: compiled programs hold memory
        _RUNNERS.pop(next(iter(_RUNNERS)))
    _RUNNERS[key] = exe
    return exe, time.perf_counter() - t0


def run(strategy, problem: Problem, key=None, *, x0=None) -> Result:
    """Run ``strategy`` on ``problem`` to its end as ONE compiled ``lax.while_loop`` (ask, the
    problem's evaluation, tell); returns its :class:`Result` (``extra["compile_time_s"]``,
    ``extra["run_time_s"]``; ``wall_time_s`` the whole call).

    The program is compiled once per structural strategy, problem functions (not the
    :class:`Problem` object: one rebuilt from the same functions reuses it) and state
    shapes; budgets, stall windows and tolerances are values in the state.

    Args:
      strategy: :class:`GA`, :class:`NSGA2`, or any object with the same methods.
      problem: the :class:`Problem`.
      key: PRNG key or int seed (default 0).
      x0: (k,) or (n, k) initial designs overriding ``problem.x0``.
    """
    t0 = time.perf_counter()
    state = strategy.init(key, problem, x0=x0)
    functions = _functions(problem, strategy.needs(problem))
    exe, t_compile = _runner(_structural(strategy, state), functions, state)
    t1 = time.perf_counter()
    state = jax.block_until_ready(exe(state))
    t_run = time.perf_counter() - t1
    kwargs = dict(compile_time_s=t_compile, run_time_s=t_run)
    if isinstance(strategy, NSGA2):
        res = strategy.result(state, problem, **kwargs)
    else:
        res = strategy.result(state, **kwargs)
    return dataclasses.replace(res, wall_time_s=time.perf_counter() - t0)
