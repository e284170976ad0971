"""The thermal-monitoring evaluation job: the classical law on the source's two cases."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from diffcell.config import ConfigError, ThermalEvaluateConfig, load_config
from diffcell.jobs.thermal_evaluate import evaluate

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "eval" / "thermal_thesis.yaml"


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "diffcell.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=900)


def test_classical_law_keeps_the_safety_radius_in_both_cases(tmp_path):
    # Through the CLI: dispatch by env id, float64 from the config, metrics.json and figures.
    # 15 s of the config's 20: the start trajectory, both drilling pulses (3 s and 13 s) and the
    # obstacles' closest approach (13.5 s, obstacle_path); after it they only retreat.
    out = tmp_path / "run"
    r = _cli("evaluate", "--env", "diffcell/ThermalMonitoring-v0", "--controller", "classical",
             "--config", CONFIG, "--out", out, "--quiet", "--set", "episode_time=15.0")
    assert r.returncode == 0, r.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    recs = {rec["case"]: rec for rec in metrics["episodes"]}
    assert set(recs) == {"link3", "link6"}
    for rec in recs.values():
        assert rec["steps"] == 1500
        assert set(rec) >= {"min_distance_m", "fov_fraction", "mean_feature_error_px", "optical_axis_deg_drilling",
                            "max_joint_speed_deg_s", "collided"}
        assert not rec["collided"] and rec["min_distance_m"] > rec["safety_radius_m"]
        assert rec["max_joint_speed_deg_s"] <= 200.0 + 1e-6
        assert rec["optical_axis_deg_drilling"] is not None  # both drilling pulses happen
    # the other tasks continue: the ring stays in view in both cases, also with the obstacle at the
    # wrist (whose position is rigid with the camera pose), and the optical axis stays near normal
    for rec in recs.values():
        assert rec["fov_fraction"] == 1.0 and rec["optical_axis_deg_drilling"] < 15.0
    for name in ("thermal_link3.png", "thermal_link6.png"):
        assert (out / name).stat().st_size > 0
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
