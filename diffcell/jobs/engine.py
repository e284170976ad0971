"""Many optimisation runs advanced together, generation by generation, through one evaluation.

A run is an ask/tell strategy (:class:`diffcell.optim.GA`, :class:`diffcell.optim.NSGA2`, or
any object with their ``ask``, ``tell`` and ``done``) with its state, and a *request*: whatever
the shared evaluation needs to know about the run's designs (for a hexapod sweep: family, case
and weights, :class:`diffcell.hexapod.problem.DesignRequest`). Each step of
:func:`advance_together`:

1. every active run asks for its next designs (its own small compiled program);
2. ``evaluate_many`` gets all of them at once, ``[(request, x (B_i, k_i)), ...]``, and returns
   one :class:`~diffcell.optim.Evaluation` per run: ONE call of the shared evaluation for the
   whole step, in blocks of a fixed size (:class:`diffcell.hexapod.problem.SharedDesignEvaluation`),
   so nothing recompiles as runs finish;
3. every run is told its evaluation, and the runs that are done drop out.

Each run's numbers are those of the same run alone (a strategy's draws come from its own key,
and a design's evaluation does not depend on the other rows of its block), so a sweep resumed
with fewer runs, or run in another order, gives the same records.

Why host-driven: the evaluation (the hexapod model, the costliest program to compile) is compiled
once for every family and optimiser instead of into each one's program; the strategies' own
programs are small. The host's round trip per step (a few dispatches per run) is what the
shared program costs in exchange.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, Iterator, Sequence

import jax
import numpy as np

__all__ = ["EngineRun", "advance_together", "warm_up"]


@dataclasses.dataclass
class EngineRun:
    """One run of :func:`advance_together`.

    Attributes:
      strategy: the ask/tell strategy (``ask(state) -> (x, state)``, ``tell(state, x,
        evaluation) -> state``, ``done(state) -> bool array``).
      state: its initial state (``strategy.init(key, problem)``).
      request: what ``evaluate_many`` needs to evaluate this run's designs.
    """

    strategy: Any
    state: Any
    request: Any


def warm_up(run: EngineRun, evaluate_many: Callable[[list], list]) -> None:
    """Compile every program one step of ``run`` uses (its ask and tell, the evaluation of its
    designs) by taking that step and discarding it: the run's state is unchanged.

    :func:`advance_together` runs its first step's programs one after another; calling this
    first from a thread per distinct kind of run (strategy settings, family, case) compiles
    them in parallel instead.
    """
    x, asked = run.strategy.ask(run.state)
    evaluation = evaluate_many([(run.request, np.asarray(jax.device_get(x)))])[0]
    jax.block_until_ready(run.strategy.tell(asked, x, evaluation))


def advance_together(runs: Sequence[EngineRun],
                     evaluate_many: Callable[[list], list]) -> Iterator[tuple[int, Any, float]]:
    """Advance every run to its end, all active runs one step at a time; a generator.

    Args:
      runs: the runs (their states are not modified).
      evaluate_many: ``[(request, x (B_i, k_i) NumPy), ...] -> [Evaluation, ...]``, one entry
        per active run, in order.

    Yields:
      ``(i, final_state, seconds)`` as run ``i`` stops (``seconds``: from the first step's
      start to the end of the step that stopped it), before the remaining runs go on; runs
      that are done from the start first, with 0 s.
    """
    t0 = time.perf_counter()
    states = [r.state for r in runs]
    done = jax.device_get([r.strategy.done(s) for r, s in zip(runs, states)])
    active = [i for i, d in enumerate(done) if not bool(d)]
    for i, d in enumerate(done):
        if bool(d):
            yield i, states[i], 0.0
    while active:
        asked = {i: runs[i].strategy.ask(states[i]) for i in active}
        xs = {i: asked[i][0] for i in active}
        host_x = jax.device_get([xs[i] for i in active])
        evaluations = evaluate_many([(runs[i].request, np.asarray(x)) for i, x in zip(active, host_x)])
        if len(evaluations) != len(active):
            raise ValueError(f"evaluate_many returned {len(evaluations)} evaluations for "
                             f"{len(active)} runs")
        for i, ev in zip(active, evaluations):
            states[i] = runs[i].strategy.tell(asked[i][1], xs[i], ev)
        done = jax.device_get([runs[i].strategy.done(states[i]) for i in active])
        now = time.perf_counter() - t0
        still = []
        for i, d in zip(active, done):
            if bool(d):
                yield i, states[i], now
            else:
                still.append(i)
        active = still
