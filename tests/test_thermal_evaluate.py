"""The thermal-monitoring evaluation job: the classical law on the source's two cases."""

import json
from pathlib import Path

import pytest

from diffcell.config import ConfigError, ThermalEvaluateConfig, load_config
from diffcell.jobs.thermal_evaluate import evaluate

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "eval" / "thermal_thesis.yaml"


def test_classical_law_keeps_the_safety_radius_in_both_cases():
    stages = []
    report = evaluate(CONFIG, "classical", lambda *a: stages.append(a))
    assert stages[-1] == ("evaluate", 2, 2)
    json.dumps({k: v for k, v in report.items() if k != "figures"})  # JSON-ready
    recs = {r["case"]: r for r in report["metrics"]}
    assert set(recs) == {"link3", "link6"}
    for r in recs.values():
        assert set(r) >= {"min_distance_m", "fov_fraction", "mean_feature_error_px", "optical_axis_deg_drilling",
                          "max_joint_speed_deg_s", "collided"}
        assert not r["collided"] and r["min_distance_m"] > r["safety_radius_m"]
        assert r["max_joint_speed_deg_s"] <= 200.0 + 1e-6
        assert r["optical_axis_deg_drilling"] is not None  # both drilling pulses happen
    assert recs["link3"]["fov_fraction"] == 1.0
    assert set(report["figures"]) == {"thermal_link3.png", "thermal_link6.png"}
    with pytest.raises(ValueError, match="unknown controller"):
        evaluate(CONFIG, "ppo")


def test_config_is_strict(tmp_path):
    cfg = load_config(CONFIG, ThermalEvaluateConfig)
    assert cfg.cases == ["link3", "link6"] and cfg.controller.gamma == 3.0
    bad = tmp_path / "bad.yaml"
    bad.write_text("cases: [link9]\n")
    with pytest.raises(ConfigError, match="cases"):
        load_config(bad, ThermalEvaluateConfig)
    with pytest.raises(ConfigError, match="unknown_key|extra"):
        load_config(CONFIG, ThermalEvaluateConfig, ["unknown_key=1"])
