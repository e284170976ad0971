"""One entry point for every optimiser: ``minimize(problem, method, key, **options)``.

Methods and the function each dispatches to (options are that function's keyword arguments):

==================  ===========================================================================
``ga``              :func:`diffcell.optim.ga.ga`
``two_stage_ga``    :func:`diffcell.optim.ga.two_stage_ga`; needs ``n_outer`` (the first
                    ``n_outer`` variables are the outer ones) and ``inner_bounds_fn``
                    (``outer (B, n_outer) -> (lower, upper)`` each ``(B, k - n_outer)``); the
                    inner bounds are intersected with the problem's own inner bounds
``nsga2``           :func:`diffcell.optim.nsga2.nsga2` (needs ``problem.objectives``)
``adam``/``lbfgs``  :func:`diffcell.optim.multistart` with that optimizer
``sqp``             :func:`diffcell.optim.sqp` (deterministic; ``key`` unused)
``multistart``      :func:`diffcell.optim.multistart_sqp`
``global_search``   :func:`diffcell.optim.global_search`
``cma_es``/``de``/  :func:`diffcell.optim.evosax_minimize` with CMA_ES,
``pso``             DifferentialEvolution, PSO; ``evosax:<Name>`` runs any evosax strategy
==================  ===========================================================================

Every method with a scalar cost also takes ``hybrid``: ``"sqp"`` (or a dict of
:func:`diffcell.optim.hybrid.hybrid_polish` keywords, e.g. ``{"max_evaluations": 100}``) polishes
the method's best design with SLSQP when it stops, MATLAB ``ga``'s ``HybridFcn``.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from typing import Callable

import jax.numpy as jnp
import numpy as np

from .baselines import global_search, multistart_sqp, sqp
from .evosax_strategies import evosax_minimize
from .ga import GASettings, as_key, ga, problem_fused_cost_constraints, two_stage_ga
from .gradient import multistart
from .hybrid import hybrid_polish
from .nsga2 import nsga2
from .problem import Problem, host_evaluation
from .result import Result

__all__ = ["minimize", "METHODS"]

METHODS = ("ga", "two_stage_ga", "nsga2", "adam", "lbfgs", "sqp", "multistart",
           "global_search", "cma_es", "de", "pso")
_EVOSAX = {"cma_es": "CMA_ES", "de": "DifferentialEvolution", "pso": "PSO"}


def _check_options(fn: Callable, options: dict, method: str, reserved=(), extra=()) -> None:
    """ValueError naming the unknown options of ``method`` and the valid ones."""
    params = inspect.signature(fn).parameters
    valid = [n for n, p in params.items()
             if n not in ("problem", "key", *reserved)
             and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)] + list(extra)
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ValueError(f"unknown option(s) {unknown} for method {method!r}; valid options: "
                         f"{sorted(valid)}")


def _two_stage(problem: Problem, key, n_outer: int | None = None,
               inner_bounds_fn: Callable | None = None, **options) -> Result:
    if n_outer is None or inner_bounds_fn is None:
        raise ValueError("method 'two_stage_ga' needs the options n_outer (number of outer "
                         "variables, first in x) and inner_bounds_fn (outer (B, n_outer) -> "
                         "(lower, upper), each (B, k - n_outer))")
    n_outer = int(n_outer)
    if not 1 <= n_outer < problem.dim:
        raise ValueError(f"n_outer must be in [1, {problem.dim - 1}], got {n_outer}")
    _check_options(two_stage_ga, options, "two_stage_ga",
                   reserved=("outer_lower", "outer_upper", "inner_bounds_fn", "cost",
                             "constraints", "cost_and_constraints", "host_cost_and_constraints"),
                   extra=("n_outer", "inner_bounds_fn"))
    if problem.cost is None:
        raise ValueError("two_stage_ga needs a scalar cost")
    bounds, joint_cost, joint_cons, joint_both = _two_stage_functions(problem, inner_bounds_fn,
                                                                      n_outer)
    host = host_evaluation(problem)
    if host is not None and options.get("inner_map") in (None, "host_loop"):
        # the problem's host evaluation (the hexapod program every family shares)
        options["host_cost_and_constraints"] = lambda xo, xi: host(np.concatenate([xo, xi], axis=-1))
    x0 = options.pop("outer_x0", None)
    if x0 is None and problem.x0 is not None:
        x0 = np.asarray(problem.x0[:n_outer])
    result = two_stage_ga(problem.lower[:n_outer], problem.upper[:n_outer], bounds,
                          joint_cost, key, outer_x0=x0, constraints=joint_cons,
                          cost_and_constraints=joint_both, **options)
    return result


@functools.lru_cache(maxsize=16)
def _two_stage_functions(problem: Problem, inner_bounds_fn: Callable, n_outer: int):
    """(outer, inner) functions of a joint problem; cached so compiled programs are reused."""
    env_lo = jnp.asarray(problem.lower[n_outer:])
    env_hi = jnp.asarray(problem.upper[n_outer:])
    cost, cons = problem.cost, problem.constraints

    def bounds(xo):
        lo, hi = inner_bounds_fn(xo)
        lo = jnp.clip(lo, env_lo, env_hi)
        return lo, jnp.clip(hi, lo, env_hi)

    def joint_cost(xo, xi):
        return cost(jnp.concatenate([xo, xi], axis=-1))

    joint_cons = None
    if cons is not None:
        def joint_cons(xo, xi):
            return cons(jnp.concatenate([xo, xi], axis=-1))

    joint_both = None
    both = problem_fused_cost_constraints(problem)
    if both is not None:
        def joint_both(xo, xi):
            return both(jnp.concatenate([xo, xi], axis=-1))

    return bounds, joint_cost, joint_cons, joint_both


def _hybrid_options(hybrid) -> dict | None:
    """:func:`hybrid_polish` keywords of a ``hybrid`` option (None: no polish)."""
    if hybrid is None or hybrid is False:
        return None
    if isinstance(hybrid, str):
        return {"method": hybrid}
    if isinstance(hybrid, dict):
        _check_options(hybrid_polish, hybrid, "hybrid", reserved=("result",))
        return dict(hybrid)
    raise ValueError(f"hybrid must be None, a method name ('sqp') or a dict of hybrid_polish "
                     f"options, got {hybrid!r}")


def minimize(problem: Problem, method: str = "ga", key=None, *, hybrid=None, **options) -> Result:
    """Minimise ``problem`` with ``method`` (see the module docstring for the table).

    Args:
      problem: a :class:`Problem`.
      method: one of :data:`METHODS`, or ``"evosax:<StrategyName>"``.
      key: PRNG key or int seed (default 0); ignored by ``sqp``.
      hybrid: ``None`` (default), ``"sqp"`` or a dict of :func:`hybrid_polish` keywords: polish
        the best design with a local solve when the method stops (not for ``nsga2``).
      **options: keyword arguments of the method's function.

    Raises:
      ValueError: unknown method or option (the message lists the valid ones), or an option
        value the method rejects.
    """
    if not isinstance(problem, Problem):
        raise ValueError(f"minimize expects a diffcell.optim.Problem, got {type(problem).__name__}")
    if not isinstance(method, str):
        raise ValueError(f"method must be a string, one of {list(METHODS)}")
    m = method.strip().lower() if not method.startswith("evosax:") else method
    polish = _hybrid_options(hybrid)
    if polish is not None:
        if m == "nsga2":
            raise ValueError("hybrid: NSGA-II returns a front, not one design to polish")
        return hybrid_polish(problem, minimize(problem, method, key, **options), **polish)
    key = as_key(key)
    if m == "ga":
        _check_options(ga, options, m, extra=[f.name for f in dataclasses.fields(GASettings)])
        return ga(problem, key, **options)
    if m == "two_stage_ga":
        return _two_stage(problem, key, **options)
    if m == "nsga2":
        _check_options(nsga2, options, m)
        return nsga2(problem, key, **options)
    if m in ("adam", "lbfgs"):
        _check_options(multistart, options, m, reserved=("optimizer",))
        return multistart(problem, key, optimizer=m, **options)
    if m == "sqp":
        _check_options(sqp, options, m)
        return sqp(problem, **options)
    if m == "multistart":
        _check_options(multistart_sqp, options, m)
        return multistart_sqp(problem, key, **options)
    if m == "global_search":
        _check_options(global_search, options, m)
        return global_search(problem, key, **options)
    if m in _EVOSAX or m.startswith("evosax:"):
        strategy = _EVOSAX.get(m) or m.split(":", 1)[1]
        _check_options(evosax_minimize, options, m, reserved=("strategy",))
        return evosax_minimize(problem, key, strategy=strategy, **options)
    raise ValueError(f"unknown method {method!r}; valid methods: {list(METHODS)} "
                     "(or 'evosax:<StrategyName>')")
