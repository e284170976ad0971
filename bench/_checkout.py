"""Run the bench scripts from a source checkout that is not installed (``PYTHONPATH=.``).

``pyproject.toml`` ships the repository's ``optim/``, ``envs/`` and ``training/`` folders as
``diffcell.optim``, ``diffcell.envs`` and ``diffcell.training`` (its ``package-dir``); an
editable or normal install maps them, a bare ``PYTHONPATH=.`` does not. :func:`map_root_packages`
maps them the same way when they are not importable, and does nothing when they are (installed).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
# In dependency order: envs/ and training/ may import diffcell.optim.
ROOT_PACKAGES = (("diffcell.optim", "optim"), ("diffcell.envs", "envs"), ("diffcell.training", "training"))


def map_root_packages() -> None:
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    import diffcell

    for name, folder in ROOT_PACKAGES:
        if name in sys.modules or importlib.util.find_spec(name) is not None:
            continue
        spec = importlib.util.spec_from_file_location(name, REPO / folder / "__init__.py",
                                                      submodule_search_locations=[str(REPO / folder)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        setattr(diffcell, name.rsplit(".", 1)[1], module)
        spec.loader.exec_module(module)
