"""The optimisation problem every optimiser in :mod:`diffcell.optim` sees.

A :class:`Problem` is a pure, *batched* cost over a box, with optional nonlinear inequality
constraints and optional objectives for multi-objective methods. Optimisers know nothing else
about the model behind it (ARCHITECTURE: "optim/ knows only a Problem"): the hexapod design
problem, for instance, is ``Problem(cost=jax.vmap(design_cost_of_one), lower, upper)``.

Conventions shared by every optimiser:

* ``x`` is ``(B, k)``: ``B`` designs of ``k`` variables, batch dimension first; costs are
  ``(B,)`` and are **minimised**.
* constraints are ``g(x) <= 0`` element-wise, ``(B, m)``; the total violation of a design is
  ``sum_i max(g_i, 0)`` (:func:`total_violation`), and a design is feasible when every
  ``g_i <= constraint_tolerance``.
* a NaN cost or constraint is treated as the worst possible value (+inf), so a model that fails
  on some designs does not poison a population.
* a model that computes cost, constraints and objectives together (the hexapod evaluator does
  all three in one pass over the trajectory) gives them as ONE function, ``fused``
  ``x (B, k) -> {"cost": (B,), "constraints": (B, m), "objectives": (B, n_obj)}``; the
  population methods (GA, two-stage GA, NSGA-II) then call it once per batch
  (:meth:`Problem.evaluator`) instead of once per quantity.
* a problem may also give the same cost and constraints as a HOST function,
  ``host_cost_and_constraints``: ``x (N, k) NumPy -> (f (N,), g (N, m))`` NumPy, computed
  outside the optimiser's program (the hexapod problem: one compiled program that every family
  shares). Host-driven optimisers use it when the problem has one (:func:`host_evaluation`);
  the hexapod problems carry one where :func:`evaluation_layout` is ``"shared"`` (where
  compiling the model into each optimiser's program costs more than the host round trips:
  a CPU).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Problem", "total_violation", "sanitize_cost", "as_box", "EVALUATION_LAYOUTS",
           "evaluation_layout", "host_evaluation", "checked_choice"]

EVALUATION_LAYOUTS = ("fused", "shared")


def checked_choice(choice: str, choices: tuple, what: str) -> str:
    """``choice`` if it is one of ``choices``, else a ``ValueError`` naming ``what``."""
    if choice not in choices:
        raise ValueError(f"{what} must be one of {', '.join(choices)}, got {choice!r}")
    return choice


def evaluation_layout(layout: str = "fused") -> str:
    """Where host-driven code (the two-stage GA and the SciPy baselines,
    :func:`~diffcell.hexapod.problem.reevaluate`) gets a model's evaluation, checked:
    ``"fused"`` (the default: traced into the caller's own program, one per problem and
    shape) or ``"shared"`` (a host function outside it: :attr:`Problem.host_cost_and_constraints`;
    for the hexapod problems ONE compiled program of the ``joints`` pseudo-family for every
    family, :func:`~diffcell.hexapod.problem.shared_joints_runner`).

    Why ``shared`` exists: compiling the hexapod evaluation is most of a program's compile time
    on a CPU (docs/optim.md, "What gets compiled"), so
    a sweep that compiles it into a program per family and optimiser spends most of a cold
    run compiling. ``fused`` keeps a whole optimisation one device program, with no host round
    trip per generation (what a GPU wants). A sweep's choice is
    :attr:`diffcell.jobs.sweep_runs.SweepExecution.evaluation_layout`."""
    return checked_choice(layout, EVALUATION_LAYOUTS, "evaluation layout")


def host_evaluation(problem: "Problem") -> Callable | None:
    """The problem's :attr:`~Problem.host_cost_and_constraints`, which host-driven optimisers
    (the two-stage GA's host loop, the SciPy baselines' batched calls) use when the problem
    has one; ``None`` otherwise. Whether a problem carries one is its builder's choice
    (:func:`~diffcell.hexapod.problem.hexapod_problem`'s ``evaluation``)."""
    return problem.host_cost_and_constraints


def as_box(lower, upper, what: str = "bounds") -> tuple[np.ndarray, np.ndarray]:
    """Validate a box and return ``(lower, upper)`` as float64 ``(k,)`` NumPy arrays.

    Raises:
      ValueError: shapes differ or are not 1-D, a bound is not finite, or ``lower >= upper``
        anywhere (a fixed variable belongs outside the problem, not in a zero-width box).
    """
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    if lo.ndim == 0:
        lo = lo[None]
    if hi.ndim == 0:
        hi = hi[None]
    if lo.ndim != 1 or hi.ndim != 1:
        raise ValueError(f"{what}: lower and upper must be 1-D (k,) arrays, got shapes "
                         f"{lo.shape} and {hi.shape}")
    if lo.shape != hi.shape:
        raise ValueError(f"{what}: lower and upper have different shapes {lo.shape} and "
                         f"{hi.shape}")
    if lo.size == 0:
        raise ValueError(f"{what}: the problem has no variables (k = 0)")
    bad = ~(np.isfinite(lo) & np.isfinite(hi))
    if bad.any():
        raise ValueError(f"{what}: every bound must be finite; variables "
                         f"{np.flatnonzero(bad).tolist()} are not (the optimisers sample the "
                         "box uniformly, so they need a finite one)")
    bad = ~(lo < hi)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{what}: need lower < upper for every variable; variable {i} has "
                         f"lower={lo[i]!r}, upper={hi[i]!r}")
    return lo, hi


@functools.lru_cache(maxsize=256)
def _batched(fn: Callable) -> Callable:
    """``jax.vmap(fn)``, one object per ``fn``: problems built from the same single-design
    functions then share their batched functions, hence their compiled programs."""
    return jax.vmap(fn)


def _project(fused: Callable, field: str) -> Callable:
    """``x -> fused(x)[field]`` (one quantity of a fused evaluation)."""
    def fn(x):
        return fused(x)[field]

    fn.__name__ = f"fused_{field}"
    return fn


def total_violation(g):
    """Total constraint violation ``sum_i max(g_i, 0)``; g (B, m) -> (B,). NaN counts as +inf."""
    g = jnp.where(jnp.isnan(g), jnp.inf, g)
    return jnp.sum(jnp.maximum(g, 0.0), axis=-1)


def sanitize_cost(f):
    """Replace NaN costs by +inf so that failed evaluations rank last; (B,) -> (B,)."""
    return jnp.where(jnp.isnan(f), jnp.inf, f)


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """A batched, box-bounded minimisation problem.

    ``eq=False`` keeps identity hashing: optimisers cache compiled programs per problem.

    Attributes:
      cost: ``x (B, k) -> (B,)`` pure JAX cost to minimise (``jit``-able; differentiable if
        gradient methods are used). May be ``None`` only when ``objectives`` is given.
      lower: (k,) lower bounds (finite; stored as float64 NumPy).
      upper: (k,) upper bounds, ``upper > lower``.
      constraints: optional ``x (B, k) -> (B, m)``, feasible where all entries are ``<= 0``.
      objectives: optional ``x (B, k) -> (B, n_obj)`` for multi-objective methods (NSGA-II).
      x0: optional (k,) initial design (must lie in the box).
      names: optional variable names, one per variable.
      name: a label for reports.
      fused: optional ``x (B, k) -> dict`` with any of the keys ``"cost"``, ``"constraints"``,
        ``"objectives"``, computed together from one model evaluation. Each key it returns
        fills the matching field when that field is ``None`` (``cost = fused(x)["cost"]``), so
        methods that need one quantity alone still work; :meth:`evaluator` gives several
        from one call.
      host_cost_and_constraints: optional host function ``x (N, k) NumPy -> (f (N,), g (N,
        m))`` NumPy giving the numbers of ``cost`` and ``constraints`` (to round-off) without
        being traced into the caller's program; host-driven optimisers use it when given.
    """

    cost: Callable | None
    lower: np.ndarray
    upper: np.ndarray
    constraints: Callable | None = None
    objectives: Callable | None = None
    x0: np.ndarray | None = None
    names: tuple[str, ...] | None = None
    name: str = "problem"
    fused: Callable | None = None
    host_cost_and_constraints: Callable | None = None

    def __post_init__(self):
        object.__setattr__(self, "_evaluators", {})
        object.__setattr__(self, "_fused_fields", ())
        if self.fused is not None:
            if not callable(self.fused):
                raise ValueError(f"Problem.fused must be callable, got {type(self.fused).__name__}")
            lo = np.asarray(self.lower, dtype=np.float64)
            probe = jax.eval_shape(self.fused, jax.ShapeDtypeStruct((1, max(lo.size, 1)), jnp.result_type(float)))
            if not isinstance(probe, dict) or not set(probe) <= {"cost", "constraints", "objectives"}:
                raise ValueError("Problem.fused must return a dict with keys among 'cost', "
                                 f"'constraints', 'objectives'; got {probe!r}")
            object.__setattr__(self, "_fused_fields", tuple(probe))
            for field in probe:
                if getattr(self, field) is None:
                    object.__setattr__(self, field, _project(self.fused, field))
        if self.host_cost_and_constraints is not None and not callable(self.host_cost_and_constraints):
            raise ValueError("Problem.host_cost_and_constraints must be callable, got "
                             f"{type(self.host_cost_and_constraints).__name__}")
        if self.cost is None and self.objectives is None:
            raise ValueError("Problem needs a cost (single objective) or objectives "
                             "(multi-objective); both are None")
        for field in ("cost", "constraints", "objectives"):
            fn = getattr(self, field)
            if fn is not None and not callable(fn):
                raise ValueError(f"Problem.{field} must be callable, got {type(fn).__name__}")
        lo, hi = as_box(self.lower, self.upper, what=f"Problem {self.name!r} bounds")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        if self.x0 is not None:
            x0 = np.asarray(self.x0, dtype=np.float64)
            if x0.shape != lo.shape:
                raise ValueError(f"Problem {self.name!r}: x0 has shape {x0.shape}, expected "
                                 f"{lo.shape}")
            if not np.all(np.isfinite(x0)):
                raise ValueError(f"Problem {self.name!r}: x0 must be finite, got {x0}")
            outside = (x0 < lo) | (x0 > hi)
            if outside.any():
                raise ValueError(f"Problem {self.name!r}: x0 lies outside the bounds in "
                                 f"variables {np.flatnonzero(outside).tolist()}")
            object.__setattr__(self, "x0", x0)
        if self.names is not None:
            names = tuple(str(n) for n in self.names)
            if len(names) != lo.size:
                raise ValueError(f"Problem {self.name!r}: {len(names)} names for {lo.size} "
                                 "variables")
            object.__setattr__(self, "names", names)

    # -- construction ------------------------------------------------------------------------

    @classmethod
    def from_single(
        cls,
        cost_one: Callable | None,
        lower,
        upper,
        constraints_one: Callable | None = None,
        objectives_one: Callable | None = None,
        **kwargs,
    ) -> "Problem":
        """Build a problem from functions of ONE design, batched with ``jax.vmap``.

        Args:
          cost_one: ``x (k,) -> ()``.
          lower, upper: (k,) bounds.
          constraints_one: optional ``x (k,) -> (m,)`` (``<= 0`` feasible).
          objectives_one: optional ``x (k,) -> (n_obj,)``.
          **kwargs: the remaining :class:`Problem` fields (``x0``, ``names``, ``name``).
        """
        vm = lambda fn: None if fn is None else _batched(fn)  # noqa: E731
        return cls(cost=vm(cost_one), lower=lower, upper=upper,
                   constraints=vm(constraints_one), objectives=vm(objectives_one), **kwargs)

    # -- helpers -----------------------------------------------------------------------------

    def evaluator(self, *fields: str) -> Callable:
        """``x (B, k) -> tuple`` of the requested quantities (``"cost"``, ``"constraints"``,
        ``"objectives"``), from ONE call of :attr:`fused` when it provides all of them, else
        from the separate functions. The same function object is returned for the same fields
        (optimisers cache compiled programs by function identity).
        """
        if fields in self._evaluators:
            return self._evaluators[fields]
        for f in fields:
            if f not in ("cost", "constraints", "objectives"):
                raise ValueError(f"unknown problem quantity {f!r}")
            if getattr(self, f) is None:
                raise ValueError(f"Problem {self.name!r} has no {f}")
        fused = self.fused
        if fused is not None and set(fields) <= set(self._fused_fields):
            def fn(x):
                out = fused(x)
                return tuple(out[f] for f in fields)
        else:
            fns = tuple(getattr(self, f) for f in fields)

            def fn(x):
                return tuple(g(x) for g in fns)
        self._evaluators[fields] = fn
        return fn

    @property
    def dim(self) -> int:
        """Number of design variables ``k``."""
        return int(self.lower.size)

    @property
    def has_constraints(self) -> bool:
        return self.constraints is not None

    def evaluate(self, x):
        """Cost of a batch, NaN mapped to +inf; x (B, k) -> (B,)."""
        if self.cost is None:
            raise ValueError(f"Problem {self.name!r} has no scalar cost (objectives only)")
        return sanitize_cost(self.cost(x))

    def violation(self, x):
        """Total constraint violation of a batch; x (B, k) -> (B,) (zeros without constraints)."""
        x = jnp.asarray(x)
        if self.constraints is None:
            return jnp.zeros(x.shape[:1], dtype=jnp.result_type(x, float))
        return total_violation(self.constraints(x))

    def max_constraint(self, x):
        """Largest constraint value of a batch, ``max_i g_i``; (B, k) -> (B,) (-inf without)."""
        x = jnp.asarray(x)
        if self.constraints is None:
            return jnp.full(x.shape[:1], -jnp.inf, dtype=jnp.result_type(x, float))
        g = self.constraints(x)
        return jnp.max(jnp.where(jnp.isnan(g), jnp.inf, g), axis=-1)

    def is_feasible(self, x, tolerance: float = 1e-6):
        """Bounds and constraints satisfied (constraints within ``tolerance``); (B, k) -> (B,)."""
        x = jnp.asarray(x)
        inside = jnp.all((x >= self.lower) & (x <= self.upper), axis=-1)
        return inside & (self.max_constraint(x) <= tolerance)

    def replace(self, **changes) -> "Problem":
        """A copy with some fields replaced (validated again)."""
        return dataclasses.replace(self, **changes)

    def variable_names(self) -> Sequence[str]:
        """``names`` or ``("x0", "x1", ...)``."""
        return self.names if self.names is not None else tuple(f"x{i}" for i in range(self.dim))
