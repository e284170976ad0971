"""The source's comparison baselines (SPEC §2.3): SQP, MultiStart and GlobalSearch.

MATLAB's ``fmincon`` (SQP), ``MultiStart`` and ``GlobalSearch`` are re-done with SciPy's SLSQP
as the local solver and JAX for values and exact gradients (one jitted value-and-gradient of a
single design; constraint Jacobians by forward mode). SLSQP runs on the host; the evaluations go
one design per call (``local_solves="sequential"``, the default, what a CPU wants) or
(``"lockstep"``, :func:`local_solves_mode`, what a GPU wants) through one 32-row program that answers up to 32 concurrent local solves per call: MultiStart's
solves side by side, GlobalSearch's speculatively (see :func:`global_search`). They are the
reference, not the fast path.

* :func:`sqp`: one SLSQP solve from ``x0`` with the box as bounds and the constraints
  ``g(x) <= 0`` passed to SciPy as ``-g(x) >= 0``; ``tolerance`` (source: 1e-6) is SLSQP's
  ``ftol``; at most ``max_evaluations`` (source: 3000) objective evaluations -- SLSQP has no such
  option, so the objective raises once the cap is reached and the best design evaluated so far
  (Deb's rules) is returned with ``termination="max_evaluations"``.
* :func:`multistart_sqp`: MATLAB ``MultiStart`` with ``run(ms, problem, k)``: ``k`` local solves,
  from ``x0`` and ``k - 1`` points uniform in the box (source: 30 points).
* :func:`global_search`: a simplified MATLAB ``GlobalSearch`` (see its docstring).

Evaluation counting: each call of the objective by SLSQP is one evaluation (it returns the value
and the exact gradient together, so SLSQP never finite-differences; the counted number equals
SciPy's ``nfev``); constraint evaluations are reported separately in ``extra``. GlobalSearch adds
its batched trial-point evaluations (one row = one evaluation).
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import Bounds, minimize as scipy_minimize

from .ga import as_key
from .problem import Problem, checked_choice, host_evaluation, sanitize_cost, total_violation
from .result import Result

__all__ = ["sqp", "multistart_sqp", "global_search", "LocalFunctions", "local_functions",
           "difference_functions", "GRADIENTS", "Rounds", "local_solves_mode", "lockstep_program", "LOCKSTEP_ROWS"]


class _BudgetExhausted(Exception):
    """Raised inside the objective to stop SLSQP at the evaluation cap."""


class _NonFinite(Exception):
    """Raised inside the objective to stop SLSQP at a non-finite cost or gradient (e.g. the
    hexapod cost's gradient at a singular design): SLSQP would otherwise step on with NaNs and
    stop with a misleading message."""


@dataclasses.dataclass(frozen=True)
class LocalFunctions:
    """Jitted single-design functions of a problem (host NumPy in and out).

    Attributes:
      value_and_grad: ``x (k,) -> (f (), grad (k,))``.
      constraints: ``x (k,) -> g (m,)`` or None.
      constraints_jac: ``x (k,) -> (m, k)`` or None.
      batch: ``X (B, k) -> (f (B,), violation (B,), max_g (B,))`` batched evaluation.
      batch_rows: the rows ``batch`` must be called with (:data:`BATCH_CHUNK`: one compiled
        shape), or None: any number of rows (a host evaluation).
    """

    value_and_grad: Callable
    constraints: Callable | None
    constraints_jac: Callable | None
    batch: Callable
    batch_rows: int | None = None


BATCH_CHUNK = 64  # rows per batched evaluation call: one compiled shape for every batch size


def _single_design(problem: Problem):
    """``(f1, g1, jac)``: the cost ``x (k,) -> ()`` and constraints ``x (k,) -> (m,)`` (None
    without constraints) of one design, and the Jacobian transform for the constraints:
    forward mode for a few variables (the hexapod families have 4-12), where k tangents compile
    and run faster than a reverse pass."""
    if problem.cost is None:
        raise ValueError(f"SQP baselines need a scalar cost; problem {problem.name!r} has none")

    def f1(x):
        return problem.cost(x[None])[0]

    g1 = None
    if problem.constraints is not None:
        def g1(x):
            return problem.constraints(x[None])[0]

    return f1, g1, (jax.jacfwd if problem.dim <= 16 else jax.jacrev)


def local_functions(problem: Problem) -> LocalFunctions:
    """Compile (once per problem and evaluation layout) the functions the SciPy solvers call.

    With a host evaluation in use (:func:`~diffcell.optim.problem.host_evaluation`: a
    hexapod problem on a CPU) ``batch`` is that host function (any number of rows, no batched
    program compiled here); otherwise:

    ``batch`` evaluates cost, violation and largest constraint from ONE call of the problem's
    ``fused`` function when it gives cost and constraints together (the hexapod problem), and is
    always called in chunks of :data:`BATCH_CHUNK` rows (one compiled shape). (One program for
    value, gradient, constraints and their Jacobian was tried: forward mode compiled and ran
    fastest at a coarse sampling (dt = 0.1 s), but a thesis sweep with it spent over 25 minutes
    in MultiStart; the cause: at the thesis sampling (dt = 0.02 s, SG4, float64, 2-core CPU)
    a forward-mode value and gradient (the cost's JVPs along the k unit vectors, vmapped)
    took 1.29 s a call against 4.8 ms in reverse mode -- 42 ms against 4.4 ms since the leg-force
    solve is differentiated implicitly (``bench/implicit_solve.py``). Reverse mode for everything compiled
    and ran slower than these three programs at dt = 0.1 s. So the three stay.)
    """
    return _local_functions(problem, host_evaluation(problem))


@functools.lru_cache(maxsize=32)
def _local_functions(problem: Problem, host: Callable | None) -> LocalFunctions:
    from .ga import problem_fused_cost_constraints

    f1, g1, jac = _single_design(problem)
    vg = jax.jit(jax.value_and_grad(f1))
    g = gj = None
    if g1 is not None:
        g = jax.jit(g1)
        gj = jax.jit(jac(g1))

    fused = problem_fused_cost_constraints(problem)
    if host is not None:
        # the problem's host evaluation (on a CPU, the hexapod program every family shares):
        # no batched model compiled here
        def batch(X):
            f, c = (np.asarray(a, dtype=np.float64) for a in host(np.asarray(X)))
            c = np.where(np.isnan(c), np.inf, c)
            f = np.where(np.isnan(f), np.inf, f)
            return f, np.sum(np.maximum(c, 0.0), axis=-1), np.max(c, axis=-1)

        return LocalFunctions(vg, g, gj, batch, None)
    if fused is not None:
        @jax.jit
        def batch(X):
            f, c = fused(X)
            c = jnp.where(jnp.isnan(c), jnp.inf, c)
            return sanitize_cost(f), total_violation(c), jnp.max(c, axis=-1)
    else:
        @jax.jit
        def batch(X):
            return problem.evaluate(X), problem.violation(X), problem.max_constraint(X)

    return LocalFunctions(vg, g, gj, batch, BATCH_CHUNK)


GRADIENTS = ("autodiff", "central_differences")
"""How SLSQP gets its gradients: JAX's (:func:`local_functions`: programs of their own, compiled
per problem) or central differences of the problem's batched evaluation
(:func:`difference_functions`: nothing new to compile)."""


@functools.lru_cache(maxsize=32)
def _batched_cost_constraints(problem: Problem) -> Callable:
    """``X (B, k) -> (f (B,), c (B, m))`` host arrays: the problem's host evaluation if it has
    one, else one jitted call of its fused or separate functions (``m = 0`` unconstrained)."""
    from .ga import problem_fused_cost_constraints

    host = host_evaluation(problem)
    if host is not None:
        return lambda X: tuple(np.asarray(a, dtype=np.float64) for a in host(np.asarray(X)))
    fused = problem_fused_cost_constraints(problem)
    if fused is None:
        cons = problem.constraints

        def fused(X):
            c = cons(X) if cons is not None else jnp.zeros((X.shape[0], 0), X.dtype)
            return problem.cost(X), c
    program = jax.jit(fused)
    return lambda X: tuple(np.asarray(a, dtype=np.float64) for a in program(jnp.asarray(X)))


def difference_functions(problem: Problem) -> LocalFunctions:
    """:class:`LocalFunctions` whose gradients and constraint Jacobians are central differences:
    a design and its ``2 k`` neighbours ``x +- h_i e_i`` (``h_i = eps^(1/3) (upper_i - lower_i)``,
    ``eps`` the running precision's; a neighbour past a bound is clipped onto it and the
    difference divided by the actual step) go through ONE call of the problem's batched
    evaluation (:func:`_batched_cost_constraints`), whose answer also serves the constraints and
    their Jacobian at that design. MATLAB's ``fmincon`` differences by default too.

    Why: with a host evaluation shared by every family (a sweep's ``shared`` program) this
    compiles nothing, where :func:`local_functions` compiles three programs per problem (10-15 s
    each on a CPU). Counting: one value-and-gradient call evaluates ``2 k + 1`` designs.
    Each call gives new functions (they keep their last design's answer), one per solve: two
    solves of one problem in two threads never share an answer."""
    both = _batched_cost_constraints(problem)
    lower, upper = problem.lower, problem.upper
    eps = float(np.finfo(jax.dtypes.canonicalize_dtype(np.float64)).eps)
    h = eps ** (1.0 / 3.0) * (upper - lower)
    k = problem.dim
    constrained = problem.constraints is not None
    last: dict = {}

    def at(x):
        x = np.asarray(x, dtype=np.float64)
        if last.get("x") is not None and np.array_equal(last["x"], x):
            return last["out"]
        plus = np.minimum(x + h, upper)
        minus = np.maximum(x - h, lower)
        X = np.repeat(x[None], 2 * k + 1, axis=0)
        X[1 + np.arange(k), np.arange(k)] = plus
        X[1 + k + np.arange(k), np.arange(k)] = minus
        f, c = both(X)
        step = plus - minus
        grad = (f[1:k + 1] - f[k + 1:]) / step
        jac = ((c[1:k + 1] - c[k + 1:]) / step[:, None]).T if constrained else None
        last["x"], last["out"] = x.copy(), (f[0], grad, c[0] if constrained else None, jac)
        return last["out"]

    def batch(X):
        f, c = both(X)
        c = np.where(np.isnan(c), np.inf, c)
        f = np.where(np.isnan(f), np.inf, f)
        if c.shape[-1] == 0:
            return f, np.zeros_like(f), np.full_like(f, -np.inf)
        return f, np.sum(np.maximum(c, 0.0), axis=-1), np.max(c, axis=-1)

    return LocalFunctions(lambda x: at(x)[:2], (lambda x: at(x)[2]) if constrained else None,
                          (lambda x: at(x)[3]) if constrained else None, batch, None)


LOCKSTEP_ROWS = 32  # rows of the lockstep program: MultiStart's 30 solves side by side (source)
LOCAL_SOLVES = ("sequential", "lockstep", "host_threads")
_SIDE_BY_SIDE = ("lockstep", "host_threads")  # the modes that run solves side by side


def local_solves_mode(mode: str = "sequential") -> str:
    """How the SciPy baselines evaluate their local solves, checked: ``"sequential"`` (the
    default: the jitted single-design value-and-gradient, constraints and constraint-Jacobian
    programs, one call each) or ``"lockstep"`` (:class:`_Lockstep`: every function of a design
    in ONE call of a :data:`LOCKSTEP_ROWS`-row program, and MultiStart's solves side by side in
    threads whose requests are evaluated together) or ``"host_threads"`` (the solves side by
    side as in lockstep, each thread evaluating its own designs with the sequential programs
    on the host's CPU device: next to a GPU, where one design is latency-bound on the device
    and the host has cores to spare, a thread per solve on a core of its own).

    Why both: a CPU is compute-bound at one design, so the sequential programs cost least there
    (and their solves are bit for bit those of one solve alone); on a GPU one call of a single
    design is latency-bound, and lockstep makes one launch instead of three per evaluation and
    one instead of 30 per MultiStart round. A sweep's choice is
    :attr:`diffcell.jobs.sweep_runs.SweepExecution.local_solves`."""
    return checked_choice(mode, LOCAL_SOLVES, "local_solves")


@functools.lru_cache(maxsize=32)
def lockstep_program(problem: Problem) -> Callable:
    """``X (LOCKSTEP_ROWS, k) -> (f, grad (., k), g (., m), jac (., m, k))``: cost, its gradient
    (reverse mode), the constraints and their Jacobian (forward mode, as
    :func:`local_functions`) of every row in one jitted call. Rows are independent: a row's
    numbers do not depend on the others."""
    f1, g1, jac = _single_design(problem)

    def row(x):
        f, grad = jax.value_and_grad(f1)(x)
        if g1 is None:
            return f, grad, jnp.zeros((0,), x.dtype), jnp.zeros((0, x.shape[0]), x.dtype)
        return f, grad, g1(x), jac(g1)(x)

    return jax.jit(jax.vmap(row))


class Rounds:
    """Requests of concurrent threads answered together, a round at a time: a request waits
    until every member (:meth:`join`; or every key given at construction) has one pending or
    has left (:meth:`leave`), then ONE call of ``answer(payloads) -> answers`` (in the same
    order) answers them all. Used for the SciPy baselines' solves in lockstep (:class:`_Lockstep`)
    and for a sweep's polishes side by side (``diffcell.jobs.sweep_runs``). An exception in
    ``answer`` is raised in every waiting thread."""

    def __init__(self, answer: Callable, members=()):
        import threading

        self.answer = answer
        self.cv = threading.Condition()
        self.active = set(members)
        self.pending: dict = {}
        self.answers: dict = {}
        self.calls = 0
        self.error: BaseException | None = None
        self._next = 0

    def join(self) -> int:
        """A new member's key."""
        with self.cv:
            self._next += 1
            while self._next in self.active:
                self._next += 1
            self.active.add(self._next)
            return self._next

    def leave(self, key) -> None:
        with self.cv:
            self.active.discard(key)
            if self.pending and len(self.pending) >= len(self.active):
                self._run()

    def _run(self) -> None:  # holding the lock, with every active member waiting
        items = list(self.pending.items())
        try:
            answers = list(self.answer([payload for _, payload in items]))
        except BaseException as exc:  # handed to every waiting member
            self.error, answers = exc, [None] * len(items)
        self.calls += 1
        for (key, _), answer in zip(items, answers):
            self.answers[key] = answer
        self.pending.clear()
        self.cv.notify_all()

    def request(self, key, payload):
        with self.cv:
            self.pending[key] = payload
            if len(self.pending) >= len(self.active):
                self._run()
            while key not in self.answers:
                self.cv.wait()
            answer = self.answers.pop(key)
            if answer is None:
                raise self.error
            return answer


class _Lockstep(Rounds):
    """Evaluates the requests of up to :data:`LOCKSTEP_ROWS` concurrent local solves (threads)
    together (:class:`Rounds`): ONE call of :func:`lockstep_program` a round answers them all.
    Solve ``i`` always sits in row ``i`` (the free rows hold a copy of a pending design), so its
    numbers never depend on which other solves run."""

    def __init__(self, problem: Problem, n_solves: int):
        if n_solves > LOCKSTEP_ROWS:
            raise ValueError(f"lockstep: at most {LOCKSTEP_ROWS} solves side by side, got {n_solves}")
        self.program = lockstep_program(problem)
        self.dtype = jax.dtypes.canonicalize_dtype(np.float64)  # the precision the program runs in
        self.constrained = problem.constraints is not None
        super().__init__(self._answer, members=range(n_solves))

    def _answer(self, payloads: list) -> list:
        X = np.repeat(payloads[0][1][None], LOCKSTEP_ROWS, axis=0)
        for i, x in payloads:
            X[i] = x
        out = [np.asarray(a, dtype=np.float64) for a in jax.device_get(self.program(X))]
        return [tuple(a[i] for a in out) for i, _ in payloads]

    def finish(self, i: int) -> None:
        self.leave(i)

    def functions(self, i: int, base: LocalFunctions) -> LocalFunctions:
        """Solve ``i``'s :class:`LocalFunctions`: each design's answer is kept, so SLSQP's
        constraint calls at the design it just evaluated cost nothing."""
        last: dict = {}

        def at(x):
            # rounded as the program will see it, so that designs equal in its precision
            # share one answer
            x = np.asarray(x, dtype=self.dtype).astype(np.float64)
            if last.get("x") is None or not np.array_equal(last["x"], x):
                last["x"], last["out"] = x.copy(), self.request(i, (i, x))
            return last["out"]

        if not self.constrained:  # as local_functions: SLSQP then gets no constraint at all
            return dataclasses.replace(base, value_and_grad=lambda x: at(x)[:2],
                                       constraints=None, constraints_jac=None)
        return dataclasses.replace(base, value_and_grad=lambda x: at(x)[:2],
                                   constraints=lambda x: at(x)[2],
                                   constraints_jac=lambda x: at(x)[3])


def _side_by_side_solves(problem: Problem, starts, caps, solve_args: tuple,
                         mode: str = "lockstep") -> list[dict]:
    """``_sqp_solve`` from every start (cap ``caps[i]``), side by side in threads: through one
    :class:`_Lockstep` (``mode="lockstep"``) or each with the sequential programs on the
    host's CPU device (``"host_threads"``; XLA releases the GIL while a program runs, so the
    solves use a core each); the outputs in the order of ``starts``."""
    import threading

    base = local_functions(problem)
    step = _Lockstep(problem, len(starts)) if mode == "lockstep" else None
    cpu = jax.local_devices(backend="cpu")[0]
    outs: list = [None] * len(starts)

    def work(i):
        try:
            if step is None:
                with jax.default_device(cpu):
                    outs[i] = _sqp_solve(problem, base, starts[i], caps[i], *solve_args)
            else:
                outs[i] = _sqp_solve(problem, step.functions(i, base), starts[i], caps[i], *solve_args)
        except BaseException as exc:  # re-raised below, in the caller's thread
            outs[i] = exc
        finally:
            if step is not None:
                step.finish(i)

    threads = [threading.Thread(target=work, args=(i,), daemon=True) for i in range(len(starts))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for o in outs:
        if isinstance(o, BaseException):
            raise o
    for o in outs:
        o["lockstep_calls"] = 0 if step is None else step.calls
    return outs


def _batch_eval(fns: LocalFunctions, X: np.ndarray):
    """``fns.batch`` on (B, k) host designs, in chunks of ``fns.batch_rows`` rows (the last
    padded with copies of its first row): one compiled shape whatever B is; in one call when
    ``fns.batch_rows`` is None (a host evaluation, which pads by itself)."""
    n = X.shape[0]
    if fns.batch_rows is None:
        return tuple(np.asarray(a, dtype=np.float64) for a in fns.batch(np.asarray(X)))
    rows = fns.batch_rows
    out = []
    for start in range(0, n, rows):
        chunk = X[start:start + rows]
        pad = np.concatenate([chunk, np.repeat(chunk[:1], rows - chunk.shape[0], axis=0)])
        out.append([np.asarray(a, dtype=np.float64)[:chunk.shape[0]] for a in fns.batch(jnp.asarray(pad))])
    return tuple(np.concatenate(parts) for parts in zip(*out))


def _deb_best(f, v, tol):
    """Index of the best design by Deb's rules (host arrays)."""
    f = np.where(np.isnan(f), np.inf, f)
    v = np.where(np.isnan(v), np.inf, v)
    key = np.where(v <= tol, 0.0, v)
    return int(np.lexsort((f, key))[0])


def _sqp_solve(problem: Problem, fns: LocalFunctions, x0, max_evaluations: int,
               tolerance: float, max_iterations: int, constraint_tolerance: float) -> dict:
    """One SLSQP solve; returns a plain dict (x, f, violation, evaluations, ...)."""
    lower, upper = problem.lower, problem.upper
    x0 = np.clip(np.asarray(x0, dtype=np.float64), lower, upper)
    visited_x, visited_f = [], []
    n_cons = [0]
    trace = {"f": [], "evaluations": []}

    def fun(x):
        if len(visited_f) >= max_evaluations:
            raise _BudgetExhausted
        f, grad = fns.value_and_grad(x)  # host array: jit moves it; no eager dispatch
        f = float(f)
        grad = np.asarray(grad, dtype=np.float64)
        visited_x.append(np.array(x, dtype=np.float64))
        visited_f.append(f)
        if not (np.isfinite(f) and np.all(np.isfinite(grad))):
            raise _NonFinite
        return f, grad

    constraints = []
    if fns.constraints is not None:
        def cfun(x):
            n_cons[0] += 1
            return -np.asarray(fns.constraints(x), dtype=np.float64)

        def cjac(x):
            return -np.asarray(fns.constraints_jac(x), dtype=np.float64)

        constraints = [{"type": "ineq", "fun": cfun, "jac": cjac}]

    def callback(xk):
        # the accepted iterate was the last point evaluated (or one of the last few)
        for xv, fv in zip(reversed(visited_x[-8:]), reversed(visited_f[-8:])):
            if np.array_equal(xv, xk):
                trace["f"].append(fv)
                break
        else:
            trace["f"].append(np.nan)
        trace["evaluations"].append(len(visited_f))

    message, status = "", None
    try:
        res = scipy_minimize(fun, x0, jac=True, method="SLSQP", bounds=Bounds(lower, upper),
                             constraints=constraints, callback=callback,
                             options={"maxiter": int(max_iterations), "ftol": float(tolerance)})
        x_end = np.clip(np.asarray(res.x, dtype=np.float64), lower, upper)
        message, status = str(res.message), int(res.status)
        if res.success:
            termination = "converged"
        elif status == 9:
            termination = "max_iterations"
        else:
            termination = "failed"
    except _BudgetExhausted:
        x_end, termination, message = None, "max_evaluations", "evaluation cap reached"
    except _NonFinite:
        x_end, termination = None, "failed"
        message = (f"non-finite cost or gradient at x = {visited_x[-1].tolist()} (a singular "
                   "design?): stopped at the best design evaluated")

    # A converged run reports SLSQP's solution; an aborted or failed one its best evaluated
    # design by Deb's rules (never a worse final iterate). The re-evaluation of these points
    # for their violations is bookkeeping of already-evaluated designs and is not counted.
    if x_end is not None and termination == "converged":
        cand = x_end[None]
    else:
        cand = np.array(visited_x + ([x_end] if x_end is not None else []))
        if cand.size == 0:
            cand = x0[None]
    f_c, v_c, g_c = _batch_eval(fns, cand)
    best = _deb_best(f_c, v_c, constraint_tolerance)
    return {
        "x": cand[best], "f": float(f_c[best]), "violation": float(v_c[best]),
        "max_constraint": float(g_c[best]), "evaluations": len(visited_f),
        "constraint_evaluations": n_cons[0], "termination": termination, "message": message,
        "status": status, "start": x0,
        "feasible": bool(v_c[best] <= constraint_tolerance),
        "trace_f": np.asarray(trace["f"], dtype=float),
        "trace_evaluations": np.asarray(trace["evaluations"], dtype=int),
    }


def sqp(
    problem: Problem,
    x0=None,
    max_evaluations: int = 3000,
    tolerance: float = 1e-6,
    max_iterations: int = 1000,
    constraint_tolerance: float = 1e-6,
    local_solves: str = "sequential",
    gradients: str = "autodiff",
) -> Result:
    """Local SQP (SciPy SLSQP) from ``x0`` (default ``problem.x0``, else the box centre).
    ``local_solves``: :func:`local_solves_mode`. ``gradients``: :data:`GRADIENTS`
    (``"central_differences"``: :func:`difference_functions`, where ``local_solves`` does not
    apply, ``max_evaluations`` caps SLSQP's value-and-gradient calls and ``evaluations``
    counts the ``2 k + 1`` designs of each).

    Returns:
      :class:`Result`; ``history`` per SLSQP iteration (``best`` running minimum of the
      iterates' costs, ``mean`` the iterate's cost, ``evaluations`` cumulative). A solve that
      meets a non-finite cost or gradient (the hexapod cost's gradient is NaN at a singular
      design) stops there: termination ``"failed"``, ``extra["message"]`` says so, and the
      result is the best design it evaluated (so are MultiStart's and GlobalSearch's solves).
    """
    t0 = time.perf_counter()
    mode = local_solves_mode(local_solves)
    if x0 is None:
        x0 = problem.x0 if problem.x0 is not None else 0.5 * (problem.lower + problem.upper)
    args = (tolerance, max_iterations, constraint_tolerance)
    differences = checked_choice(gradients, GRADIENTS, "gradients") == "central_differences"
    if differences:
        out = _sqp_solve(problem, difference_functions(problem), x0, int(max_evaluations), *args)
        rows = 2 * problem.dim + 1  # designs per counted evaluation; the cap counts calls
        out["evaluations"] *= rows
        out["trace_evaluations"] = out["trace_evaluations"] * rows
        mode = "central_differences"
    elif mode in _SIDE_BY_SIDE:
        out = _side_by_side_solves(problem, [np.asarray(x0, dtype=np.float64)], [int(max_evaluations)],
                                   args, mode)[0]
    else:
        out = _sqp_solve(problem, local_functions(problem), x0, int(max_evaluations), *args)
    tf = out["trace_f"]
    with np.errstate(invalid="ignore"):
        best = np.fmin.accumulate(tf) if tf.size else tf
    return Result(
        x=out["x"], f=out["f"],
        history={"best": best, "mean": tf, "evaluations": out["trace_evaluations"]},
        evaluations=out["evaluations"], wall_time_s=time.perf_counter() - t0,
        termination=out["termination"], method="sqp", feasible=out["feasible"],
        extra={**{k: out[k] for k in ("violation", "max_constraint", "constraint_evaluations",
                                      "message", "status", "start")}, "local_solves": mode},
    )


def _random_starts(problem: Problem, key, n: int) -> np.ndarray:
    u = np.asarray(jax.random.uniform(as_key(key), (n, problem.dim), dtype=jnp.float32),
                   dtype=np.float64)
    return problem.lower + (problem.upper - problem.lower) * u


def _summarise_locals(locals_: list, tol: float):
    f = np.array([r["f"] for r in locals_])
    v = np.array([r["violation"] for r in locals_])
    best = _deb_best(f, v, tol)
    return best, f, v


def multistart_sqp(
    problem: Problem,
    key=None,
    n_points: int = 30,
    x0=None,
    max_evaluations: int | None = None,
    local_max_evaluations: int = 3000,
    tolerance: float = 1e-6,
    max_iterations: int = 1000,
    constraint_tolerance: float = 1e-6,
    local_solves: str = "sequential",
) -> Result:
    """MATLAB ``MultiStart``: ``n_points`` SLSQP solves, from ``x0`` (if any) and uniform points.

    Args:
      problem: the problem.
      key: PRNG key / seed for the random start points.
      n_points: number of start points including ``x0`` (source: 30).
      x0: overrides ``problem.x0``.
      max_evaluations: optional budget over all solves (later solves get what is left).
      local_max_evaluations: cap per local solve.
      tolerance, max_iterations, constraint_tolerance: as :func:`sqp`.
      local_solves: :func:`local_solves_mode`; ``"lockstep"`` runs the solves side by side
        (in rounds of :data:`LOCKSTEP_ROWS`), each with the cap it would have had alone (with
        ``max_evaluations`` set they run one after another, since each later solve gets what
        the earlier ones left).

    Returns:
      :class:`Result`; ``history`` per local solve (``best`` so far, ``mean`` = that solve's
      cost, ``evaluations`` cumulative); ``extra["local_solutions"]`` lists every solve.
    """
    t0 = time.perf_counter()
    if int(n_points) < 1:
        raise ValueError(f"multistart_sqp: n_points must be >= 1, got {n_points}")
    mode = local_solves_mode(local_solves)
    x0 = problem.x0 if x0 is None else np.asarray(x0, dtype=np.float64)
    n_random = int(n_points) - (0 if x0 is None else 1)
    starts = _random_starts(problem, key, max(n_random, 0))
    if x0 is not None:
        starts = np.concatenate([np.asarray(x0, dtype=np.float64)[None], starts], axis=0)
    locals_, used, termination = [], 0, None
    args = (tolerance, max_iterations, constraint_tolerance)
    if mode in _SIDE_BY_SIDE and max_evaluations is None:
        for r in range(0, len(starts), LOCKSTEP_ROWS):
            part = list(starts[r:r + LOCKSTEP_ROWS])
            locals_ += _side_by_side_solves(problem, part, [local_max_evaluations] * len(part),
                                            args, mode)
        used = sum(o["evaluations"] for o in locals_)
        starts = starts[:0]
    fns = local_functions(problem) if mode == "sequential" else None
    for start in starts:
        cap = local_max_evaluations
        if max_evaluations is not None:
            cap = min(cap, int(max_evaluations) - used)
            if cap <= 0:
                termination = "max_evaluations"
                break
        if fns is None:
            out = _side_by_side_solves(problem, [start], [cap], args, mode)[0]
        else:
            out = _sqp_solve(problem, fns, start, cap, *args)
        used += out["evaluations"]
        locals_.append(out)
    best, f, v = _summarise_locals(locals_, constraint_tolerance)
    if termination is None:
        termination = ("converged" if any(r["termination"] == "converged" for r in locals_)
                       else locals_[-1]["termination"])
    evals = np.cumsum([r["evaluations"] for r in locals_])
    running = np.minimum.accumulate(np.where(v <= constraint_tolerance, f, np.inf))
    return Result(
        x=locals_[best]["x"], f=locals_[best]["f"],
        history={"best": np.where(np.isfinite(running), running, np.nan), "mean": f,
                 "evaluations": evals},
        evaluations=int(used), wall_time_s=time.perf_counter() - t0,
        termination=termination, method="multistart", feasible=locals_[best]["feasible"],
        extra={"local_solutions": [_public(r) for r in locals_], "n_local_solves": len(locals_),
               "best_violation": float(v[best]), "local_solves": mode},
    )


def _public(r: dict) -> dict:
    keys = ("x", "f", "violation", "feasible", "evaluations", "termination", "start")
    return {k: r[k] for k in keys}


@dataclasses.dataclass
class _ScanState:
    """GlobalSearch's stage-two bookkeeping (step 5): basins, their wait counters, the
    local-solver threshold and its wait counter."""

    centers: list
    radii: list
    basin_f: list
    basin_wait: list
    threshold: float = np.inf
    wait_threshold: int = 0

    def copy(self) -> "_ScanState":
        return _ScanState(list(self.centers), list(self.radii), list(self.basin_f),
                          list(self.basin_wait), self.threshold, self.wait_threshold)


def _scan_point(st: _ScanState, p, score: float, distance_threshold_factor: float,
                basin_radius_factor: float, max_wait_cycle: int,
                penalty_threshold_factor: float) -> bool:
    """One stage-two trial point ``p`` (step 5): True when a local solve starts from it (the
    threshold then becomes its score and every counter resets; the caller adds the solve's
    basin), otherwise the counters and radii are updated and False is returned."""
    if st.centers:
        dist = np.linalg.norm(np.asarray(st.centers) - p, axis=1)
        inside = dist <= distance_threshold_factor * np.asarray(st.radii)
    else:
        inside = np.zeros((0,), dtype=bool)
    if score < st.threshold and not inside.any():
        st.threshold = float(score)
        st.wait_threshold = 0
        st.basin_wait = [0] * len(st.basin_wait)
        return True
    # counters count *consecutive* points: a basin not containing p, or a point scored below
    # the threshold, resets its counter (MATLAB's rules)
    for j in range(len(st.basin_wait)):
        st.basin_wait[j] = st.basin_wait[j] + 1 if inside[j] else 0
        if st.basin_wait[j] >= max_wait_cycle:
            st.radii[j] *= 1.0 - basin_radius_factor
            st.basin_wait[j] = 0
    if score >= st.threshold:
        st.wait_threshold += 1
        if st.wait_threshold >= max_wait_cycle:
            st.threshold += penalty_threshold_factor * (1.0 + abs(st.threshold))
            st.wait_threshold = 0
    else:
        st.wait_threshold = 0
    return False


def global_search(
    problem: Problem,
    key=None,
    trial_points: int = 10000,
    stage_one_points: int = 20,
    x0=None,
    penalty_factor: float = 1000.0,
    distance_threshold_factor: float = 0.75,
    basin_radius_factor: float = 0.2,
    max_wait_cycle: int = 20,
    penalty_threshold_factor: float = 0.2,
    max_local_solves: int | None = None,
    local_max_evaluations: int = 3000,
    tolerance: float = 1e-6,
    x_tolerance: float = 1e-6,
    max_iterations: int = 1000,
    constraint_tolerance: float = 1e-6,
    local_solves: str = "sequential",
    speculative_solves: int | None = None,
) -> Result:
    """A simplified MATLAB ``GlobalSearch`` with SLSQP as the local solver.

    Algorithm (MATLAB's, with the simplifications marked *):

    1. Local solve from ``x0`` (default ``problem.x0``, else the box centre).
    2. Trial points: ``trial_points`` designs, *uniform in the box (MATLAB: scatter search),
       scored in ONE batched call: ``score = f + penalty_factor * total violation``.
    3. Stage one: a local solve from the best-scoring of the first ``stage_one_points``.
    4. Basins: a sphere around each distinct local solution, radius = distance from its start
       point to it; solutions closer than ``x_tolerance * max(1, |x|)`` with costs within
       ``tolerance * max(1, |f|)`` are the same solution and merge (the radius grows to the
       larger one). The local-solver threshold starts at the lower score of the two start
       points.
    5. Stage two, the remaining trial points in order: a local solve starts from a point whose
       score is below the threshold and that lies outside every basin (distance >
       ``distance_threshold_factor * radius``); the threshold then becomes that point's score.
       Otherwise: a basin containing ``max_wait_cycle`` consecutive points shrinks by
       ``(1 - basin_radius_factor)``; ``max_wait_cycle`` consecutive points scored at or above
       the threshold raise it by ``penalty_threshold_factor * (1 + |threshold|)``; a local
       solve resets all counters.
    6. *``max_local_solves`` (default unlimited) caps the number of local solves.

    Each local solve depends on the ones before it (basins, threshold). ``local_solves``
    (:func:`local_solves_mode`) chooses how each evaluates; in ``"lockstep"`` mode the solves
    also run *speculatively*, ``speculative_solves`` (default :data:`LOCKSTEP_ROWS`; 1 = one
    after another) side by side: when the algorithm needs a solve it has not got, the scan
    goes on past it as if that solve added no basin, and the next start points it would
    then pick are solved together with it. The algorithm itself then goes on exactly as one
    after another, taking each solve it reaches from those already made (a solve's outcome
    depends only on its start point) and speculating afresh where the guess was wrong: the
    same local solves in the same order, in far fewer rounds of launches. Unused speculative
    solves are reported in ``extra`` only.

    Returns:
      :class:`Result`: ``evaluations`` = trial points + every local solve's evaluations;
      ``history`` per local solve; ``extra["local_solutions"]`` lists every solve,
      ``extra["trial_evaluations"]`` the batched ones, ``extra["speculative_evaluations"]``
      the evaluations of speculative solves the algorithm did not use and
      ``extra["solve_rounds"]`` the rounds of side-by-side solves.
    """
    t0 = time.perf_counter()
    if int(trial_points) < 1 or int(stage_one_points) < 1:
        raise ValueError("global_search: trial_points and stage_one_points must be >= 1")
    stage_one_points = min(int(stage_one_points), int(trial_points))
    mode = local_solves_mode(local_solves)
    if speculative_solves is None:
        speculative_solves = LOCKSTEP_ROWS if mode in _SIDE_BY_SIDE else 1
    speculative_solves = int(speculative_solves)
    if not 1 <= speculative_solves <= LOCKSTEP_ROWS or (mode == "sequential" and speculative_solves > 1):
        raise ValueError(f"global_search: speculative_solves must be 1..{LOCKSTEP_ROWS} in "
                         f"lockstep mode and 1 in sequential mode, got {speculative_solves} "
                         f"({mode})")
    fns = local_functions(problem)
    lower, upper = problem.lower, problem.upper
    x0 = problem.x0 if x0 is None else np.asarray(x0, dtype=np.float64)
    if x0 is None:
        x0 = 0.5 * (lower + upper)
    x0 = np.asarray(x0, dtype=np.float64)

    trials = _random_starts(problem, key, int(trial_points))
    f_t, v_t, _ = _batch_eval(fns, np.asarray(trials))
    score = np.where(np.isnan(f_t), np.inf, f_t) + penalty_factor * np.nan_to_num(v_t,
                                                                                nan=np.inf)
    f_0, v_0, _ = _batch_eval(fns, x0[None])
    score_x0 = float(f_0[0] + penalty_factor * v_0[0])  # x0's score: bookkeeping, not counted
    first = int(np.argmin(score[:stage_one_points]))
    cap = None if max_local_solves is None else int(max_local_solves)
    rules = (distance_threshold_factor, basin_radius_factor, max_wait_cycle,
             penalty_threshold_factor)
    args = (tolerance, max_iterations, constraint_tolerance)

    def start_of(k):
        return x0 if k == "x0" else trials[first] if k == "stage_one" else trials[k]

    def machine():
        """The algorithm, one local solve after another: yields (key, scan state after the
        trigger, next trial index, local solves so far) for each solve and is sent its
        outcome; returns (solve keys in order, state, whether the cap stopped it)."""
        st = _ScanState([], [], [], [])
        order: list = []

        def add_basin(k, out):
            order.append(k)
            r = float(np.linalg.norm(out["x"] - start_of(k)))
            for j, c in enumerate(st.centers):
                if (np.linalg.norm(out["x"] - c) <= x_tolerance * max(1.0, float(np.linalg.norm(c)))
                        and abs(out["f"] - st.basin_f[j]) <= tolerance * max(1.0, abs(st.basin_f[j]))):
                    st.radii[j] = max(st.radii[j], r)
                    return
            st.centers.append(out["x"])
            st.radii.append(r)
            st.basin_f.append(out["f"])
            st.basin_wait.append(0)

        add_basin("x0", (yield "x0", None, None, 0))
        add_basin("stage_one", (yield "stage_one", None, None, 1))
        st.threshold = min(score_x0, float(score[first]))
        for i in range(stage_one_points, len(trials)):
            if cap is not None and len(order) >= cap:
                return order, st, True
            if _scan_point(st, trials[i], score[i], *rules):
                add_basin(i, (yield i, st.copy(), i + 1, len(order)))
        return order, st, False

    def speculate(st, i_next, n_solves, room):
        """Up to ``room`` more start points (trial indices) the scan would pick from trial
        ``i_next`` on, given ``st`` and ``n_solves`` solves made, if no pending solve added a
        basin."""
        if st is None:  # before stage one: its threshold with no basin known yet
            picks = ["stage_one"] if room > 0 else []
            st = _ScanState([], [], [], [], min(score_x0, float(score[first])))
            i_next, n_solves = stage_one_points, 2
        else:
            st, picks = st.copy(), []
        for i in range(i_next, len(trials)):
            if len(picks) >= room or (cap is not None and n_solves + len(picks) >= cap):
                break
            if _scan_point(st, trials[i], score[i], *rules):
                picks.append(i)
        return picks

    solved: dict = {}
    rounds = 0

    def run_solves(keys):
        nonlocal rounds
        rounds += 1
        starts = [start_of(k) for k in keys]
        if mode in _SIDE_BY_SIDE:
            outs = _side_by_side_solves(problem, starts, [local_max_evaluations] * len(keys), args,
                                        mode)
        else:
            outs = [_sqp_solve(problem, fns, s, local_max_evaluations, *args) for s in starts]
        solved.update(zip(keys, outs))

    gen = machine()
    request = next(gen)
    try:
        while True:
            k, st, i_next, n_solves = request
            if k not in solved:
                more = speculate(st, i_next, n_solves + 1, speculative_solves - 1)
                run_solves([k] + [m for m in more if m != k and m not in solved])
            request = gen.send(solved[k])
    except StopIteration as stop:
        order, st, budget_hit = stop.value

    locals_ = [solved[k] for k in order]
    best, f, v = _summarise_locals(locals_, constraint_tolerance)
    local_evals = int(sum(r["evaluations"] for r in locals_))
    used = set(order)
    wasted = int(sum(o["evaluations"] for k, o in solved.items() if k not in used))
    evals = int(trial_points) + np.cumsum([r["evaluations"] for r in locals_])
    running = np.minimum.accumulate(np.where(v <= constraint_tolerance, f, np.inf))
    if budget_hit:
        termination = "max_iterations"
    elif any(r["termination"] == "converged" for r in locals_):
        termination = "converged"
    else:
        termination = locals_[best]["termination"]
    return Result(
        x=locals_[best]["x"], f=locals_[best]["f"],
        history={"best": np.where(np.isfinite(running), running, np.nan), "mean": f,
                 "evaluations": evals},
        evaluations=int(trial_points) + local_evals, wall_time_s=time.perf_counter() - t0,
        termination=termination, method="global_search", feasible=locals_[best]["feasible"],
        extra={"local_solutions": [_public(r) for r in locals_],
               "n_local_solves": len(locals_), "trial_evaluations": int(trial_points),
               "local_evaluations": local_evals, "n_basins": len(st.centers),
               "best_violation": float(v[best]), "local_solves": mode,
               "speculative_solves": speculative_solves, "solve_rounds": rounds,
               "speculative_evaluations": wasted,
               "unused_speculative_solves": len(solved) - len(order)},
    )
