"""The hexapod design problem's side of the sweep engine (:mod:`diffcell.jobs.engine`).

:class:`SharedDesignEvaluation` evaluates the designs of many runs -- any families, cases and
weights -- through the ONE compiled analytic program of the ``joints`` pseudo-family
(:func:`diffcell.optim.hexapod.shared_joints_runner`): each family's designs become joint
centres (``A``, ``B``: its own small build program), the rows of every run with the same case
go through the shared program together in blocks of ``rows`` rows, and each family's
constraints are formed from the shared numbers. The cost, constraints and objectives are
those of :func:`~diffcell.optim.hexapod.hexapod_problem` (the same numbers as its host
evaluation, bit for bit at the same block size).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import jax.numpy as jnp
import numpy as np

from diffcell.optim.hexapod import (SHARED_ROWS, HexapodModel, host_build, host_constraints)
from diffcell.optim.strategy import Evaluation

__all__ = ["DesignRequest", "SharedDesignEvaluation"]


@dataclasses.dataclass(frozen=True, eq=False)
class DesignRequest:
    """What the shared evaluation needs to know about one run's designs.

    Attributes:
      model: the run's :class:`~diffcell.optim.hexapod.HexapodModel` (family, case; the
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
        program per value). :data:`~diffcell.optim.hexapod.SHARED_ROWS` (19) suits a CPU,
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
