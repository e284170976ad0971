"""The extended GA of a sweep (issue 27): the hybrid polish of every run's best design, the
best-known F of every cell, and the weighting trend.

Truths: the cell table's best-known F recomputed by hand from the records' W1 and V_W (a
design found for one weighting counts for every other), the model's own re-evaluation of each
polished design, the bounds, Deb's rules (the polish never ends worse than the GA)."""

import numpy as np
import pytest

from diffcell.config import SweepConfig, load_config
from diffcell.hexapod.geometry import geometry
from diffcell.jobs import sweep as job
from diffcell.jobs.sweep_runs import SweepExecution, protocol, run_sweep
from tests.optim.test_cli_sweep import SMOKE


def _rec(g, case, k2, W1, V, method="ga", seed=0, hybrid=False, feasible=True, **extra):
    return {"geometry": g, "case": case, "k1": 0.1, "k2": k2, "method": method, "seed": seed,
            "W1": W1, "V_W": V, "F": None if W1 is None else 0.1 * W1 - k2 * V, "feasible": feasible,
            "run_id": f"{g}{k2}{seed}{method}{hybrid}",
            "options": {"hybrid": {"method": "sqp"}} if hybrid else {}, "extra": extra}


def test_best_known_f_reweights_every_feasible_design_of_the_family_and_case():
    records = [
        _rec("sg4", "I", 100.0, 250.0, 0.53),                    # thesis, k2 = 100
        _rec("sg4", "I", 10.0, 300.0, 0.60),                     # thesis, k2 = 10 (F = -6)
        _rec("sg4", "I", 10.0, 200.0, 0.40, hybrid=True),        # extended k2 = 10: F = 16
        _rec("sg4", "I", 10.0, 210.0, 0.41, seed=1, hybrid=True),
        _rec("sg4", "I", 100.0, 240.0, 0.80, feasible=False),    # infeasible: never counts
        _rec("sg4", "II", 100.0, 10.0, 0.9),                     # another case: never counts
        _rec("sg4", "I", 100.0, None, None, method="nsga2", feasible=True,
             pareto_W1=[100.0, 400.0], pareto_V_W=[0.1, 0.71]),  # front points count
    ]
    rows = {r["k2"]: r for r in job.cell_rows(records, [("sg4", "I", 0.1, 100.0), ("sg4", "I", 0.1, 10.0)])}
    # by hand: the candidates' F at k2 = 100 and 10
    designs = [(250, .53), (300, .60), (200, .40), (210, .41), (100, .1), (400, .71)]
    for k2 in (100.0, 10.0):
        assert rows[k2]["best_known_F"] == pytest.approx(min(0.1 * w - k2 * v for w, v in designs))
    assert rows[100.0]["best_known_by"] == "nsga2 front"                      # 40 - 71 = -31
    r10 = rows[10.0]
    assert r10["thesis_GA_F"] == pytest.approx(30.0 - 6.0) and r10["thesis_seeds"] == 1
    assert r10["extended_GA_F"] == pytest.approx(16.0) and r10["extended_seeds"] == 2
    assert r10["extended_spread"] == pytest.approx((21.0 - 4.1) - 16.0)
    best = r10["best_known_F"]
    assert r10["extended_gap_pct"] == pytest.approx(100 * (16.0 - best) / abs(best))
    assert r10["reported_F"] == r10["extended_GA_F"]
    assert r10["within_0.1pct"] is (r10["extended_gap_pct"] <= 0.1)
    # the trend: the reported optimum of k2 = 10 (the extended one) against that of k2 = 100
    (t,) = job.trend_rows(records, [("sg4", "I", 0.1, 100.0), ("sg4", "I", 0.1, 10.0)])
    assert t["V_W_L_low"] == pytest.approx(400.0) and t["V_W_L_high"] == pytest.approx(530.0)
    assert t["trend_holds"] is True
    assert protocol(records[0]) == "thesis" and protocol(records[2]) == "extended"


@pytest.mark.slow
def test_extended_runs_are_polished_inside_the_bounds_and_never_worse_than_their_ga():
    cfg = load_config(SMOKE, SweepConfig, [
        "comparison.enabled=false", "pareto.enabled=false", "figures=false", "off_task=false",
        "k2=[100.0]", "geometries=[sg4]", "extended.enabled=true", "extended.seeds=[0, 1]",
        "extended.hybrid.max_evaluations=40"])
    specs = job.sweep_specs(cfg)
    assert sorted(s.study for s in specs) == ["extended", "extended", "grid"]
    records = [rec for _, rec in run_sweep(specs, execution=SweepExecution(workers=1))]
    # the polishes in lockstep (one shared call a round for both; what a GPU runs) end where
    # they end one by one: a row's numbers do not depend on the other rows of its call
    lockstep = {r["run_id"]: r for _, r in run_sweep(
        specs, execution=SweepExecution(workers=1, polish_solves="lockstep"))}
    for r in records:
        assert lockstep[r["run_id"]]["F"] == pytest.approx(r["F"], rel=1e-9)
        assert lockstep[r["run_id"]]["evaluations"] == r["evaluations"]
    g = geometry("sg4")
    extended = [r for r in records if r["study"] == "extended"]
    for r in extended:
        x = np.array([r["variables"][n] for n in g.names])
        assert np.all(x >= g.lower - 1e-12) and np.all(x <= g.upper + 1e-12)
        h = r["extra"]["hybrid"]
        assert r["feasible"] and r["F"] <= h["f_before"] + 1e-12
        assert r["optimizer_f"] == pytest.approx(r["F"], rel=1e-9)  # the model's own re-evaluation
        assert (h["evaluations"] - h["restore_evaluations"]) % (2 * g.dim + 1) == 0 and h["evaluations"] > 0
        assert h["violation"] in (0.0, None) or h["violation"] == 0.0
        assert r["evaluations"] > h["evaluations"]
        # the polish's start is the GA's own best (a GA of the same seed without the polish
        # would have ended there): it lies in the box too
        x0 = np.asarray(h["x_before"])
        assert np.all(x0 >= g.lower - 1e-12) and np.all(x0 <= g.upper + 1e-12)
    (row,) = job.cell_rows(records, [("sg4", "I", 0.1, 100.0)])
    assert row["extended_seeds"] == 2 and row["best_known_F"] <= min(r["F"] for r in records)
