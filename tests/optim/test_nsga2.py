"""NSGA-II: the ZDT1 front, and the sorting/crowding kernels against brute-force references."""

import itertools

import jax.numpy as jnp
import numpy as np
import pytest
from optim_benchmarks import zdt1

from diffcell.optim import Problem, nsga2
from diffcell.optim.nsga2 import crowding_distance, domination_matrix, nondominated_rank


def test_zdt1_front():
    k = 10
    problem = Problem(None, np.zeros(k), np.ones(k), objectives=zdt1, name="zdt1")
    res = nsga2(problem, 0, population=100, generations=150)
    pf = res.extra["pareto_f"]
    px = res.extra["pareto_x"]
    assert pf.shape[0] >= 50 and px.shape == (pf.shape[0], k)
    assert np.all(px >= 0.0) and np.all(px <= 1.0)
    # near the true front f2 = 1 - sqrt(f1)
    distance = np.abs(pf[:, 1] - (1.0 - np.sqrt(pf[:, 0])))
    assert distance.mean() < 5e-3
    # spread: the front covers f1 in [0, 1] without large holes
    f1 = np.sort(pf[:, 0])
    assert f1[0] < 0.02 and f1[-1] > 0.98
    assert np.max(np.diff(f1)) < 0.1
    # the returned front is mutually non-dominated
    dominated = np.asarray(domination_matrix(jnp.asarray(pf))).any(axis=0)
    assert not dominated.any()
    assert res.evaluations == 100 * 151
    assert res.history["best"].shape == (151, 2)


def _reference_ranks(F):
    """Textbook front peeling in NumPy."""
    n = len(F)
    dom = np.array([[np.all(F[i] <= F[j]) and np.any(F[i] < F[j]) for j in range(n)]
                    for i in range(n)])
    rank = -np.ones(n, int)
    front, remaining = 0, set(range(n))
    while remaining:
        current = [j for j in remaining if not any(dom[i, j] for i in remaining)]
        for j in current:
            rank[j] = front
        remaining -= set(current)
        front += 1
    return rank


def _reference_crowding(F, rank):
    n, m = F.shape
    d = np.zeros(n)
    for r in np.unique(rank):
        idx = np.flatnonzero(rank == r)
        for j in range(m):
            order = idx[np.argsort(F[idx, j], kind="stable")]
            span = F[order[-1], j] - F[order[0], j]
            d[order[0]] = d[order[-1]] = np.inf
            for a, b, c in zip(order[:-2], order[1:-1], order[2:]):
                if span > 0:
                    d[b] += (F[c, j] - F[a, j]) / span
    return d


@pytest.mark.parametrize("seed", [0, 1])
def test_sorting_and_crowding_match_reference(rng, seed):
    F = rng.uniform(size=(60, 3)) if seed == 0 else rng.integers(0, 5, size=(60, 2)) * 1.0
    rank = np.asarray(nondominated_rank(domination_matrix(jnp.asarray(F))))
    np.testing.assert_array_equal(rank, _reference_ranks(F))
    if seed == 0:  # continuous values: no ties, so the sort order is unique
        crowd = np.asarray(crowding_distance(jnp.asarray(F), jnp.asarray(rank)))
        np.testing.assert_allclose(crowd, _reference_crowding(F, rank))


def test_constrained_domination():
    F = jnp.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
    v = jnp.array([1.0, 0.0, 0.5, 0.0])  # the best objectives are infeasible
    D = np.asarray(domination_matrix(F, v))
    for i, j in itertools.permutations(range(4), 2):
        expected = {(1, 0), (1, 2), (1, 3), (3, 0), (3, 2), (2, 0)}
        assert D[i, j] == ((i, j) in expected), (i, j)


def test_needs_objectives(sphere):
    with pytest.raises(ValueError, match="objectives"):
        nsga2(sphere, 0)


def test_copies_do_not_take_the_fronts_places():
    """Of two designs with the same objectives, the later counts as dominated by the earlier:
    survival keeps distinct designs first (pymoo's and Deb's duplicate elimination)."""
    from diffcell.optim.nsga2 import _survivors

    F = jnp.array([[0.0, 1.0], [1.0, 0.0], [0.0, 1.0], [0.5, 0.5], [2.0, 2.0]])
    v = jnp.zeros(5)
    order, rank, _ = _survivors(F, v, 4, 0.0)
    assert set(np.asarray(order[:3]).tolist()) == {0, 1, 3}   # the first front, no copy
    assert int(order[3]) == 2 and int(rank[3]) == 1          # the copy behind it
