import jax
import pytest

# Tests check exactness in float64; library code never depends on it being on.
jax.config.update("jax_enable_x64", True)


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(1234)
