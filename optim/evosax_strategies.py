"""evosax strategies (CMA-ES, DE, PSO, ...) behind the common :class:`Problem` interface.

The strategies themselves are evosax's (0.3.x API: ``Strategy(population_size, solution)``,
``init``/``ask``/``tell`` with explicit keys and ``params``; fitness is minimised); this module
only adapts them to this package's ask/tell protocol (:class:`Evosax`, over an explicit
:class:`EvosaxState`), and :func:`evosax_minimize` runs one with :func:`~diffcell.optim.run`:
``ask -> evaluate -> tell`` in one compiled ``lax.while_loop``.

Choices (documented because evosax knows nothing of bounds or constraints):

* **Normalised coordinates**: strategies search ``u`` with ``x = lower + (upper - lower) u``, the
  box being ``[0, 1]^k``; so ``std_init`` (default 0.25, for strategies whose params have one)
  is a fraction of each variable's range, and the CMA-ES mean starts at ``x0`` (or the centre).
* **Bounds**: every candidate is evaluated at its projection ``clip(u, 0, 1)``, so the cost is
  never called outside the box. Distribution-based strategies (CMA-ES, NES, ...) are told the
  *sampled* ``u`` with the fitness ``f(clip u) + bound_penalty * |u - clip u|^2 (1 + |f|)``
  (telling them the clipped points would bias their step-size and covariance updates);
  population-based strategies (DE, PSO, GA) are told the *clipped* points (repair: their
  populations stay in the box).
* **Constraints**: Deb's parameter-free penalty within each generation: a feasible design keeps
  its cost, an infeasible one gets ``(worst feasible cost of the generation, or 0) + total
  violation``, so every feasible design ranks ahead of every infeasible one. The reported best
  uses Deb's rules on the raw cost and violation.
* NaN costs count as +inf.

Evaluation counting: population-based strategies spend one initial population (evosax's
``init`` takes an evaluated population), then ``population`` per generation.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .problem import Problem, sanitize_cost, total_violation
from .result import Result

__all__ = ["STRATEGIES", "ALIASES", "Evosax", "EvosaxState", "evosax_minimize",
           "resolve_strategy"]

# Strategies exercised by the tests through this adapter.
STRATEGIES = ("CMA_ES", "Sep_CMA_ES", "DifferentialEvolution", "PSO", "SimpleGA", "xNES",
              "SNES", "MA_ES", "LM_MA_ES", "Open_ES")
ALIASES = {"cma_es": "CMA_ES", "cmaes": "CMA_ES", "sep_cma_es": "Sep_CMA_ES",
           "de": "DifferentialEvolution", "pso": "PSO", "simple_ga": "SimpleGA",
           "xnes": "xNES", "snes": "SNES", "ma_es": "MA_ES", "lm_ma_es": "LM_MA_ES",
           "open_es": "Open_ES"}
# Strategies with a population-size rule of their own (Hansen's 4 + 3 ln k for the ES family).
_ES_FAMILY = ("CMA_ES", "Sep_CMA_ES", "xNES", "SNES", "MA_ES", "LM_MA_ES")


def _evosax_algorithms() -> dict:
    from evosax.algorithms import algorithms  # imported lazily: evosax pulls in flax

    return algorithms


def resolve_strategy(name: str):
    """evosax class for a name (evosax's, or an alias such as ``"de"``); ValueError if unknown."""
    algorithms = _evosax_algorithms()
    canonical = ALIASES.get(name, ALIASES.get(str(name).lower(), name))
    if canonical not in algorithms:
        raise ValueError(f"unknown evosax strategy {name!r}; tested: {list(STRATEGIES)}; "
                         f"aliases: {sorted(ALIASES)}; all evosax names: {sorted(algorithms)}")
    return canonical, algorithms[canonical]


def _default_kwargs(name: str, k: int) -> dict:
    """Constructor defaults that suit the normalised [0, 1] box (evosax's defaults are for
    unit-scale neural-network weights)."""
    import optax

    if name == "SimpleGA":
        return {"std_schedule": optax.constant_schedule(0.1)}
    if name == "Open_ES":
        return {"optimizer": optax.adam(0.05), "std_schedule": optax.constant_schedule(0.1)}
    return {}


def default_population(name: str, k: int) -> int:
    """Population default: ``4 + floor(3 ln k)`` (min 8) for the ES family, else ``15 k``
    (min 16) like the GA; Open_ES needs an even size."""
    if name in _ES_FAMILY:
        return max(4 + int(math.floor(3 * math.log(max(k, 1)))), 8)
    p = max(15 * k, 16)
    return p + (p % 2)


def _fitness_rules(distribution: bool, constrained: bool, bound_penalty: float, tol: float):
    """The adapter's rules (module docstring) as functions of the normalised candidates ``u``
    (P, k), their costs ``f`` (P,) and violations ``v`` (P,): ``shaped`` the fitness evosax is
    told, ``best_of`` the generation's best by Deb's rules, ``better`` Deb's comparison."""
    def shaped(u, f, v):
        fit = f
        if constrained:
            feas = v <= tol
            worst = jnp.max(jnp.where(feas & jnp.isfinite(f), f, -jnp.inf))
            worst = jnp.where(jnp.isfinite(worst), worst, 0.0)
            fit = jnp.where(feas, f, worst + v)
        if distribution:
            d2 = jnp.sum((u - jnp.clip(u, 0.0, 1.0)) ** 2, axis=-1)
            fit = fit + bound_penalty * d2 * (1.0 + jnp.abs(jnp.where(jnp.isfinite(fit), fit, 0.0)))
        return fit

    def best_of(x, f, v):
        vk = jnp.where(v <= tol, 0.0, v)
        i = jnp.lexsort((f, vk))[0]
        return x[i], f[i], v[i]

    def better(f_a, v_a, f_b, v_b):
        va = jnp.where(v_a <= tol, 0.0, v_a)
        vb = jnp.where(v_b <= tol, 0.0, v_b)
        return (va < vb) | ((va == vb) & (f_a < f_b))

    return shaped, best_of, better


@functools.partial(jax.tree_util.register_dataclass,
                   data_fields=["es", "params", "keys", "k_init", "u", "started", "gen", "n",
                                "best_x", "best_f", "best_v", "history", "lower", "upper"],
                   meta_fields=[])
@dataclasses.dataclass(frozen=True)
class EvosaxState:
    """State of an :class:`Evosax` run (a pytree; P candidates, k variables, G generations).

    Attributes:
      es, params: evosax's state and params. keys: (G, 2) each generation's key (split into
        ask and tell keys). k_init: the key of evosax's ``init``. u: (P, k) the candidates of
        the last ask in normalised coordinates (population-based strategies: the initial
        population until it is evaluated). started: () evosax's state holds an evaluated start
        (distribution-based: from ``init``; population-based: after the first ``tell``).
        gen: () generations told. n: ()
        evaluations. best_x, best_f, best_v: the best design so far (Deb's rules), its cost and
        violation. history: ``best``, ``violation``, ``mean`` (G,) per generation. lower, upper:
        (k,) the box.
    """

    es: Any
    params: Any
    keys: jax.Array
    k_init: jax.Array
    u: jax.Array
    started: jax.Array
    gen: jax.Array
    n: jax.Array
    best_x: jax.Array
    best_f: jax.Array
    best_v: jax.Array
    history: dict
    lower: jax.Array
    upper: jax.Array


@functools.lru_cache(maxsize=64)
def _algorithm(name: str, population: int, k: int, kwargs: tuple):
    """The evosax strategy object of ``name`` for (k,) solutions (normalised space)."""
    _, cls = resolve_strategy(name)
    kw = {**_default_kwargs(name, k), **dict(kwargs)}
    try:
        return cls(population_size=population, solution=jnp.zeros((k,)), **kw)
    except (AssertionError, TypeError) as err:
        raise ValueError(f"evosax {name} rejected population={population} / strategy_kwargs "
                         f"{sorted(kw)}: {err}") from err


@dataclasses.dataclass(frozen=True)
class Evosax:
    """An evosax strategy (CMA-ES, DE, PSO, ...) as an ask/tell strategy of this package
    (:mod:`diffcell.optim.strategy`), with the bound and constraint handling of the module
    docstring: ``ask`` gives the P candidates (the box's projection of evosax's ``u``; for a
    population-based strategy the first ask is its initial population), ``tell`` takes their
    cost (and constraints) and makes evosax's ``tell`` (or, for the initial population, its
    ``init``). :func:`~diffcell.optim.run` runs it as one compiled loop;
    :func:`evosax_minimize` is that call.

    Attributes:
      strategy: evosax class name or alias (``"CMA_ES"``, ``"de"``, ``"pso"``, ...).
      population: P (``None``: :func:`default_population` of the problem's k).
      generations: ask/tell generations G (population-based: one more ask, the initial
        population).
      std_init: initial search width as a fraction of the range, for strategies whose params
        have ``std_init`` (``None`` keeps evosax's default of 1).
      strategy_kwargs: extra constructor arguments, as ``(name, value)`` pairs or a dict.
      params: overrides of the strategy's ``default_params`` fields, pairs or a dict.
      bound_penalty: weight of the out-of-box penalty for distribution-based strategies.
      constraint_tolerance: feasibility tolerance on the total violation.
    """

    strategy: str = "CMA_ES"
    population: int | None = None
    generations: int = 100
    std_init: float | None = 0.25
    strategy_kwargs: Any = ()
    params: Any = ()
    bound_penalty: float = 1e3
    constraint_tolerance: float = 1e-6

    def __post_init__(self):
        name, _ = resolve_strategy(self.strategy)
        object.__setattr__(self, "strategy", name)
        object.__setattr__(self, "strategy_kwargs", tuple(sorted(dict(self.strategy_kwargs or {}).items())))
        object.__setattr__(self, "params", tuple(sorted((k_, _frozen(v)) for k_, v in
                                                        dict(self.params or {}).items())))
        if self.population is not None and int(self.population) < 2:
            raise ValueError(f"population must be >= 2, got {self.population}")
        if int(self.generations) < 1:
            raise ValueError(f"generations must be >= 1, got {self.generations}")

    def _size(self, k: int) -> int:
        return default_population(self.strategy, k) if self.population is None else int(self.population)

    def _algo(self, k: int):
        return _algorithm(self.strategy, self._size(k), k, self.strategy_kwargs)

    def _distribution(self, algo) -> bool:
        from evosax.algorithms.distribution_based.base import DistributionBasedAlgorithm

        return isinstance(algo, DistributionBasedAlgorithm)

    def needs(self, problem: Problem) -> tuple[str, ...]:
        if problem.cost is None:
            raise ValueError(f"evosax strategies need a scalar cost; problem {problem.name!r} "
                             "has none")
        return ("cost", "constraints") if problem.constraints is not None else ("cost",)

    def overrides(self, k: int) -> dict:
        """The fields of evosax's params this strategy sets: ``params``, and ``std_init``
        where the strategy's params have one. Raises ValueError for a field they lack."""
        fields = {f.name for f in dataclasses.fields(self._algo(k).default_params)}
        overrides = dict(self.params)
        if self.std_init is not None and "std_init" in fields and "std_init" not in overrides:
            overrides["std_init"] = self.std_init
        unknown = set(overrides) - fields
        if unknown:
            raise ValueError(f"evosax {self.strategy} params have no field(s) {sorted(unknown)}; "
                             f"fields: {sorted(fields)}")
        return overrides

    def evosax_params(self, k: int):
        """evosax's params of this strategy: its ``default_params`` with :meth:`overrides`."""
        return self._algo(k).default_params.replace(**{
            k_: jnp.asarray(v) if isinstance(v, (int, float, tuple)) and not isinstance(v, bool)
            else v for k_, v in self.overrides(k).items()})

    def init(self, key, problem: Problem, x0=None) -> EvosaxState:
        """The first state (``x0`` (k,) overrides ``problem.x0``: the mean of a
        distribution-based strategy, the first member of a population otherwise)."""
        from .ga import as_key
        from .strategy import _box

        self.needs(problem)
        lower, upper, x0s = _box(problem, x0)
        params = self.evosax_params(problem.dim)
        return _evosax_init(self, lower, upper, as_key(key), None if x0s is None else x0s[0],
                            params)

    def ask(self, state: EvosaxState):
        """``(x (P, k), state)``: the candidates to evaluate next."""
        return _evosax_ask(self, state)

    def tell(self, state: EvosaxState, x, evaluation) -> EvosaxState:
        """``state`` with the cost (and constraints) of the asked candidates taken in."""
        from .strategy import _check_rows

        if evaluation.cost is None:
            raise ValueError("Evosax.tell needs Evaluation.cost")
        _check_rows("Evosax.tell", x, cost=evaluation.cost, constraints=evaluation.constraints)
        return _evosax_tell(self, state, x, evaluation.cost, evaluation.constraints)

    def done(self, state: EvosaxState):
        """() bool: all G generations told."""
        return state.started & (state.gen >= int(self.generations))

    def result(self, state: EvosaxState, *, compile_time_s: float = 0.0, run_time_s: float = 0.0,
               wall_time_s: float = 0.0) -> Result:
        k = state.lower.shape[-1]
        P = self._size(k)
        G = int(self.generations)
        distribution = self._distribution(self._algo(k))
        n0 = 0 if distribution else P
        return Result(
            x=np.asarray(state.best_x), f=float(state.best_f),
            history={**{k_: np.asarray(v) for k_, v in state.history.items()},
                     "evaluations": n0 + P * np.arange(1, G + 1)},
            evaluations=int(state.n), wall_time_s=wall_time_s,
            termination="max_generations", method=self.strategy,
            feasible=bool(state.best_v <= self.constraint_tolerance),
            extra={"strategy": self.strategy, "population": P, "generations": G,
                   "best_violation": float(state.best_v),
                   "params_overrides": {k_: np.asarray(v).tolist() for k_, v in
                                        self.overrides(k).items()},
                   "compile_time_s": compile_time_s, "run_time_s": run_time_s},
        )


@functools.partial(jax.jit, static_argnums=0)
def _evosax_init(strategy: Evosax, lower, upper, key, x0, params) -> EvosaxState:
    k = lower.shape[-1]
    algo = strategy._algo(k)
    P = strategy._size(k)
    dtype = lower.dtype
    width = upper - lower
    key, k_init, k_pop = jax.random.split(key, 3)
    u0 = 0.5 * jnp.ones((k,), dtype) if x0 is None else jnp.clip(
        (jnp.asarray(x0, dtype).reshape(k) - lower) / width, 0.0, 1.0)
    inf = jnp.asarray(jnp.inf, dtype)
    if strategy._distribution(algo):
        es = algo.init(k_init, u0, params)
        u = jnp.zeros((P, k), dtype)
        started = jnp.asarray(True)
    else:
        u = jax.random.uniform(k_pop, (P, k), dtype=dtype)
        if x0 is not None:
            u = u.at[0].set(u0)
        es = algo.init(k_init, u, jnp.zeros((P,), dtype), params)  # replaced at the first tell
        started = jnp.asarray(False)
    G = int(strategy.generations)
    nan = jnp.full((G,), jnp.nan, dtype)
    return EvosaxState(es=es, params=params, keys=jax.random.split(key, G), k_init=k_init, u=u,
                       started=started, gen=jnp.asarray(0, jnp.int32), n=jnp.asarray(0, jnp.int32),
                       best_x=lower + width * u0, best_f=inf, best_v=inf,
                       history={"best": nan, "violation": nan, "mean": nan},
                       lower=lower, upper=upper)


@functools.partial(jax.jit, static_argnums=0)
def _evosax_ask(strategy: Evosax, s: EvosaxState):
    algo = strategy._algo(s.lower.shape[-1])

    def fresh(s):
        k_ask, _ = jax.random.split(s.keys[jnp.minimum(s.gen, s.keys.shape[0] - 1)])
        u, es = algo.ask(k_ask, s.es, s.params)
        return dataclasses.replace(s, es=es, u=u.astype(s.u.dtype))

    s = jax.lax.cond(s.started, fresh, lambda s: s, s)
    return s.lower + (s.upper - s.lower) * jnp.clip(s.u, 0.0, 1.0), s


@functools.partial(jax.jit, static_argnums=0)
def _evosax_tell(strategy: Evosax, s: EvosaxState, x, cost, constraints) -> EvosaxState:
    k = s.lower.shape[-1]
    algo = strategy._algo(k)
    distribution = strategy._distribution(algo)
    dtype = s.lower.dtype
    P = strategy._size(k)
    f = sanitize_cost(cost).astype(dtype)
    v = jnp.zeros_like(f) if constraints is None else total_violation(constraints).astype(dtype)
    shaped, best_of, better = _fitness_rules(distribution, constraints is not None,
                                             strategy.bound_penalty, strategy.constraint_tolerance)
    fit = shaped(s.u, f, v)

    def generation(s):
        _, k_tell = jax.random.split(s.keys[jnp.minimum(s.gen, s.keys.shape[0] - 1)])
        told = s.u if distribution else jnp.clip(s.u, 0.0, 1.0)
        es, _ = algo.tell(k_tell, told, fit, s.es, s.params)
        cx, cf, cv = best_of(x, f, v)
        b = better(cf, cv, s.best_f, s.best_v)
        bx, bf, bv = (jnp.where(b, cx, s.best_x), jnp.where(b, cf, s.best_f),
                      jnp.where(b, cv, s.best_v))
        finite = jnp.isfinite(f)
        mean = jnp.sum(jnp.where(finite, f, 0.0)) / jnp.maximum(jnp.sum(finite), 1)
        history = {"best": s.history["best"].at[s.gen].set(bf),
                   "violation": s.history["violation"].at[s.gen].set(bv),
                   "mean": s.history["mean"].at[s.gen].set(mean)}
        return dataclasses.replace(s, es=es, gen=s.gen + 1, n=s.n + P, best_x=bx, best_f=bf,
                                   best_v=bv, history=history)

    def first(s):  # population-based: the initial population's evaluation starts evosax
        es = algo.init(s.k_init, s.u, fit, s.params)
        bx, bf, bv = best_of(x, f, v)
        return dataclasses.replace(s, es=es, started=jnp.asarray(True), n=s.n + P, best_x=bx,
                                   best_f=bf, best_v=bv)

    if distribution:
        return generation(s)
    return jax.lax.cond(s.started, generation, first, s)


def _frozen(value) -> Any:
    """A params value made hashable (arrays and lists as nested tuples), so that the strategy
    can key compiled programs."""
    if hasattr(value, "shape") or isinstance(value, (list, tuple)):
        value = np.asarray(value).tolist()
        freeze = lambda v: tuple(freeze(a) for a in v) if isinstance(v, list) else v  # noqa: E731
        return freeze(value)
    return value


def evosax_minimize(
    problem: Problem,
    key=None,
    strategy: str = "CMA_ES",
    population: int | None = None,
    generations: int = 100,
    *,
    std_init: float | None = 0.25,
    strategy_kwargs: dict | None = None,
    params: dict | None = None,
    bound_penalty: float = 1e3,
    constraint_tolerance: float = 1e-6,
    x0=None,
) -> Result:
    """Minimise ``problem.cost`` with an evosax strategy (see the module docstring).

    Args:
      problem: the :class:`Problem`.
      key: PRNG key or seed.
      strategy: evosax class name (``"CMA_ES"``, ``"DifferentialEvolution"``, ``"PSO"``, ...) or
        an alias (``"cma_es"``, ``"de"``, ``"pso"``).
      population: population size (default :func:`default_population`).
      generations: ask/tell generations.
      std_init: initial search width as a fraction of the range, for strategies whose params
        have ``std_init`` (ignored otherwise; ``None`` keeps evosax's default of 1).
      strategy_kwargs: extra constructor arguments (e.g. an optax optimizer for Open_ES).
      params: overrides of the strategy's ``default_params`` fields.
      bound_penalty: weight of the out-of-box penalty for distribution-based strategies.
      constraint_tolerance: feasibility tolerance on the total violation.
      x0: overrides ``problem.x0``.
    """
    from .strategy import run

    # Evosax.init checks the problem and the params before anything compiles
    return run(Evosax(strategy, population, generations, std_init, strategy_kwargs or {},
                      params or {}, bound_penalty, constraint_tolerance), problem, key, x0=x0)
