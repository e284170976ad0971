"""The hexapod design problem adapter: one evaluation gives cost, constraints and objectives;
GD2+6 by the source's two-stage GA and by a single-stage GA on gd26u."""

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.hexapod.cases import case_study
from diffcell.hexapod.design import evaluate
from diffcell.hexapod.geometry import gd26_to_unit, geometry
from diffcell.hexapod.kinematics import leg_lengths
from diffcell.optim import minimize
from diffcell.optim.hexapod import gd26_inner_bounds, hexapod_problem, reevaluate

FAST = dict(dt=0.1, n_slices=16)


def test_cost_constraints_and_objectives_match_the_evaluator_and_kinematics():
    # A short leg range makes the initial SG4 design leave it: the leg constraint is its
    # largest excursion over the stroke, computed here from the inverse kinematics.
    leg_range = (0.45, 0.60)
    p = hexapod_problem("sg4", "I", 0.1, 100.0, leg_range=leg_range, **FAST)
    g = geometry("sg4")
    X = jnp.asarray(np.stack([g.x0, 0.5 * (g.lower + g.upper)]))
    out = jax.jit(p.fused)(X)
    case = case_study("I", 0.1)
    # the evaluator called directly (its own program): the adapter adds nothing to F, W1, V_W
    ev = jax.jit(jax.vmap(lambda x: evaluate(g, x, case, 0.1, 100.0, leg_range=leg_range,
                                             n_slices=16)))(X)
    np.testing.assert_allclose(out["cost"], ev.F, rtol=1e-10)
    np.testing.assert_allclose(out["objectives"], np.stack([ev.W1, -ev.V_W], -1), rtol=1e-10)
    for i in range(2):
        A, B = g.build(X[i])
        lengths = np.asarray(jax.jit(jax.vmap(lambda x: leg_lengths(A, B, x)))(case.pose))
        margin = min((lengths - leg_range[0]).min(), (leg_range[1] - lengths).min())
        np.testing.assert_allclose(out["constraints"][i, 0], -margin / 0.15, rtol=1e-9)
        assert out["constraints"][i, 2] <= 0  # SG4's box is fixed: never a bound excess
    assert out["constraints"][0, 0] > 0  # x0 reaches 0.693 m of platform height: too long
    np.testing.assert_array_equal(np.all(out["constraints"] <= 0, -1), ev.feasible)


def test_gd26_two_stage_and_single_stage_ga_are_both_feasible():
    two = minimize(hexapod_problem("gd26", "I", **FAST), "two_stage_ga", key=0, n_outer=2,
                   inner_bounds_fn=gd26_inner_bounds,
                   outer_settings=dict(population=6, generations=2),
                   inner_settings=dict(population=8, generations=2))
    one = minimize(hexapod_problem("gd26u", "I", **FAST), "ga", key=0, population=12,
                   generations=3)
    assert two.feasible and one.feasible
    geometry("gd26").check(two.x)  # inside the side-dependent bounds
    # both are GD2+6 designs: the single-stage optimum maps back into gd26 and both
    # re-evaluate feasible (legs in range, away from singularity) with their costs
    r_two = reevaluate("gd26", two.x[None], "I", 0.1, 100.0, **FAST)
    r_one = reevaluate("gd26u", one.x[None], "I", 0.1, 100.0, **FAST)
    assert r_two["feasible"][0] and r_one["feasible"][0]
    np.testing.assert_allclose([r_two["F"][0], r_one["F"][0]], [two.f, one.f], rtol=1e-9)
    np.testing.assert_allclose(gd26_to_unit(jnp.asarray(two.x))[:2], two.x[:2])
    assert two.evaluations > two.extra["outer_evaluations"]


def test_mjx_evaluator_agrees_with_the_analytic_models():
    """The MJX forward simulation (the source's SimMechanics route) as the problem's evaluator:
    same workspace and kinematics, leg forces within the MJX model's measured 1e-3 agreement."""
    g = geometry("sg4")
    # two regular designs (the box centre, th_b = th, is architecturally singular: the analytic
    # forces are clipped there, the simulation's are not)
    X = np.stack([g.x0, g.lower + 0.3 * (g.upper - g.lower)])
    ana = reevaluate("sg4", X, "I", 0.1, 100.0, **FAST)
    assert ana["feasible"].all()
    sim = reevaluate("sg4", X, "I", 0.1, 100.0, evaluator="mjx", **FAST)
    np.testing.assert_array_equal(sim["V_W"], ana["V_W"])
    np.testing.assert_allclose(sim["W1"], ana["W1"], rtol=3e-3)
    np.testing.assert_allclose(sim["max_force_positioning"], ana["max_force_positioning"], rtol=1e-2)
    np.testing.assert_array_equal(sim["feasible"], ana["feasible"])
    # the host layout (a GPU machine's CPU cores, a thread per design) runs the same
    # single-design program: the same numbers, bit for bit, whatever the threads' order
    X3 = np.concatenate([X, g.lower + 0.6 * (g.upper - g.lower)[None]])
    host = reevaluate("sg4", X3, ["I", "II", "I"], 0.1, [100.0, 10.0, 10.0], evaluator="mjx",
                      layout="host", **FAST)
    alone = reevaluate("sg4", X3, ["I", "II", "I"], 0.1, [100.0, 10.0, 10.0], evaluator="mjx",
                       layout="per_design", **FAST)
    for f in alone:
        np.testing.assert_array_equal(host[f], alone[f])
    np.testing.assert_array_equal(host["W1"][0], sim["W1"][0])
    import pytest

    with pytest.raises(ValueError, match="re-evaluation layout must be one of"):
        reevaluate("sg4", X, "I", 0.1, 100.0, layout="gpu", **FAST)


def test_sqp_constraints_from_the_kinematics_equal_the_fused_ones_and_their_jacobian_is_exact():
    """The SQP baselines take the constraints from the kinematics alone (no leg forces, no
    workspace): same numbers as the one-pass evaluation, Jacobian equal to central differences."""
    from diffcell.optim.baselines import local_functions

    # the first test's problem and batch shape: its compiled evaluation is reused
    p = hexapod_problem("sg4", "I", 0.1, 100.0, leg_range=(0.45, 0.60), **FAST)
    g = geometry("sg4")
    X = jnp.asarray(np.stack([g.x0, g.lower + 0.3 * (g.upper - g.lower)]))
    np.testing.assert_array_equal(jax.jit(p.constraints)(X), jax.jit(p.fused)(X)["constraints"])
    fns = local_functions(p)
    x = np.asarray(X[1])
    J = np.asarray(fns.constraints_jac(jnp.asarray(x)))
    h = 1e-6 * (g.upper - g.lower)
    fd = np.stack([(np.asarray(fns.constraints(jnp.asarray(x + h[i] * e)))
                    - np.asarray(fns.constraints(jnp.asarray(x - h[i] * e)))) / (2 * h[i])
                   for i, e in enumerate(np.eye(g.dim))], axis=1)
    np.testing.assert_allclose(J[:2], fd[:2], rtol=1e-5, atol=1e-6 * np.abs(fd[:2]).max())
