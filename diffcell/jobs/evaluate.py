"""Dispatch of ``diffcell evaluate --env ID``: the table of evaluators, one per environment id.

Each entry maps a registered environment id to ``"module:function"``. The function has the
signature ``evaluate(config_path_or_model, controller: str, progress) -> report`` and returns
``{"records": [...], "summary": {...}, "figures": {filename: Figure}, ...}`` (JSON-ready except
the figures); its module names the pydantic model of its config as ``CONFIG_MODEL`` and the
controllers it knows as ``CONTROLLERS``. The CLI is the only writer: ``metrics.json`` from the
records and summary, then the figures.
"""

from __future__ import annotations

import importlib
from typing import Callable

__all__ = ["EVALUATORS", "resolve"]

EVALUATORS = {
    "diffcell/DrillingForce-v0": "diffcell.jobs.drilling_evaluate:evaluate",
    "diffcell/ThermalMonitoring-v0": "diffcell.jobs.thermal_evaluate:evaluate",
    "diffcell/JigInsertion-v0": "diffcell.jobs.jig_evaluate:evaluate",
}


def resolve(env_id: str) -> tuple[Callable, type, tuple[str, ...]]:
    """(evaluate function, config model, controller names) of an environment id.

    Raises:
      KeyError: with the known ids, when ``env_id`` has no evaluator.
    """
    if env_id not in EVALUATORS:
        raise KeyError(f"no evaluator for environment {env_id!r}; known: {sorted(EVALUATORS)}")
    module_name, func_name = EVALUATORS[env_id].split(":")
    module = importlib.import_module(module_name)
    return getattr(module, func_name), getattr(module, "CONFIG_MODEL"), tuple(getattr(module, "CONTROLLERS", ()))
