"""The hybrid polish of a global optimiser's best design (MATLAB ``ga``'s ``HybridFcn``).

MATLAB's ``ga`` can hand its best design to a local solver when it stops (``HybridFcn =
fmincon``): the GA finds the basin, the local solver its bottom. The thesis did not use it;
its GA stopped two or three generations after the best stopped moving, a few per cent above
the local optimum next to it. :func:`hybrid_polish` is that step here: SciPy's SLSQP
(:func:`~diffcell.optim.baselines.sqp`, with the problem's own gradients) started at the
result's design, within the problem's bounds and constraints, and the better of the two
designs by Deb's rules is returned (a feasible design beats an infeasible one; then the lower
cost). The polish can therefore never make a result worse, and it never leaves the box: SLSQP
keeps the bounds, and a design it ends on outside the constraints' tolerance loses against the
feasible start. SLSQP converges onto active constraints from either side; a design it ends on
inside the tolerance but outside the constraints is moved back along the segment towards the
start to the nearest point with exactly zero violation (one batched evaluation of
:data:`RESTORE_STEPS` points), so a polished design is feasible at zero violation.

    result = ga(problem, key)                       # or any Result with x, f, feasible
    polished = hybrid_polish(problem, result)       # SLSQP from result.x
    polished.extra["hybrid"]                        # what the polish did

Cost: ``max_evaluations`` value-and-gradient calls at most (SLSQP's own convergence test,
``tolerance``, usually stops it after tens), each one design with JAX's gradients or ``2 k + 1``
designs in one batched call with central differences (``gradients``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .baselines import sqp
from .problem import Problem
from .result import Result

__all__ = ["hybrid_polish", "HYBRID_METHODS"]

HYBRID_METHODS = ("sqp",)
"""Local solvers :func:`hybrid_polish` runs (MATLAB's ``fmincon`` is SLSQP's counterpart here)."""


def _better(f_a: float, feasible_a: bool, f_b: float, feasible_b: bool) -> bool:
    """Whether design a beats design b by Deb's rules (feasibility first, then cost; a NaN
    cost never wins)."""
    if feasible_a != feasible_b:
        return feasible_a
    if not np.isfinite(f_a):
        return False
    return not np.isfinite(f_b) or f_a < f_b


RESTORE_STEPS = 16
"""Points of the segment back to the start that :func:`_strictly_feasible` tries in one call."""


def _strictly_feasible(problem: Problem, local: Result, start: np.ndarray) -> tuple[Result, int]:
    """``local`` moved onto zero violation when SLSQP ended within the constraint tolerance but
    outside the constraints (it converges onto active constraints from either side): the points
    ``x + t (start - x)``, ``t = 10^-12 ... 1`` geometrically, in ONE batched evaluation, and the
    first with zero violation; if none has (the start itself infeasible), ``local`` unchanged
    but not feasible. Returns the result and the designs evaluated."""
    from .baselines import _batched_cost_constraints

    x = np.asarray(local.x, dtype=np.float64)
    t = np.concatenate([np.geomspace(1e-12, 1.0, RESTORE_STEPS - 1), [1.0]])[:RESTORE_STEPS]
    X = x[None] + t[:, None] * (start - x)[None]
    X = np.clip(X, problem.lower, problem.upper)
    f, c = _batched_cost_constraints(problem)(X)
    violation = np.sum(np.maximum(np.nan_to_num(c, nan=np.inf), 0.0), axis=-1) if c.size else np.zeros(len(X))
    ok = np.flatnonzero((violation == 0.0) & np.isfinite(f))
    extra = dict(local.extra)
    if ok.size == 0:
        extra["violation"] = float(local.extra.get("violation", np.inf))
        return dataclasses.replace(local, feasible=False, extra=extra), len(X)
    i = int(ok[0])
    extra["violation"] = 0.0
    return dataclasses.replace(local, x=X[i], f=float(f[i]), feasible=True, extra=extra), len(X)


def hybrid_polish(problem: Problem, result: Result, *, method: str = "sqp",
                  max_evaluations: int = 200, tolerance: float = 1e-9,
                  constraint_tolerance: float = 1e-6, local_solves: str = "sequential",
                  gradients: str = "autodiff") -> Result:
    """Polish ``result`` (any optimiser's) with a local solve from its design.

    Args:
      problem: the problem ``result`` solved (a scalar cost; its gradients are autodiff's).
      result: the global optimiser's :class:`Result` (``x`` (k,), ``f``, ``feasible``).
      method: the local solver, :data:`HYBRID_METHODS` (``"sqp"``: SciPy SLSQP).
      max_evaluations: the local solve's budget of SLSQP's cost-and-gradient calls.
      tolerance: SLSQP's ``ftol``: the polish stops when an iteration changes the cost by less.
      constraint_tolerance: a design is feasible at a total violation ``sum max(g, 0)`` at most
        this (the GA's own default).
      local_solves: where SLSQP's evaluations run, :func:`~diffcell.optim.baselines.local_solves_mode`.
      gradients: :data:`~diffcell.optim.baselines.GRADIENTS`: JAX's (``"autodiff"``) or central
        differences of the problem's batched evaluation (``"central_differences"``: nothing new
        to compile where the problem has a shared host evaluation; each call then evaluates
        ``2 k + 1`` designs, and the evaluation counts say so).

    Returns:
      A :class:`Result` with the better design (by Deb's rules) of ``result`` and the local
      solve's, ``evaluations`` the sum of both runs', ``wall_time_s`` the sum, the global
      run's ``history`` and ``termination``, and ``extra["hybrid"]``: ``method``,
      ``f_before``, ``feasible_before``, ``x_before`` (the global optimiser's design),
      ``evaluations`` and ``termination`` of the local solve (the restoring points included),
      ``improved`` (whether its design replaced the global one), ``violation`` of the returned
      design and ``restore_evaluations`` (0 when the local solve ended at zero violation).

    Raises:
      ValueError: an unknown ``method``, a non-positive budget, or a problem without a scalar
        cost (a multi-objective problem has no single design to polish).
    """
    if method not in HYBRID_METHODS:
        raise ValueError(f"hybrid method must be one of {', '.join(HYBRID_METHODS)}, got {method!r}")
    if int(max_evaluations) < 1:
        raise ValueError(f"hybrid max_evaluations must be a positive integer, got {max_evaluations!r}")
    if problem.cost is None:
        raise ValueError("hybrid_polish needs a problem with a scalar cost")
    x0 = np.asarray(result.x, dtype=np.float64)
    local = sqp(problem, x0=x0, max_evaluations=int(max_evaluations), tolerance=float(tolerance),
                constraint_tolerance=float(constraint_tolerance), local_solves=local_solves,
                gradients=gradients)
    restored = 0
    if local.feasible and local.extra.get("violation", 0.0) > 0.0:
        local, restored = _strictly_feasible(problem, local, x0)
    improved = _better(float(local.f), bool(local.feasible), float(result.f), bool(result.feasible))
    best = local if improved else result
    violation = local.extra.get("violation") if improved else result.extra.get("violation")
    info = {"method": method, "f_before": float(result.f), "feasible_before": bool(result.feasible),
            "x_before": x0, "evaluations": int(local.evaluations) + restored, "termination": local.termination,
            "improved": bool(improved), "violation": violation, "restore_evaluations": restored}
    return dataclasses.replace(
        result, x=np.asarray(best.x, dtype=np.float64), f=float(best.f), feasible=bool(best.feasible),
        evaluations=int(result.evaluations) + info["evaluations"],
        wall_time_s=float(result.wall_time_s) + float(local.wall_time_s),
        extra={**result.extra, "hybrid": info})
