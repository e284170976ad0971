"""The hexapod design problem (SPEC §2.2) as a :class:`~diffcell.optim.Problem`.

The one small adapter between :mod:`diffcell.hexapod` and the optimisers (ARCHITECTURE:
"optim/ knows only a Problem"). One call of the evaluator on a batch of designs gives
everything the optimisers need, through :attr:`Problem.fused`:

* ``cost``: ``F = k1 W1 + k2 W2`` (``W1`` mean leg-force norm, N; ``W2 = -V_W``, m^3);
* ``constraints`` (B, 3), feasible where ``<= 0``, each scaled to be dimensionless and O(1)
  so that Deb's rules (which sum violations) weigh them alike:

  ``leg_range``   ``-min_leg_margin / stroke``: some leg leaves ``[l_min, l_max]`` along the
                  case when positive (stroke ``l_max - l_min``, 0.25 m);
  ``singularity`` ``(c_min - min_inverse_condition) / c_min``: the Jacobian's inverse condition
                  number drops below ``c_min`` (default 1e-3, the evaluator's threshold);
  ``bounds``      the largest bound excess over the variable's fixed range (zero for every
                  family with a fixed box; GD2+6's side-dependent edge bounds otherwise);

* ``objectives`` (B, 2): ``(W1, -V_W)`` for NSGA-II (minimise leg forces, maximise the
  workspace).

The evaluator is a choice of the problem: ``"analytic"`` (default: :func:`diffcell.hexapod.
design.evaluate`, inverse dynamics plus Gosselin's workspace) or ``"mjx"`` (the leg forces from a
forward simulation of the closed-chain MJX model, as the source's SimMechanics model did; the
workspace and the kinematic constraints stay analytic, they involve no dynamics).
:func:`reevaluate` evaluates finished designs with either evaluator on the host, so a sweep can
report both.

The sweep engine's side (:mod:`diffcell.jobs.engine`): :class:`DesignRequest` and
:class:`SharedDesignEvaluation`, which evaluates the designs of many runs -- any families, cases
and weights -- through the ONE compiled analytic program of the ``joints`` pseudo-family
(:func:`shared_joints_runner`).
"""

from __future__ import annotations

import dataclasses
import functools
import threading
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.hexapod.bodies import WORKOBJECT, Payload
from diffcell.hexapod.cases import CASES, Case, case_study, compress_case
from diffcell.hexapod.design import evaluate
from diffcell.hexapod.geometry import LEG_LENGTH_RANGE, Geometry, geometry
from diffcell.hexapod.kinematics import inverse_condition_number, leg_lengths
from diffcell.hexapod.workspace import DEFAULT_FLOOR, checked_floor, workspace_volume

from diffcell.optim.problem import EVALUATION_LAYOUTS, Problem, checked_choice, evaluation_layout
from diffcell.optim.strategy import Evaluation

__all__ = [
    "CONSTRAINT_NAMES",
    "EVALUATORS",
    "HexapodModel",
    "hexapod_model",
    "hexapod_problem",
    "gd26_inner_bounds",
    "reevaluate",
    "REPORT_FIELDS",
    "JOINTS",
    "REEVALUATE_CHUNK",
    "case_arguments",
    "joints_of",
    "reevaluate_joints",
    "EVALUATION_LAYOUTS",
    "SHARED_ROWS",
    "evaluation_layout",
    "shared_joints_runner",
    "shared_cost_and_constraints",
    "host_constraints",

    "DesignRequest",
    "SharedDesignEvaluation",
]

CONSTRAINT_NAMES = ("leg_range", "singularity", "bounds")
EVALUATORS = ("analytic", "mjx")
# Per-design numbers reported by :func:`reevaluate` (and by the sweep's result.json).
REPORT_FIELDS = ("F", "W1", "W2", "V_W", "max_force_positioning", "max_force_manufacturing",
                 "min_leg_margin", "min_inverse_condition", "feasible")


def _joints_build(p):
    return p[:18].reshape(6, 3), p[18:].reshape(6, 3)


_JOINTS_LO, _JOINTS_HI = -np.full(36, 10.0), np.full(36, 10.0)
# A pseudo-family whose 36 variables are the joint centres themselves (A then B, row-major, m):
# every family's designs evaluate through ONE compiled program per case (re-evaluations,
# cross-case tables and figures), whatever family they come from. Its box is a mere container;
# each family's own bounds are checked on the family's variables.
JOINTS = Geometry("joints", tuple(f"{ab}{i + 1}_{c}" for ab in "AB" for i in range(6) for c in "xyz"),
                  _JOINTS_LO, _JOINTS_HI, np.zeros(36), _joints_build,
                  lambda p: (jnp.asarray(_JOINTS_LO, jnp.result_type(p, float)),
                             jnp.asarray(_JOINTS_HI, jnp.result_type(p, float))), False)


def _family(name: str) -> Geometry:
    return JOINTS if name == "joints" else geometry(name)


def _as_case(case: str, dt: float, payload: Payload, dtype) -> Case:
    c = case_study(case, dt, payload)
    return jax.tree_util.tree_map(
        lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, c)


def _bound_excess(g: Geometry, x):
    """Largest excess of ``x`` (k,) over its (possibly side-dependent) bounds, in units of
    the variable's fixed range; <= 0 inside."""
    lo, hi = g.bounds(x)
    width = jnp.asarray(g.upper - g.lower, x.dtype)
    return jnp.max(jnp.maximum(lo - x, x - hi) / width)


@dataclasses.dataclass(frozen=True, eq=False)
class HexapodModel:
    """Batched hexapod design evaluation of one family along one case (pure JAX).

    ``evaluate(x (B, k), k1, k2) -> dict`` of (B,) arrays: the :data:`REPORT_FIELDS` plus
    ``constraints`` (B, 3) and ``objectives`` (B, 2). ``k1``, ``k2`` may be traced (a sweep
    vmaps over them). Build with :func:`hexapod_model`.

    ``evaluate_case(x, k1, k2, case_args)`` is the same evaluation with the case as a traced
    argument: ``case_args`` is the ``case_args`` of any case's model at the same ``dt`` (every
    case is padded to one length; analytic: :func:`case_arguments`),
    so one compiled program serves every case study -- a sweep batches the runs of cases I and
    II of a family together, and re-evaluates designs on every case with one program.
    ``case_args`` holds this model's own case in that form (``evaluate`` is
    ``evaluate_case(..., case_args)``). The same function object is shared by every case of a
    family and settings, so compiled programs keyed on it are shared too.

    ``constraints_case(x (B, k), case_args) -> (B, 3)`` (analytic evaluator only): the
    ``constraints`` alone, from the kinematics (leg lengths along the case, the Jacobian's
    conditioning, the bounds) without the leg forces and the workspace, which they do not
    depend on -- the same operations as ``evaluate_case``'s, so the same numbers. The SQP
    baselines differentiate it (a Jacobian of the whole evaluation was the sweep's slowest
    compile).

    ``joints_runner`` (analytic evaluator only): the host-side runner of the same evaluation
    for designs of any family given as joints (:func:`shared_joints_runner`, one compiled
    program for every family; :func:`shared_cost_and_constraints`).
    """

    geometry: Geometry
    case: Case
    evaluator: str
    evaluate: Callable
    leg_range: tuple[float, float]
    min_inverse_condition: float
    evaluate_case: Callable | None = None
    case_args: Any = None
    constraints_case: Callable | None = None
    joints_runner: Any = None


def _pad_case(case: Case, n: int) -> Case:
    """``case`` (compressed, with weights) padded to ``n`` samples by repeating its last
    sample with weight 0 and both phase flags off: every sum, maximum and minimum that
    :func:`diffcell.hexapod.design.evaluate` reports is unchanged. ``name`` is dropped (it is
    static pytree metadata: equal names keep one compiled program for every case)."""
    pad = n - case.t.shape[0]

    def rep(x, fill=None):
        tail = (jnp.repeat(x[-1:], pad, axis=0) if fill is None
                else jnp.full((pad,) + x.shape[1:], fill, x.dtype))
        return jnp.concatenate([x, tail])

    return Case(t=rep(case.t), pose=rep(case.pose), velocity=rep(case.velocity),
                acceleration=rep(case.acceleration), force=rep(case.force),
                force_point=case.force_point, positioning=rep(case.positioning, False),
                manufacturing=rep(case.manufacturing, False), weight=rep(case.weight, 0.0), name="")


CONDITION_STRIDE = 10  # the evaluator's default: conditioning checked every 10th sample


@functools.lru_cache(maxsize=64)
def case_arguments(case: str, dt: float = 0.01, payload: Payload = WORKOBJECT,
                   float64: bool | None = None) -> tuple[Case, jax.Array]:
    """Case ``case`` as a traced argument of :attr:`HexapodModel.evaluate_case`:
    ``(padded case, conditioning poses (C, 6))``.

    The case is compressed (:func:`~diffcell.hexapod.cases.compress_case`) and padded (exactly,
    see ``_pad_case``) to the longest compressed case of :data:`~diffcell.hexapod.cases.CASES`
    at this ``dt``; the conditioning poses are the compressed case's every
    ``CONDITION_STRIDE``-th pose, padded by repeating the last one, so the evaluation checks
    exactly the poses it checks for the unpadded case. Every case at one ``dt`` gives arrays
    of the same shapes, hence one compiled program.
    """
    x64 = jax.config.jax_enable_x64 if float64 is None else bool(float64)
    dtype = jnp.float64 if x64 else jnp.float32
    compressed = {c: compress_case(_as_case(c, dt, payload, dtype)) for c in CASES}
    n = max(c.t.shape[0] for c in compressed.values())
    n_cond = max(c.pose[::CONDITION_STRIDE].shape[0] for c in compressed.values())
    own = compressed[case]
    cond = own.pose[::CONDITION_STRIDE]
    cond = jnp.concatenate([cond, jnp.repeat(cond[-1:], n_cond - cond.shape[0], axis=0)])
    return _pad_case(own, n), cond


def _constraints(g: Geometry, x, margin, inv_cond, leg_range, c_min):
    stroke = leg_range[1] - leg_range[0]
    return jnp.stack([-margin / stroke, (c_min - inv_cond) / c_min,
                      jax.vmap(lambda p: _bound_excess(g, p))(x)], axis=-1)


@functools.lru_cache(maxsize=64)
def hexapod_model(geometry_name: str, case: str = "I", *, evaluator: str = "analytic",
                  dt: float = 0.01, n_slices: int = 48, leg_range=LEG_LENGTH_RANGE,
                  min_inverse_condition: float = 1e-3, payload: Payload = WORKOBJECT,
                  float64: bool | None = None, mjx_options: tuple = (),
                  workspace_floor: str = DEFAULT_FLOOR) -> HexapodModel:
    """The batched evaluation of family ``geometry_name`` along ``case``.

    Args:
      geometry_name: ``"sg4"``, ``"sg8"``, ``"oa12"``, ``"gd26"``, ``"gd26u"``, ``"msp6"``, or
        ``"joints"`` (variables: the joint centres ``A``, ``B`` flattened, (36,) m; any family).
      case: ``"I"``, ``"II"``, ``"traj2"``, ``"robust"`` (sampled every ``dt`` s).
      evaluator: ``"analytic"`` or ``"mjx"`` (see the module docstring).
      n_slices: workspace slices (Gosselin's method).
      leg_range: (l_min, l_max) m. min_inverse_condition: singularity threshold.
      float64: dtype of the case samples (default: JAX's x64 flag).
      mjx_options: ``(name, value)`` pairs for the MJCF builder (e.g. ``(("timestep", 0.002),)``)
        when ``evaluator="mjx"``.
      workspace_floor: the workspace volume's floor, ``"shell_centres"`` or ``"base_plane"``
        (:data:`diffcell.hexapod.workspace.WORKSPACE_FLOORS`).

    Cached: the same arguments give the same object, so compiled programs are reused.
    """
    if evaluator not in EVALUATORS:
        raise ValueError(f"unknown evaluator {evaluator!r}: expected one of {EVALUATORS}")
    checked_floor(workspace_floor, "workspace_floor")
    g = _family(geometry_name)
    x64 = jax.config.jax_enable_x64 if float64 is None else bool(float64)
    dtype = jnp.float64 if x64 else jnp.float32
    c = _as_case(case, dt, payload, dtype)
    leg_range = (float(leg_range[0]), float(leg_range[1]))
    c_min = float(min_inverse_condition)

    if evaluator == "analytic":
        batch_case = _analytic_batch(geometry_name, n_slices, leg_range, c_min, payload,
                                     workspace_floor)
        args = case_arguments(case, float(dt), payload, x64)

        def batch(x, k1, k2):
            return batch_case(x, k1, k2, args)

        return HexapodModel(geometry=g, case=c, evaluator=evaluator, evaluate=batch,
                            leg_range=leg_range, min_inverse_condition=c_min,
                            evaluate_case=batch_case, case_args=args,
                            constraints_case=_analytic_constraints(geometry_name, leg_range, c_min),
                            joints_runner=shared_joints_runner(n_slices, leg_range, c_min, payload,
                                                               workspace_floor))
    batch_case = _mjx_batch(geometry_name, float(dt), payload, leg_range, c_min, n_slices,
                            tuple(mjx_options), workspace_floor)
    args = _mjx_case_arguments(case, float(dt), payload, x64)

    def batch(x, k1, k2):
        return batch_case(x, k1, k2, args)

    return HexapodModel(geometry=g, case=c, evaluator=evaluator, evaluate=batch,
                        leg_range=leg_range, min_inverse_condition=c_min,
                        evaluate_case=batch_case, case_args=args)


@functools.lru_cache(maxsize=64)
def _mjx_case_arguments(case: str, dt: float, payload: Payload, float64: bool):
    """Case ``case`` for the MJX evaluator's ``evaluate_case``: ``(case, weight (T,),
    conditioning poses (C, 6))``, NOT compressed (the simulation runs in time) and padded to
    the longest case of :data:`CASES` at this ``dt`` by holding the last sample (weight 0, phase
    flags off). The simulation is causal, so the padded tail changes no real sample's force."""
    dtype = jnp.float64 if float64 else jnp.float32
    cases = {c: _as_case(c, dt, payload, dtype) for c in CASES}
    n = max(c.t.shape[0] for c in cases.values())
    n_cond = max(c.pose[::CONDITION_STRIDE].shape[0] for c in cases.values())
    own = cases[case]
    weight = jnp.concatenate([jnp.ones(own.t.shape[0], dtype), jnp.zeros(n - own.t.shape[0], dtype)])
    cond = own.pose[::CONDITION_STRIDE]
    cond = jnp.concatenate([cond, jnp.repeat(cond[-1:], n_cond - cond.shape[0], axis=0)])
    padded = _pad_case(dataclasses.replace(own, weight=weight[:own.t.shape[0]]), n)
    return padded, cond


@functools.lru_cache(maxsize=64)
def _analytic_batch(geometry_name: str, n_slices: int, leg_range: tuple, c_min: float,
                    payload: Payload, workspace_floor: str = DEFAULT_FLOOR) -> Callable:
    """``batch_case(x (B, k), k1, k2, case_args)``: the analytic evaluation with the case as an
    argument (:func:`case_arguments`); one function object per family and settings."""
    g = _family(geometry_name)

    def one(p, k1, k2, case, cond):
        return evaluate(g, p, case, k1, k2, payload, leg_range, n_slices=n_slices,
                        min_inverse_condition=c_min, compress=False, condition_poses=cond,
                        workspace_floor=workspace_floor)

    def batch_case(x, k1, k2, case_args):
        case, cond = case_args
        ev = jax.vmap(one, in_axes=(0, None, None, None, None))(x, k1, k2, case, cond)
        out = {f: getattr(ev, f) for f in REPORT_FIELDS}
        out["constraints"] = _constraints(g, x, ev.min_leg_margin, ev.min_inverse_condition,
                                          leg_range, c_min)
        out["objectives"] = jnp.stack([ev.W1, -ev.V_W], axis=-1)
        return out

    return batch_case


SHARED_ROWS = 19
"""Rows of one call of the shared program (:func:`shared_joints_runner`): a divisor of the SG4
GA's 57 children, and on the 2-core CPU within 7 % of the per-row time of 57- and 114-row
blocks (0.72 against 0.67 ms, SG4 case I at the thesis sampling), so a batch of any size wastes
at most 18 padded rows."""
_SHARED_FIELDS = ("F", "W1", "V_W", "max_force_positioning", "max_force_manufacturing",
                  "min_leg_margin", "min_inverse_condition")


class _SharedJoints:
    """The shared analytic evaluation on the host: designs given as joints ``J`` (N, 36), each
    row with its own weights, one case per call, evaluated in blocks of :data:`SHARED_ROWS`
    rows by one compiled program per dtype and case shape (compiled once, under a lock: the
    sweep's lanes call it from several threads). A row's numbers do not depend on the other
    rows of its block (checked in tests)."""

    def __init__(self, n_slices: int, leg_range: tuple, c_min: float, payload: Payload,
                 workspace_floor: str = DEFAULT_FLOOR):
        batch_case = _analytic_batch("joints", n_slices, leg_range, c_min, payload, workspace_floor)

        def block(J, k1, k2, case_args):
            def row(j, a, b):
                out = batch_case(j[None], a, b, case_args)
                return tuple(out[f][0] for f in _SHARED_FIELDS)
            return jax.vmap(row)(J, k1, k2)

        self.block = block
        self._programs: dict = {}
        self._lock = threading.Lock()

    def program(self, dtype, case_args, rows: int = SHARED_ROWS) -> Callable:
        leaves, tree = jax.tree_util.tree_flatten(case_args)
        key = (np.dtype(dtype), int(rows), tree,
               tuple((np.shape(a), np.dtype(a.dtype)) for a in leaves))
        exe = self._programs.get(key)
        if exe is None:
            with self._lock:
                exe = self._programs.get(key)
                if exe is None:
                    weights = jax.ShapeDtypeStruct((rows,), dtype)
                    shapes = jax.tree_util.tree_map(
                        lambda a: jax.ShapeDtypeStruct(np.shape(a), a.dtype), case_args)
                    exe = jax.jit(self.block).lower(
                        jax.ShapeDtypeStruct((rows, 36), dtype), weights, weights, shapes).compile()
                    self._programs[key] = exe
        return exe

    def __call__(self, J, k1, k2, case_args, rows: int = SHARED_ROWS) -> tuple[np.ndarray, ...]:
        """``J`` (N, 36), ``k1``, ``k2`` (N,) or scalars, one case -> the fields of
        ``_SHARED_FIELDS``, each (N,) NumPy in ``J``'s dtype; in blocks of ``rows`` rows (one
        compiled program per block size; a row's numbers depend on the block size at most in
        the last bits, never on the other rows)."""
        J = np.asarray(J)
        n = J.shape[0]
        rows = int(rows)
        k1 = np.broadcast_to(np.asarray(k1, J.dtype), (n,))
        k2 = np.broadcast_to(np.asarray(k2, J.dtype), (n,))
        exe = self.program(J.dtype, case_args, rows)
        m = -(-n // rows) * rows
        pad = lambda a: np.concatenate([a, np.repeat(a[-1:], m - n, axis=0)])  # noqa: E731
        J, k1, k2 = pad(J), pad(k1), pad(k2)

        def block(i):
            out = exe(J[i:i + rows], k1[i:i + rows], k2[i:i + rows], case_args)
            return [np.asarray(a) for a in out]

        starts = range(0, m, rows)
        # A block runs on one core (19 rows are too few for XLA to split), and one device runs
        # its calls one after another: the blocks of a call go to a thread per core, so that a
        # sweep's last lane alone still keeps every core busy. Each block is the same program
        # on the same rows, so the numbers are those of one after another.
        outs = list(_block_pool().map(block, starts)) if len(starts) > 1 else [block(0)]
        return tuple(np.concatenate([o[f] for o in outs])[:n] for f in range(len(_SHARED_FIELDS)))


@functools.lru_cache(maxsize=1)
def _block_pool():
    """Threads for the shared program's blocks (:meth:`_SharedJoints.__call__`), one per core."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    return ThreadPoolExecutor(max(1, min(os.cpu_count() or 1, 8)), thread_name_prefix="shared-blocks")


def shared_joints_runner(n_slices: int = 48, leg_range: tuple = LEG_LENGTH_RANGE,
                         min_inverse_condition: float = 1e-3,
                         payload: Payload = WORKOBJECT,
                         workspace_floor: str = DEFAULT_FLOOR) -> _SharedJoints:
    """The host-side runner of the shared analytic evaluation (:func:`evaluation_layout`) for
    these settings: ``runner(J (N, 36), k1, k2, case_args) -> (F, W1, V_W,
    max_force_positioning, max_force_manufacturing, min_leg_margin, min_inverse_condition)``,
    each (N,) NumPy (``case_args``: :func:`case_arguments`). One per settings (however they
    are passed), so every caller shares its compiled program."""
    return _shared_joints_runner(int(n_slices), (float(leg_range[0]), float(leg_range[1])),
                                 float(min_inverse_condition), payload, str(workspace_floor))


@functools.lru_cache(maxsize=16)
def _shared_joints_runner(n_slices: int, leg_range: tuple, c_min: float, payload: Payload,
                          workspace_floor: str) -> _SharedJoints:
    return _SharedJoints(n_slices, leg_range, c_min, payload, workspace_floor)


@functools.lru_cache(maxsize=64)
def host_constraints(geometry_name: str, leg_range: tuple, c_min: float) -> Callable:
    """``(X (N, k), min_leg_margin (N,), min_inverse_condition (N,)) -> constraints (N, 3)``
    of family ``geometry_name``, jitted: the constraints of :attr:`HexapodModel.evaluate`
    from the shared evaluation's numbers (:func:`shared_cost_and_constraints`)."""
    g = _family(geometry_name)
    return jax.jit(lambda X, margin, inv: _constraints(g, X, margin, inv, leg_range, c_min))


def shared_cost_and_constraints(model: HexapodModel, k1, k2, case_args,
                                objectives: bool = False, rows: int = SHARED_ROWS) -> Callable:
    """A host function ``X (N, k) NumPy -> (F (N,), constraints (N, 3))`` NumPy: the cost
    and constraints of :attr:`HexapodModel.evaluate_case` (analytic evaluator) through the
    shared program (:func:`shared_joints_runner`), for one weighting and case: the
    problem's :attr:`~diffcell.optim.Problem.host_cost_and_constraints` with
    ``evaluation="shared"``. With ``objectives=True``: ``X -> (objectives (N, 2) = (W1, -V_W),
    constraints, F)``. Every program runs in blocks of ``rows`` rows (a CPU's
    :data:`SHARED_ROWS`; a GPU wants a whole call in one block); a row's numbers depend on
    ``rows`` at most in the last bits."""
    rows = int(rows)
    if model.joints_runner is None:
        raise ValueError(f"the shared evaluation needs the analytic evaluator, not {model.evaluator!r}")
    g = model.geometry
    build = host_build(g.name)
    constraints = host_constraints(g.name, model.leg_range, model.min_inverse_condition)

    def evaluate(X):
        X = np.asarray(X)
        n = X.shape[0]
        # the family's own programs (joints, constraints) run in blocks of ``rows`` too:
        # one compiled shape each, whatever the batch (the two-stage GA's vary every call)
        m = -(-n // rows) * rows
        Xp = np.concatenate([X, np.repeat(X[-1:], m - n, axis=0)])
        blocks = [Xp[i:i + rows] for i in range(0, m, rows)]
        J = np.concatenate([np.concatenate([np.asarray(A).reshape(rows, -1),
                                            np.asarray(B).reshape(rows, -1)], axis=1)
                            for A, B, _ in map(build, blocks)])
        F, W1, V, _, _, margin, inv_cond = model.joints_runner(J, k1, k2, case_args, rows)
        g = np.concatenate([np.asarray(constraints(b, margin[i:i + rows], inv_cond[i:i + rows]))
                            for b, i in zip(blocks, range(0, m, rows))])
        F, W1, V, g = F[:n], W1[:n], V[:n], g[:n]
        return (np.stack([W1, -V], axis=-1), g, F) if objectives else (F, g)

    return evaluate


@jax.custom_jvp
def _min_inverse_condition(A, B, poses):
    """Smallest ``sigma_min / sigma_max`` () of the geometric Jacobian over ``poses`` (S, 6):
    the evaluator's number (:func:`~diffcell.hexapod.newton_euler.inverse_condition_numbers`,
    Jacobi rotations), with the derivative from the SVD, ``d sigma_i = u_i^T dJ v_i``.

    Why: differentiating through the unrolled Jacobi sweeps compiled for ~40 CPU-seconds
    (forward mode; ~60 s reverse); the SVD route is a LAPACK call and a few products.
    """
    from diffcell.hexapod import newton_euler as ne

    return jnp.min(ne.inverse_condition_numbers(A, B, poses))


@_min_inverse_condition.defjvp
def _min_inverse_condition_jvp(primals, tangents):
    from diffcell.hexapod.kinematics import jacobian

    A, B, poses = primals
    value = _min_inverse_condition(A, B, poses)
    J, dJ = jax.jvp(lambda A, B, P: jax.vmap(lambda p: jacobian(A, B, p))(P), primals, tangents)
    U, s, Vt = jnp.linalg.svd(J)  # (S, 6, 6), s descending
    ds = jnp.einsum("sji,sjk,sik->si", U, dJ, Vt)  # u_i^T dJ v_i, (S, 6)
    ratio = s[:, -1] / s[:, 0]
    d_ratio = (ds[:, -1] * s[:, 0] - s[:, -1] * ds[:, 0]) / s[:, 0] ** 2
    return value, d_ratio[jnp.argmin(ratio)]


@functools.lru_cache(maxsize=64)
def _analytic_constraints(geometry_name: str, leg_range: tuple, c_min: float) -> Callable:
    """``constraints_case(x (B, k), case_args) -> (B, 3)``: :func:`_analytic_batch`'s
    ``constraints`` from the kinematics alone.

    The leg lengths are computed by the operations of
    :func:`~diffcell.hexapod.newton_euler.leg_forces_and_lengths` (which the evaluation uses),
    the smallest margin over the samples of positive weight as in
    :func:`~diffcell.hexapod.design.evaluate`, the conditioning by the same
    :func:`~diffcell.hexapod.newton_euler.inverse_condition_numbers` at the same poses.
    """
    from diffcell.hexapod import newton_euler as ne

    g = _family(geometry_name)
    l_min, l_max = leg_range

    def one(p, case, cond):
        A, B = g.build(p)
        motion = ne.platform_motion(case.pose, case.velocity, case.acceleration)
        col = lambda v: v[:, None]  # noqa: E731  (S,) -> (S, 1), against the legs (6,)
        Rc = tuple(tuple(col(e) for e in row) for row in ne._rows(motion["R"]))
        r = ne._matvec(Rc, ne._split(B))
        d = ne._sub(ne._add(tuple(col(e) for e in ne._split(motion["p"])), r), ne._split(A))
        lengths = jnp.sqrt(ne._dot(d, d))  # (S, 6)
        m = jnp.min(jnp.minimum(lengths - l_min, l_max - lengths), axis=-1)
        margin = jnp.minimum(jnp.asarray(jnp.inf, A.dtype),
                             jnp.min(jnp.where(case.weight > 0, m, jnp.inf)))
        return margin, _min_inverse_condition(A, B, cond)

    def constraints_case(x, case_args):
        case, cond = case_args
        margin, inv_cond = jax.vmap(one, in_axes=(0, None, None))(x, case, cond)
        return _constraints(g, x, margin, inv_cond, leg_range, c_min)

    return constraints_case


@functools.lru_cache(maxsize=64)
def _mjx_batch(geometry_name: str, dt_case: float, payload, leg_range, c_min, n_slices,
               mjcf_options: tuple, workspace_floor: str = DEFAULT_FLOOR):
    """``batch_case(x, k1, k2, case_args)`` with the leg forces from the MJX forward simulation
    (``case_args`` from ``_mjx_case_arguments``: one program for every case)."""
    from diffcell.mjcf import hexapod as hx

    g = _family(geometry_name)
    x0 = np.asarray(g.x0) if g is not JOINTS else np.concatenate(
        [np.asarray(a).ravel() for a in geometry("sg4").build(jnp.asarray(geometry("sg4").x0))])
    A0, B0 = (np.asarray(a) for a in g.build(jnp.asarray(x0)))
    # The unbatched template straight from MuJoCo's compiler (no JAX program: the batched
    # design fields of hx.batched_models_from_joints cost ~5 CPU-seconds to compile on a CPU,
    # and batch_case below overwrites every design-dependent entry anyway).
    template, mj = hx.model_template(A0, B0, payload, hx.INITIAL_POSE, **dict(mjcf_options))
    home_pose = np.asarray(hx.INITIAL_POSE, float)
    models0 = hx.HexapodModels(model=template, A=A0[None], B=B0[None], template=mj,
                               home_pose=home_pose, payload=payload)
    home = jnp.asarray(home_pose, template.body_pos.dtype)
    fields_of = jax.vmap(hx.design_fields, in_axes=(None, 0, 0, None, None))
    l_min, l_max = leg_range

    def batch_case(x, k1, k2, case_args):
        c, cond = case_args
        w = c.weight
        dt = template.body_pos.dtype
        A, B = jax.vmap(g.build)(x.astype(dt))
        models = dataclasses.replace(models0, model=template.tree_replace(
            fields_of(template, A, B, payload, home)), A=A, B=B)
        # simulate_case reads the sample interval from the case's times, which are traced here
        # the padded tail (weight 0, phase flags off: it enters no number) is not simulated
        sim = hx.simulate_leg_forces(models, c.pose, dt=dt_case, forces=c.force,
                                     force_point=c.force_point, trajectory_rates=c.velocity,
                                     n_samples=jnp.sum(w > 0))
        tau = sim.leg_force.astype(x.dtype)  # (B, T, 6)
        tau = jnp.nan_to_num(tau, nan=1e6, posinf=1e6, neginf=-1e6)
        W1 = jnp.sum(w * jnp.linalg.norm(tau, axis=-1), axis=-1) / jnp.sum(w)
        absmax = jnp.max(jnp.abs(tau), axis=-1)
        max_pos = jnp.max(jnp.where(c.positioning, absmax, 0.0), axis=-1)
        max_man = jnp.max(jnp.where(c.manufacturing, absmax, 0.0), axis=-1)

        def kinematics(Ai, Bi):
            lengths = jax.vmap(lambda p: leg_lengths(Ai, Bi, p))(c.pose)
            margin = jnp.min(jnp.minimum(lengths - l_min, l_max - lengths))
            inv = jnp.min(jax.vmap(lambda p: inverse_condition_number(Ai, Bi, p))(cond))
            return margin, inv, workspace_volume(Ai, Bi, l_min, l_max, n_slices=n_slices,
                                                 floor=workspace_floor)

        margin, inv_cond, V = jax.vmap(kinematics)(A.astype(x.dtype), B.astype(x.dtype))
        cons = _constraints(g, x, margin, inv_cond, leg_range, c_min)
        return {"F": k1 * W1 - k2 * V, "W1": W1, "W2": -V, "V_W": V,
                "max_force_positioning": max_pos, "max_force_manufacturing": max_man,
                "min_leg_margin": margin, "min_inverse_condition": inv_cond,
                "feasible": jnp.all(cons <= 0, axis=-1),
                "constraints": cons, "objectives": jnp.stack([W1, -V], axis=-1)}

    return batch_case


@functools.lru_cache(maxsize=64)
def _cached_problem(geometry_name: str, case: str, k1: float, k2: float, shared: bool,
                    shared_rows: int, options: tuple) -> Problem:
    return _make_problem(geometry_name, case, k1, k2, shared, shared_rows, **dict(options))


def hexapod_problem(geometry_name: str, case: str = "I", k1: float = 0.1, k2: float = 100.0,
                    evaluation: str = "fused", shared_rows: int = SHARED_ROWS,
                    **model_options) -> Problem:
    """The design problem of SPEC §2.2 for one family, case and weighting.

    ``model_options`` go to :func:`hexapod_model` (evaluator, dt, n_slices, ...). The problem's
    :attr:`~Problem.fused` gives cost, constraints and objectives from one evaluation; with
    ``evaluation`` (:func:`evaluation_layout`) ``"shared"`` and the analytic evaluator it also
    carries the same numbers as a host function (:attr:`~Problem.host_cost_and_constraints`,
    the program every family shares, in blocks of ``shared_rows`` rows), which host-driven
    optimisers then use. Bounds
    and ``x0`` are the family's (for ``gd26`` the fixed box is the loosest one and the
    side-dependent bounds are the ``bounds`` constraint; prefer ``gd26u`` or the two-stage GA).
    Cached: equal arguments give the same :class:`Problem`, so compiled programs (the SQP
    baselines' gradients, the GA) are reused across runs.
    """
    return _cached_problem(geometry_name, case, float(k1), float(k2),
                           evaluation_layout(evaluation) == "shared", _checked_rows(shared_rows),
                           tuple(sorted(model_options.items())))


def _checked_rows(rows) -> int:
    if isinstance(rows, bool) or int(rows) != rows or int(rows) < 1:
        raise ValueError(f"shared_rows must be a whole number >= 1, got {rows!r}")
    return int(rows)


def _make_problem(geometry_name: str, case: str = "I", k1: float = 0.1, k2: float = 100.0,
                  shared: bool = True, shared_rows: int = SHARED_ROWS, **model_options) -> Problem:
    model = hexapod_model(geometry_name, case, **model_options)
    g = model.geometry
    k1 = float(k1)
    k2 = float(k2)

    def fused(x):
        out = model.evaluate(x, k1, k2)
        return {"cost": out["F"], "constraints": out["constraints"],
                "objectives": out["objectives"]}

    constraints = None
    if model.constraints_case is not None:
        # the constraints alone (kinematics only) for methods that need them without the cost
        # (the SQP baselines' constraint values and Jacobian); ``fused`` still gives them with
        # the cost in one evaluation to the GA and NSGA-II.
        def constraints(x):
            return model.constraints_case(x, model.case_args)

    # the same cost and constraints through the program every family shares (analytic
    # evaluator): what host-driven optimisers then call (optim.problem.host_evaluation)
    host = (None if model.joints_runner is None or not shared
            else shared_cost_and_constraints(model, k1, k2, model.case_args, rows=shared_rows))
    return Problem(cost=None, lower=g.lower, upper=g.upper, x0=g.x0, names=g.names,
                   name=f"{g.name}-{model.case.name}-k1={k1:g}-k2={k2:g}-{model.evaluator}",
                   constraints=constraints, fused=fused, host_cost_and_constraints=host)


def gd26_inner_bounds(outer):
    """GD2+6 edge-point bounds of the sides ``outer = (l_b, l)`` (B, 2) m -> (lower, upper),
    each (B, 6) m (SPEC §2.1; the inner problem of the source's two-stage GA)."""
    g = geometry("gd26")

    def one(o):
        lo, hi = g.bounds(jnp.concatenate([o, jnp.zeros(6, o.dtype)]))
        return lo[2:], hi[2:]

    return jax.vmap(one)(outer)


REEVALUATE_CHUNK = 4  # designs per re-evaluation call (a sweep group: a family's 2 cases x 2 weightings)


@functools.lru_cache(maxsize=64)
def _jitted(fn: Callable):
    return jax.jit(fn)


@functools.lru_cache(maxsize=64)
def _row_program(evaluate_case: Callable, batched: bool = True):
    """``evaluate_case`` with every row its own weights and case: ``(x (B, k), k1 (B,),
    k2 (B,), case_args with leading axis B) -> dict of (B,)``, jitted; with ``batched=False``
    one design: ``(x (k,), k1 (), k2 (), case_args) -> dict of ()``."""
    def row(x, k1, k2, case_args):
        out = evaluate_case(x[None], k1, k2, case_args)
        return {f: out[f][0] for f in REPORT_FIELDS}

    return jax.jit(jax.vmap(row) if batched else row)


REEVALUATE_LAYOUTS = ("per_design", "chunked", "host", "mujoco")


def reevaluate_layout(layout: str = "per_design") -> str:
    """How :func:`reevaluate_joints` evaluates designs, checked: ``"per_design"`` (the
    default: one compiled single-design program, called per design), ``"chunked"``
    (:data:`REEVALUATE_CHUNK` designs per call on the default device) or ``"host"`` (the
    single-design program on the host's CPU device, the designs spread over a thread per core)
    or, for the MJX evaluator, ``"mujoco"`` (the same model stepped by MuJoCo's C engine on the
    host, :func:`diffcell.mjcf.hexapod.simulate_leg_forces_mujoco`, a thread per design; the
    kinematic numbers from the analytic evaluation; nothing to compile; the leg forces agree
    with MJX's to the constraint solver's tolerance).

    Why per design on a CPU: a batched program buys nothing there and costs twice the compile
    time and the padded rows. Why the host's cores next to a GPU: the MJX evaluator's
    thousands of sequential 1 ms steps are latency-bound on the device, whatever a call's rows
    (docs/optim.md, "Execution choices")."""
    return checked_choice(layout, REEVALUATE_LAYOUTS, "re-evaluation layout")


def _on_host_threads(program: Callable, calls: Sequence[tuple]) -> list:
    """``program(*args)`` for every ``args`` of ``calls`` on the host's CPU device, spread over
    a thread per core (XLA releases the GIL while it runs); the first call alone first, so
    that it compiles once. Outputs as NumPy, in the order of ``calls``."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    cpu = jax.local_devices(backend="cpu")[0]

    def one(args):
        with jax.default_device(cpu):
            res = program(*jax.device_put(args, cpu))
            return jax.tree_util.tree_map(np.asarray, res)

    if not calls:
        return []
    first = one(calls[0])
    workers = max(1, min(len(calls) - 1, os.cpu_count() or 1))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return [first] + list(pool.map(one, calls[1:]))


@functools.lru_cache(maxsize=64)
def host_build(geometry_name: str) -> Callable:
    """``X (N, k) -> (A (N, 6, 3), B (N, 6, 3), in_bounds (N,))`` for family
    ``geometry_name``, jitted: one compiled program per family and shape instead of the dozens
    of single-operation programs an eager call compiles (the sweep's host-side bookkeeping)."""
    g = _family(geometry_name)

    @jax.jit
    def build(X):
        A, B = jax.vmap(g.build)(X)
        return A, B, g.in_bounds(X)

    return build


def reevaluate(geometry_name: str, X, case, k1, k2, **model_options) -> dict:
    """Evaluate finished designs ``X`` (N, k) of family ``geometry_name`` on the host; returns
    ``{field: (N,) numpy}`` for the :data:`REPORT_FIELDS` (``k1``, ``k2`` scalars or (N,);
    ``case`` one case name or (N,) names, one per design).

    The designs go through the :data:`JOINTS` pseudo-family (one compiled program per evaluator
    for every family and every case: the case is an argument), in fixed-size chunks padded with
    copies, each row with its own case and weights: one compiled shape, few calls (a sweep
    re-evaluates a family's optima of every case and weighting in one call), and a design's
    numbers do not depend on how many others, or which, are evaluated with it (XLA may
    vectorise a batch of one differently, at the last-bit level). ``feasible`` also requires
    the family's own bounds. With the ``per_design`` layout (the default,
    :func:`reevaluate_layout`) each design is its own call of a single-design program, which
    keeps that property.
    """
    X = np.atleast_2d(np.asarray(X, float))
    J, in_bounds = joints_of(geometry_name, X)
    return reevaluate_joints(J, in_bounds, case, k1, k2, **model_options)


def joints_of(geometry_name: str, X) -> tuple[np.ndarray, np.ndarray]:
    """Designs ``X`` (N, k) of a family as :data:`JOINTS` variables ``(N, 36)`` (``A`` then
    ``B``, m) with their own bounds test ``in_bounds`` (N,)."""
    X = np.atleast_2d(np.asarray(X, float))
    n = X.shape[0]
    A, B, in_bounds = host_build(geometry_name)(jnp.asarray(X))
    J = np.concatenate([np.asarray(A).reshape(n, -1), np.asarray(B).reshape(n, -1)], axis=1)
    return J, np.asarray(in_bounds)


def reevaluate_joints(J, in_bounds, case, k1, k2, chunk: int | None = None,
                      layout: str = "per_design", evaluation: str = "fused",
                      shared_rows: int = SHARED_ROWS, **model_options) -> dict:
    """:func:`reevaluate` of designs of ANY families given as joints ``J`` (N, 36) (see
    :func:`joints_of`) with their own bounds tests ``in_bounds`` (N,): one program and, with
    ``chunk`` rows per call (default :data:`REEVALUATE_CHUNK`; used by the ``"chunked"``
    layout only), few calls -- a sweep on a GPU re-evaluates all its optima with
    the MJX evaluator in one call of 32 rows (``diffcell.jobs.sweep_runs.run_sweep``). ``layout``:
    :func:`reevaluate_layout`. With the analytic evaluator and ``evaluation``
    (:func:`evaluation_layout`) ``"shared"`` the designs go through the
    shared program instead, a call per case in blocks of ``shared_rows`` rows: a GA that ran
    through the same program (and block size) then gets the same numbers bit for bit."""
    J = np.atleast_2d(np.asarray(J, float))
    n = J.shape[0]
    in_bounds = np.broadcast_to(np.asarray(in_bounds, bool), (n,))
    cases = [case] * n if isinstance(case, str) else [str(c) for c in case]
    if len(cases) != n:
        raise ValueError(f"reevaluate: {len(cases)} case names for {n} designs")
    per_call = int(chunk or REEVALUATE_CHUNK)
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64)  # float32 unless x64 is on
    k1 = np.broadcast_to(np.asarray(k1, float), (n,))
    k2 = np.broadcast_to(np.asarray(k2, float), (n,))
    models = {c: hexapod_model("joints", c, **model_options) for c in dict.fromkeys(cases)}
    out = {f: np.zeros(n, bool if f == "feasible" else float) for f in REPORT_FIELDS}
    layout = reevaluate_layout(layout)
    if layout == "mujoco" and model_options.get("evaluator", "analytic") == "mjx":
        return _reevaluate_mujoco(J, in_bounds, cases, k1, k2, models, evaluation, model_options,
                                  shared_rows)
    if (model_options.get("evaluator", "analytic") == "analytic"
            and evaluation_layout(evaluation) == "shared"):
        m0 = next(iter(models.values()))
        runner = m0.joints_runner  # the runner of these settings (one per settings)
        for c, model in models.items():
            rows = np.flatnonzero(np.asarray([ci == c for ci in cases]))
            res = dict(zip(_SHARED_FIELDS, runner(J[rows].astype(np.dtype(dtype)), k1[rows],
                                                  k2[rows], model.case_args, shared_rows)))
            res["W2"] = -res["V_W"]
            res["feasible"] = ((res["min_leg_margin"] >= 0)
                               & (res["min_inverse_condition"] >= m0.min_inverse_condition))
            for f in REPORT_FIELDS:
                out[f][rows] = res[f]
        out["feasible"] = out["feasible"] & in_bounds
        return out
    if all(m.evaluate_case is not None for m in models.values()) and layout in ("per_design", "host"):
        program = _row_program(next(iter(models.values())).evaluate_case, batched=False)
        np_dtype = np.dtype(dtype)
        calls = [(J[i].astype(np_dtype), np_dtype.type(k1[i]), np_dtype.type(k2[i]),
                  models[cases[i]].case_args) for i in range(n)]
        if layout == "host":
            results = _on_host_threads(program, calls)
        else:
            results = [program(*(jnp.asarray(a) for a in c[:3]), c[3]) for c in calls]
        for i, res in enumerate(results):
            for f in REPORT_FIELDS:
                out[f][i] = np.asarray(res[f])
    elif all(m.evaluate_case is not None for m in models.values()):
        program = _row_program(next(iter(models.values())).evaluate_case)
        for start in range(0, n, per_call):
            idx = np.arange(start, min(start + per_call, n))
            rows = np.concatenate([idx, np.repeat(idx[-1:], per_call - idx.size)])
            case_args = jax.tree_util.tree_map(  # stacked on the host: no per-shape programs
                lambda *a: jnp.asarray(np.stack([np.asarray(v) for v in a])),
                *[models[cases[i]].case_args for i in rows])
            res = program(jnp.asarray(J[rows], dtype), jnp.asarray(k1[rows], dtype),
                          jnp.asarray(k2[rows], dtype), case_args)
            for f in REPORT_FIELDS:
                out[f][idx] = np.asarray(res[f])[:idx.size]
    else:  # a model without a case argument: one call per case and weighting
        for c, model in models.items():
            fn = _jitted(model.evaluate)
            of_case = np.asarray([ci == c for ci in cases])
            for w in sorted(set(zip(k1[of_case].tolist(), k2[of_case].tolist()))):
                rows_w = np.flatnonzero(of_case & (k1 == w[0]) & (k2 == w[1]))
                for start in range(0, rows_w.size, per_call):
                    idx = rows_w[start:start + per_call]
                    rows = jnp.asarray(np.concatenate(
                        [J[idx], np.repeat(J[idx[-1:]], per_call - idx.size, 0)]), dtype)
                    res = fn(rows, jnp.asarray(w[0], dtype), jnp.asarray(w[1], dtype))
                    for f in REPORT_FIELDS:
                        out[f][idx] = np.asarray(res[f])[:idx.size]
    out["feasible"] = out["feasible"] & in_bounds
    return out


def _reevaluate_mujoco(J, in_bounds, cases, k1, k2, models, evaluation, model_options,
                       shared_rows: int = SHARED_ROWS) -> dict:
    """:func:`reevaluate_joints` of the MJX evaluator with its simulation stepped by MuJoCo's C
    engine (layout ``"mujoco"``): the leg-force numbers (W1, maxima) from
    :func:`~diffcell.mjcf.hexapod.simulate_leg_forces_mujoco` of each design along its case
    (a thread per design: ``mj_step`` releases the GIL), the workspace, leg margins and
    conditioning from the analytic evaluation (the MJX evaluator computes the same formulas)."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    from diffcell.mjcf.hexapod import simulate_leg_forces_mujoco

    n = J.shape[0]
    analytic = reevaluate_joints(J, in_bounds, cases, k1, k2, evaluation=evaluation,
                                 shared_rows=shared_rows, **dict(model_options, evaluator="analytic"))
    dt = float(model_options.get("dt", 0.01))
    payload = model_options.get("payload", WORKOBJECT)
    mjcf = dict(model_options.get("mjx_options", ()))

    def legs(i):
        c = models[cases[i]].case
        A, B = J[i, :18].reshape(6, 3), J[i, 18:].reshape(6, 3)
        sim = simulate_leg_forces_mujoco(A, B, np.asarray(c.pose), dt, np.asarray(c.force),
                                         np.asarray(c.force_point),
                                         trajectory_rates=np.asarray(c.velocity),
                                         payload=payload, **mjcf)
        tau = np.nan_to_num(sim.leg_force, nan=1e6, posinf=1e6, neginf=-1e6)
        w = np.ones(tau.shape[0]) if c.weight is None else np.asarray(c.weight, float)
        absmax = np.abs(tau).max(-1)
        return (float((w * np.linalg.norm(tau, axis=-1)).sum() / w.sum()),
                float(np.where(np.asarray(c.positioning), absmax, 0.0).max()),
                float(np.where(np.asarray(c.manufacturing), absmax, 0.0).max()))

    with ThreadPoolExecutor(max_workers=max(1, min(n, os.cpu_count() or 1))) as pool:
        numbers = list(pool.map(legs, range(n)))
    out = {f: np.array(analytic[f], copy=True) for f in REPORT_FIELDS}
    out["W1"] = np.asarray([v[0] for v in numbers])
    out["max_force_positioning"] = np.asarray([v[1] for v in numbers])
    out["max_force_manufacturing"] = np.asarray([v[2] for v in numbers])
    out["F"] = k1 * out["W1"] - k2 * out["V_W"]
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class DesignRequest:
    """What the shared evaluation needs to know about one run's designs.

    Attributes:
      model: the run's :class:`~diffcell.hexapod.problem.HexapodModel` (family, case; the
        analytic evaluator: its ``joints_runner`` is the shared program).
      k1, k2: cost weights (N^-1 and m^-3 scaling of ``F = k1 W1 - k2 V_W``).
      objectives: also give NSGA-II's objectives ``(W1, -V_W)`` and the cost (for
        :class:`~diffcell.optim.NSGA2`), else cost and constraints (:class:`~diffcell.optim.GA`).
    """

    model: HexapodModel
    k1: float
    k2: float
    objectives: bool = False

    def __post_init__(self):
        if self.model.joints_runner is None:
            raise ValueError("the shared design evaluation needs the analytic evaluator, not "
                             f"{self.model.evaluator!r}")


def _padded_blocks(X: np.ndarray, rows: int) -> list[np.ndarray]:
    """``X`` (n, k) padded with copies of its last row to a multiple of ``rows``, in blocks:
    every family program then runs at one shape, whatever the batch."""
    n = X.shape[0]
    m = -(-n // rows) * rows
    Xp = np.concatenate([X, np.repeat(X[-1:], m - n, axis=0)])
    return [Xp[i:i + rows] for i in range(0, m, rows)]


class SharedDesignEvaluation:
    """``evaluate_many`` of :func:`~diffcell.jobs.engine.advance_together` for hexapod design
    runs: ``[(DesignRequest, x (B_i, k_i)), ...] -> [Evaluation, ...]``.

    Args:
      rows: rows of one call of the shared program (an execution choice, one compiled
        program per value). :data:`~diffcell.hexapod.problem.SHARED_ROWS` (19) suits a CPU,
        where the blocks of a call go to a thread per core; a GPU wants one call for a
        whole step (e.g. 1024: the thesis sweep's 20 GA runs ask ~1 100 designs a step, in
        two cases). A row's numbers depend on ``rows`` at most in the last bits.
    """

    def __init__(self, rows: int = SHARED_ROWS):
        if int(rows) < 1:
            raise ValueError(f"rows must be a positive integer, got {rows!r}")
        self.rows = int(rows)
        self.calls = 0  # steps evaluated
        self.designs = 0  # designs evaluated (padding rows not counted)

    def __call__(self, requests: Sequence[tuple[DesignRequest, Any]]) -> list[Evaluation]:
        joints, families = [], []
        for request, x in requests:
            x = np.asarray(x)
            g = request.model.geometry
            blocks = _padded_blocks(x, SHARED_ROWS)
            J = np.concatenate([np.concatenate([np.asarray(A).reshape(SHARED_ROWS, -1),
                                                np.asarray(B).reshape(SHARED_ROWS, -1)], axis=1)
                                for A, B, _ in map(host_build(g.name), blocks)])[:x.shape[0]]
            joints.append(J)
            families.append(blocks)
        # rows of every run that share a case (and model settings) go through one call
        by_case: dict = {}
        for r, (request, _) in enumerate(requests):
            key = (id(request.model.joints_runner), id(request.model.case_args))
            by_case.setdefault(key, []).append(r)
        shared: list = [None] * len(requests)
        for members in by_case.values():
            m0 = requests[members[0]][0].model
            J = np.concatenate([joints[r] for r in members])
            k1 = np.concatenate([np.full(joints[r].shape[0], requests[r][0].k1) for r in members])
            k2 = np.concatenate([np.full(joints[r].shape[0], requests[r][0].k2) for r in members])
            out = m0.joints_runner(J, k1, k2, m0.case_args, rows=self.rows)
            start = 0
            for r in members:
                n = joints[r].shape[0]
                shared[r] = [a[start:start + n] for a in out]
                start += n
        evaluations = []
        for (request, x), blocks, (F, W1, V, _, _, margin, inv_cond) in zip(requests, families, shared):
            model = request.model
            n = np.asarray(x).shape[0]
            constraints = host_constraints(model.geometry.name, model.leg_range,
                                           model.min_inverse_condition)
            pad = lambda a: np.concatenate([a, np.repeat(a[-1:], len(blocks) * SHARED_ROWS - n)])  # noqa: E731
            margin_p, inv_p = pad(margin), pad(inv_cond)
            g = np.concatenate([np.asarray(constraints(b, margin_p[i:i + SHARED_ROWS], inv_p[i:i + SHARED_ROWS]))
                                for b, i in zip(blocks, range(0, len(blocks) * SHARED_ROWS, SHARED_ROWS))])[:n]
            if request.objectives:
                evaluations.append(Evaluation(cost=jnp.asarray(F), constraints=jnp.asarray(g),
                                              objectives=jnp.asarray(np.stack([W1, -V], axis=-1))))
            else:
                evaluations.append(Evaluation(cost=jnp.asarray(F), constraints=jnp.asarray(g)))
            self.designs += n
        self.calls += 1
        return evaluations
