import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from diffcell.cli import app

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "hexapod" / "evaluate_sg4_initial.yaml"


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "diffcell.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=900)


@pytest.mark.slow
def test_hexapod_evaluate_writes_result_and_figures(tmp_path):
    out = tmp_path / "run"
    r = _cli("hexapod", "evaluate", CONFIG, "--out", out, "--quiet", "--set", "dt=0.1",
             "--set", "workspace.n_slices=16", "--set", "workspace.grid_resolution=16")
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "result.json").read_text())
    for key in ("geometry", "case", "k1", "k2", "variables", "A", "B", "F", "W1", "V_W",
                "max_force_positioning", "max_force_manufacturing", "feasible"):
        assert key in res, key
    assert res["feasible"] and len(res["A"]) == 6 and set(res["variables"]) == {"th_b", "th", "rho_b", "rho"}
    assert set(res["cases"]) == {"I", "II", "traj2", "robust"}
    for name in ("attachment_points.png", "workspace.png", "leg_forces.png", "leg_lengths.png",
                 "leg_forces.csv", "manifest.json", "config.yaml"):
        assert (out / name).stat().st_size > 0, name


@pytest.mark.parametrize("override, message", [
    ("params={th_b: 0.5, th: 0.3, rho_b: 0.9, rho: 0.07}", "rho_b=0.9 not in"),
    ("params={th_b: 0.5, bogus: 1}", "unknown sg4 variable"),
    ("params=[0.5, 0.3]", "expected 4 design variables"),
    ("geometry=sg5", "geometry"),
    ("leg_length_range=[0.7, 0.45]", "inverted"),
])
def test_bad_designs_give_clear_errors(tmp_path, monkeypatch, override, message):
    # In process (a subprocess is mostly Python start-up and imports; the evaluate test above
    # runs the real `python -m diffcell.cli`): the config is rejected before a run directory
    # or JAX is set up, and the user sees the message of cli._fail on stderr, exit code 2.
    monkeypatch.chdir(tmp_path)  # a run directory, if one were made, lands here
    r = CliRunner().invoke(app, ["hexapod", "evaluate", str(CONFIG), "--set", override])
    assert r.exit_code == 2, (r.output, r.exception)
    assert isinstance(r.exception, SystemExit)  # handled: no exception escaped to a traceback
    assert message in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "runs").exists()
