"""SQP / MultiStart / GlobalSearch baselines (SciPy SLSQP with JAX gradients)."""

import jax.numpy as jnp
import numpy as np
from optim_benchmarks import CAMEL_MIN, DISK_X, G06_F, G06_X

from diffcell.optim import Problem, global_search, multistart_sqp, sqp


def test_sqp_rosenbrock(rosenbrock2):
    res = sqp(rosenbrock2)  # from x0 = (-1.2, 1)
    assert res.termination == "converged"
    np.testing.assert_allclose(res.x, 1.0, atol=1e-3)
    assert 0 < res.evaluations <= 3000


def test_sqp_constrained(disk, g06):
    res = sqp(disk, x0=np.array([0.5, 0.2]))
    assert res.feasible and res.termination == "converged"
    assert abs(res.f + np.sqrt(2.0)) < 1e-6  # ftol = 1e-6; x is flat to first order
    np.testing.assert_allclose(res.x, DISK_X, atol=1e-3)
    res = sqp(g06)  # from x0 = (20, 5)
    assert res.feasible
    np.testing.assert_allclose(res.x, G06_X, atol=1e-5)
    assert abs(res.f - G06_F) < 1e-3
    assert res.extra["constraint_evaluations"] > 0


def test_sqp_evaluation_cap(rosenbrock2):
    res = sqp(rosenbrock2, max_evaluations=10)
    assert res.evaluations == 10
    assert res.termination == "max_evaluations"
    assert res.f <= 24.2 + 1e-9  # never worse than x0's cost: the best evaluated design


def test_sqp_stops_clearly_at_a_non_finite_gradient():
    """The cone's gradient is NaN at its apex (0/0, as the hexapod cost's at a singular
    design): the solve stops there with a message that says so and the best design evaluated,
    not with SLSQP's "Inequality constraints incompatible" after NaN steps; a start elsewhere
    converges as before, and MultiStart over both kinds of start completes."""
    apex = np.array([0.5, 0.5])
    cone = Problem(lambda x: jnp.sqrt(jnp.sum((x - apex) ** 2, axis=-1)), -np.ones(2), np.ones(2),
                   x0=apex, name="cone")
    res = sqp(cone)
    assert res.termination == "failed" and "non-finite" in res.extra["message"]
    assert res.evaluations == 1 and res.f == 0.0
    np.testing.assert_array_equal(res.x, apex)
    res = sqp(cone, x0=np.array([0.9, -0.3]))
    assert res.termination == "converged" and res.f < 1e-5
    res = multistart_sqp(cone, 0, n_points=4)
    assert np.all(np.isfinite(res.x)) and res.f < 1e-5
    assert [r["termination"] for r in res.extra["local_solutions"]][0] == "failed"  # x0 first


def test_multistart_sqp_camel(camel):
    res = multistart_sqp(camel, 0, n_points=30)
    assert abs(res.f - CAMEL_MIN) < 1e-6
    local = res.extra["local_solutions"]
    assert len(local) == 30
    assert res.evaluations == sum(r["evaluations"] for r in local) > 30
    assert res.history["evaluations"][-1] == res.evaluations


def test_multistart_sqp_includes_x0(rosenbrock2):
    res = multistart_sqp(rosenbrock2, 0, n_points=3)
    np.testing.assert_array_equal(res.extra["local_solutions"][0]["start"], rosenbrock2.x0)
    np.testing.assert_allclose(res.x, 1.0, atol=1e-3)


def test_global_search(camel, g06):
    res = global_search(camel, 0, trial_points=10000, stage_one_points=20)
    assert abs(res.f - CAMEL_MIN) < 1e-6
    n_local = res.extra["n_local_solves"]
    assert n_local >= 2
    assert res.evaluations == 10000 + res.extra["local_evaluations"]
    res = global_search(g06, 0, trial_points=2000, stage_one_points=20)
    assert res.feasible and abs(res.f - G06_F) < 1e-2


def test_lockstep_local_solves_equal_the_sequential_ones(camel, g06):
    """The GPU's way (every function of a design in one call, MultiStart's solves side by side
    in threads answered together) against the CPU's (three single-design programs, one solve
    after another): the same SLSQP solves, so the same solutions and evaluation counts."""
    import pytest

    from diffcell.optim.baselines import local_solves_mode

    assert local_solves_mode() == "sequential"  # the default, whatever the backend
    with pytest.raises(ValueError, match="local_solves must be one of sequential, lockstep, host_threads"):
        local_solves_mode("auto")  # no backend-dependent choice
    seq = multistart_sqp(camel, 0, n_points=12, local_solves="sequential")
    lock = multistart_sqp(camel, 0, n_points=12, local_solves="lockstep")
    assert lock.extra["local_solves"] == "lockstep"
    for a, b in zip(seq.extra["local_solutions"], lock.extra["local_solutions"]):
        np.testing.assert_allclose(b["x"], a["x"], atol=1e-9)
        np.testing.assert_array_equal(b["start"], a["start"])
    assert abs(lock.f - CAMEL_MIN) < 1e-6
    assert abs(lock.evaluations - seq.evaluations) <= 2  # round-off may move a line search
    # side by side with the sequential programs on the host's CPU device, a thread per solve:
    # on a CPU the very programs of the sequential solves, so the same solves bit for bit
    threads = multistart_sqp(camel, 0, n_points=12, local_solves="host_threads")
    assert threads.extra["local_solves"] == "host_threads"
    for a, b in zip(seq.extra["local_solutions"], threads.extra["local_solutions"]):
        np.testing.assert_array_equal(b["x"], a["x"])
        assert b["evaluations"] == a["evaluations"]
    assert sqp(g06, local_solves="host_threads").f == sqp(g06, local_solves="sequential").f
    assert all(r["evaluations"] > 0 for r in lock.extra["local_solutions"])
    one = sqp(g06, local_solves="lockstep")
    ref = sqp(g06, local_solves="sequential")
    np.testing.assert_allclose(one.x, ref.x, atol=1e-7)
    assert one.feasible and one.extra["constraint_evaluations"] == ref.extra["constraint_evaluations"]
    capped = sqp(g06, max_evaluations=5, local_solves="lockstep")
    assert capped.evaluations == 5 and capped.termination == "max_evaluations"
    res = global_search(g06, 0, trial_points=500, stage_one_points=20, local_solves="lockstep")
    assert res.feasible and abs(res.f - G06_F) < 1e-2
    with pytest.raises(ValueError, match="local_solves must be one of sequential, lockstep, host_threads"):
        sqp(g06, local_solves="threads")


def test_global_search_speculative_solves_are_the_one_at_a_time_solves(camel, g06):
    """Speculation (the GPU's default: up to 32 local solves side by side, guessing the start
    points the scan would pick next) must give exactly the algorithm run one solve after
    another: the same starts in the same order, the same solutions and evaluation counts."""
    import pytest

    for problem, n in ((camel, 3000), (g06, 800)):
        one = global_search(problem, 0, trial_points=n, stage_one_points=20,
                            local_solves="lockstep", speculative_solves=1)
        spec = global_search(problem, 0, trial_points=n, stage_one_points=20,
                             local_solves="lockstep")
        seq = global_search(problem, 0, trial_points=n, stage_one_points=20,
                            local_solves="sequential")
        assert one.extra["solve_rounds"] == one.extra["n_local_solves"] >= 3
        assert one.extra["speculative_evaluations"] == 0
        assert spec.extra["speculative_solves"] == 32
        assert spec.extra["solve_rounds"] < one.extra["solve_rounds"]
        for ref in (one, seq):
            assert len(spec.extra["local_solutions"]) == len(ref.extra["local_solutions"])
            for a, b in zip(ref.extra["local_solutions"], spec.extra["local_solutions"]):
                np.testing.assert_array_equal(b["start"], a["start"])
                np.testing.assert_allclose(b["x"], a["x"], atol=1e-9)
        assert spec.evaluations == one.evaluations
        assert abs(spec.evaluations - seq.evaluations) <= 2 * spec.extra["n_local_solves"]
        # speculation with a thread per solve on the host's cores: the sequential solves
        threads = global_search(problem, 0, trial_points=n, stage_one_points=20,
                                local_solves="host_threads")
        assert threads.extra["speculative_solves"] == 32
        assert [r["start"].tolist() for r in threads.extra["local_solutions"]] == [
            r["start"].tolist() for r in seq.extra["local_solutions"]]
        assert threads.f == seq.f and threads.evaluations == seq.evaluations
        np.testing.assert_array_equal(spec.x, one.x)
    capped = global_search(camel, 0, trial_points=3000, max_local_solves=3, local_solves="lockstep")
    assert capped.extra["n_local_solves"] == 3 and capped.termination == "max_iterations"
    with pytest.raises(ValueError, match="speculative_solves must be 1..32"):
        global_search(camel, 0, trial_points=100, local_solves="sequential", speculative_solves=4)
