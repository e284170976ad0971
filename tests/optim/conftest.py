"""Shared benchmark problems for the optimiser tests.

Session-scoped so that every test using the same problem and settings reuses one compiled
program (the optimisers cache compiled programs per cost function).
"""

import jax.numpy as jnp
import numpy as np
import pytest
from optim_benchmarks import (disk_constraint, disk_cost, g06_constraints, g06_cost, rastrigin,
                              rosenbrock, six_hump_camel)

from diffcell.optim import Problem


@pytest.fixture(scope="session")
def rastrigin_box():
    return rastrigin, -5.12 * np.ones(4), 5.12 * np.ones(4)


@pytest.fixture(scope="session")
def rosenbrock2():
    return Problem(rosenbrock, -2.0 * np.ones(2), 2.0 * np.ones(2), x0=np.array([-1.2, 1.0]),
                   name="rosenbrock2")


@pytest.fixture(scope="session")
def rosenbrock4():
    return Problem(rosenbrock, -2.0 * np.ones(4), 2.0 * np.ones(4), name="rosenbrock4")


@pytest.fixture(scope="session")
def disk():
    return Problem(disk_cost, -2.0 * np.ones(2), 2.0 * np.ones(2), constraints=disk_constraint,
                   name="disk")


@pytest.fixture(scope="session")
def g06():
    # g06 (Floudas & Pardalos; CEC 2006): a thin crescent between two circles
    return Problem(g06_cost, np.array([13.0, 0.0]), np.array([100.0, 100.0]),
                   constraints=g06_constraints, x0=np.array([20.0, 5.0]), name="g06")


@pytest.fixture(scope="session")
def camel():
    return Problem(six_hump_camel, np.array([-3.0, -2.0]), np.array([3.0, 2.0]), name="camel")


@pytest.fixture(scope="session")
def sphere():
    return Problem(lambda x: jnp.sum((x - 0.3) ** 2, axis=-1), -2.0 * np.ones(3),
                   2.0 * np.ones(3), name="sphere")
