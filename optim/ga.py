"""A real-coded genetic algorithm, as ONE compiled JAX program: Deb's GA by default, the
source's MATLAB ``ga`` as :meth:`GASettings.thesis`.

Two sets of settings matter:

* **The defaults** (``GASettings()``, ``GA()``): a general-purpose real-coded GA as Deb and
  pymoo's ``GA()`` run it, with DE children beside the SBX ones -- population 100; binary
  tournaments on the ranking below; 90 % of the parent pairs cross over, two children a pair,
  by SBX (index 15) or by DE/best/1/bin (F 0.5, CR 0.7), the share of DE pairs adapted each
  generation to the survival rates of the two kinds of children; polynomial mutation
  (index 20, probability 1/k per variable) of every child; (mu + lambda) survival: the best
  100 of parents and children, exact duplicates last; feasible only at zero total violation;
  stop after ``100 k`` generations, a budget, or 50 generations without a gain of 1e-6.
  ``bench/pymoo_suite.py`` compares them with pymoo's GA and DE (BENCHMARKS.md).
* **The thesis protocol** (:meth:`GASettings.thesis`, what the hexapod sweep's tables use):
  population 15 x the number of variables, 50 generations, stop when the best fitness changes
  less than 1e-6 over two generations, 5 % elitism, intermediate crossover and MATLAB's
  adaptive feasible mutation, rank scaling with stochastic-uniform selection.

The pieces:

* **Initial population**: the rows of ``x0`` (if given) followed by points drawn uniformly in the
  box (MATLAB's ``gacreationuniform``).
* **Ranking** (feasibility first, Deb's rules): a feasible design (total violation
  ``<= constraint_tolerance``) beats an infeasible one; feasible designs are ranked by cost,
  infeasible ones by total violation ``sum max(g, 0)`` (ties by cost). NaN costs rank last.
  This replaces MATLAB's augmented-Lagrangian treatment of nonlinear constraints (the brief's
  choice: parameter-free and a single batched evaluation per generation).
* **Selection**: tournaments on rank (``selection="tournament"``, size ``tournament_size``);
  or rank fitness scaling (expectation ``~ 1/sqrt(rank)``, ``fitscalingrank``) with
  stochastic-uniform sampling (``selectionstochunif``). Parents are shuffled before pairing.
* **Reproduction**: ``"sequential"`` -- every child is made by crossover of a pair (with
  probability ``crossover_fraction``; else it copies a parent) and then mutated; ``"split"``
  (MATLAB) -- ``crossover_fraction`` of the children come from crossover, the rest from
  mutation of one parent.
* **Survival**: ``"plus"`` -- parents and children compete, the best ``population`` survive
  (exact duplicates ranked last); ``"elitist"`` (MATLAB) -- the best
  ``ceil(elite_fraction * population)`` designs survive unchanged and are *not*
  re-evaluated, the children replace the rest.
* **Crossover**: ``"sbx"`` (bounded simulated binary crossover, index ``eta_crossover``),
  ``"intermediate"`` (``child = p1 + u * ratio * (p2 - p1)``, u ~ U(0, 1) per gene: with
  ``ratio <= 1`` the child lies in the parents' bounding box, hence in the bounds),
  ``"scattered"`` (random gene mask; always in bounds), ``"heuristic"`` (``child = worse + R
  (better - worse)``, R = ``crossover_ratio``, default 1.2, reflected into the box) or
  ``"blend"`` (BLX-alpha, reflected).
* **Mutation**: ``"polynomial"`` (bounded polynomial mutation, index ``eta_mutation``,
  probability ``mutation_probability`` per variable); ``"adaptfeasible"`` (like MATLAB's
  ``mutationadaptfeasible``: a Gaussian direction whose components pointing out of the box are
  flipped, scaled down so that the mutant stays in the box; the step, relative to the box width,
  is multiplied by ``adapt_expand`` after a generation that improved the best and by
  ``adapt_contract`` otherwise -- 1.5 and 0.8 by default, gentler than halving/doubling, which
  left more Rastrigin runs in local minima in our trials) or ``"gaussian"``
  (``mutationgaussian``: sigma shrinking linearly over the generations, the mutant reflected
  into the box).
* **Bounds** are therefore respected by construction; a final clip guards rounding.
* **Stopping**: ``generations`` reached (``"max_generations"``); stall -- the best changed by at
  most ``tolerance * max(1, |best|)`` over the last ``stall_generations`` generations
  (``"stall"``; compared on violation while the best is infeasible); or the next generation would
  exceed ``max_evaluations`` (``"max_evaluations"``: the budget is never exceeded, the last
  generation that fits is the last one run).

Each generation is ONE batched call of the cost on the ``population - elites`` new children
(``population`` with plus survival), and
the whole run is one ``lax.while_loop`` with the history in fixed-size arrays (``generations + 1``
rows, index 0 the initial population; rows after termination are NaN). The cost has a single
call site in the compiled program: the loop's first ``ceil(population / children)`` iterations
evaluate the initial population in children-sized chunks, so the cost (or, for the two-stage GA,
the whole inner GA) is compiled once, not twice. :func:`ga_run` is pure and traceable, so
``jax.vmap`` over keys, ``x0`` or a parameter closed over by the cost works, and
:func:`two_stage_ga_run` vmaps an inner GA over the outer population.

Evaluation counting: one row of a batched cost call is one evaluation; the initial population
costs ``population`` evaluations, each generation ``population - elites`` (elites keep their
cost; no elites with plus survival). The last chunk of the initial population is padded with copies of its first design up
to the children's batch size; those padding rows are computed and discarded -- they are not
counted and cannot influence the run (``ceil(population / children) * children - population``
rows, once per run: ``children - elites`` with the default fractions).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .problem import Problem, as_box, sanitize_cost, total_violation
from .result import Result

__all__ = [
    "GASettings",
    "GAOutput",
    "TERMINATION_CODES",
    "ga_run",
    "ga",
    "two_stage_ga_run",
    "two_stage_ga_host_loop",
    "TwoStageGA",
    "TwoStageState",
    "two_stage_ga",
    "reflect_into_box",
    "rank_order",
    "default_inner_settings",
    "as_key",
    "StochasticUniformSelection",
    "TournamentSelection",
    "IntermediateCrossover",
    "ScatteredCrossover",
    "HeuristicCrossover",
    "BlendCrossover",
    "AdaptFeasibleMutation",
    "GaussianMutation",
    "SimulatedBinaryCrossover",
    "DifferentialCrossover",
    "SBXDifferentialCrossover",
    "PolynomialMutation",
]

# Termination codes of the compiled loop (0 = still running).
TERMINATION_CODES = {1: "max_generations", 2: "stall", 3: "max_evaluations"}
_RUNNING, _MAX_GEN, _STALL, _MAX_EVAL = 0, 1, 2, 3

_CROSSOVERS = ("sbx_de", "sbx", "de", "intermediate", "scattered", "heuristic", "blend")
_MUTATIONS = ("polynomial", "adaptfeasible", "gaussian")
_SELECTIONS = ("tournament", "stochastic_uniform")
_REPRODUCTIONS = ("sequential", "split")
_SURVIVALS = ("plus", "elitist")


@dataclasses.dataclass(frozen=True)
class GASettings:
    """Static GA settings (hashable: one compiled program per settings and problem shape).

    The defaults are general-purpose (Deb's real-coded GA, as pymoo's ``GA()``: population
    100, binary tournaments, SBX crossover then polynomial mutation of every child, (mu +
    lambda) survival without duplicates, feasible only at zero violation, a stall test that
    needs 50 generations of stagnation); :meth:`thesis` gives the source's MATLAB ``ga``
    settings, which the hexapod sweep's tables use. bench/pymoo_suite.py compares the
    defaults with pymoo's GA and DE.

    Attributes:
      population: population size; ``None`` -> 15 x number of variables (source, MATLAB ga).
      generations: maximum number of generations after the initial population; ``None`` ->
        100 x number of variables (MATLAB's ``MaxGenerations``; the stall test or the budget
        usually ends a run first).
      elite_fraction: ``survival="elitist"`` only: elites per generation
        ``ceil(elite_fraction * population)`` (MATLAB: 0.05).
      crossover_fraction: ``reproduction="split"``: fraction of the non-elite children made
        by crossover (MATLAB: 0.8), the others by mutation; ``"sequential"``: the probability
        that a parent pair crosses over (else the child copies its first parent before
        mutation; Deb: 0.9).
      tolerance: stall tolerance on the best cost, relative for |best| > 1.
      stall_generations: stall window in generations; ``None`` switches the stall test (early
        stopping) off: the run goes on to ``generations`` or the budget.
      max_evaluations: evaluation budget (``None``: unlimited); never exceeded.
      crossover: ``"sbx_de"`` (:class:`SBXDifferentialCrossover`) | ``"sbx"`` | ``"de"``
        (:class:`DifferentialCrossover`) | ``"intermediate"`` | ``"scattered"`` |
        ``"heuristic"`` | ``"blend"``, or an operator: a hashable callable ``(u, p1, p2, better_is_1, lower,
        upper) -> children`` (e.g. :class:`BlendCrossover` ``(alpha=0.3)``; see
        :meth:`operators`); an operator may say how many uniforms per pair it takes
        (``uniforms(k) -> int``, default ``k``) and how many children a pair gives
        (``children_per_pair``, default 1: ``(n, k)`` children of ``n`` pairs).
      crossover_ratio: ``None`` -> 1.0 for intermediate, 1.2 for heuristic (MATLAB defaults),
        alpha = 0.5 for blend (BLX-alpha).
      eta_crossover: SBX distribution index (larger: children nearer their parents).
      differential_weight, differential_rate: DE's F and CR (``"de"``, ``"sbx_de"``).
      differential_fraction: ``"sbx_de"``: the share of pairs whose children come from DE (the
        first generation's; with plus survival it then follows the two kinds' survival rates).
      mutation: ``"polynomial"`` | ``"adaptfeasible"`` | ``"gaussian"``, or an operator ``(u,
        parents, step, gen, generations, lower, upper) -> mutants``
        (:class:`PolynomialMutation`, :class:`AdaptFeasibleMutation`,
        :class:`GaussianMutation`; ``uniforms(k)``: uniforms per mutant, default ``k``).
      eta_mutation: polynomial mutation's distribution index.
      mutation_probability: polynomial mutation's probability per variable; ``None`` -> 1 / k.
      mutation_scale: initial mutation step (adaptfeasible) or sigma (gaussian), as a fraction
        of each variable's range.
      mutation_shrink: gaussian only: sigma shrinks as ``1 - shrink * gen / generations``.
      adapt_expand, adapt_contract: adaptfeasible step multipliers after a generation that
        improved / did not improve the best.
      min_step: smallest adaptfeasible step (fraction of the range).
      selection: ``"tournament"`` | ``"stochastic_uniform"`` (rank scaling, MATLAB default), or
        an operator with ``draws(n_parents) -> int`` and ``(u, p, n_parents) -> indices``
        (:class:`TournamentSelection`, :class:`StochasticUniformSelection`).
      tournament_size: tournament size when ``selection="tournament"``.
      reproduction: ``"sequential"`` (every child: crossover with probability
        ``crossover_fraction``, then mutation) | ``"split"`` (MATLAB: a child comes from
        crossover or from mutation).
      survival: ``"plus"`` (the best ``population`` of parents and children, exact duplicates
        last; ``population`` children a generation) | ``"elitist"`` (MATLAB: the elites and
        ``population - elites`` children).
      constraint_tolerance: a design is feasible when its total violation is at most this
        (the result states it: ``extra["constraint_tolerance"]``).
      dtype: ``"float32"`` | ``"float64"`` | ``None`` (JAX's default float: float32 unless
        ``jax_enable_x64`` is on); the run's arithmetic, recorded in ``extra["dtype"]``.
      keep_population: also record every generation's population in the history
        (``(generations + 1, population, k)``; memory grows with it).
    """

    population: int | None = 100
    generations: int | None = None
    elite_fraction: float = 0.05
    crossover_fraction: float = 0.9
    tolerance: float = 1e-6
    stall_generations: int | None = 50
    max_evaluations: int | None = None
    crossover: str | Callable = "sbx_de"
    crossover_ratio: float | None = None
    eta_crossover: float = 15.0
    differential_weight: float = 0.5
    differential_rate: float = 0.7
    differential_fraction: float = 0.5
    mutation: str | Callable = "polynomial"
    eta_mutation: float = 20.0
    mutation_probability: float | None = None
    mutation_scale: float = 0.25
    mutation_shrink: float = 1.0
    adapt_expand: float = 1.5
    adapt_contract: float = 0.8
    min_step: float = 1e-9
    selection: str | Any = "tournament"
    tournament_size: int = 2
    reproduction: str = "sequential"
    survival: str = "plus"
    constraint_tolerance: float = 0.0
    dtype: str | None = None
    keep_population: bool = False

    @classmethod
    def thesis(cls, **overrides) -> "GASettings":
        """The source's settings (SPEC §2.3, MATLAB ``ga``): population 15 x variables, 50
        generations, elitism 5 %, 80 % crossover children (intermediate) and 20 % mutants
        (adaptfeasible), rank scaling with stochastic-uniform selection, stall after 2
        generations within 1e-6, feasible within a total violation of 1e-6; ``overrides``
        replace any of them."""
        base = dict(population=None, generations=50, elite_fraction=0.05, crossover_fraction=0.8,
                    tolerance=1e-6, stall_generations=2, crossover="intermediate",
                    mutation="adaptfeasible", selection="stochastic_uniform",
                    reproduction="split", survival="elitist", constraint_tolerance=1e-6)
        return cls(**{**base, **overrides})

    def __post_init__(self):
        def need(cond, msg):
            if not cond:
                raise ValueError(f"GASettings: {msg}")

        need(self.population is None or int(self.population) >= 2,
             f"population must be >= 2, got {self.population}")
        need(self.generations is None or int(self.generations) >= 0,
             f"generations must be >= 0 or None, got {self.generations}")
        need(0.0 <= self.elite_fraction < 1.0,
             f"elite_fraction must be in [0, 1), got {self.elite_fraction}")
        need(0.0 <= self.crossover_fraction <= 1.0,
             f"crossover_fraction must be in [0, 1], got {self.crossover_fraction}")
        need(self.tolerance >= 0.0, f"tolerance must be >= 0, got {self.tolerance}")
        need(self.stall_generations is None or int(self.stall_generations) >= 1,
             f"stall_generations must be >= 1 or None (no stall test), got "
             f"{self.stall_generations}")
        need(self.max_evaluations is None or int(self.max_evaluations) >= 1,
             f"max_evaluations must be a positive int or None, got {self.max_evaluations}")
        def named_or(value, names, what, ok):
            if isinstance(value, str):
                need(value in names, f"{what} must be one of {names} or an operator, got {value!r}")
            else:
                need(ok(value), f"{what} must be one of {names} or an operator (see "
                     f"diffcell.optim.ga), got {value!r}")
                try:
                    hash(value)
                except TypeError:
                    need(False, f"{what} operator must be hashable (a frozen dataclass or a "
                         f"function), got {value!r}")

        named_or(self.crossover, _CROSSOVERS, "crossover", callable)
        named_or(self.mutation, _MUTATIONS, "mutation", callable)
        named_or(self.selection, _SELECTIONS, "selection",
                 lambda v: callable(v) and callable(getattr(v, "draws", None)))
        need(self.mutation_scale > 0.0, f"mutation_scale must be > 0, got {self.mutation_scale}")
        need(self.adapt_expand >= 1.0 and 0.0 < self.adapt_contract <= 1.0,
             "need adapt_expand >= 1 and 0 < adapt_contract <= 1")
        need(int(self.tournament_size) >= 1,
             f"tournament_size must be >= 1, got {self.tournament_size}")
        need(self.constraint_tolerance >= 0.0, "constraint_tolerance must be >= 0")
        need(self.reproduction in _REPRODUCTIONS,
             f"reproduction must be one of {_REPRODUCTIONS}, got {self.reproduction!r}")
        need(self.survival in _SURVIVALS,
             f"survival must be one of {_SURVIVALS}, got {self.survival!r}")
        need(self.eta_crossover > 0 and self.eta_mutation > 0,
             "eta_crossover and eta_mutation must be > 0")
        need(self.differential_weight > 0 and 0.0 <= self.differential_rate <= 1.0
             and 0.0 <= self.differential_fraction <= 1.0,
             "need differential_weight > 0 and differential_rate, differential_fraction in [0, 1]")
        need(self.mutation_probability is None or 0.0 <= self.mutation_probability <= 1.0,
             f"mutation_probability must be in [0, 1] or None, got {self.mutation_probability}")
        need(self.dtype in (None, "float32", "float64"),
             f"dtype must be 'float32', 'float64' or None, got {self.dtype!r}")

    def operators(self) -> tuple:
        """``(selection, crossover, mutation)``: the operators these settings name (with their
        parameters: ``crossover_ratio``, ``eta_crossover``, ``eta_mutation``,
        ``mutation_probability``, ``mutation_scale``, ``mutation_shrink``,
        ``tournament_size``), or the ones given."""
        sel, cx, mut = self.selection, self.crossover, self.mutation
        if isinstance(sel, str):
            sel = (TournamentSelection(int(self.tournament_size)) if sel == "tournament"
                   else StochasticUniformSelection())
        if isinstance(cx, str):
            r = self.crossover_ratio
            cx = {"sbx_de": lambda: SBXDifferentialCrossover(
                      self.eta_crossover, self.differential_weight, self.differential_rate,
                      self.differential_fraction, self.survival == "plus"),
                  "sbx": lambda: SimulatedBinaryCrossover(self.eta_crossover),
                  "de": lambda: DifferentialCrossover(self.differential_weight,
                                                      self.differential_rate),
                  "intermediate": lambda: IntermediateCrossover(1.0 if r is None else r),
                  "scattered": ScatteredCrossover,
                  "heuristic": lambda: HeuristicCrossover(1.2 if r is None else r),
                  "blend": lambda: BlendCrossover(0.5 if r is None else r)}[cx]()
        if isinstance(mut, str):
            mut = {"polynomial": lambda: PolynomialMutation(self.eta_mutation,
                                                            self.mutation_probability),
                   "gaussian": lambda: GaussianMutation(self.mutation_scale, self.mutation_shrink),
                   "adaptfeasible": AdaptFeasibleMutation}[mut]()
        return sel, cx, mut

    def resolve(self, k: int) -> "GASettings":
        """Fill the ``None`` defaults for ``k`` variables: population 15 k, generations 100 k."""
        fill = {}
        if self.population is None:
            fill["population"] = max(15 * int(k), 4)
        if self.generations is None:
            fill["generations"] = 100 * int(k)
        return dataclasses.replace(self, **fill) if fill else self

    def counts(self, k: int) -> tuple[int, int, int, int]:
        """``(population, elites, crossover children, mutation-only children)`` for ``k``
        variables. With ``survival="plus"`` there are no elites (parents compete with their
        children); with ``reproduction="sequential"`` every child is a crossover child (that
        mutation then changes)."""
        p = int(self.resolve(k).population)
        n_elite = (0 if self.survival == "plus"
                   else min(int(math.ceil(self.elite_fraction * p - 1e-12)), p - 1))
        n_children = p - n_elite
        if self.reproduction == "sequential":
            return p, n_elite, n_children, 0
        n_xover = int(round(self.crossover_fraction * n_children))
        return p, n_elite, n_xover, n_children - n_xover

    def stopping(self, dtype) -> dict:
        """The stopping settings as arrays (``tolerance``, ``stall`` window, ``budget``; -1 for
        no budget, a window past ``generations`` for no stall test): the values that
        :func:`_ga_steps` reads from the loop state, so that programs compiled for
        :meth:`structural` settings serve every budget, tolerance and window."""
        stall = 2 ** 30 if self.stall_generations is None else int(self.stall_generations)
        budget = -1 if self.max_evaluations is None else int(self.max_evaluations)
        return {"tolerance": jnp.asarray(self.tolerance, dtype),
                "stall": jnp.asarray(stall, jnp.int32), "budget": jnp.asarray(budget, jnp.int32)}

    def structural(self) -> "GASettings":
        """These settings with the stopping ones (:meth:`stopping`) at their defaults: what a
        compiled program depends on."""
        return dataclasses.replace(self, tolerance=GASettings.tolerance,
                                   stall_generations=GASettings.stall_generations,
                                   max_evaluations=None)

    def max_run_evaluations(self, k: int) -> int:
        """Largest number of evaluations one run can spend."""
        p, n_elite, _, _ = self.counts(k)
        most = p + int(self.resolve(k).generations) * (p - n_elite)
        return most if self.max_evaluations is None else min(most, int(self.max_evaluations))


class GAOutput(NamedTuple):
    """Output of :func:`ga_run` (a pytree; every leaf gains a leading axis under ``vmap``).

    Attributes:
      best_x: (k,) best design (Deb's rules over every evaluated design).
      best_f: () its cost.
      history: dict of fixed-size arrays, ``generations + 1`` rows (row 0 the initial
        population, NaN after termination): ``best``, ``mean`` (mean finite cost of the
        population), ``violation`` (of the best), ``step`` (mutation step, fraction of the
        range), ``evaluations`` (cumulative, int; 0 after termination) and, with
        ``keep_population``, ``population`` (G + 1, P, k).
      evaluations: () int, cost evaluations spent.
      termination: () int, see :data:`TERMINATION_CODES`.
      best_violation: () total constraint violation of ``best_x``.
      generations: () int, generations run after the initial population.
      population: (P, k) final population, ranked best first.
      population_f: (P,) its costs.
      population_violation: (P,) its total violations.
    """

    best_x: jax.Array
    best_f: jax.Array
    history: dict
    evaluations: jax.Array
    termination: jax.Array
    best_violation: jax.Array
    generations: jax.Array
    population: jax.Array
    population_f: jax.Array
    population_violation: jax.Array


# ---------------------------------------------------------------------------------------------
# Operators (pure, batched)
# ---------------------------------------------------------------------------------------------


def reflect_into_box(x, lower, upper):
    """Reflect ``x`` (..., k) at the faces of the box until inside (a triangle wave).

    Reflection, unlike clipping, does not pile mutants up on the bounds. Zero-width variables
    (``lower == upper``, possible for dependent inner bounds) are set to the bound.
    """
    width = upper - lower
    safe = jnp.where(width > 0, width, 1.0)
    y = jnp.mod(x - lower, 2.0 * safe)
    y = jnp.where(y > safe, 2.0 * safe - y, y)
    return jnp.where(width > 0, jnp.clip(lower + y, lower, upper), lower)


def rank_order(f, v, constraint_tolerance: float = 0.0):
    """Indices sorting designs best first by Deb's rules; f, v (P,) -> (P,) int.

    Feasible (``v <= constraint_tolerance``) before infeasible, feasible by cost, infeasible by
    violation (ties broken by cost). NaN costs/violations count as +inf.
    """
    f = sanitize_cost(f)
    v = jnp.where(jnp.isnan(v), jnp.inf, v)
    v_key = jnp.where(v <= constraint_tolerance, 0.0, v)
    return jnp.lexsort((f, v_key))


def _better(f_a, v_a, f_b, v_b, tol):
    """Design a beats design b by Deb's rules (elementwise)."""
    va = jnp.where(v_a <= tol, 0.0, v_a)
    vb = jnp.where(v_b <= tol, 0.0, v_b)
    return (va < vb) | ((va == vb) & (f_a < f_b))


def _draws(key, sizes: dict, dtype) -> dict:
    """All of a generation's uniform numbers from ONE ``jax.random.uniform`` call.

    Each ``jax.random`` call adds a threefry kernel (~0.3 s of XLA compile on CPU); drawing
    everything at once keeps the compiled GA small -- it matters most for the two-stage GA,
    which nests one GA inside another.
    """
    total = sum(int(np.prod(shape)) for shape in sizes.values())
    u = jax.random.uniform(key, (max(total, 1),), dtype=dtype)
    out, i = {}, 0
    for name, shape in sizes.items():
        n = int(np.prod(shape))
        out[name] = u[i:i + n].reshape(shape)
        i += n
    return out


def _normal_from_uniform(u):
    """Standard normals from uniforms in [0, 1) by the inverse CDF (as ``jax.random.normal``)."""
    eps = jnp.finfo(u.dtype).eps
    return jnp.sqrt(2.0).astype(u.dtype) * jax.lax.erf_inv(jnp.clip(2.0 * u - 1.0, -1.0 + eps,
                                                                    1.0 - eps))


# ---------------------------------------------------------------------------------------------
# Operators: small frozen callables (hashable: part of a compiled program's key), chosen by
# name in GASettings or passed in. Each gets its uniforms from the GA (one draw per generation,
# so a run's numbers depend on its key alone) and returns designs inside the box.
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class StochasticUniformSelection:
    """MATLAB's default: rank fitness scaling (``fitscalingrank``, expectation ``~ 1/sqrt(rank)``)
    and stochastic-uniform sampling (``selectionstochunif``: one uniform offset, equally spaced
    pointers along the roulette)."""

    def draws(self, n_parents: int) -> int:
        """Uniforms one selection takes."""
        return 1

    def __call__(self, u, p: int, n_parents: int):
        """Parent indices (n_parents,) int32 into a population of ``p`` ranked best first, from
        ``u`` (:meth:`draws`,) uniforms in [0, 1)."""
        expectation = 1.0 / jnp.sqrt(jnp.arange(1, p + 1, dtype=u.dtype))
        expectation = expectation * (n_parents / jnp.sum(expectation))
        wheel = jnp.cumsum(expectation)
        pointers = u[0] + jnp.arange(n_parents, dtype=u.dtype)
        parents = jnp.sum(wheel[None, :] <= pointers[:, None], axis=1)
        return jnp.clip(parents, 0, p - 1).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class TournamentSelection:
    """Tournaments of ``size`` uniformly drawn designs; the best ranked wins."""

    size: int = 2

    def __post_init__(self):
        if int(self.size) < 1:
            raise ValueError(f"TournamentSelection: size must be >= 1, got {self.size}")

    def draws(self, n_parents: int) -> int:
        return n_parents * int(self.size)

    def __call__(self, u, p: int, n_parents: int):
        cand = jnp.minimum((u * p).astype(jnp.int32), p - 1)
        # ranked population: the smallest index is the best candidate
        return jnp.min(cand.reshape(n_parents, int(self.size)), axis=1)


@dataclasses.dataclass(frozen=True)
class IntermediateCrossover:
    """``child = p1 + u * ratio * (p2 - p1)``, u ~ U(0, 1) per gene (MATLAB's
    ``crossoverintermediate``): with ``ratio <= 1`` the child lies in the parents' box."""

    ratio: float = 1.0

    def __call__(self, u, p1, p2, better_is_1, lower, upper):
        """Children (n, k) of parent pairs ``p1``, ``p2`` (n, k); ``u`` (n, k) uniforms;
        ``better_is_1`` (n,) bool: ``p1`` ranks above ``p2``; the box ``lower``, ``upper``."""
        return reflect_into_box(p1 + u * self.ratio * (p2 - p1), lower, upper)


@dataclasses.dataclass(frozen=True)
class ScatteredCrossover:
    """Each gene from either parent with probability 1/2 (``crossoverscattered``)."""

    def __call__(self, u, p1, p2, better_is_1, lower, upper):
        return jnp.where(u < 0.5, p1, p2)


@dataclasses.dataclass(frozen=True)
class HeuristicCrossover:
    """``child = worse + ratio (better - worse)``: beyond the better parent, away from the worse
    one (``crossoverheuristic``, ratio 1.2), reflected into the box."""

    ratio: float = 1.2

    def __call__(self, u, p1, p2, better_is_1, lower, upper):
        better = jnp.where(better_is_1[:, None], p1, p2)
        worse = jnp.where(better_is_1[:, None], p2, p1)
        return reflect_into_box(worse + self.ratio * (better - worse), lower, upper)


@dataclasses.dataclass(frozen=True)
class BlendCrossover:
    """BLX-alpha: uniform in the parents' box widened by ``alpha`` on each side, reflected."""

    alpha: float = 0.5

    def __call__(self, u, p1, p2, better_is_1, lower, upper):
        child = p1 + (u * (1.0 + 2.0 * self.alpha) - self.alpha) * (p2 - p1)
        return reflect_into_box(child, lower, upper)


def _sbx_sizes(n: int, k: int) -> dict:
    return {"pair": (n, 1), "var": (n, k), "beta": (n, k), "swap": (n, k)}


def _sbx(u: dict, p1, p2, lower, upper, eta: float, probability: float):
    """Bounded SBX (Deb & Agrawal; Deb's bounded form) of pairs ``p1``, ``p2`` (n, k) from
    pre-drawn uniforms ``u`` (:func:`_sbx_sizes`): two children (n, k) each, in the box. A pair
    crosses with ``probability``, each variable of a crossing pair with probability 0.5."""
    do_pair = u["pair"] < probability
    do_var = u["var"] < 0.5
    beta_u = u["beta"]
    y1, y2 = jnp.minimum(p1, p2), jnp.maximum(p1, p2)
    dy = y2 - y1
    active = do_pair & do_var & (dy > 1e-14)
    safe_dy = jnp.where(dy > 1e-14, dy, 1.0)
    e1 = 1.0 / (eta + 1.0)

    def betaq(beta):
        alpha = 2.0 - beta ** (-(eta + 1.0))
        return jnp.where(beta_u <= 1.0 / alpha, (beta_u * alpha) ** e1,
                         (1.0 / jnp.maximum(2.0 - beta_u * alpha, 1e-300)) ** e1)

    b1 = betaq(1.0 + 2.0 * (y1 - lower) / safe_dy)
    b2 = betaq(1.0 + 2.0 * (upper - y2) / safe_dy)
    c1 = jnp.clip(0.5 * ((y1 + y2) - b1 * dy), lower, upper)
    c2 = jnp.clip(0.5 * ((y1 + y2) + b2 * dy), lower, upper)
    swap = u["swap"] < 0.5
    c1, c2 = jnp.where(swap, c2, c1), jnp.where(swap, c1, c2)
    return jnp.where(active, c1, p1), jnp.where(active, c2, p2)


def _polynomial(u_do, u, x, lower, upper, eta: float, probability: float):
    """Bounded polynomial mutation (Deb) of ``x`` (n, k) from pre-drawn uniforms (both shaped
    like x): each variable mutates with ``probability``; mutants stay in the box."""
    do = u_do < probability
    width = upper - lower
    safe = jnp.where(width > 0, width, 1.0)
    d1 = (x - lower) / safe
    d2 = (upper - x) / safe
    p = 1.0 / (eta + 1.0)
    lo_branch = (2.0 * u + (1.0 - 2.0 * u) * (1.0 - d1) ** (eta + 1.0)) ** p - 1.0
    hi_branch = 1.0 - (2.0 * (1.0 - u) + 2.0 * (u - 0.5) * (1.0 - d2) ** (eta + 1.0)) ** p
    dq = jnp.where(u < 0.5, lo_branch, hi_branch)
    return jnp.where(do, jnp.clip(x + dq * width, lower, upper), x)


def _uniforms(operator, k: int) -> int:
    """Uniforms per pair (crossover) or mutant an operator takes (its ``uniforms(k)``, else
    ``k``)."""
    count = getattr(operator, "uniforms", None)
    return int(count(k)) if callable(count) else int(k)


@dataclasses.dataclass(frozen=True)
class SimulatedBinaryCrossover:
    """Bounded simulated binary crossover (SBX, Deb & Agrawal 1995; the bounded form of Deb's
    NSGA-II code): each variable, with probability 1/2, is spread around the parents' mean by
    a polynomial distribution of index ``eta`` that stays inside the box. Two children per
    pair (``children_per_pair``), mirrored about the parents' mean as SBX makes them: the
    children of ``n`` pairs are ``(2 n, k)``, first children first. The pair probability is the
    GA's ``crossover_fraction`` (sequential reproduction), applied by the GA."""

    eta: float = 15.0
    children_per_pair = 2

    def uniforms(self, k: int) -> int:
        """Uniforms per pair."""
        return 3 * int(k)

    def __call__(self, u, p1, p2, better_is_1, lower, upper):
        n, k = p1.shape
        parts = {"var": u[:, :k], "beta": u[:, k:2 * k], "swap": u[:, 2 * k:],
                 "pair": jnp.zeros((n, 1), u.dtype)}
        c1, c2 = _sbx(parts, p1, p2, lower, upper, self.eta, 1.0)
        return jnp.concatenate([c1, c2], axis=0)


def _differential(u, pop, targets, lower, upper, weight: float, rate: float, base: str):
    """DE children (Storn & Price): ``base + weight (pop[r1] - pop[r2])`` crossed binomially
    with ``pop[targets]`` (each variable from the mutant with probability ``rate``, one always),
    reflected into the box; ``u`` (n, 3 + k) uniforms: r1, r2, the forced variable, the mask."""
    P, k = pop.shape
    r1 = jnp.minimum((u[:, 0] * P).astype(jnp.int32), P - 1)
    r2 = jnp.minimum((u[:, 1] * P).astype(jnp.int32), P - 1)
    forced = jnp.minimum((u[:, 2] * k).astype(jnp.int32), k - 1)
    start = pop[0][None, :] if base == "best" else pop[targets]
    mutant = start + weight * (pop[r1] - pop[r2])
    take = (u[:, 3:] < rate) | (jnp.arange(k)[None, :] == forced[:, None])
    return reflect_into_box(jnp.where(take, mutant, pop[targets]), lower, upper)


@dataclasses.dataclass(frozen=True)
class DifferentialCrossover:
    """Differential evolution's variation as a GA crossover (DE/best/1/bin with
    ``base="best"``, DE/target/1/bin with ``"target"``): the child of a selected parent (the
    target) takes each variable, with probability ``rate`` (one variable always), from
    ``base + weight (x_r1 - x_r2)``, ``x_r1``, ``x_r2`` random members of the ranked
    population, reflected into the box. A *population operator*: it is called as
    ``(u, population, first, second, lower, upper)`` with the parents' indices into the ranked
    population (``population_operator``); one child per pair, the first parent its target."""

    weight: float = 0.5
    rate: float = 0.7
    base: str = "best"
    children_per_pair = 1
    population_operator = True

    def __post_init__(self):
        if self.base not in ("best", "target"):
            raise ValueError(f"DifferentialCrossover: base must be 'best' or 'target', got "
                             f"{self.base!r}")

    def uniforms(self, k: int) -> int:
        return 3 + int(k)

    def __call__(self, u, pop, first, second, lower, upper):
        return _differential(u, pop, first, lower, upper, self.weight, self.rate, self.base)


@dataclasses.dataclass(frozen=True)
class SBXDifferentialCrossover:
    """The defaults' crossover: of each generation's pairs, the fraction ``differential``
    makes two DE/best/1/bin children (:class:`DifferentialCrossover`, each parent a target),
    the others two SBX children (:class:`SimulatedBinaryCrossover`). With ``adaptive`` (and
    plus survival) the GA moves the share towards the kind whose children survive more
    often (per child made, within [0.1, 0.9]; ``differential`` is the first generation's
    share): adaptive operator selection. The two kinds of children compete: SBX and polynomial mutation search coordinate-wise (what
    separable multimodal functions want), DE's differences follow the population's shape
    (valleys, constraint boundaries) and refine the best design (bench/pymoo_suite.py)."""

    eta: float = 15.0
    weight: float = 0.5
    rate: float = 0.7
    differential: float = 0.5
    adaptive: bool = True
    children_per_pair = 2
    population_operator = True

    def __post_init__(self):
        if not 0.0 <= self.differential <= 1.0:
            raise ValueError(f"SBXDifferentialCrossover: differential must be in [0, 1], got "
                             f"{self.differential}")

    def uniforms(self, k: int) -> int:
        return 3 * int(k) + 2 * (3 + int(k))

    def __call__(self, u, pop, first, second, lower, upper):
        return self.shared(u, pop, first, second, lower, upper, self.differential)[0]

    def shared(self, u, pop, first, second, lower, upper, share):
        """``(children (2 n, k), from_de (2 n,) bool)`` with the share ``share`` () of pairs
        (a traced value: the GA adapts it when ``adaptive``) made by DE."""
        n, = first.shape
        k = pop.shape[1]
        parts = {"var": u[:, :k], "beta": u[:, k:2 * k], "swap": u[:, 2 * k:3 * k],
                 "pair": jnp.zeros((n, 1), u.dtype)}
        c1, c2 = _sbx(parts, pop[first], pop[second], lower, upper, self.eta, 1.0)
        de = u[:, 3 * k:]
        d1 = _differential(de[:, :3 + k], pop, first, lower, upper, self.weight, self.rate, "best")
        d2 = _differential(de[:, 3 + k:], pop, second, lower, upper, self.weight, self.rate,
                           "best")
        use_de = (jnp.arange(n) >= n - jnp.round(share * n))[:, None]
        children = jnp.concatenate([jnp.where(use_de, d1, c1), jnp.where(use_de, d2, c2)], axis=0)
        return children, jnp.concatenate([use_de[:, 0], use_de[:, 0]])


@dataclasses.dataclass(frozen=True)
class PolynomialMutation:
    """Bounded polynomial mutation (Deb): each variable mutates with ``probability`` (``None``
    -> 1 / k) by a polynomial distribution of index ``eta`` that stays inside the box."""

    eta: float = 20.0
    probability: float | None = None

    def uniforms(self, k: int) -> int:
        return 2 * int(k)

    def __call__(self, u, parents, step, gen, generations: int, lower, upper):
        k = parents.shape[-1]
        prob = 1.0 / k if self.probability is None else self.probability
        return _polynomial(u[:, :k], u[:, k:], parents, lower, upper, self.eta, prob)


@dataclasses.dataclass(frozen=True)
class AdaptFeasibleMutation:
    """MATLAB's ``mutationadaptfeasible``: a Gaussian direction whose components pointing out of
    the box are flipped, shortened so that the mutant lands inside; its length is the GA's
    adaptive ``step`` (a fraction of the box width, :attr:`GASettings.mutation_scale` at first,
    times ``adapt_expand`` / ``adapt_contract`` after each generation)."""

    def __call__(self, u, parents, step, gen, generations: int, lower, upper):
        """Mutants (n, k) of ``parents`` (n, k) from uniforms ``u`` (n, k); ``step`` () the
        adaptive step, ``gen`` () the generation, ``generations`` the run's limit."""
        width = upper - lower
        delta = step * width * _normal_from_uniform(u)
        trial = parents + delta
        delta = jnp.where((trial > upper) | (trial < lower), -delta, delta)
        room = jnp.where(delta > 0, upper - parents, lower - parents)
        safe = jnp.where(delta != 0, delta, 1.0)
        t = jnp.where(delta != 0, room / safe, jnp.inf)
        t = jnp.clip(jnp.min(t, axis=-1, keepdims=True), 0.0, 1.0)
        return jnp.clip(parents + t * delta, lower, upper)


@dataclasses.dataclass(frozen=True)
class GaussianMutation:
    """MATLAB's ``mutationgaussian``: ``sigma = scale (1 - shrink gen / generations)`` of the box
    width, the mutant reflected into the box."""

    scale: float = 0.25
    shrink: float = 1.0

    def __call__(self, u, parents, step, gen, generations: int, lower, upper):
        frac = 1.0 - self.shrink * gen / max(int(generations), 1)
        sigma = self.scale * jnp.maximum(frac, 0.0) * (upper - lower)
        return reflect_into_box(parents + sigma * _normal_from_uniform(u), lower, upper)


def _selection_sizes(n_parents: int, settings: GASettings) -> dict:
    return {"select": (settings.operators()[0].draws(n_parents),), "shuffle": (n_parents,)}


def _select_parents(u_select, u_shuffle, p: int, n_parents: int, settings: GASettings):
    """Parent indices (n_parents,) into a population of ``p`` ranked best first, shuffled by
    ``u_shuffle`` (n_parents,) so that pairing is not correlated with rank (as MATLAB does)."""
    parents = settings.operators()[0](u_select, p, n_parents)
    return parents[jnp.argsort(u_shuffle)]


# ---------------------------------------------------------------------------------------------
# The compiled loop
# ---------------------------------------------------------------------------------------------


_UNKNOWN = object()


class _Core(NamedTuple):
    out: GAOutput
    best_aux: Any


def _plain_evaluate(cost, constraints, cost_and_constraints=None):
    """``evaluate(x, key) -> (f, v, aux, counts)`` for a batched cost and constraints, or for
    one function giving both (``x -> (f (B,), g (B, m))``, one model evaluation per batch)."""

    def evaluate(x, key):
        del key
        if cost_and_constraints is not None:
            f, g = cost_and_constraints(x)
            f = sanitize_cost(f)
            return f, total_violation(g).astype(f.dtype), None, jnp.ones(x.shape[:1], jnp.int32)
        f = sanitize_cost(cost(x))
        if constraints is None:
            v = jnp.zeros_like(f)
        else:
            v = total_violation(constraints(x)).astype(f.dtype)
        return f, v, None, jnp.ones(x.shape[:1], jnp.int32)

    evaluate.aux_shape = None  # known: no aux (spares _ga_core a trace of the model)
    return evaluate


class _GASteps(NamedTuple):
    """One GA run cut at its evaluation (:func:`_ga_steps`): ``init`` the loop state,
    ``propose(s) -> (s, kids (B, k), key)`` the designs to evaluate next, ``absorb(s, kids, f,
    v, aux, counts) -> s`` their costs taken in (ranking, history, termination), ``finish(s)
    -> _Core``. :func:`_ga_core` runs them in a ``lax.while_loop``; the strategy (:class:`diffcell.optim.GA`)
    calls them as compiled programs from the host, the evaluation between them."""
    init: dict
    propose: Callable
    absorb: Callable
    finish: Callable


def _ga_core(evaluate, lower, upper, key, x0, settings: GASettings, batch_cost: int | None = None):
    """The GA loop over a generic ``evaluate(x (B, k), key) -> (f, v, aux, counts)``.

    ``aux`` is a pytree with leading axis B carried along with each design (the two-stage GA
    stores the inner solution there); ``counts`` (B,) the cost evaluations each row spent;
    ``batch_cost`` the most one generation's batch can spend (for the budget test).

    The program calls ``evaluate`` at ONE site, inside the loop: the first
    ``ceil(population / children)`` iterations evaluate the initial population in chunks of
    the children's batch size (rows of the last chunk past the population are padding, not
    counted), the following ones are generations. A separate evaluation of the initial
    population before the loop would compile the cost -- or, for the two-stage GA, a whole
    inner GA -- twice.
    """
    steps = _ga_steps(evaluate, lower, upper, key, x0, settings, batch_cost)

    def body(s):
        s, kids, k_eval = steps.propose(s)
        return steps.absorb(s, kids, *evaluate(kids, k_eval))

    return steps.finish(jax.lax.while_loop(lambda s: s["term"] == _RUNNING, body, steps.init))


def _ga_steps(evaluate, lower, upper, key, x0, settings: GASettings,
              batch_cost: int | None = None, stopping: dict | None = None) -> _GASteps:
    """The pieces of :func:`_ga_core` (see :class:`_GASteps`); ``evaluate`` only gives the
    shapes of its ``aux`` output (``evaluate.aux_shape``, else traced). The stopping settings
    live in the loop state (``init["stop"]``: ``stopping``, default ``settings.stopping``), so
    that they can be traced values (:class:`diffcell.optim.GA`)."""
    lower = jnp.asarray(lower)
    upper = jnp.asarray(upper)
    dtype = jnp.result_type(lower.dtype, upper.dtype, float)
    lower, upper = lower.astype(dtype), upper.astype(dtype)
    k = lower.shape[-1]
    settings = settings.resolve(k)
    p, n_elite, n_xover, n_mut = settings.counts(k)
    n_children = p - n_elite
    n_chunks = -(-p // n_children)
    G = int(settings.generations)
    tol_c = settings.constraint_tolerance
    batch_cost = n_children if batch_cost is None else int(batch_cost)
    budget = None if settings.max_evaluations is None else int(settings.max_evaluations)
    if budget is not None and budget < p:
        raise ValueError(f"max_evaluations={budget} is smaller than the initial population "
                         f"({p} evaluations)")

    # -- initial population: x0 rows first, the rest uniform in the box
    key, k_init = jax.random.split(key)
    pop0 = lower + (upper - lower) * jax.random.uniform(k_init, (p, k), dtype=dtype)
    if x0 is not None:
        x0 = jnp.atleast_2d(jnp.asarray(x0, dtype=dtype))
        if x0.shape[-1] != k or x0.ndim != 2:
            raise ValueError(f"x0 must be (k,) or (n, k) with k = {k}, got {x0.shape}")
        n0 = min(x0.shape[0], p)
        pop0 = pop0.at[:n0].set(jnp.clip(x0[:n0], lower, upper))
    padded0 = jnp.concatenate([pop0, jnp.broadcast_to(pop0[:1], (n_chunks * n_children - p, k))])
    real0 = jnp.arange(n_chunks * n_children) < p

    # shapes of evaluate's aux output, to allocate the carried buffers: given by the evaluate
    # function when known (``evaluate.aux_shape``, leading axis any length), else traced -- a
    # whole extra trace of the model (or, for the two-stage GA, of the inner GA)
    aux_shape = getattr(evaluate, "aux_shape", _UNKNOWN)
    if aux_shape is _UNKNOWN:
        aux_shape = jax.eval_shape(evaluate, jax.ShapeDtypeStruct((n_children, k), dtype), key)[2]

    def zeros_like_rows(rows):
        return jax.tree_util.tree_map(
            lambda a: jnp.zeros((rows, *a.shape[1:]), a.dtype), aux_shape)

    def nan_hist(*shape):
        return jnp.full((G + 1, *shape), jnp.nan, dtype=dtype)

    hist = {
        "best": nan_hist(),
        "mean": nan_hist(),
        "violation": nan_hist(),
        "step": nan_hist(),
        "evaluations": jnp.zeros((G + 1,), dtype=jnp.int32),
    }
    if settings.keep_population:
        hist["population"] = nan_hist(p, k)

    def record(hist, i, pop, f, best_f, best_v, step, n_evals):
        finite = jnp.isfinite(f)
        mean = jnp.sum(jnp.where(finite, f, 0.0)) / jnp.maximum(jnp.sum(finite), 1)
        hist = dict(hist)
        hist["best"] = hist["best"].at[i].set(best_f)
        hist["mean"] = hist["mean"].at[i].set(jnp.where(jnp.any(finite), mean, jnp.nan))
        hist["violation"] = hist["violation"].at[i].set(best_v)
        hist["step"] = hist["step"].at[i].set(step)
        hist["evaluations"] = hist["evaluations"].at[i].set(n_evals)
        if "population" in hist:
            hist["population"] = hist["population"].at[i].set(pop)
        return hist

    def termination(stop, gen, hist, n_evals):
        """Code after ``gen`` generations (0: keep going); ``stop`` the stopping settings."""
        best, viol = hist["best"], hist["violation"]
        S, tol = stop["stall"], stop["tolerance"]
        past = jnp.maximum(gen - S, 0)
        fb, fp = best[gen], best[past]
        vb, vp = viol[gen], viol[past]
        feas_b, feas_p = vb <= tol_c, vp <= tol_c
        df = jnp.abs(fp - fb) <= tol * jnp.maximum(1.0, jnp.abs(fb))
        dv = jnp.abs(vp - vb) <= tol * jnp.maximum(1.0, jnp.abs(vb))
        # inf - inf is NaN: an all-failed population has not stalled, it keeps searching
        stalled = (gen >= S) & jnp.where(feas_b & feas_p, df, (~feas_b) & (~feas_p) & dv)
        code = jnp.where(stalled, _STALL, _RUNNING)
        code = jnp.where((code == _RUNNING) & (gen >= G), _MAX_GEN, code)
        budget = stop["budget"]  # -1: none
        over = (budget >= 0) & (n_evals + batch_cost > budget)
        code = jnp.where((code == _RUNNING) & over, _MAX_EVAL, code)
        return code.astype(jnp.int32)

    plus = settings.survival == "plus"

    def ordering(f, v, x, dedupe):
        order = rank_order(f, v, tol_c)
        if dedupe:
            # exact copies of the design ranked just above go last (pymoo's and Deb's
            # duplicate elimination): copies would crowd the population out
            xs = x[order]
            dup = jnp.concatenate([jnp.zeros((1,), bool), jnp.all(xs[1:] == xs[:-1], axis=1)])
            order = order[jnp.argsort(dup, stable=True)]
        return order

    def rank_all(x, f, v, aux, dedupe=False, order=None):
        order = ordering(f, v, x, dedupe) if order is None else order
        return x[order], f[order], v[order], jax.tree_util.tree_map(lambda a: a[order], aux)

    _, crossover, mutation = settings.operators()
    # adaptive operator selection (SBXDifferentialCrossover): the share of DE pairs follows
    # the survival rates of the two kinds of children
    adaptive = plus and n_xover > 0 and bool(getattr(crossover, "adaptive", False))
    step0 = jnp.asarray(settings.mutation_scale, dtype=dtype)
    zero_f = jnp.zeros((p,), dtype)
    init = dict(
        it=jnp.asarray(0, dtype=jnp.int32),   # loop iteration (chunks, then generations)
        gen=jnp.asarray(0, dtype=jnp.int32),  # generations done after the initial population
        key=key,
        pop=pop0, f=zero_f, v=zero_f, aux=zeros_like_rows(p),
        buf_f=jnp.zeros((n_chunks * n_children,), dtype),
        buf_v=jnp.zeros((n_chunks * n_children,), dtype),
        buf_aux=zeros_like_rows(n_chunks * n_children),
        best_x=pop0[0], best_f=jnp.asarray(jnp.inf, dtype), best_v=jnp.asarray(jnp.inf, dtype),
        best_aux=jax.tree_util.tree_map(lambda a: a[0], zeros_like_rows(1)),
        step=step0,
        share=jnp.asarray(float(getattr(crossover, "differential", 0.0)), dtype),
        origin=jnp.zeros((n_children,), bool),
        n_evals=jnp.asarray(0, dtype=jnp.int32),
        hist=hist,
        term=jnp.asarray(_RUNNING, dtype=jnp.int32),
        stop=settings.stopping(dtype) if stopping is None else stopping,
    )

    sequential = settings.reproduction == "sequential"
    n_mutated = n_children if sequential else n_mut  # children that mutation makes or changes
    per_pair = int(getattr(crossover, "children_per_pair", 1))
    n_pairs = -(-n_xover // per_pair)
    n_parents = 2 * n_pairs + n_mut
    u_sizes = {**_selection_sizes(n_parents, settings),
               "cross": (n_pairs, _uniforms(crossover, k)),
               "mutate": (n_mutated, _uniforms(mutation, k)),
               "pair": (n_pairs, 1)}

    def make_children(s, u):
        pop = s["pop"]  # ranked best first
        parents = _select_parents(u["select"], u["shuffle"], p, n_parents, settings)
        p1, p2 = parents[:n_pairs], parents[n_pairs:2 * n_pairs]
        G_static = int(settings.generations)
        children = []
        origin = jnp.zeros((n_children,), bool)  # children made by DE (adaptive only)
        if n_xover > 0:
            if adaptive:
                kids, origin = crossover.shared(u["cross"], pop, p1, p2, lower, upper, s["share"])
                origin = origin[:n_xover]
            elif getattr(crossover, "population_operator", False):
                kids = crossover(u["cross"], pop, p1, p2, lower, upper)
            else:
                kids = crossover(u["cross"], pop[p1], pop[p2], p1 < p2, lower, upper)
            if sequential:  # a pair crosses with probability crossover_fraction
                crossed = jnp.tile(u["pair"] < settings.crossover_fraction, (per_pair, 1))
                kids = jnp.where(crossed, kids, jnp.concatenate([pop[p1], pop[p2]])[:len(kids)])
            children.append(kids[:n_xover])
        if sequential:
            kids = mutation(u["mutate"], children[0], s["step"], s["gen"], G_static, lower, upper)
            return jnp.clip(kids, lower, upper), origin
        if n_mut > 0:
            children.append(mutation(u["mutate"], pop[parents[2 * n_pairs:]], s["step"],
                                     s["gen"], G_static, lower, upper))
        return jnp.clip(jnp.concatenate(children, axis=0), lower, upper), origin

    def absorb_initial(s, fk, vk, auxk, n_evals):
        """Store one chunk of the initial population; rank it after the last chunk."""
        start = s["it"] * n_children
        put = lambda buf, new: jax.lax.dynamic_update_slice_in_dim(buf, new, start, 0)  # noqa
        buf_f, buf_v = put(s["buf_f"], fk), put(s["buf_v"], vk)
        buf_aux = jax.tree_util.tree_map(put, s["buf_aux"], auxk)
        pop, f, v, aux = rank_all(pop0, buf_f[:p], buf_v[:p],
                                  jax.tree_util.tree_map(lambda a: a[:p], buf_aux))
        last = s["it"] == n_chunks - 1
        hist = record(s["hist"], 0, pop, f, f[0], v[0], step0, n_evals)
        keep = lambda new, old: jax.tree_util.tree_map(  # noqa: E731
            lambda a, b: jnp.where(last, a, b), new, old)
        out = dict(s, buf_f=buf_f, buf_v=buf_v, buf_aux=buf_aux, n_evals=n_evals)
        done = dict(pop=pop, f=f, v=v, aux=aux, best_x=pop[0], best_f=f[0], best_v=v[0],
                    best_aux=jax.tree_util.tree_map(lambda a: a[0], aux), hist=hist,
                    term=termination(s["stop"], jnp.asarray(0, jnp.int32), hist, n_evals))
        for name, value in done.items():
            out[name] = keep(value, s[name])
        return out

    def absorb_generation(s, kids, fk, vk, auxk, n_evals):
        """Elites + children -> next ranked population; best, step, history, termination."""
        f, v = s["f"], s["v"]
        n_keep = p if plus else n_elite  # parents that compete with the children
        allx = jnp.concatenate([s["pop"][:n_keep], kids], axis=0)
        allf = jnp.concatenate([f[:n_keep], fk])
        allv = jnp.concatenate([v[:n_keep], vk])
        allaux = jax.tree_util.tree_map(
            lambda a, b: jnp.concatenate([a[:n_keep], b], axis=0), s["aux"], auxk)
        order = ordering(allf, allv, allx, plus)
        allx, allf, allv, allaux = rank_all(allx, allf, allv, allaux, order=order)
        share = s["share"]
        if adaptive:
            # survivors per child made, each kind (+1/+2: no rate of 0 or 1 from few children)
            kind = jnp.concatenate([jnp.zeros((n_keep,), jnp.int32),
                                    1 + s["origin"].astype(jnp.int32)])[order[:p]]
            n_de = jnp.sum(s["origin"])
            rate_de = (jnp.sum(kind == 2) + 1.0) / (n_de + 2.0)
            rate_sbx = (jnp.sum(kind == 1) + 1.0) / (n_children - n_de + 2.0)
            target = rate_de / (rate_de + rate_sbx)
            share = jnp.clip(0.5 * share + 0.5 * target, 0.1, 0.9).astype(dtype)
        if plus:
            allx, allf, allv = allx[:p], allf[:p], allv[:p]
            allaux = jax.tree_util.tree_map(lambda a: a[:p], allaux)

        improved = _better(allf[0], allv[0], s["best_f"], s["best_v"], tol_c)
        pick = lambda new, old: jnp.where(improved, new, old)  # noqa: E731
        best_x = pick(allx[0], s["best_x"])
        best_f = pick(allf[0], s["best_f"])
        best_v = pick(allv[0], s["best_v"])
        best_aux = jax.tree_util.tree_map(lambda a, b: pick(a[0], b), allaux, s["best_aux"])
        factor = jnp.where(improved, settings.adapt_expand, settings.adapt_contract)
        step = jnp.clip(s["step"] * factor, settings.min_step, 1.0)

        gen = s["gen"] + 1
        hist = record(s["hist"], gen, allx, allf, best_f, best_v, step, n_evals)
        return dict(s, gen=gen, pop=allx, f=allf, v=allv, aux=allaux,
                    best_x=best_x, best_f=best_f, best_v=best_v, best_aux=best_aux,
                    step=step, share=share, n_evals=n_evals, hist=hist,
                    term=termination(s["stop"], gen, hist, n_evals))

    def propose(s):
        key, k_u, k_eval = jax.random.split(s["key"], 3)
        u = _draws(k_u, u_sizes, dtype)
        initial = s["it"] < n_chunks
        chunk = jnp.minimum(s["it"], n_chunks - 1) * n_children
        made, origin = make_children(s, u)
        kids = jnp.where(initial, jax.lax.dynamic_slice_in_dim(padded0, chunk, n_children, 0),
                         made)
        return dict(s, key=key, origin=origin), kids, k_eval

    def absorb(s, kids, fk, vk, auxk, counts):
        initial = s["it"] < n_chunks
        chunk = jnp.minimum(s["it"], n_chunks - 1) * n_children
        real = jnp.where(initial, jax.lax.dynamic_slice_in_dim(real0, chunk, n_children, 0),
                         True)
        n_evals = s["n_evals"] + jnp.sum(jnp.where(real, counts, 0)).astype(jnp.int32)
        s = jax.lax.cond(initial,
                         lambda s: absorb_initial(s, fk, vk, auxk, n_evals),
                         lambda s: absorb_generation(s, kids, fk, vk, auxk, n_evals), s)
        return dict(s, it=s["it"] + 1)

    def finish(s):
        out = GAOutput(
            best_x=s["best_x"], best_f=s["best_f"], history=s["hist"], evaluations=s["n_evals"],
            termination=s["term"], best_violation=s["best_v"], generations=s["gen"],
            population=s["pop"], population_f=s["f"], population_violation=s["v"],
        )
        return _Core(out=out, best_aux=s["best_aux"])

    return _GASteps(init=init, propose=propose, absorb=absorb, finish=finish)


def ga_run(cost: Callable, lower, upper, key, x0=None, settings: GASettings = GASettings(),
           constraints: Callable | None = None,
           cost_and_constraints: Callable | None = None) -> GAOutput:
    """Pure GA run: traceable, ``jit``-able and ``vmap``-able over ``key``, ``x0``, the bounds
    and any parameter the cost closes over.

    Args:
      cost: ``x (B, k) -> (B,)`` batched cost to minimise (called once per generation).
      lower, upper: (k,) bounds.
      key: PRNG key.
      x0: optional (k,) or (n, k) designs placed first in the initial population.
      settings: :class:`GASettings` (static).
      constraints: optional ``x (B, k) -> (B, m)``, feasible where ``<= 0``.
      cost_and_constraints: optional ``x (B, k) -> (f (B,), g (B, m))`` used instead of
        ``cost`` and ``constraints`` (one model evaluation per generation; see
        :meth:`Problem.evaluator`).

    Returns:
      :class:`GAOutput` (fields in the order ``best_x, best_f, history, evaluations,
      termination, ...``).
    """
    return _ga_core(_plain_evaluate(cost, constraints, cost_and_constraints), lower, upper,
                    key, x0, settings).out


class _NoAux:
    aux_shape = None  # a plain cost: no aux carried (see _plain_evaluate)


def host_loop_jit(fn: Callable) -> Callable:
    """``jax.jit`` for the host loops' and strategies' small logic programs (selection,
    ranking, history; not the evaluation), compiled at XLA's backend optimisation level 1
    instead of the default 2. Why: these programs run once a generation, milliseconds in all,
    but their compilation is most of a new problem's start on a CPU; level 1 compiles them in
    markedly less time with the same numbers bit for bit in the thesis sweep. Level 0
    is faster still but rounds differently."""
    return jax.jit(fn, compiler_options={"xla_backend_optimization_level": 1})


def _absorb_host_costs(steps: _GASteps, s, kids, f, g):
    """``steps.absorb`` of a host's costs ``f`` (B,) and constraints ``g`` (B, m): the
    operations of :func:`_plain_evaluate` (NaN costs last, total violation, one evaluation a
    row)."""
    f = sanitize_cost(f)
    v = total_violation(g).astype(f.dtype)
    return steps.absorb(s, kids, f, v, None, jnp.ones(kids.shape[:1], jnp.int32))


# ---------------------------------------------------------------------------------------------
# User-facing wrapper
# ---------------------------------------------------------------------------------------------

_COMPILED: dict = {}


def _compiled(tag, fn, static_key, args):
    """AOT-compile ``fn(*args)`` once per ``(tag, static_key, shapes)``; returns (exe, seconds)."""
    shapes = tuple((np.shape(a), str(jnp.result_type(a))) if a is not None else None
                   for a in jax.tree_util.tree_leaves(args, is_leaf=lambda a: a is None))
    cache_key = (tag, static_key, shapes, jax.config.jax_enable_x64)
    if cache_key in _COMPILED:
        return _COMPILED[cache_key], 0.0
    t0 = time.perf_counter()
    exe = jax.jit(fn).lower(*args).compile()
    dt = time.perf_counter() - t0
    if len(_COMPILED) > 64:  # keep the cache bounded; compiled programs hold device memory
        _COMPILED.pop(next(iter(_COMPILED)))
    _COMPILED[cache_key] = exe
    return exe, dt


def _run_program(tag, run, static_key, lower, upper, key, x0):
    """Compile (cached) and run ``run(lower, upper, key, x0)`` once; the shared tail of every
    user-facing wrapper. Returns ``(outputs, compile_seconds, run_seconds)``."""
    args = (jnp.asarray(lower), jnp.asarray(upper), as_key(key), None if x0 is None else jnp.asarray(x0))
    exe, t_compile = _compiled(tag, run, static_key, args)
    t1 = time.perf_counter()
    out = jax.block_until_ready(exe(*args))
    return out, t_compile, time.perf_counter() - t1


def problem_fused_cost_constraints(problem: Problem) -> Callable | None:
    """``x -> (f, g)`` from one model evaluation when the problem's ``fused`` function gives
    both cost and constraints, else ``None`` (the GA then calls them separately)."""
    if problem.fused is None or problem.constraints is None:
        return None
    if not {"cost", "constraints"} <= set(problem._fused_fields):
        return None
    return problem.evaluator("cost", "constraints")


def as_key(key):
    """A PRNG key from a key or an int seed (``None`` -> seed 0)."""
    if key is None:
        return jax.random.PRNGKey(0)
    if isinstance(key, (int, np.integer)):
        return jax.random.PRNGKey(int(key))
    return key


def _settings_from(settings: GASettings | dict | None, base: Callable = GASettings,
                   **overrides) -> GASettings:
    """``settings`` as :class:`GASettings`: ``None`` -> ``base()``, a dict -> ``base(**dict)``
    (``base``: ``GASettings`` for the general-purpose defaults, ``GASettings.thesis``)."""
    if settings is None:
        settings = base()
    elif isinstance(settings, dict):
        settings = base(**settings)
    return dataclasses.replace(settings, **overrides) if overrides else settings


def _history_numpy(hist: dict, n_rows: int) -> dict:
    out = {}
    for name, arr in hist.items():
        out[name] = np.asarray(arr)[:n_rows]
    return out


def ga(problem: Problem, key=None, settings: GASettings | dict | None = None, *, x0=None,
       **overrides) -> Result:
    """Minimise ``problem.cost`` with the GA of this module (general-purpose defaults;
    ``settings=GASettings.thesis()`` for the source's MATLAB ``ga`` settings): the
    :class:`~diffcell.optim.GA` strategy run to its end by :func:`diffcell.optim.run`, ONE
    compiled program per structural settings, problem functions and shapes (a changed budget,
    stall window or tolerance, or a new :class:`Problem` of the same functions, reuses it).

    Args:
      problem: the :class:`Problem` (constraints handled feasibility-first).
      key: PRNG key or int seed (default 0); the run is deterministic for a given key.
      settings: a :class:`GASettings` (or dict of its fields); default ``GASettings()``.
      x0: (k,) or (n, k) initial designs overriding ``problem.x0``.
      **overrides: :class:`GASettings` fields replacing those of ``settings``
        (``ga(p, generations=100, stall_generations=None)``).

    Returns:
      :class:`Result`: ``history`` rows 0..generations (row 0 the initial population);
      ``extra`` holds the final population (ranked), its costs and violations, the settings,
      ``generations``, ``compile_time_s`` and ``run_time_s``.

    Raises:
      ValueError: an unknown or invalid setting, a problem without a scalar cost, or a budget
        below the initial population.
    """
    from .strategy import GA, run

    fields = {f.name for f in dataclasses.fields(GASettings)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"ga: unknown setting(s) {unknown}; valid: {sorted(fields)}")
    settings = _settings_from(settings, **overrides)
    if problem.cost is None:
        raise ValueError(f"ga needs a scalar cost; problem {problem.name!r} has only objectives "
                         "(use nsga2)")
    return run(GA(settings), problem, key, x0=x0)


# ---------------------------------------------------------------------------------------------
# Two-stage GA (inner bounds depend on the outer variables)
# ---------------------------------------------------------------------------------------------

DEFAULT_INNER = GASettings.thesis(generations=30, stall_generations=3)


def default_inner_settings(k_inner: int) -> GASettings:
    """Inner GA defaults: :meth:`GASettings.thesis` with population max(10 ki, 10), 30
    generations, stall window 3.

    Smaller than the outer GA's (15 k, 50) because one inner run is spent per outer individual
    and generation; the window of 3 (instead of 2) makes the short inner runs less likely to
    stop on a lucky plateau.
    """
    return dataclasses.replace(DEFAULT_INNER, population=max(10 * int(k_inner), 10))


def two_stage_ga_run(
    cost: Callable,
    outer_lower,
    outer_upper,
    inner_bounds_fn: Callable,
    key,
    outer_settings: GASettings,
    inner_settings: GASettings,
    outer_x0=None,
    constraints: Callable | None = None,
    cost_and_constraints: Callable | None = None,
    inner_map: str = "vmap",
):
    """Pure two-stage GA: an outer GA whose individuals are scored by an inner GA.

    Args:
      cost: ``(outer (B, ko), inner (B, ki)) -> (B,)`` batched cost.
      outer_lower, outer_upper: (ko,) outer bounds.
      inner_bounds_fn: ``outer (B, ko) -> (lower (B, ki), upper (B, ki))`` inner bounds of each
        outer design (``lower <= upper``).
      key: PRNG key.
      outer_settings, inner_settings: :class:`GASettings` (static; populations resolved).
      outer_x0: optional (ko,) or (n, ko) outer designs for the initial outer population.
      constraints: optional ``(outer (B, ko), inner (B, ki)) -> (B, m)`` (``<= 0`` feasible),
        handled by the inner GA; the outer GA ranks by the inner best's cost and violation.
      cost_and_constraints: optional ``(outer, inner) -> (f (B,), g (B, m))`` replacing
        ``cost`` and ``constraints`` (one model evaluation per inner generation).

      inner_map: how one outer generation runs the inner GAs of its new individuals:
        ``"vmap"`` (default) side by side, one batched program: the cost sees ``(B_outer,
        P_inner)`` designs per inner generation, and the inner loops advance together (a
        finished inner GA idles, masked, until the slowest one ends); ``"map"`` one after
        another (``lax.map``), each to its own stop -- fewer evaluations computed and a
        smaller program, what a compute-bound CPU wants. The
        results are the same.

    Returns:
      ``(GAOutput of the outer GA, best inner x (ki,), inner evaluations spent on the best
      outer individual ())``; ``GAOutput.evaluations`` counts every inner cost evaluation.
    """
    if inner_map not in ("vmap", "map"):
        raise ValueError(f"inner_map must be 'vmap' or 'map', got {inner_map!r}")
    outer_lower = jnp.asarray(outer_lower)
    ko = outer_lower.shape[-1]
    outer_settings = outer_settings.resolve(ko)

    def evaluate(xo, key):
        lo, hi = inner_bounds_fn(xo)
        keys = jax.random.split(key, xo.shape[0])

        def inner(xo_i, lo_i, hi_i, key_i):
            def cost_i(xi):
                return cost(jnp.broadcast_to(xo_i, (xi.shape[0], ko)), xi)

            cons_i = None
            if constraints is not None:
                def cons_i(xi):
                    return constraints(jnp.broadcast_to(xo_i, (xi.shape[0], ko)), xi)

            both_i = None
            if cost_and_constraints is not None:
                def both_i(xi):
                    return cost_and_constraints(jnp.broadcast_to(xo_i, (xi.shape[0], ko)), xi)

            return _ga_core(_plain_evaluate(cost_i, cons_i, both_i), lo_i, hi_i, key_i, None,
                            inner_settings).out

        if inner_map == "map":
            res = jax.lax.map(lambda a: inner(*a), (xo, lo, hi, keys))
        else:
            res = jax.vmap(inner)(xo, lo, hi, keys)
        aux = {"inner_x": res.best_x, "inner_evaluations": res.evaluations}
        return res.best_f, res.best_violation, aux, res.evaluations

    # the aux shapes without tracing the inner GA (as _ga_core would)
    outer_dtype = jnp.result_type(outer_lower.dtype, jnp.asarray(outer_upper).dtype, float)
    evaluate.aux_shape, ki = _two_stage_aux_shape(inner_bounds_fn, ko, outer_dtype)
    per_inner = inner_settings.max_run_evaluations(ki)
    _, n_elite, _, _ = outer_settings.counts(ko)
    batch_cost = (outer_settings.population - n_elite) * per_inner
    core = _ga_core(evaluate, outer_lower, outer_upper, key, outer_x0, outer_settings,
                    batch_cost=batch_cost)
    return core.out, core.best_aux["inner_x"], core.best_aux["inner_evaluations"]


class _AuxOnly:
    """Stands in for an evaluate function in :func:`_ga_steps`, giving only its aux shapes."""

    def __init__(self, aux_shape):
        self.aux_shape = aux_shape


def _two_stage_aux_shape(inner_bounds_fn: Callable, ko: int, outer_dtype) -> tuple[dict, int]:
    """The outer GA's aux of the two-stage GA (the inner best design, its dtype that of the
    inner bounds promoted to a float, and the inner evaluation count) without tracing an
    inner GA; and the number of inner variables."""
    lo, hi = jax.eval_shape(inner_bounds_fn, jax.ShapeDtypeStruct((1, ko), outer_dtype))
    ki = lo.shape[-1]
    return {"inner_x": jax.ShapeDtypeStruct((1, ki), jnp.result_type(lo.dtype, hi.dtype, float)),
            "inner_evaluations": jax.ShapeDtypeStruct((1,), jnp.int32)}, ki


@functools.lru_cache(maxsize=16)
def _two_stage_host_programs(outer: GASettings, inner: GASettings, inner_bounds_fn: Callable,
                             aux_shape_key: tuple, batch_cost: int):
    """The compiled pieces of :func:`two_stage_ga_host_loop`: the outer GA's steps (as
    :func:`_host_loop_programs`, with the inner results as aux) and the inner GAs' steps,
    vmapped over the outer generation's new individuals, a finished inner GA's state kept as
    it is (``active`` mask)."""
    aux_shape = {name: jax.ShapeDtypeStruct(shape, dtype) for name, shape, dtype in aux_shape_key}

    def outer_steps(lower, upper, key, x0):
        return _ga_steps(_AuxOnly(aux_shape), lower, upper, key, x0, outer, batch_cost)

    def inner_steps(lo, hi, key):
        return _ga_steps(_NoAux, lo, hi, key, None, inner)

    def start(xo, k_eval):
        lo, hi = inner_bounds_fn(xo)
        keys = jax.random.split(k_eval, xo.shape[0])  # as two_stage_ga_run's evaluate
        return lo, hi, keys, jax.vmap(lambda *a: inner_steps(*a).init)(lo, hi, keys)

    def propose(S, lo, hi, keys):
        return jax.vmap(lambda s, *a: inner_steps(*a).propose(s)[:2])(S, lo, hi, keys)

    def absorb(S, active, kids, f, g, lo, hi, keys):
        new = jax.vmap(lambda s, kids, f, g, *a: _absorb_host_costs(inner_steps(*a), s, kids, f, g))(
            S, kids, f, g, lo, hi, keys)
        return jax.tree_util.tree_map(
            lambda a, b: jnp.where(active.reshape(active.shape + (1,) * (a.ndim - 1)), a, b), new, S)

    def finish(S, lo, hi, keys):
        out = jax.vmap(lambda s, *a: inner_steps(*a).finish(s).out)(S, lo, hi, keys)
        return out.best_f, out.best_violation, out.best_x, out.evaluations, S["term"]

    return {
        "outer_init": host_loop_jit(lambda *a: outer_steps(*a).init),
        "outer_propose": host_loop_jit(lambda s, *a: outer_steps(*a).propose(s)),
        "outer_absorb": host_loop_jit(
            lambda s, kids, f, v, aux, counts, *a: outer_steps(*a).absorb(s, kids, f, v, aux, counts)),
        "outer_finish": host_loop_jit(lambda s, *a: outer_steps(*a).finish(s)),
        "inner_start": host_loop_jit(start), "inner_propose": host_loop_jit(propose),
        "inner_absorb": host_loop_jit(absorb), "inner_finish": host_loop_jit(finish),
        "inner_term": host_loop_jit(lambda S: S["term"]),
    }


def _real_rows(it: int, p: int, n_children: int) -> np.ndarray:
    """Which rows of loop iteration ``it``'s batch of :func:`_ga_steps` are real designs: the
    initial population's last chunk is padded past ``p`` (see :func:`_ga_core`); every row of
    a generation is."""
    if it >= -(-p // n_children):
        return np.ones(n_children, bool)
    return np.arange(it * n_children, (it + 1) * n_children) < p


@dataclasses.dataclass(frozen=True)
class TwoStageState:
    """State of a :class:`TwoStageGA` run (host side: the device states of the two GAs and where
    the run stands).

    Attributes:
      outer: the outer GA's loop state. args: its ``(lower, upper, key, x0)``.
      outer_it: outer loop iterations done (the initial population's chunks, then generations).
      xo: (B, ko) the outer designs whose inner GAs run now; k_eval: their key.
      inner: ``(lo, hi, keys, S)``: those inner GAs' bounds (B, ki), keys and vmapped state.
      active: (B,) NumPy, the inner GAs still running (padding rows of the outer initial
        population never run). inner_it: their loop iterations done.
      asked: ``(rows, cols, kids)`` of the last ask (which inner GAs and children it gave).
      finished: the outer GA has stopped.
    """

    outer: dict
    args: tuple
    outer_it: int
    xo: Any
    k_eval: Any
    inner: tuple
    active: np.ndarray
    inner_it: int
    asked: tuple | None
    finished: bool


@dataclasses.dataclass(frozen=True)
class TwoStageGA:
    """The two-stage GA (the source's GD2+6 scheme) as two GAs composed, ask/tell over explicit
    state: an outer GA over the first ``n_outer`` variables whose every individual is scored by
    an inner GA over the rest, within ``inner_bounds_fn(outer)``. ``ask`` gives JOINT designs
    ``(N, k) = concat(outer, inner)``: the current children of every inner GA still running,
    each next to its outer design (no padding rows); ``tell`` takes their cost and
    constraints. An outer generation is as many asks as its slowest inner GA's generations.
    The outer GA's and the inner GAs' steps are :func:`_ga_steps`, as in
    :func:`two_stage_ga_run`: with the same costs, the same run as ``inner_map="vmap"``.

    Host-driven (the rows an ask gives depend on which inner GAs still run): drive it with a
    loop over ``ask``/``tell`` (:func:`two_stage_ga_host_loop` is one), not
    :func:`diffcell.optim.run`; :func:`two_stage_ga` with ``inner_map="vmap"`` or ``"map"``
    is the same algorithm as one compiled program.

    Attributes:
      outer, inner: the two GAs' :class:`GASettings` (``population=None``: 15 k of their own
        variables; ``inner=None``: :func:`default_inner_settings`).
      inner_bounds_fn: ``outer (B, n_outer) -> (lower, upper)``, each (B, k - n_outer), inside
        the problem's box (``minimize(..., "two_stage_ga")`` clips them to it).
      n_outer: the number of outer variables (first in ``x``).
    """

    outer: GASettings
    inner: GASettings | None
    inner_bounds_fn: Callable
    n_outer: int

    def needs(self, problem: Problem) -> tuple[str, ...]:
        if problem.cost is None:
            raise ValueError("TwoStageGA needs a scalar cost")
        return ("cost", "constraints") if problem.constraints is not None else ("cost",)

    def _setup(self, dtype):
        """(programs, (p_outer, outer children, p_inner, inner children), inner dtype)."""
        return _two_stage_setup(self, np.dtype(dtype).str)

    def _build(self, dtype):
        ko = int(self.n_outer)
        outer = self.outer.resolve(ko)
        aux_shape, ki = _two_stage_aux_shape(self.inner_bounds_fn, ko, dtype)
        inner = default_inner_settings(ki) if self.inner is None else self.inner.resolve(ki)
        p_o, e_o, _, _ = outer.counts(ko)
        p_i, e_i, _, _ = inner.counts(ki)
        progs = _two_stage_host_programs(
            outer, inner, self.inner_bounds_fn,
            tuple((k, v.shape, np.dtype(v.dtype).str) for k, v in aux_shape.items()),
            (p_o - e_o) * inner.max_run_evaluations(ki))
        return progs, (p_o, p_o - e_o, p_i, p_i - e_i), aux_shape["inner_x"].dtype

    def init(self, key, problem: Problem, x0=None) -> TwoStageState:
        """The first state: the outer GA started, its first batch's inner GAs too (``x0``:
        (k,) or (n_outer,): its first ``n_outer`` entries start the outer GA; default
        ``problem.x0``)."""
        ko = int(self.n_outer)
        if not 1 <= ko < problem.dim:
            raise ValueError(f"n_outer must be in [1, {problem.dim - 1}], got {self.n_outer}")
        self.needs(problem)
        x0 = problem.x0 if x0 is None else np.asarray(x0)
        return self.start(key, problem.lower[:ko], problem.upper[:ko],
                          None if x0 is None else np.asarray(x0)[:ko])

    def start(self, key, outer_lower, outer_upper, outer_x0=None) -> TwoStageState:
        """:meth:`init` from the outer box alone (the problem's inner box is the bounds')."""
        outer_lower, outer_upper = jnp.asarray(outer_lower), jnp.asarray(outer_upper)
        dtype = jnp.result_type(outer_lower.dtype, outer_upper.dtype, float)
        args = (outer_lower.astype(dtype), outer_upper.astype(dtype), as_key(key),
                None if outer_x0 is None else jnp.asarray(outer_x0, dtype))
        progs, _, _ = self._setup(dtype)
        state = TwoStageState(outer=progs["outer_init"](*args), args=args, outer_it=0, xo=None,
                              k_eval=None, inner=(), active=np.zeros(0, bool), inner_it=0,
                              asked=None, finished=False)
        return self._next_outer_batch(state)

    def _programs(self, state: TwoStageState):
        return self._setup(state.args[0].dtype)

    def _next_outer_batch(self, state: TwoStageState) -> TwoStageState:
        if int(state.outer["term"]) != _RUNNING:
            return dataclasses.replace(state, finished=True)
        progs, (p_o, nc_o, _, _), _ = self._programs(state)
        outer, xo, k_eval = progs["outer_propose"](state.outer, *state.args)
        return dataclasses.replace(state, outer=outer, xo=xo, k_eval=k_eval,
                                   inner=progs["inner_start"](xo, k_eval),
                                   active=_real_rows(state.outer_it, p_o, nc_o).copy(), inner_it=0)

    def ask(self, state: TwoStageState):
        """``(x (N, k) NumPy, state)``: the joint designs of the running inner GAs' next
        children."""
        if state.finished:
            raise ValueError("TwoStageGA.ask: the run is over (done(state) is True)")
        progs, (_, _, p_i, nc_i), _ = self._programs(state)
        lo, hi, keys, S = state.inner
        S, kids = progs["inner_propose"](S, lo, hi, keys)
        kids_host = np.asarray(kids)  # (B, nc_i, ki)
        rows = np.flatnonzero(state.active)
        cols = np.flatnonzero(_real_rows(state.inner_it, p_i, nc_i))
        xi = kids_host[rows][:, cols].reshape(-1, kids_host.shape[-1])
        xo = np.repeat(np.asarray(state.xo)[rows], cols.size, axis=0)
        return (np.concatenate([xo, xi], axis=1),
                dataclasses.replace(state, inner=(lo, hi, keys, S), asked=(rows, cols, kids)))

    def tell(self, state: TwoStageState, x, evaluation) -> TwoStageState:
        """The asked designs' cost (N,) and constraints (N, m) taken in: the inner GAs step;
        once none runs, the outer GA takes their results and proposes its next batch."""
        from .strategy import _check_rows

        if state.asked is None:
            raise ValueError("TwoStageGA.tell: nothing was asked")
        progs, _, inner_dtype = self._programs(state)
        f_sel = np.asarray(evaluation.cost)
        g_sel = (np.zeros((f_sel.shape[0], 0)) if evaluation.constraints is None
                 else np.asarray(evaluation.constraints))
        _check_rows("TwoStageGA.tell", np.asarray(x), cost=f_sel, constraints=g_sel)
        rows, cols, kids = state.asked
        lo, hi, keys, S = state.inner
        f = np.zeros(kids.shape[:2], inner_dtype)
        g = np.zeros(kids.shape[:2] + g_sel.shape[1:], inner_dtype)
        f[np.ix_(rows, cols)] = f_sel.reshape(rows.size, cols.size)
        g[np.ix_(rows, cols)] = g_sel.reshape(rows.size, cols.size, -1)
        S = progs["inner_absorb"](S, jnp.asarray(state.active), kids, jnp.asarray(f),
                                  jnp.asarray(g), lo, hi, keys)
        active = state.active & (np.asarray(progs["inner_term"](S)) == _RUNNING)
        state = dataclasses.replace(state, inner=(lo, hi, keys, S), active=active,
                                    inner_it=state.inner_it + 1, asked=None)
        if active.any():
            return state
        best_f, best_v, best_x, evaluations, _ = progs["inner_finish"](S, lo, hi, keys)
        outer = progs["outer_absorb"](state.outer, state.xo, best_f, best_v,
                                      {"inner_x": best_x, "inner_evaluations": evaluations},
                                      evaluations, *state.args)
        return self._next_outer_batch(
            dataclasses.replace(state, outer=outer, outer_it=state.outer_it + 1))

    def done(self, state: TwoStageState) -> bool:
        return state.finished

    def output(self, state: TwoStageState):
        """``(GAOutput of the outer GA, best inner x (ki,), its inner evaluations ())`` NumPy,
        as :func:`two_stage_ga_run` returns them."""
        progs, _, _ = self._programs(state)
        core = jax.tree_util.tree_map(np.asarray, progs["outer_finish"](state.outer, *state.args))
        return core.out, core.best_aux["inner_x"], core.best_aux["inner_evaluations"]


@functools.lru_cache(maxsize=32)
def _two_stage_setup(strategy: TwoStageGA, dtype: str):
    """:meth:`TwoStageGA._setup`, once per strategy and dtype (it traces the bounds' shapes)."""
    return strategy._build(np.dtype(dtype))


def two_stage_ga_host_loop(cost_and_constraints: Callable, outer_lower, outer_upper,
                           inner_bounds_fn: Callable, key, outer_settings: GASettings,
                           inner_settings: GASettings, outer_x0=None):
    """:func:`two_stage_ga_run` with the generations driven from the host and the cost a host
    function ``cost_and_constraints(outer (N, ko), inner (N, ki)) -> (f (N,), g (N, m))``
    NumPy (e.g. a compiled program several optimisers share): a loop over
    :class:`TwoStageGA`'s ``ask``/``tell``, the same algorithm, draws and counts as
    ``inner_map="vmap"``, so with the same costs the same run.

    Only the designs of the inner GAs still running -- and no padding rows of an initial
    population -- are evaluated, in ONE host call per inner generation: ``inner_map="map"``'s
    evaluation count in calls of up to ``(P_outer - elites) * (P_inner - elites)`` rows.
    Returns what :func:`two_stage_ga_run` returns, as NumPy arrays.

    Why: on a CPU the fused two-stage GA compiles a whole inner GA with the cost in it; this
    way nothing but the GA's own logic is compiled here."""
    from .strategy import Evaluation

    ko = jnp.asarray(outer_lower).shape[-1]
    strategy = TwoStageGA(outer_settings, inner_settings, inner_bounds_fn, ko)
    state = strategy.start(key, outer_lower, outer_upper, outer_x0)
    while not strategy.done(state):
        x, state = strategy.ask(state)
        f, g = cost_and_constraints(x[:, :ko], x[:, ko:])
        f, g = np.asarray(f), np.asarray(g)
        if f.shape != (x.shape[0],) or g.ndim != 2 or g.shape[0] != x.shape[0]:
            raise ValueError(f"two_stage_ga_host_loop: cost_and_constraints of {x.shape[0]} "
                             f"designs gave costs {f.shape} and constraints {g.shape}; expected "
                             f"({x.shape[0]},) and ({x.shape[0]}, m)")
        state = strategy.tell(state, x, Evaluation(cost=f, constraints=g))
    return strategy.output(state)


def two_stage_ga(
    outer_lower,
    outer_upper,
    inner_bounds_fn: Callable,
    cost: Callable,
    key=None,
    *,
    outer_settings: GASettings | dict | None = None,
    inner_settings: GASettings | dict | None = None,
    outer_x0=None,
    constraints: Callable | None = None,
    cost_and_constraints: Callable | None = None,
    inner_map: str | None = None,
    host_cost_and_constraints: Callable | None = None,
) -> Result:
    """Two-stage GA (the source's GD2+6 scheme): outer GA over the outer variables, an inner GA
    over the inner variables within ``inner_bounds_fn(outer)`` for each outer individual.

    Defaults: outer :meth:`GASettings.thesis` (15 ko, 50 generations, stall 2 / 1e-6; a dict
    of settings is taken on top of them); inner :func:`default_inner_settings`. An outer budget ``outer_settings.max_evaluations`` counts
    inner cost evaluations; the budget test assumes the worst case of every inner GA running to
    its generation limit. ``inner_map``: ``"vmap"``, ``"map"`` (see :func:`two_stage_ga_run`),
    ``"host_loop"`` (:func:`two_stage_ga_host_loop` with ``host_cost_and_constraints``, a host
    function ``(outer (N, ko) NumPy, inner (N, ki)) -> (f (N,), g (N, m))`` giving the
    numbers of ``cost_and_constraints``) or ``None`` (the default): ``"host_loop"`` when
    ``host_cost_and_constraints`` is given, else ``"vmap"``. ``"map"`` computes fewer
    generations and compiles a smaller program, what a compute-bound CPU wants; ``"vmap"``
    keeps a GPU busy.

    Returns:
      :class:`Result` with ``x = concat(outer, inner)`` (ko + ki,), ``evaluations`` = all inner
      cost evaluations, ``extra["outer_x"]``, ``extra["inner_x"]``, ``extra["outer_evaluations"]``
      (outer individuals scored) and the settings. ``history`` is the outer GA's.
    """
    lo, hi = as_box(outer_lower, outer_upper, what="two_stage_ga outer bounds")
    ko = lo.size
    ki = jax.eval_shape(inner_bounds_fn, jax.ShapeDtypeStruct((1, ko), jnp.asarray(lo).dtype))
    ki = ki[0].shape[-1]
    outer = _settings_from(outer_settings, GASettings.thesis).resolve(ko)
    inner = (default_inner_settings(ki) if inner_settings is None
             else _settings_from(inner_settings, GASettings.thesis).resolve(ki))
    if inner_map is None:
        inner_map = "vmap" if host_cost_and_constraints is None else "host_loop"
    if inner_map not in ("vmap", "map", "host_loop"):
        raise ValueError(f"inner_map must be None, 'vmap', 'map' or 'host_loop', got {inner_map!r}")
    if inner_map == "host_loop" and host_cost_and_constraints is None:
        raise ValueError("two_stage_ga: inner_map='host_loop' needs host_cost_and_constraints")
    t0 = time.perf_counter()
    x0 = None if outer_x0 is None else jnp.asarray(outer_x0)
    args = (jnp.asarray(lo), jnp.asarray(hi), as_key(key), x0)
    if inner_map == "host_loop":
        # compiled inside the run (a few small programs): reported as no compile time
        t_compile = 0.0
        t1 = time.perf_counter()
        out, inner_x, inner_evals = two_stage_ga_host_loop(
            host_cost_and_constraints, *args[:2], inner_bounds_fn, args[2], outer, inner, x0)
    else:
        def run(lower, upper, key, x0):
            return two_stage_ga_run(cost, lower, upper, inner_bounds_fn, key, outer, inner, x0,
                                    constraints, cost_and_constraints, inner_map)

        exe, t_compile = _compiled("two_stage_ga", run,
                                   (cost, inner_bounds_fn, constraints, cost_and_constraints,
                                    outer, inner, inner_map), args)
        t1 = time.perf_counter()
        out, inner_x, inner_evals = jax.block_until_ready(exe(*args))
    t_run = time.perf_counter() - t1
    gens = int(out.generations)
    p_outer, n_elite, _, _ = outer.counts(ko)
    x = np.concatenate([np.asarray(out.best_x), np.asarray(inner_x)])
    return Result(
        x=x, f=float(out.best_f), history=_history_numpy(out.history, gens + 1),
        evaluations=int(out.evaluations), wall_time_s=time.perf_counter() - t0,
        termination=TERMINATION_CODES[int(out.termination)], method="two_stage_ga",
        feasible=bool(out.best_violation <= inner.constraint_tolerance),
        extra={
            "outer_x": np.asarray(out.best_x),
            "inner_x": np.asarray(inner_x),
            "generations": gens,
            "outer_evaluations": p_outer + gens * (p_outer - n_elite),
            "best_violation": float(out.best_violation),
            "outer_settings": dataclasses.asdict(outer),
            "inner_settings": dataclasses.asdict(inner),
            "inner_map": inner_map,
            "compile_time_s": t_compile,
            "run_time_s": t_run,
        },
    )
