"""``diffcell evaluate --env diffcell/JigInsertion-v0``: the CLI end to end on a tiny grid (the
controller's behaviour over full cycles is tested in test_jig.py)."""

import json
from pathlib import Path

from typer.testing import CliRunner

from diffcell.cli import app

REPO = Path(__file__).resolve().parents[2]


def test_evaluate_jig_writes_metrics_and_figures(tmp_path):
    """The shipped residual policy: its env runs the jig's classical controller under the policy (one
    compile for both; ``classical`` alone is that controller, run over full cycles in test_jig.py)."""
    cfg = tmp_path / "eval.yaml"
    cfg.write_text("grid: {force_setpoints: [100], offsets_mm: [0.4], misalignments_deg: [1]}\nsteps: 200\n")
    out = tmp_path / "run"
    runner = CliRunner()
    r = runner.invoke(app, ["evaluate", "--env", "diffcell/JigInsertion-v0", "--controller",
                            "policy:jig_sb3_ppo", "--config", str(cfg), "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert [e["controller"] for e in metrics["episodes"]] == ["policy:jig_sb3_ppo"]
    rec = metrics["episodes"][0]
    for key in ("force_setpoint_N", "offset0_mm", "misalignment0_deg", "max_force_N", "max_moment_Nm",
                "max_tangential_insertion_N", "max_moment_extraction_Nm", "inserted", "drilled", "extracted",
                "success", "lateral_offset_drilling_mm", "episode_time_s"):
        assert key in rec, key
    assert rec["offset0_mm"] == 0.4 and rec["misalignment0_deg"] == 1
    # 0.4 s: the tare (0.5 s) is still running (the residual is small against the hold) -- nothing reached
    assert rec["inserted"] is False and rec["max_tangential_drilling_N"] is None and rec["success"] is False
    stats = metrics["summary"]["statistics"]
    assert "offset0_mm" not in stats and stats["success"]["rate"] == 0.0
    for name in ("forces.png", "moments.png", "misalignment.png", "insertion.png", "comparison.png"):
        assert (out / name).stat().st_size > 0, name
    # clear errors: offsets beyond the chamfer, a policy of another env, an unknown controller
    bad = tmp_path / "bad.yaml"
    bad.write_text("grid: {offsets_mm: [2.0]}\n")
    r = runner.invoke(app, ["evaluate", "--env", "diffcell/JigInsertion-v0", "--config", str(bad),
                            "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "chamfer + clearance" in r.output and "Traceback" not in r.output
    for controller, message in (("policy:drilling_sb3_ppo", "not diffcell/JigInsertion-v0"),
                                ("magic", "unknown controller")):
        r = runner.invoke(app, ["evaluate", "--env", "diffcell/JigInsertion-v0", "--controller", controller,
                                "--config", str(cfg), "--out", str(tmp_path / "y")])
        assert r.exit_code == 2 and message in r.output, r.output
