"""Benchmark functions with known optima for the optimiser tests (batched: (B, k) -> (B,))."""

import jax.numpy as jnp
import numpy as np


def rastrigin(x):
    """Bounded Rastrigin, global minimum 0 at x = 0; (B, k) -> (B,)."""
    return 10.0 * x.shape[-1] + jnp.sum(x**2 - 10.0 * jnp.cos(2.0 * jnp.pi * x), axis=-1)


def rosenbrock(x):
    """Rosenbrock, global minimum 0 at x = ones; (B, k) -> (B,)."""
    return jnp.sum(100.0 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1.0 - x[:, :-1]) ** 2, axis=-1)


def six_hump_camel(x):
    """Six-hump camel back: 6 local minima, global -1.0316284535 at (+-0.0898, -+0.7127)."""
    a, b = x[:, 0], x[:, 1]
    return (4.0 - 2.1 * a**2 + a**4 / 3.0) * a**2 + a * b + (-4.0 + 4.0 * b**2) * b**2


CAMEL_MIN = -1.0316284534898774
DISK_X = -1.0 / np.sqrt(2.0)  # argmin of x + y on the unit disk, in both coordinates
G06_X = np.array([14.09500000000000064, 0.8429607892154795668])
G06_F = -6961.81387558015


def disk_cost(x):
    return x[:, 0] + x[:, 1]


def disk_constraint(x):
    return (x[:, 0] ** 2 + x[:, 1] ** 2 - 1.0)[:, None]


def g06_cost(x):
    return (x[:, 0] - 10.0) ** 3 + (x[:, 1] - 20.0) ** 3


def g06_constraints(x):
    return jnp.stack([-(x[:, 0] - 5.0) ** 2 - (x[:, 1] - 5.0) ** 2 + 100.0,
                      (x[:, 0] - 6.0) ** 2 + (x[:, 1] - 5.0) ** 2 - 82.81], axis=-1)


def zdt1(x):
    """ZDT1 (Zitzler, Deb, Thiele 2000): Pareto front f2 = 1 - sqrt(f1), f1 in [0, 1]."""
    f1 = x[:, 0]
    g = 1.0 + 9.0 * jnp.mean(x[:, 1:], axis=-1)
    return jnp.stack([f1, g * (1.0 - jnp.sqrt(f1 / g))], axis=-1)


