"""diffcell: differentiable, batched models, optimisers and environments for a robotic
aircraft-assembly cell (robotised drilling, Stewart-platform positioning, thermographic
monitoring).

The core package holds pure JAX models (``diffcell.robots``, ``diffcell.manipulability``,
``diffcell.control``, ...). ``diffcell.envs``, ``diffcell.optim`` and ``diffcell.training`` are
shipped from the repository's ``envs/``, ``optim/`` and ``training/`` folders.
"""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("diffcell")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
