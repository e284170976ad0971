"""The outcome of one optimiser run, common to every method of :mod:`diffcell.optim`.

``Result`` holds host (NumPy / Python) values only, so it can be printed, compared and written
to a run store (:meth:`Result.to_dict` is JSON-friendly: arrays become nested lists and
non-finite floats become ``None``, as strict JSON has no inf/NaN).

Evaluation counting (``evaluations``) is per method and documented there; in short: one row of a
batched cost call is one evaluation, one value-and-gradient of a single design is one evaluation.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

__all__ = ["Result", "TERMINATIONS", "to_jsonable"]

# Termination reasons used across optimisers.
TERMINATIONS = (
    "max_generations",   # generation/iteration limit reached
    "stall",             # best value changed less than the tolerance over the stall window
    "max_evaluations",   # the next generation would exceed the evaluation budget
    "converged",         # a local method's own convergence test (gradient, SLSQP success)
    "max_iterations",    # a local method hit its iteration limit
    "failed",            # a local method reported failure (see extra["message"])
    "running",           # a strategy's result taken before it was done (optim.strategy)
)


def to_jsonable(value: Any) -> Any:
    """Convert NumPy/JAX values, tuples and dicts recursively to JSON-friendly Python."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, (str, bool)) or value is None:
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.bool_):
        return bool(value)
    if hasattr(value, "shape") and hasattr(value, "dtype"):  # numpy or jax array
        arr = np.asarray(value)
        if arr.dtype == bool:
            return arr.tolist()
        if np.issubdtype(arr.dtype, np.integer):
            return arr.tolist()
        if arr.ndim == 0:
            return to_jsonable(float(arr))
        return [to_jsonable(v) for v in arr]
    return str(value)


@dataclasses.dataclass(frozen=True, eq=False)
class Result:
    """One optimiser run.

    Attributes:
      x: (k,) best design found.
      f: () its cost (for NSGA-II: see ``extra["selection"]``).
      history: per generation/iteration arrays, index 0 the initial population where a method
        has one: ``best`` (best cost so far), ``mean`` (mean finite cost of the population),
        ``evaluations`` (cumulative); methods may add more (e.g. ``violation``, ``population``).
      evaluations: total number of cost evaluations (see the method for what counts).
      wall_time_s: wall-clock seconds including compilation (``extra["compile_time_s"]`` where
        measured separately).
      termination: one of :data:`TERMINATIONS`.
      method: the method's name (``"ga"``, ``"sqp"``, ...).
      feasible: the best design satisfies the constraints (always True without constraints).
      extra: method-specific details (Pareto front, local solutions, settings, ...).
    """

    x: np.ndarray
    f: float
    history: dict
    evaluations: int
    wall_time_s: float
    termination: str
    method: str
    feasible: bool = True
    extra: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "x", np.asarray(self.x, dtype=np.float64))
        object.__setattr__(self, "f", float(self.f))
        object.__setattr__(self, "evaluations", int(self.evaluations))
        object.__setattr__(self, "wall_time_s", float(self.wall_time_s))
        object.__setattr__(self, "feasible", bool(self.feasible))
        object.__setattr__(self, "history", {k: np.asarray(v) for k, v in self.history.items()})

    @property
    def generations(self) -> int:
        """Number of generations/iterations recorded after the initial one."""
        best = self.history.get("best")
        return 0 if best is None else max(int(np.shape(best)[0]) - 1, 0)

    def to_dict(self) -> dict:
        """JSON-friendly dict (``json.dumps(result.to_dict())`` works; inf/NaN -> None)."""
        return {
            "method": self.method,
            "x": to_jsonable(self.x),
            "f": to_jsonable(self.f),
            "feasible": self.feasible,
            "evaluations": self.evaluations,
            "wall_time_s": self.wall_time_s,
            "termination": self.termination,
            "history": to_jsonable(self.history),
            "extra": to_jsonable(self.extra),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "Result":
        """Inverse of :meth:`to_dict` (``None`` in numeric arrays comes back as NaN)."""
        history = {}
        for k, v in data.get("history", {}).items():
            try:
                history[k] = _numeric(v)
            except (TypeError, ValueError):
                history[k] = np.asarray(v, dtype=object)
        f = data.get("f")
        return cls(x=np.asarray(data["x"], dtype=float), f=np.nan if f is None else f,
                   history=history, evaluations=data["evaluations"],
                   wall_time_s=data["wall_time_s"], termination=data["termination"],
                   method=data["method"], feasible=data.get("feasible", True),
                   extra=dict(data.get("extra", {})))

    def __repr__(self) -> str:
        x = np.array2string(self.x, precision=6, max_line_width=120)
        return (f"Result(method={self.method!r}, f={self.f:.8g}, x={x}, feasible={self.feasible}, "
                f"evaluations={self.evaluations}, termination={self.termination!r}, "
                f"wall_time_s={self.wall_time_s:.3f})")


def _numeric(v) -> np.ndarray:
    """Nested lists with ``None`` for non-finite values -> float array (None -> NaN)."""
    a = np.array(v, dtype=object)
    if a.dtype != object:
        return a.astype(float)
    return np.vectorize(lambda e: np.nan if e is None else float(e), otypes=[float])(a)
