import jax
import pytest

# Tests check exactness in float64; library code never depends on it being on.
jax.config.update("jax_enable_x64", True)


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(1234)


@pytest.fixture(autouse=True)
def _restore_x64():
    # In-process CLI runs (typer's CliRunner) call diffcell.cli._setup_jax, which sets
    # jax_enable_x64 from their config (float32 runs turn it off); without this, the tests that
    # follow on the same xdist worker would silently run in float32.
    yield
    if not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
