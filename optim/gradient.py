"""Gradient multistart: many local gradient descents in ONE vmapped, compiled program.

Each start descends ``loss(z) = cost(x(z)) + mu * sum_i max(g_i(x(z)), 0)^2`` with optax, on
unbounded variables ``z`` mapped into the box by

    x = lower + (upper - lower) * sigmoid(z)

so every iterate respects the bounds (at the price of a vanishing gradient near the bounds: an
optimum *on* a bound is approached, never reached exactly). Gradients come from ``jax.grad`` of
the cost of one design, ``problem.cost(x[None])[0]``, so the cost must be differentiable.

* ``optimizer="adam"``: ``optax.adam`` with a cosine-decayed learning rate (``learning_rate`` in
  z units per step, default 0.1, decaying to ``learning_rate * final_lr_fraction``); the
  penalty weight ramps geometrically from ``penalty_start`` to ``penalty`` over the steps
  (continuation: early steps explore, late steps enforce the constraints).
* ``optimizer="lbfgs"``: ``optax.lbfgs`` with its zoom linesearch (``learning_rate`` None:
  the linesearch sets the step) and a fixed penalty weight ``penalty``.

Constraints are a quadratic exterior penalty, so a constrained optimum is approached from
slightly outside (violation ~ |grad f| / (2 mu)); feasibility is judged with
``constraint_tolerance`` (default 1e-4, looser than the GA's for that reason).

Starts: ``problem.x0`` (if any) and uniform points in the box (kept a relative ``margin`` away
from the bounds, where the sigmoid's inverse is infinite). Each start stops when the gradient
infinity-norm in z drops below ``gtol`` or after ``steps`` iterations. The best design seen along
all trajectories (Deb's rules: feasible first, then cost) is returned.

Evaluation counting: one value-and-gradient of one design is one evaluation (its cost is a
small multiple of a plain cost evaluation -- reverse mode); L-BFGS adds one per linesearch step
(``num_linesearch_steps`` of optax's zoom linesearch); each final iterate adds one plain
evaluation.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .ga import _run_program
from .problem import Problem, sanitize_cost, total_violation
from .result import Result

__all__ = ["GradientSettings", "GradientMultistart", "GradientState", "multistart",
           "multistart_run", "to_box", "from_box"]

_OPTIMIZERS = ("adam", "lbfgs")


@dataclasses.dataclass(frozen=True)
class GradientSettings:
    """Static multistart settings.

    Attributes:
      starts: number of starting points (x0 counts as one when given).
      steps: maximum optimiser iterations per start.
      optimizer: ``"adam"`` | ``"lbfgs"``.
      learning_rate: Adam: initial step in z (default 0.1); L-BFGS: ``None`` (linesearch) or
        a fixed scale.
      final_lr_fraction: Adam: the cosine schedule ends at ``learning_rate * this``.
      penalty: quadratic penalty weight (final weight for Adam).
      penalty_start: Adam: initial penalty weight (``None``: ``penalty * 1e-6``).
      gtol: a start converges when ``max |dloss/dz| <= gtol``.
      constraint_tolerance: feasible when the total violation is at most this.
      memory_size: L-BFGS memory.
      margin: starting points lie in ``[lower + margin r, upper - margin r]``.
    """

    starts: int = 32
    steps: int = 200
    optimizer: str = "adam"
    learning_rate: float | None = None
    final_lr_fraction: float = 1e-3
    penalty: float = 1e6
    penalty_start: float | None = None
    gtol: float = 1e-9
    constraint_tolerance: float = 1e-4
    memory_size: int = 10
    margin: float = 1e-6

    def __post_init__(self):
        if self.optimizer not in _OPTIMIZERS:
            raise ValueError(f"GradientSettings: optimizer must be one of {_OPTIMIZERS}, got "
                             f"{self.optimizer!r}")
        if int(self.starts) < 1 or int(self.steps) < 1:
            raise ValueError("GradientSettings: starts and steps must be >= 1")
        if self.learning_rate is not None and self.learning_rate <= 0:
            raise ValueError(f"GradientSettings: learning_rate must be > 0, got "
                             f"{self.learning_rate}")
        if self.penalty < 0:
            raise ValueError("GradientSettings: penalty must be >= 0")
        if not 0.0 <= self.margin < 0.5:
            raise ValueError("GradientSettings: margin must be in [0, 0.5)")


def to_box(z, lower, upper):
    """Unbounded z (..., k) -> x in the box: ``lower + (upper - lower) sigmoid(z)``."""
    return lower + (upper - lower) * jax.nn.sigmoid(z)


def from_box(x, lower, upper, margin: float = 1e-6):
    """Inverse of :func:`to_box`, with x first pulled ``margin`` (relative) inside the box."""
    u = jnp.clip((x - lower) / (upper - lower), margin, 1.0 - margin)
    return jnp.log(u) - jnp.log1p(-u)


def _optimizer(settings: GradientSettings):
    if settings.optimizer == "adam":
        lr = 0.1 if settings.learning_rate is None else settings.learning_rate
        schedule = optax.cosine_decay_schedule(lr, int(settings.steps),
                                               alpha=settings.final_lr_fraction)
        return optax.adam(schedule)
    return optax.lbfgs(learning_rate=settings.learning_rate, memory_size=settings.memory_size)


def multistart_run(cost: Callable, lower, upper, key, x0=None,
                   settings: GradientSettings = GradientSettings(),
                   constraints: Callable | None = None):
    """Pure multistart (``jit``-able): all starts advance together under ``vmap``.

    Args:
      cost: ``x (B, k) -> (B,)`` differentiable batched cost.
      lower, upper: (k,) bounds.
      key: PRNG key for the random starts.
      x0: optional (k,) start (the first one).
      settings: :class:`GradientSettings` (static).
      constraints: optional ``x (B, k) -> (B, m)``.

    Returns:
      dict with ``best_x (k,)``, ``best_f ()``, ``best_violation ()``, per-start ``x (S, k)``,
      ``f (S,)``, ``violation (S,)``, ``iterations (S,)``, ``converged (S,)``, ``evaluations
      (S,)``, ``starts (S, k)`` and per-iteration traces ``trace_f (S, steps)`` (cost of the
      iterate, NaN after a start stopped), ``trace_violation`` and ``trace_evaluations``.
    """
    lower = jnp.asarray(lower)
    upper = jnp.asarray(upper)
    dtype = jnp.result_type(lower.dtype, upper.dtype, float)
    lower, upper = lower.astype(dtype), upper.astype(dtype)
    k = lower.shape[-1]
    S, T = int(settings.starts), int(settings.steps)
    tol_c = settings.constraint_tolerance
    opt = _optimizer(settings)
    is_lbfgs = settings.optimizer == "lbfgs"
    mu_end = settings.penalty
    mu_start = mu_end * 1e-6 if settings.penalty_start is None else settings.penalty_start

    starts = lower + (upper - lower) * jax.random.uniform(key, (S, k), dtype=dtype)
    if x0 is not None:
        starts = starts.at[0].set(jnp.clip(jnp.asarray(x0, dtype=dtype).reshape(k), lower, upper))
    z0 = from_box(starts, lower, upper, settings.margin)

    def f_and_v(x):
        f = sanitize_cost(cost(x[None]))[0]
        if constraints is None:
            return f, jnp.zeros((), dtype), jnp.zeros((), dtype)
        g = constraints(x[None])[0]
        return f, total_violation(g), jnp.sum(jnp.maximum(g, 0.0) ** 2)

    def loss(z, mu):
        f, v, sq = f_and_v(to_box(z, lower, upper))
        return f + mu * sq, (f, v)

    def penalty_at(it):
        if is_lbfgs or mu_start <= 0 or mu_end <= 0:
            return jnp.asarray(mu_end, dtype)
        frac = jnp.minimum(it / max(T - 1, 1), 1.0)
        return jnp.asarray(mu_start, dtype) * (mu_end / mu_start) ** frac

    def one_start(z):
        trace = dict(f=jnp.full((T,), jnp.nan, dtype), v=jnp.full((T,), jnp.nan, dtype),
                     n=jnp.zeros((T,), jnp.int32))
        init = dict(z=z, opt=opt.init(z), it=jnp.asarray(0, jnp.int32),
                    done=jnp.asarray(False), converged=jnp.asarray(False),
                    best_x=to_box(z, lower, upper), best_f=jnp.asarray(jnp.inf, dtype),
                    best_v=jnp.asarray(jnp.inf, dtype), n=jnp.asarray(0, jnp.int32),
                    trace=trace)

        def body(s):
            mu = penalty_at(s["it"])
            (value, (f, v)), grad = jax.value_and_grad(loss, has_aux=True)(s["z"], mu)
            x = to_box(s["z"], lower, upper)
            better = (((v <= tol_c) & ~(s["best_v"] <= tol_c))
                      | (((v <= tol_c) == (s["best_v"] <= tol_c))
                         & jnp.where(v <= tol_c, f < s["best_f"], v < s["best_v"])))
            if is_lbfgs:
                updates, opt_state = opt.update(grad, s["opt"], s["z"], value=value, grad=grad,
                                                value_fn=lambda zz: loss(zz, mu)[0])
                n_step = 1 + jnp.asarray(
                    optax.tree.get(opt_state, "num_linesearch_steps"), jnp.int32)
            else:
                updates, opt_state = opt.update(grad, s["opt"], s["z"])
                n_step = jnp.asarray(1, jnp.int32)
            z_new = optax.apply_updates(s["z"], updates)
            # a failed linesearch can return non-finite steps: stay put and stop
            finite = jnp.all(jnp.isfinite(z_new))
            z_new = jnp.where(finite, z_new, s["z"])
            converged = jnp.max(jnp.abs(grad)) <= settings.gtol
            it = s["it"] + 1
            tr = s["trace"]
            tr = dict(f=tr["f"].at[s["it"]].set(f), v=tr["v"].at[s["it"]].set(v),
                      n=tr["n"].at[s["it"]].set(n_step))
            return dict(z=z_new, opt=opt_state, it=it,
                        done=converged | (it >= T) | ~finite, converged=converged,
                        best_x=jnp.where(better, x, s["best_x"]),
                        best_f=jnp.where(better, f, s["best_f"]),
                        best_v=jnp.where(better, v, s["best_v"]),
                        n=s["n"] + n_step, trace=tr)

        s = jax.lax.while_loop(lambda s: ~s["done"], body, init)
        # the last update's destination has not been evaluated yet
        x_end = to_box(s["z"], lower, upper)
        f_end, v_end, _ = f_and_v(x_end)
        better = (((v_end <= tol_c) & ~(s["best_v"] <= tol_c))
                  | (((v_end <= tol_c) == (s["best_v"] <= tol_c))
                     & jnp.where(v_end <= tol_c, f_end < s["best_f"], v_end < s["best_v"])))
        return dict(x=jnp.where(better, x_end, s["best_x"]),
                    f=jnp.where(better, f_end, s["best_f"]),
                    violation=jnp.where(better, v_end, s["best_v"]),
                    iterations=s["it"], converged=s["converged"], evaluations=s["n"] + 1,
                    trace_f=s["trace"]["f"], trace_violation=s["trace"]["v"],
                    trace_evaluations=s["trace"]["n"])

    out = jax.vmap(one_start)(z0)
    feas = out["violation"] <= tol_c
    order = jnp.lexsort((out["f"], jnp.where(feas, 0.0, out["violation"])))
    best = order[0]
    out.update(best_x=out["x"][best], best_f=out["f"][best],
               best_violation=out["violation"][best], starts=starts)
    return out


def multistart(
    problem: Problem,
    key=None,
    starts: int = 32,
    steps: int = 200,
    optimizer: str = "adam",
    learning_rate: float | None = None,
    *,
    penalty: float = 1e6,
    penalty_start: float | None = None,
    gtol: float = 1e-9,
    constraint_tolerance: float = 1e-4,
    memory_size: int = 10,
    final_lr_fraction: float = 1e-3,
    x0=None,
    settings: GradientSettings | dict | None = None,
) -> Result:
    """Gradient multistart on ``problem`` (see the module docstring for the method).

    Returns:
      :class:`Result` (``method`` = the optimizer name). ``history`` is per iteration:
      ``best`` (best feasible cost so far over all starts, NaN before the first feasible
      iterate), ``mean`` (mean cost of the active starts' iterates) and ``evaluations``
      (cumulative). ``extra`` holds per-start final designs, costs, violations, iterations,
      convergence flags and the start points. ``termination`` is ``"converged"`` when every
      start met ``gtol``, else ``"max_iterations"``.
    """
    if problem.cost is None:
        raise ValueError(f"multistart needs a scalar cost; problem {problem.name!r} has none")
    if settings is None:
        settings = GradientSettings(
            starts=starts, steps=steps, optimizer=optimizer, learning_rate=learning_rate,
            penalty=penalty, penalty_start=penalty_start, gtol=gtol,
            constraint_tolerance=constraint_tolerance, memory_size=memory_size,
            final_lr_fraction=final_lr_fraction)
    elif isinstance(settings, dict):
        settings = GradientSettings(**settings)
    x0 = problem.x0 if x0 is None else np.asarray(x0, dtype=np.float64)
    cost, constraints = problem.cost, problem.constraints
    t0 = time.perf_counter()

    def run(lower, upper, key, x0):
        return multistart_run(cost, lower, upper, key, x0, settings, constraints)

    out, t_compile, t_run = _run_program("multistart", run, (cost, constraints, settings),
                                         problem.lower, problem.upper, key, x0)
    return _multistart_result(out, settings, time.perf_counter() - t0, t_compile, t_run)


def _multistart_result(out: dict, settings: GradientSettings, wall_time_s: float,
                       compile_time_s: float, run_time_s: float) -> Result:
    """The :class:`Result` of a multistart's outputs (:func:`multistart_run`'s dict)."""
    out = {k: np.asarray(v) for k, v in out.items()}
    tf, tv, tn = out["trace_f"], out["trace_violation"], out["trace_evaluations"]
    finite = np.isfinite(tf)
    feas_f = np.where(finite & (tv <= settings.constraint_tolerance), tf, np.inf)
    best = np.minimum.accumulate(feas_f.min(axis=0))
    best = np.where(np.isfinite(best), best, np.nan)
    count = finite.sum(axis=0)
    mean = np.where(count > 0, np.where(finite, tf, 0.0).sum(axis=0) / np.maximum(count, 1),
                    np.nan)
    n_iter = int(out["iterations"].max())
    history = {"best": best[:n_iter], "mean": mean[:n_iter],
               "evaluations": np.cumsum(tn.sum(axis=0))[:n_iter]}
    return Result(
        x=out["best_x"], f=float(out["best_f"]), history=history,
        evaluations=int(out["evaluations"].sum()), wall_time_s=wall_time_s,
        termination="converged" if bool(out["converged"].all()) else "max_iterations",
        method=settings.optimizer,
        feasible=bool(out["best_violation"] <= settings.constraint_tolerance),
        extra={
            "starts_x": out["starts"], "x": out["x"], "f": out["f"],
            "violation": out["violation"], "iterations": out["iterations"],
            "converged": out["converged"], "evaluations_per_start": out["evaluations"],
            "best_violation": float(out["best_violation"]),
            "settings": dataclasses.asdict(settings),
            "compile_time_s": compile_time_s, "run_time_s": run_time_s,
        },
    )


# ---------------------------------------------------------------------------------------------
# The same multistart (Adam) as an ask/tell strategy
# ---------------------------------------------------------------------------------------------


@functools.partial(jax.tree_util.register_dataclass,
                   data_fields=["z", "opt", "it", "done", "converged", "final", "best_x", "best_f",
                                "best_v", "n", "trace", "starts", "lower", "upper"],
                   meta_fields=[])
@dataclasses.dataclass(frozen=True)
class GradientState:
    """State of a :class:`GradientMultistart` run (a pytree; S starts, k variables, T steps).

    Attributes:
      z: (S, k) unbounded variables (``x = to_box(z)``). opt: optax's state, one per start.
      it: () steps taken. done, converged: (S,) per start. final: () the last designs (the
        destinations of the last updates) have been evaluated: the run is over.
      best_x, best_f, best_v, n: (S, k), (S,), (S,), (S,) each start's best design (Deb's
        rules), its cost and violation, its evaluations. trace: per-step ``f``, ``v``, ``n``
        (S, T). starts: (S, k) the start points. lower, upper: (k,) the box.
    """

    z: jax.Array
    opt: Any
    it: jax.Array
    done: jax.Array
    converged: jax.Array
    final: jax.Array
    best_x: jax.Array
    best_f: jax.Array
    best_v: jax.Array
    n: jax.Array
    trace: dict
    starts: jax.Array
    lower: jax.Array
    upper: jax.Array


def _better(f, v, best_f, best_v, tol_c):
    """Deb's rules, element-wise: feasible beats infeasible, then the cost or the violation."""
    return (((v <= tol_c) & ~(best_v <= tol_c))
            | (((v <= tol_c) == (best_v <= tol_c)) & jnp.where(v <= tol_c, f < best_f, v < best_v)))


@dataclasses.dataclass(frozen=True)
class GradientMultistart:
    """:func:`multistart` with Adam as an ask/tell strategy over explicit state: every step
    asks for the S starts' current designs and is told their cost, constraints and
    derivatives (:class:`~diffcell.optim.Evaluation` ``cost_gradient``,
    ``constraints_jacobian``), then takes one optax Adam step of the penalised loss of
    :func:`multistart_run` per active start (chain rule through :func:`to_box`); a last ask
    evaluates the destinations of the last updates. :func:`~diffcell.optim.run` runs it as one
    compiled loop. The numbers are :func:`multistart`'s to round-off without constraints; with
    the penalty's stiff ramp (to ``penalty``, 1e6 by default) the round-off between the two
    gradients' operation orders grows along some starts' paths, which then end elsewhere
    (tested: most starts the same, both runs at the optimum).

    L-BFGS is not offered here: its linesearch evaluates the loss inside each update, which a
    step of ask and tell cannot hold (use :func:`multistart` with ``optimizer="lbfgs"``).

    Attributes:
      settings: :class:`GradientSettings` (``optimizer="adam"``).
    """

    settings: GradientSettings = GradientSettings()

    def __post_init__(self):
        if self.settings.optimizer != "adam":
            raise ValueError("GradientMultistart runs Adam; for L-BFGS (a linesearch inside each "
                             "update) use multistart(problem, optimizer='lbfgs')")

    def needs(self, problem: Problem) -> tuple[str, ...]:
        if problem.cost is None:
            raise ValueError(f"GradientMultistart needs a scalar cost; problem {problem.name!r} "
                             "has none")
        if problem.constraints is None:
            return ("cost", "cost_gradient")
        return ("cost", "constraints", "cost_gradient", "constraints_jacobian")

    def init(self, key, problem: Problem, x0=None) -> GradientState:
        """The first state: S start points (``problem.x0`` or ``x0`` first, then uniform)."""
        from .ga import as_key
        from .strategy import _box

        self.needs(problem)
        lower, upper, x0s = _box(problem, x0)
        return _gradient_init(self.settings, lower, upper, as_key(key),
                              None if x0s is None else x0s[0])

    def ask(self, state: GradientState):
        """``(x (S, k), state)``: every start's current design."""
        return to_box(state.z, state.lower, state.upper), state

    def tell(self, state: GradientState, x, evaluation) -> GradientState:
        """One Adam step per active start (or, once every start is done, the final designs'
        evaluation taken in)."""
        from .strategy import _check_rows

        if evaluation.cost is None or evaluation.cost_gradient is None:
            raise ValueError("GradientMultistart.tell needs Evaluation.cost and .cost_gradient")
        _check_rows("GradientMultistart.tell", x, cost=evaluation.cost,
                    constraints=evaluation.constraints)
        return _gradient_tell(self.settings, state, evaluation.cost, evaluation.constraints,
                              evaluation.cost_gradient, evaluation.constraints_jacobian)

    def done(self, state: GradientState):
        return state.final

    def output(self, state: GradientState) -> dict:
        """:func:`multistart_run`'s dict of the finished run."""
        return _gradient_output(self.settings, state)

    def result(self, state: GradientState, compile_time_s: float = 0.0,
               run_time_s: float = 0.0, wall_time_s: float = 0.0) -> Result:
        return _multistart_result(jax.device_get(self.output(state)), self.settings, wall_time_s,
                                  compile_time_s, run_time_s)


def _penalty_at(settings: GradientSettings, it, dtype):
    mu_end = settings.penalty
    mu_start = mu_end * 1e-6 if settings.penalty_start is None else settings.penalty_start
    if mu_start <= 0 or mu_end <= 0:
        return jnp.asarray(mu_end, dtype)
    frac = jnp.minimum(it / max(int(settings.steps) - 1, 1), 1.0)
    return jnp.asarray(mu_start, dtype) * (mu_end / mu_start) ** frac


@functools.partial(jax.jit, static_argnums=0)
def _gradient_init(settings: GradientSettings, lower, upper, key, x0):
    S, T, k = int(settings.starts), int(settings.steps), lower.shape[-1]
    dtype = lower.dtype
    starts = lower + (upper - lower) * jax.random.uniform(key, (S, k), dtype=dtype)
    if x0 is not None:
        starts = starts.at[0].set(jnp.clip(jnp.asarray(x0, dtype).reshape(k), lower, upper))
    z = from_box(starts, lower, upper, settings.margin)
    nan = jnp.full((S, T), jnp.nan, dtype)
    return GradientState(
        z=z, opt=jax.vmap(_optimizer(settings).init)(z), it=jnp.asarray(0, jnp.int32),
        done=jnp.zeros(S, bool), converged=jnp.zeros(S, bool), final=jnp.asarray(False),
        best_x=to_box(z, lower, upper), best_f=jnp.full(S, jnp.inf, dtype),
        best_v=jnp.full(S, jnp.inf, dtype), n=jnp.zeros(S, jnp.int32),
        trace={"f": nan, "v": nan, "n": jnp.zeros((S, T), jnp.int32)},
        starts=starts, lower=lower, upper=upper)


@functools.partial(jax.jit, static_argnums=0)
def _gradient_tell(settings: GradientSettings, s: GradientState, cost, constraints, grad_f, jac_g):
    dtype = s.lower.dtype
    tol_c = settings.constraint_tolerance
    T = int(settings.steps)
    f = sanitize_cost(cost).astype(dtype)
    x = to_box(s.z, s.lower, s.upper)
    if constraints is None:
        v = jnp.zeros_like(f)
        grad_x = grad_f
    else:
        v = total_violation(constraints).astype(dtype)
        mu = _penalty_at(settings, s.it, dtype)
        excess = jnp.maximum(constraints, 0.0)
        grad_x = grad_f + 2.0 * mu * jnp.einsum("sm,smk->sk", excess, jac_g)
    sig = jax.nn.sigmoid(s.z)
    grad = grad_x * (s.upper - s.lower) * sig * (1.0 - sig)  # d x / d z, element-wise

    def step():
        active = ~s.done
        better = _better(f, v, s.best_f, s.best_v, tol_c) & active
        updates, opt_new = jax.vmap(_optimizer(settings).update)(grad, s.opt, s.z)
        z_new = optax.apply_updates(s.z, updates)
        finite = jnp.all(jnp.isfinite(z_new), axis=-1)
        z_new = jnp.where(finite[:, None], z_new, s.z)  # a non-finite step: stay put, stop
        converged = jnp.max(jnp.abs(grad), axis=-1) <= settings.gtol
        keep = lambda new, old: jnp.where(  # noqa: E731  (done starts are frozen)
            active.reshape(active.shape + (1,) * (new.ndim - 1)), new, old)
        it = s.it + 1
        col = jnp.minimum(s.it, T - 1)
        trace = {"f": s.trace["f"].at[:, col].set(jnp.where(active, f, s.trace["f"][:, col])),
                 "v": s.trace["v"].at[:, col].set(jnp.where(active, v, s.trace["v"][:, col])),
                 "n": s.trace["n"].at[:, col].set(jnp.where(active, 1, s.trace["n"][:, col]))}
        done = s.done | (active & (converged | (it >= T) | ~finite))
        return dataclasses.replace(
            s, z=keep(z_new, s.z), opt=jax.tree_util.tree_map(keep, opt_new, s.opt), it=it,
            done=done, converged=jnp.where(active, converged, s.converged),
            best_x=jnp.where(better[:, None], x, s.best_x), best_f=jnp.where(better, f, s.best_f),
            best_v=jnp.where(better, v, s.best_v), n=s.n + active.astype(jnp.int32), trace=trace)

    def final():
        # the destinations of the last updates, evaluated once every start is done
        better = _better(f, v, s.best_f, s.best_v, tol_c)
        return dataclasses.replace(
            s, final=jnp.asarray(True), best_x=jnp.where(better[:, None], x, s.best_x),
            best_f=jnp.where(better, f, s.best_f), best_v=jnp.where(better, v, s.best_v),
            n=s.n + 1)

    return jax.lax.cond(jnp.all(s.done), final, step)


@functools.partial(jax.jit, static_argnums=0)
def _gradient_output(settings: GradientSettings, s: GradientState) -> dict:
    tol_c = settings.constraint_tolerance
    feas = s.best_v <= tol_c
    order = jnp.lexsort((s.best_f, jnp.where(feas, 0.0, s.best_v)))
    best = order[0]
    return dict(x=s.best_x, f=s.best_f, violation=s.best_v,
                iterations=jnp.sum(s.trace["n"] > 0, axis=-1).astype(jnp.int32), converged=s.converged,
        evaluations=s.n, trace_f=s.trace["f"], trace_violation=s.trace["v"],
        trace_evaluations=s.trace["n"], best_x=s.best_x[best], best_f=s.best_f[best],
        best_violation=s.best_v[best], starts=s.starts)
