"""The hexapod design problem adapter: one evaluation gives cost, constraints and objectives.
(GD2+6 by the source's two-stage GA and by a single-stage GA on gd26u, and the strategy runner on
the design problem: test_shared_evaluation.py, whose shared program they use.)"""

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.hexapod.cases import case_study
from diffcell.hexapod.design import evaluate
from diffcell.hexapod.geometry import geometry
from diffcell.hexapod.kinematics import leg_lengths
from diffcell.hexapod.problem import hexapod_problem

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
    lengths_of = jax.jit(jax.vmap(leg_lengths, in_axes=(None, None, 0)))  # one program, both designs
    for i in range(2):
        A, B = g.build(X[i])
        lengths = np.asarray(lengths_of(A, B, case.pose))
        margin = min((lengths - leg_range[0]).min(), (leg_range[1] - lengths).min())
        np.testing.assert_allclose(out["constraints"][i, 0], -margin / 0.15, rtol=1e-9)
        assert out["constraints"][i, 2] <= 0  # SG4's box is fixed: never a bound excess
    assert out["constraints"][0, 0] > 0  # x0 reaches 0.693 m of platform height: too long
    np.testing.assert_array_equal(np.all(out["constraints"] <= 0, -1), ev.feasible)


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
