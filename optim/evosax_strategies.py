"""evosax strategies (CMA-ES, DE, PSO, ...) behind the common :class:`Problem` interface.

The strategies themselves are evosax's (0.3.x API: ``Strategy(population_size, solution)``,
``init``/``ask``/``tell`` with explicit keys and ``params``; fitness is minimised); this module
only adapts a :class:`Problem` to them and runs ``ask -> evaluate -> tell`` in a ``lax.scan``
over generations, one compiled program.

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
import math
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from .ga import _compiled, as_key
from .problem import Problem, sanitize_cost, total_violation
from .result import Result

__all__ = ["STRATEGIES", "ALIASES", "evosax_minimize", "evosax_run", "resolve_strategy"]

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


def evosax_run(strategy, params, cost: Callable, lower, upper, key, x0, generations: int,
               constraints: Callable | None = None, bound_penalty: float = 1e3,
               constraint_tolerance: float = 1e-6):
    """Pure ask/tell loop (``jit``-able): returns a dict of best, history and counts.

    Args:
      strategy: an evosax strategy built on a (k,) solution template (normalised space).
      params: its params.
      cost, constraints: batched problem functions.
      lower, upper: (k,) bounds.
      key: PRNG key.
      x0: optional (k,) start (mean of distribution-based strategies, first member otherwise).
      generations: number of ask/tell generations.
    """
    from evosax.algorithms.distribution_based.base import DistributionBasedAlgorithm

    lower = jnp.asarray(lower)
    upper = jnp.asarray(upper)
    dtype = jnp.result_type(lower.dtype, upper.dtype, float)
    lower, upper = lower.astype(dtype), upper.astype(dtype)
    width = upper - lower
    k = lower.shape[-1]
    P = strategy.population_size
    distribution = isinstance(strategy, DistributionBasedAlgorithm)
    tol = constraint_tolerance

    def raw(u):
        x = lower + width * jnp.clip(u, 0.0, 1.0)
        f = sanitize_cost(cost(x)).astype(dtype)
        v = (jnp.zeros_like(f) if constraints is None
             else total_violation(constraints(x)).astype(dtype))
        return x, f, v

    def shaped(u, f, v):
        fit = f
        if constraints is not None:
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

    key, k_init, k_pop = jax.random.split(key, 3)
    u0 = 0.5 * jnp.ones((k,), dtype) if x0 is None else jnp.clip(
        (jnp.asarray(x0, dtype).reshape(k) - lower) / width, 0.0, 1.0)
    if distribution:
        state = strategy.init(k_init, u0, params)
        n0 = 0
        best = (lower + width * u0, jnp.asarray(jnp.inf, dtype), jnp.asarray(jnp.inf, dtype))
    else:
        pop = jax.random.uniform(k_pop, (P, k), dtype=dtype)
        if x0 is not None:
            pop = pop.at[0].set(u0)
        x, f, v = raw(pop)
        state = strategy.init(k_init, pop, shaped(pop, f, v), params)
        n0 = P
        best = best_of(x, f, v)

    def step(carry, key):
        state, (bx, bf, bv) = carry
        k_ask, k_tell = jax.random.split(key)
        u, state = strategy.ask(k_ask, state, params)
        x, f, v = raw(u)
        told = u if distribution else jnp.clip(u, 0.0, 1.0)
        state, _ = strategy.tell(k_tell, told, shaped(u, f, v), state, params)
        cx, cf, cv = best_of(x, f, v)
        b = better(cf, cv, bf, bv)
        bx, bf, bv = jnp.where(b, cx, bx), jnp.where(b, cf, bf), jnp.where(b, cv, bv)
        finite = jnp.isfinite(f)
        mean = jnp.sum(jnp.where(finite, f, 0.0)) / jnp.maximum(jnp.sum(finite), 1)
        return (state, (bx, bf, bv)), (bf, bv, mean)

    keys = jax.random.split(key, int(generations))
    (state, (bx, bf, bv)), (hist_best, hist_v, hist_mean) = jax.lax.scan(
        step, (state, best), keys)
    evals = n0 + P * jnp.arange(1, int(generations) + 1)
    return {"best_x": bx, "best_f": bf, "best_violation": bv,
            "history": {"best": hist_best, "mean": hist_mean, "violation": hist_v,
                        "evaluations": evals},
            "evaluations": n0 + P * int(generations)}


def _hashable(obj) -> Any:
    try:
        hash(obj)
        return obj
    except TypeError:
        return id(obj)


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
    if problem.cost is None:
        raise ValueError(f"evosax strategies need a scalar cost; problem {problem.name!r} has "
                         "none")
    name, cls = resolve_strategy(strategy)
    k = problem.dim
    P = default_population(name, k) if population is None else int(population)
    if P < 2:
        raise ValueError(f"population must be >= 2, got {P}")
    if int(generations) < 1:
        raise ValueError(f"generations must be >= 1, got {generations}")
    kwargs = {**_default_kwargs(name, k), **(strategy_kwargs or {})}
    try:
        algo = cls(population_size=P, solution=jnp.zeros((k,)), **kwargs)
    except (AssertionError, TypeError) as err:
        raise ValueError(f"evosax {name} rejected population={P} / strategy_kwargs "
                         f"{sorted(kwargs)}: {err}") from err
    p = algo.default_params
    fields = {f.name for f in dataclasses.fields(p)}
    overrides = dict(params or {})
    if std_init is not None and "std_init" in fields and "std_init" not in overrides:
        overrides["std_init"] = std_init
    unknown = set(overrides) - fields
    if unknown:
        raise ValueError(f"evosax {name} params have no field(s) {sorted(unknown)}; "
                         f"fields: {sorted(fields)}")
    p = p.replace(**{k_: jnp.asarray(v) if isinstance(v, (int, float)) and not isinstance(v, bool)
                     else v for k_, v in overrides.items()})
    x0 = problem.x0 if x0 is None else np.asarray(x0, dtype=np.float64)
    cost, constraints = problem.cost, problem.constraints
    t0 = time.perf_counter()

    def run(lower, upper, key, x0):
        return evosax_run(algo, p, cost, lower, upper, key, x0, int(generations), constraints,
                          bound_penalty, constraint_tolerance)

    static = (name, P, int(generations), cost, constraints, bound_penalty, constraint_tolerance,
              tuple(sorted((k_, _hashable(v)) for k_, v in kwargs.items())),
              tuple(sorted((k_, _hashable(v) if not hasattr(v, "shape") else
                            (str(v), np.shape(v))) for k_, v in overrides.items())))
    args = (jnp.asarray(problem.lower), jnp.asarray(problem.upper), as_key(key),
            None if x0 is None else jnp.asarray(x0))
    exe, t_compile = _compiled("evosax", run, static, args)
    t1 = time.perf_counter()
    out = jax.block_until_ready(exe(*args))
    t_run = time.perf_counter() - t1
    hist = {k_: np.asarray(v) for k_, v in out["history"].items()}
    return Result(
        x=np.asarray(out["best_x"]), f=float(out["best_f"]), history=hist,
        evaluations=int(out["evaluations"]), wall_time_s=time.perf_counter() - t0,
        termination="max_generations", method=name,
        feasible=bool(out["best_violation"] <= constraint_tolerance),
        extra={"strategy": name, "population": P, "generations": int(generations),
               "best_violation": float(out["best_violation"]),
               "params_overrides": {k_: np.asarray(v).tolist() if hasattr(v, "shape") else v
                                    for k_, v in overrides.items()},
               "compile_time_s": t_compile, "run_time_s": t_run},
    )
