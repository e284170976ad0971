"""NSGA-II (Deb et al., 2002), vectorised in JAX as one compiled program.

Minimises ``problem.objectives`` ``(B, k) -> (B, n_obj)``. One generation:

1. binary tournament selection on (front rank, larger crowding distance);
2. simulated binary crossover (SBX, bounded form of Deb & Agrawal; probability
   ``crossover_probability`` per pair, each variable exchanged with probability 0.5) and
   polynomial mutation (bounded form; probability ``1 / k`` per variable by default) -- both
   keep children inside the box by construction (a final clip guards rounding);
3. ONE batched call of the objectives on the ``population`` children;
4. parents + children (2N) are ranked by non-dominated sorting and crowding distance, and the
   best N survive.

The objectives have one call site in the compiled ``fori_loop``: iteration 0 evaluates the
initial population, iterations 1..G the children (N designs either way), so the objectives are
compiled once. All of a generation's random numbers come from one ``jax.random`` call (each call
adds compile time). Non-dominated sorting is array work: a ``(2N, 2N)`` domination matrix and a ``while_loop`` that
peels one front per iteration; crowding distances come from one sort per objective with
segment min/max per front. Constraints, when the problem has them, use Deb's constrained
domination (a feasible design dominates an infeasible one; two infeasible designs compare by
total violation). NaN objectives count as +inf.

Evaluation counting: one row of an objectives call is one evaluation (``population`` for the
initial population and per generation), plus the final front's cost evaluations when the
problem has a scalar cost that its fused evaluation does not give with the objectives (see
:func:`nsga2`).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .ga import _draws, _polynomial, _sbx, _sbx_sizes
from .problem import Problem, sanitize_cost, total_violation
from .result import Result

__all__ = [
    "NSGA2Settings",
    "NSGA2Output",
    "nsga2_run",
    "nsga2",
    "domination_matrix",
    "nondominated_rank",
    "crowding_distance",
    "sbx_crossover",
    "polynomial_mutation",
]


@dataclasses.dataclass(frozen=True)
class NSGA2Settings:
    """Static NSGA-II settings.

    Attributes:
      population: population size N (even numbers pair up exactly; an odd N drops one child).
      generations: generations after the initial population.
      crossover_probability: SBX probability per parent pair (Deb: 0.9).
      eta_crossover: SBX distribution index (Deb: 20; larger = children nearer the parents).
      mutation_probability: per-variable mutation probability; ``None`` -> 1 / k.
      eta_mutation: polynomial-mutation distribution index (Deb: 20).
      constraint_tolerance: feasible when the total violation is at most this (stated in the
        result's ``extra["constraint_tolerance"]``).
      dtype: ``"float32"`` | ``"float64"`` | ``None`` (JAX's default float), recorded in
        ``extra["dtype"]``.
    """

    population: int = 100
    generations: int = 100
    crossover_probability: float = 0.9
    eta_crossover: float = 20.0
    mutation_probability: float | None = None
    eta_mutation: float = 20.0
    constraint_tolerance: float = 0.0
    dtype: str | None = None

    def __post_init__(self):
        if int(self.population) < 4:
            raise ValueError(f"NSGA2Settings: population must be >= 4, got {self.population}")
        if int(self.generations) < 0:
            raise ValueError(f"NSGA2Settings: generations must be >= 0, got {self.generations}")
        if not 0.0 <= self.crossover_probability <= 1.0:
            raise ValueError("NSGA2Settings: crossover_probability must be in [0, 1]")
        if self.mutation_probability is not None and not 0.0 <= self.mutation_probability <= 1.0:
            raise ValueError("NSGA2Settings: mutation_probability must be in [0, 1] or None")
        if self.eta_crossover <= 0 or self.eta_mutation <= 0:
            raise ValueError("NSGA2Settings: distribution indices must be > 0")
        if self.dtype not in (None, "float32", "float64"):
            raise ValueError(f"NSGA2Settings: dtype must be 'float32', 'float64' or None, got "
                             f"{self.dtype!r}")


class NSGA2Output(NamedTuple):
    """Output of :func:`nsga2_run`.

    Attributes:
      population: (N, k) final population (sorted by rank, then crowding, descending).
      objectives: (N, n_obj) its objective values.
      violation: (N,) its total constraint violations.
      rank: (N,) front index (0 = first front).
      crowding: (N,) crowding distances (inf at the ends of each front).
      history: ``best`` and ``mean`` (G + 1, n_obj) per-objective min / mean over the
        population, ``front_size`` (G + 1,) and ``evaluations`` (G + 1,) cumulative.
      evaluations: () int.
      cost: (N,) the population's scalar costs when ``nsga2_run`` was given a function that
        returns them with the objectives (``None`` otherwise).
    """

    population: jax.Array
    objectives: jax.Array
    violation: jax.Array
    rank: jax.Array
    crowding: jax.Array
    history: dict
    evaluations: jax.Array
    cost: jax.Array | None = None


# ---------------------------------------------------------------------------------------------
# Sorting
# ---------------------------------------------------------------------------------------------


def domination_matrix(F, v=None, constraint_tolerance: float = 0.0):
    """``D[i, j]``: design i dominates design j; F (N, n_obj), v (N,) violations -> (N, N) bool.

    Pareto domination (no worse in all objectives, better in one) between feasible designs;
    constrained domination (Deb) otherwise.
    """
    F = jnp.where(jnp.isnan(F), jnp.inf, F)
    le = jnp.all(F[:, None, :] <= F[None, :, :], axis=-1)
    lt = jnp.any(F[:, None, :] < F[None, :, :], axis=-1)
    D = le & lt
    if v is None:
        return D
    v = jnp.where(jnp.isnan(v), jnp.inf, v)
    feas = v <= constraint_tolerance
    both = feas[:, None] & feas[None, :]
    one = feas[:, None] & ~feas[None, :]
    neither = ~feas[:, None] & ~feas[None, :]
    return (both & D) | one | (neither & (v[:, None] < v[None, :]))


def nondominated_rank(D):
    """Front index of every design from a domination matrix D (N, N) -> (N,) int32.

    Peels one front per ``while_loop`` iteration: the designs not dominated by any remaining
    design form the next front.
    """
    n = D.shape[0]

    def cond(s):
        _, remaining, front = s
        return jnp.any(remaining) & (front < n)

    def body(s):
        rank, remaining, front = s
        dominated = jnp.any(D & remaining[:, None], axis=0)
        current = remaining & ~dominated
        # a cycle (impossible for a strict partial order) would stall: put the rest in one front
        current = jnp.where(jnp.any(current), current, remaining)
        return jnp.where(current, front, rank), remaining & ~current, front + 1

    init = (jnp.full((n,), n, dtype=jnp.int32), jnp.ones((n,), dtype=bool),
            jnp.asarray(0, dtype=jnp.int32))
    rank, _, _ = jax.lax.while_loop(cond, body, init)
    return rank


def crowding_distance(F, rank):
    """Crowding distance of every design within its front; F (N, n_obj), rank (N,) -> (N,).

    Per objective: sort by (front, value); interior points add (next - previous) / (front's
    max - min), the two ends of each front get +inf (Deb et al. 2002). Fronts of one or two
    points are all ends.
    """
    n, m = F.shape
    F = jnp.nan_to_num(jnp.where(jnp.isnan(F), jnp.inf, F), posinf=jnp.finfo(F.dtype).max / 4)

    def one_objective(fj):
        order = jnp.lexsort((fj, rank))
        r, f = rank[order], fj[order]
        fmin = jax.ops.segment_min(f, r, num_segments=n + 1)[r]
        fmax = jax.ops.segment_max(f, r, num_segments=n + 1)[r]
        span = fmax - fmin
        prev_same = jnp.concatenate([jnp.array([False]), r[1:] == r[:-1]])
        next_same = jnp.concatenate([r[:-1] == r[1:], jnp.array([False])])
        f_prev = jnp.concatenate([f[:1], f[:-1]])
        f_next = jnp.concatenate([f[1:], f[-1:]])
        interior = prev_same & next_same
        d = jnp.where(span > 0, (f_next - f_prev) / jnp.where(span > 0, span, 1.0), 0.0)
        d = jnp.where(interior, d, jnp.inf)
        return jnp.zeros((n,), F.dtype).at[order].set(d)

    return jnp.sum(jax.vmap(one_objective, in_axes=1)(F), axis=0)


# ---------------------------------------------------------------------------------------------
# Variation operators (bounded)
# ---------------------------------------------------------------------------------------------


def sbx_crossover(key, p1, p2, lower, upper, eta: float, probability: float):
    """Bounded simulated binary crossover; parents (n, k) -> two children (n, k) each.

    Each pair crosses with ``probability``, each variable of a crossing pair with
    probability 0.5; children stay in ``[lower, upper]``.
    """
    u = _draws(key, _sbx_sizes(*p1.shape), p1.dtype)
    return _sbx(u, p1, p2, lower, upper, eta, probability)


def polynomial_mutation(key, x, lower, upper, eta: float, probability: float):
    """Bounded polynomial mutation (Deb); x (n, k) -> (n, k), inside the box."""
    u = _draws(key, {"do": x.shape, "u": x.shape}, x.dtype)
    return _polynomial(u["do"], u["u"], x, lower, upper, eta, probability)


# ---------------------------------------------------------------------------------------------
# The compiled loop
# ---------------------------------------------------------------------------------------------


def _survivors(F, v, n_keep, tol):
    """Indices of the ``n_keep`` best of (2N) designs, their ranks and crowding distances.
    A design whose objectives and violation repeat an earlier design's counts as dominated by
    it (Deb's and pymoo's duplicate elimination): copies would take the front's places."""
    n = F.shape[0]
    same = jnp.all(F[:, None, :] == F[None, :, :], axis=-1) & (v[:, None] == v[None, :])
    earlier = jnp.arange(n)[:, None] < jnp.arange(n)[None, :]
    rank = nondominated_rank(domination_matrix(F, v, tol) | (same & earlier))
    crowd = crowding_distance(F, rank)
    order = jnp.lexsort((-crowd, rank))[:n_keep]
    return order, rank[order], crowd[order]


def nsga2_run(objectives: Callable, lower, upper, key, x0=None,
              settings: NSGA2Settings = NSGA2Settings(),
              constraints: Callable | None = None,
              objectives_and_constraints: Callable | None = None) -> NSGA2Output:
    """Pure NSGA-II run (``jit``/``vmap``-able over ``key``).

    Args:
      objectives: ``x (B, k) -> (B, n_obj)`` to minimise.
      lower, upper: (k,) bounds.
      key: PRNG key.
      x0: optional (k,) or (n, k) designs placed first in the initial population.
      settings: :class:`NSGA2Settings` (static).
      constraints: optional ``x (B, k) -> (B, m)``, ``<= 0`` feasible.
      objectives_and_constraints: optional ``x -> (F (B, n_obj), g (B, m))`` replacing both
        (one model evaluation per generation); or ``x -> (F, g, cost (B,))``, whose scalar
        cost is carried along with each design (not ranked on) and returned as
        :attr:`NSGA2Output.cost`.
    """
    lower = jnp.asarray(lower)
    upper = jnp.asarray(upper)
    dtype = jnp.result_type(lower.dtype, upper.dtype, float)
    lower, upper = lower.astype(dtype), upper.astype(dtype)
    k = lower.shape[-1]
    n = int(settings.population)
    G = int(settings.generations)

    def evaluate(x):
        """(objectives, violation, cost (zeros when none is given))."""
        if objectives_and_constraints is not None:
            F, g, *c = objectives_and_constraints(x)
            F = jnp.where(jnp.isnan(F), jnp.inf, F).astype(dtype)
            c = sanitize_cost(c[0]).astype(dtype) if c else jnp.zeros(x.shape[0], dtype)
            return F, total_violation(g).astype(dtype), c
        F = objectives(x)
        F = jnp.where(jnp.isnan(F), jnp.inf, F).astype(dtype)
        v = (jnp.zeros(x.shape[0], dtype) if constraints is None
             else total_violation(constraints(x)).astype(dtype))
        return F, v, jnp.zeros(x.shape[0], dtype)

    probe = jax.ShapeDtypeStruct((n, k), dtype)
    if objectives_and_constraints is not None:
        shapes = jax.eval_shape(objectives_and_constraints, probe)
        with_cost = len(shapes) == 3
    else:
        shapes, with_cost = jax.eval_shape(evaluate, probe), False
    steps = _nsga2_steps(lower, upper, key, x0, settings, shapes[0].shape[-1])

    # One evaluation site: iteration 0 evaluates the initial population, iterations 1..G the
    # children (both are N designs), so the objectives are compiled once.
    def body(i, s):
        s, kids = steps.propose(i, s)
        return steps.absorb(i, s, kids, *evaluate(kids))

    return steps.finish(jax.lax.fori_loop(0, G + 1, body, steps.init), with_cost)


class _NSGA2Steps(NamedTuple):
    """One NSGA-II run cut at its evaluation, as :class:`diffcell.optim.ga._GASteps`:
    ``propose(i, s) -> (s, kids (N, k))``, ``absorb(i, s, kids, F, v, cost) -> s`` (``F``,
    ``v``, ``cost`` as :func:`nsga2_run`'s evaluation gives them), ``finish(s, with_cost)``."""
    init: tuple
    propose: Callable
    absorb: Callable
    finish: Callable


def _nsga2_steps(lower, upper, key, x0, settings: NSGA2Settings, n_obj: int) -> _NSGA2Steps:
    """The pieces of :func:`nsga2_run` (bounds already of one float dtype)."""
    dtype = lower.dtype
    k = lower.shape[-1]
    n = int(settings.population)
    n_pairs = (n + 1) // 2
    G = int(settings.generations)
    tol = settings.constraint_tolerance
    pm = 1.0 / k if settings.mutation_probability is None else settings.mutation_probability
    key, k_init = jax.random.split(key)
    pop0 = lower + (upper - lower) * jax.random.uniform(k_init, (n, k), dtype=dtype)
    if x0 is not None:
        x0 = jnp.atleast_2d(jnp.asarray(x0, dtype=dtype))
        n0 = min(x0.shape[0], n)
        pop0 = pop0.at[:n0].set(jnp.clip(x0[:n0], lower, upper))
    hist = {
        "best": jnp.full((G + 1, n_obj), jnp.nan, dtype),
        "mean": jnp.full((G + 1, n_obj), jnp.nan, dtype),
        "front_size": jnp.zeros((G + 1,), jnp.int32),
        "evaluations": jnp.zeros((G + 1,), jnp.int32),
    }

    def record(hist, i, F, rank):
        finite = jnp.isfinite(F)
        mean = jnp.sum(jnp.where(finite, F, 0.0), 0) / jnp.maximum(jnp.sum(finite, 0), 1)
        return {
            "best": hist["best"].at[i].set(jnp.min(F, axis=0)),
            "mean": hist["mean"].at[i].set(mean),
            "front_size": hist["front_size"].at[i].set(jnp.sum(rank == 0).astype(jnp.int32)),
            "evaluations": hist["evaluations"].at[i].set(
                (n * (i + 1)).astype(jnp.int32)),
        }

    def tournament(u, rank, crowd):
        a = jnp.minimum((u[:, 0] * n).astype(jnp.int32), n - 1)
        b = jnp.minimum((u[:, 1] * n).astype(jnp.int32), n - 1)
        a_wins = (rank[a] < rank[b]) | ((rank[a] == rank[b]) & (crowd[a] >= crowd[b]))
        return jnp.where(a_wins, a, b)

    def propose(i, s):
        pop, F, v, C, rank, crowd, key, hist = s
        key, k_u = jax.random.split(key)
        u = _draws(k_u, {"select": (2 * n_pairs, 2), **{f"x_{name}": shape for name, shape in
                                                       _sbx_sizes(n_pairs, k).items()},
                         "m_do": (n, k), "m_u": (n, k)}, dtype)
        parents = tournament(u["select"], rank, crowd)
        sbx_u = {name[2:]: val for name, val in u.items() if name.startswith("x_")}
        c1, c2 = _sbx(sbx_u, pop[parents[:n_pairs]], pop[parents[n_pairs:]], lower, upper,
                      settings.eta_crossover, settings.crossover_probability)
        kids = jnp.concatenate([c1, c2], axis=0)[:n]
        kids = _polynomial(u["m_do"], u["m_u"], kids, lower, upper, settings.eta_mutation, pm)
        kids = jnp.where(i == 0, pop0, jnp.clip(kids, lower, upper))
        return (pop, F, v, C, rank, crowd, key, hist), kids

    def absorb(i, s, kids, Fk, vk, ck):
        pop, F, v, C, rank, crowd, key, hist = s

        def first(_):
            order, rank, crowd = _survivors(Fk, vk, n, tol)
            return kids[order], Fk[order], vk[order], ck[order], rank, crowd

        def merge(_):
            allx = jnp.concatenate([pop, kids])
            allF = jnp.concatenate([F, Fk])
            allv = jnp.concatenate([v, vk])
            allc = jnp.concatenate([C, ck])
            order, rank, crowd = _survivors(allF, allv, n, tol)
            return allx[order], allF[order], allv[order], allc[order], rank, crowd

        pop, F, v, C, rank, crowd = jax.lax.cond(i == 0, first, merge, None)
        hist = record(hist, i, F, rank)
        return pop, F, v, C, rank, crowd, key, hist

    init = (pop0, jnp.zeros((n, n_obj), dtype), jnp.zeros((n,), dtype), jnp.zeros((n,), dtype),
            jnp.zeros((n,), jnp.int32), jnp.zeros((n,), dtype), key, hist)

    def finish(s, with_cost: bool):
        pop, F, v, C, rank, crowd, key, hist = s
        return NSGA2Output(population=pop, objectives=F, violation=v, rank=rank, crowding=crowd,
                           history=hist, evaluations=jnp.asarray(n * (G + 1), jnp.int32),
                           cost=C if with_cost else None)

    return _NSGA2Steps(init=init, propose=propose, absorb=absorb, finish=finish)


@functools.lru_cache(maxsize=32)
def _jitted_evaluate(problem: Problem):
    """The problem's cost, jitted once per problem (op-by-op evaluation of a large model is
    slow)."""
    return jax.jit(problem.evaluate)


def nsga2(
    problem: Problem,
    key=None,
    population: int = 100,
    generations: int = 100,
    *,
    crossover_probability: float = 0.9,
    eta_crossover: float = 20.0,
    mutation_probability: float | None = None,
    eta_mutation: float = 20.0,
    constraint_tolerance: float = 0.0,
    x0=None,
    settings: NSGA2Settings | dict | None = None,
) -> Result:
    """Multi-objective minimisation of ``problem.objectives`` with NSGA-II: the
    :class:`~diffcell.optim.NSGA2` strategy run to its end by :func:`diffcell.optim.run` (one
    compiled program per settings, problem functions and shapes).

    Returns:
      :class:`Result` whose ``extra`` holds ``pareto_x`` (n_front, k) and ``pareto_f``
      (n_front, n_obj): the first front of the final population (feasible designs only when
      any is feasible), plus the final population, ranks and crowding. ``x``/``f`` is one
      representative design of that front (``extra["selection"]``): the front member with the
      lowest ``problem.cost`` when the problem has a scalar cost (taken from the same fused
      evaluation as the objectives when it gives both; otherwise evaluated afterwards, and
      those evaluations are counted), otherwise the member nearest the ideal point after scaling each objective to
      [0, 1] over the front, ``f`` being that scaled distance.
    """
    if problem.objectives is None:
        raise ValueError(f"nsga2 needs problem.objectives (x (B, k) -> (B, n_obj)); problem "
                         f"{problem.name!r} has none")
    given = dict(population=population, generations=generations,
                 crossover_probability=crossover_probability, eta_crossover=eta_crossover,
                 mutation_probability=mutation_probability, eta_mutation=eta_mutation,
                 constraint_tolerance=constraint_tolerance)
    if settings is None:
        settings = NSGA2Settings(**given)
    else:
        settings = NSGA2Settings(**settings) if isinstance(settings, dict) else settings
        defaults = {n: p.default for n, p in inspect.signature(nsga2).parameters.items()}
        clash = sorted(n for n, v in given.items() if v != defaults[n])
        if clash:
            raise ValueError(f"nsga2: give the settings either as settings= or as keywords, not "
                             f"both ({clash} given with settings=)")
    from .strategy import NSGA2, run

    return run(NSGA2(settings), problem, key, x0=x0)


def nsga2_result(out, settings: NSGA2Settings, problem: Problem | None = None,
                 compile_time_s: float = 0.0, run_time_s: float = 0.0,
                 wall_time_s: float = 0.0) -> Result:
    """The :class:`Result` of one finished NSGA-II run ``out`` (an :class:`NSGA2Output` of
    NumPy or JAX arrays, unbatched): the first front, its representative design (see
    :func:`nsga2`) and the history. Shared by :func:`nsga2` and the sweep's batched runs.
    ``problem`` is needed only when the run has no costs (``out.cost`` None) but the problem
    has a scalar cost (the front is then evaluated)."""
    pop = np.asarray(out.population)
    F = np.asarray(out.objectives)
    v = np.asarray(out.violation)
    rank = np.asarray(out.rank)
    front = rank == 0
    feasible_front = front & (v <= settings.constraint_tolerance)
    if feasible_front.any():
        front = feasible_front
    px, pf = pop[front], F[front]
    evaluations = int(out.evaluations)
    if out.cost is not None or (problem is not None and problem.cost is not None):
        if out.cost is not None:  # evaluated with the objectives: not counted again
            costs = np.asarray(out.cost)[front]
        else:
            costs = np.asarray(_jitted_evaluate(problem)(jnp.asarray(px)))
            evaluations += px.shape[0]
        best = int(np.argmin(costs))
        f, selection = float(costs[best]), "min problem.cost over the first front"
    else:
        lo, hi = pf.min(axis=0), pf.max(axis=0)
        scaled = (pf - lo) / np.where(hi > lo, hi - lo, 1.0)
        dist = np.linalg.norm(scaled, axis=1)
        best = int(np.argmin(dist))
        f = float(dist[best])
        selection = "nearest to the ideal point (objectives scaled to [0, 1] over the front)"
    return Result(
        x=px[best], f=f, history={k: np.asarray(a) for k, a in out.history.items()},
        evaluations=evaluations, wall_time_s=wall_time_s,
        termination="max_generations", method="nsga2",
        feasible=bool(v[front][best] <= settings.constraint_tolerance),
        extra={
            "pareto_x": px,
            "pareto_f": pf,
            "selection": selection,
            "population": pop,
            "population_objectives": F,
            "population_violation": v,
            "rank": rank,
            "crowding": np.asarray(out.crowding),
            "settings": dataclasses.asdict(settings),
            "dtype": str(pop.dtype),
            "constraint_tolerance": settings.constraint_tolerance,
            "compile_time_s": compile_time_s,
            "run_time_s": run_time_s,
        },
    )
