"""Matrix products of the drilling physics and controller run in full float32 on every backend
(TF32 on Ampere/Hopper GPUs makes the classical controller fail: diffcell/precision.py)."""

import jax
import jax.numpy as jnp

from diffcell.precision import dot_precisions, full_matmul_precision

HIGHEST = str(jax.lax.Precision.HIGHEST)


def _full(precisions):
    # a dot_general's precision is a pair (lhs, rhs) once set; None means the backend default
    return bool(precisions) and all(p != "None" and p.count(HIGHEST) == 2 for p in precisions)


def test_decorator_sets_highest_and_plain_code_does_not():
    a = jnp.ones((3, 3), jnp.float32)
    assert not _full(dot_precisions(lambda x: x @ x, a))
    assert _full(dot_precisions(full_matmul_precision(lambda x: x @ x), a))


# The products are read off traced jaxprs: the states the steps are traced with need only their
# shapes (jax.eval_shape of the reset: traced, not run; an eager reset dispatches every primitive
# on its own, seconds of CPU each).


def test_drilling_env_and_controller_products_are_full_precision():
    from diffcell.control.drilling import ClassicalController
    from diffcell.envs.drilling import DrillingConfig, DrillingEnv
    from diffcell.envs.jig import JigInsertionEnv

    cfg = DrillingConfig()
    ctrl = ClassicalController.for_env(cfg)
    key = jax.random.PRNGKey(0)
    for env in (DrillingEnv(cfg), JigInsertionEnv()):
        assert _full(dot_precisions(env.reset, key))
        s = jax.eval_shape(env.reset, key)
        a = jnp.zeros(env.action_size, jnp.float32)
        assert _full(dot_precisions(env.step, s, a))
    s = jax.eval_shape(DrillingEnv(cfg).reset, key)
    assert _full(dot_precisions(ctrl, ctrl.init(()), s.obs))
    # (That this controller acts finitely on the env's observations, from the reset on, is
    # checked by tests/control/test_drilling_controller.py, whose episodes of the same env config
    # must meet the reported behaviour.)


def test_thermal_env_and_monitoring_law_products_are_full_precision():
    from diffcell.envs.thermal import ThermalMonitoring

    core = ThermalMonitoring()
    key = jax.random.PRNGKey(0)
    assert _full(dot_precisions(core.reset, key))
    s = jax.eval_shape(core.reset, key)
    assert _full(dot_precisions(core.step, s, jnp.zeros(core.action_size, jnp.float32)))
    ctrl = core.controller()
    assert _full(dot_precisions(ctrl, s.obs))
