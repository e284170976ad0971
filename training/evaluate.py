"""Controllers compared on the same seeded scenario set: ``diffcell evaluate --controller A,B,...``.

Each controller (``classical``, a baseline name, an SB3 ``.zip`` / Brax ``.msgpack`` policy file
or ``policy:NAME``) runs through the environment's own evaluation job (the EVALUATORS table of
:mod:`diffcell.jobs.evaluate`) with the same config, hence the same seed and the same episodes;
this module adds the statistics and the comparison figure:

* per metric and controller: mean, 95 % confidence interval of the mean (Student t,
  ``scipy.stats.t.interval``), standard deviation, n (episodes where the metric is defined);
* per boolean metric (``success``, ``collided``): the rate and its 95 % Wilson interval
  (``scipy.stats.binomtest(...).proportion_ci``);
* ``comparison.png``: every numeric metric, one panel each, the episodes of every controller
  as points and the mean with its interval.

The report has the evaluation jobs' shape: ``records`` (each with its ``controller``),
``summary`` (``{controller: {..., "statistics": {...}}}``; a single controller keeps its job's
summary and gains ``"statistics"``), ``figures``.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

__all__ = ["evaluate_controllers", "statistics", "comparison_figure", "split_controllers"]


# Scenario descriptors in the records, not metrics.
_DESCRIPTORS = {"controller", "case", "episode", "seed", "force_setpoint_N", "misalignment0_deg", "safety_radius_m",
                "dt_s", "steps", "offset0_mm", "stiffness_N_per_m", "friction", "delay_ms"}


def split_controllers(value: str) -> list[str]:
    """``"classical, policy:x"`` -> ``["classical", "policy:x"]`` (empty items dropped)."""
    return [v.strip() for v in value.split(",") if v.strip()]


def _label(name: str) -> str:
    from pathlib import Path

    if name.startswith("policy:"):
        return name[len("policy:"):]
    if name.endswith((".zip", ".msgpack")):
        return Path(name).stem
    return name


def statistics(records: list[dict], confidence: float = 0.95) -> dict:
    """Mean and t-interval of every numeric field, rate and Wilson interval of every boolean one."""
    from scipy import stats

    keys = [k for k in records[0] if k not in _DESCRIPTORS] if records else []
    out: dict[str, Any] = {}
    for k in keys:
        vals = [r.get(k) for r in records]
        if all(isinstance(v, bool) for v in vals if v is not None) and any(isinstance(v, bool) for v in vals):
            b = [v for v in vals if v is not None]
            ci = stats.binomtest(int(sum(b)), len(b)).proportion_ci(confidence, method="wilson")
            out[k] = {"rate": float(np.mean(b)), "ci95": [float(ci.low), float(ci.high)], "n": len(b)}
            continue
        num = np.asarray([float(v) for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool)
                          and v is not None and math.isfinite(v)])
        if num.size == 0 or not any(isinstance(v, float) for v in vals):
            continue
        mean = float(num.mean())
        if num.size > 1 and num.std() > 0:
            lo, hi = stats.t.interval(confidence, num.size - 1, loc=mean, scale=stats.sem(num))
            ci = [float(lo), float(hi)]
        else:
            ci = [mean, mean]
        out[k] = {"mean": mean, "ci95": ci, "std": float(num.std(ddof=1)) if num.size > 1 else 0.0,
                  "n": int(num.size), "undefined": len(vals) - int(num.size)}
    return out


def comparison_figure(by_controller: dict[str, list[dict]], stats_by: dict[str, dict], title: str):
    """One panel per numeric metric: episodes (points) and mean ± 95 % CI (bar) per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(by_controller)
    metrics = [k for k in stats_by[names[0]] if "mean" in stats_by[names[0]][k] or "rate" in stats_by[names[0]][k]]
    metrics = [m for m in metrics if all(m in stats_by[n] for n in names)]
    cols = min(4, max(1, len(metrics)))
    rows = max(1, math.ceil(len(metrics) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.9 * rows), squeeze=False)
    rng = np.random.default_rng(0)
    for ax, m in zip(axes.flat, metrics):
        for i, n in enumerate(names):
            s = stats_by[n][m]
            vals = [r.get(m) for r in by_controller[n]]
            if "rate" in s:
                ax.bar(i, s["rate"], color=f"C{i}", alpha=0.6)
                ax.errorbar(i, s["rate"], yerr=[[s["rate"] - s["ci95"][0]], [s["ci95"][1] - s["rate"]]], color="k",
                            capsize=4)
            else:
                v = np.asarray([x for x in vals if isinstance(x, (int, float)) and x is not None], float)
                ax.scatter(i + 0.15 * rng.standard_normal(v.size).clip(-2, 2), v, s=6, color=f"C{i}", alpha=0.4)
                ax.errorbar(i, s["mean"], yerr=[[s["mean"] - s["ci95"][0]], [s["ci95"][1] - s["mean"]]], fmt="o",
                            color="k", capsize=4)
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels([_label(n) for n in names], rotation=20, fontsize=7)
        ax.set_title(m + (" (rate)" if "rate" in stats_by[names[0]][m] else ""), fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(metrics):]:
        ax.axis("off")
    fig.suptitle(title + " — mean and 95 % CI", fontsize=9)
    fig.tight_layout()
    return fig


def evaluate_controllers(run_evaluation: Callable, cfg, controllers: list[str], env_id: str,
                         progress: Callable[[str, int, int], None] | None = None) -> dict:
    """Run every controller through the env's evaluation job on ``cfg`` and compare them.

    Raises:
      diffcell.training.policies.PolicyError: a policy file is missing, corrupt or for another env.
    """
    from diffcell.training.policies import is_policy_ref, load_policy

    for name in controllers:  # fail before any (long) evaluation runs
        if is_policy_ref(name):
            load_policy(name, env_id)
    reports = {}
    for i, name in enumerate(controllers):
        progress and progress("controllers", i, len(controllers))
        reports[name] = run_evaluation(cfg, name, progress)
    progress and progress("controllers", len(controllers), len(controllers))
    by = {n: [dict(r, controller=n) for r in rep["records"]] for n, rep in reports.items()}
    stats_by = {n: statistics(recs) for n, recs in by.items()}
    records = [r for recs in by.values() for r in recs]
    if len(controllers) == 1:
        name = controllers[0]
        rep = reports[name]
        figures = dict(rep["figures"])
        summary = {**rep["summary"], "statistics": stats_by[name]}
    else:
        figures = {}
        for n, rep in reports.items():
            figures.update({f"{_label(n)}_{k}": f for k, f in rep["figures"].items()})
        summary = {n: {**reports[n]["summary"], "statistics": stats_by[n]} for n in controllers}
    figures["comparison.png"] = comparison_figure(by, stats_by, env_id)
    out = {"env": env_id, "controller": ",".join(controllers), "records": records, "summary": summary,
           "figures": figures}
    design = [rep["design"] for rep in reports.values() if "design" in rep]
    if design:
        out["design"] = design[0]
    return out
