"""End to end: ``diffcell sweep`` killed mid-way resumes without losing or changing a run;
``diffcell optimize`` writes the issue's result.json fields."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from diffcell.jobs.sweep_runs import RESULT_FIELDS

REPO = Path(__file__).resolve().parents[2]
SMOKE = REPO / "configs" / "sweeps" / "smoke.yaml"
# Eight GA runs of two families (the engine's), no extra studies.
TINY = ["--set", "comparison.enabled=false", "--set", "pareto.enabled=false",
        "--set", "figures=false", "--set", "off_task=false", "--set", "ga.generations=3",
        "--set", "k2=[100.0, 10.0]", "--set", "seeds=[0, 1]"]
# How long a run took and how many runs shared its batch program vary; nothing else may.
TIMING = ("wall_time_s", "batch_wall_time_s", "compile_time_s", "batch_size")


def _cmd(*args):
    return [sys.executable, "-m", "diffcell.cli", *map(str, args)]


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    # A persistent compilation cache shared by this module's invocations (as users get by
    # default): programs compiled by one test (re-evaluation, figures) are reused by the next.
    return tmp_path_factory.mktemp("jax-cache")


def _env(cache):
    return dict(os.environ, DIFFCELL_CACHE_DIR=str(cache), JAX_PLATFORMS="cpu")


def _results(out: Path) -> dict:
    return {p.parent.name: json.loads(p.read_text()) for p in sorted(out.glob("runs/*/result.json"))}


def _strip(rec):
    return {k: v for k, v in rec.items() if k not in TIMING}


@pytest.mark.slow
def test_sweep_killed_midway_resumes_and_reproduces(tmp_path, cache_dir):
    env = _env(cache_dir)
    # The engine stores its eight GA runs one after another, each followed by its MJX
    # re-evaluation (MuJoCo's C engine, a fraction of a second): SIGKILL (no clean-up possible)
    # as soon as the first is stored lands between two of them. A kill that came too late (a
    # loaded machine: every run already stored) is tried again in a new directory.
    for attempt in range(3):
        out = tmp_path / f"sweep{attempt}"
        proc = subprocess.Popen(_cmd("sweep", SMOKE, "--out", out, "--quiet", *TINY,
                                     "--set", "reevaluate=true", "--set", "execution.workers=1"),
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                start_new_session=True)
        deadline = time.time() + 600
        try:
            while time.time() < deadline and proc.poll() is None and not _results(out):
                time.sleep(0.005)
        finally:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        if 1 <= len(_results(out)) < 8:
            break
    first = _results(out)
    assert 1 <= len(first) < 8, sorted(first)
    assert not (out / "summary.csv").exists()  # killed before the end

    # identical seeds give identical results: one stored run is lost as well, so that the
    # resumed engine advances another set of runs (two lanes); the lost run must come back
    # as the killed sweep made it
    victim = sorted(first)[0]
    (out / "runs" / victim / "result.json").unlink()
    r = subprocess.run(_cmd("sweep", SMOKE, "--out", out, *TINY, "--set", "reevaluate=true",
                            "--set", "execution.workers=2"),
                       env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"8 runs ({len(first) - 1} already stored)" in r.stdout
    done = _results(out)
    assert len(done) == 8 and {r["geometry"] for r in done.values()} == {"sg4", "msp6"}
    for name, rec in first.items():  # completed runs are kept, byte for byte
        if name != victim:
            assert done[name] == rec
    assert _strip(done[victim]) == _strip(first[victim])
    for rec in done.values():
        assert list(rec)[:len(RESULT_FIELDS)] == list(RESULT_FIELDS)
        assert len(rec["A"]) == 6 and len(rec["B"][0]) == 3 and rec["feasible"]
        assert rec["evaluations"] > 0 and rec["termination"] in ("stall", "max_generations")
        # each run's weights reach its cost: F = k1 W1 - k2 V_W with the run's own k2, and the
        # GA (batched with the other weighting) ranked by that same F
        assert rec["F"] == pytest.approx(rec["k1"] * rec["W1"] - rec["k2"] * rec["V_W"], rel=1e-9)
        assert rec["optimizer_f"] == pytest.approx(rec["F"], rel=1e-9)
    summary = (out / "summary.md").read_text()
    for column in ("max_force_positioning_N", "max_force_manufacturing_N", "V_W_L"):
        assert column in summary
    assert (out / "summary.csv").read_text().count("\n") == 9


@pytest.mark.slow
def test_optimize_writes_result_and_figures(tmp_path, cache_dir):
    out = tmp_path / "opt"
    r = subprocess.run(_cmd("optimize", REPO / "configs" / "optimize" / "sg4_case_I.yaml", "--out", out,
                            "--set", "model.dt=0.1", "--set", "model.n_slices=16", "--set", "ga.generations=3",
                            "--set", "ga.population=12", "--set", "reevaluate=false"),
                       env=_env(cache_dir), capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    rec = json.loads((out / "result.json").read_text())
    assert list(rec)[:len(RESULT_FIELDS)] == list(RESULT_FIELDS)
    assert set(rec["variables"]) == {"th_b", "th", "rho_b", "rho"} and rec["method"] == "ga"
    for name in ("attachment_points.png", "workspace.png", "leg_forces.png", "manifest.json", "config.yaml"):
        assert (out / name).stat().st_size > 0, name


def test_bad_config_and_foreign_directory_give_clear_errors(tmp_path):
    # in-process (typer's CliRunner; both errors come before any JAX set-up): a process of its
    # own would cost ~3 CPU-seconds of imports for each
    from typer.testing import CliRunner

    from diffcell.cli import app

    def invoke(*args):
        r = CliRunner().invoke(app, list(map(str, args)))
        assert isinstance(r.exception, SystemExit), r.exception  # no traceback: a clean exit
        return r

    r = invoke("sweep", SMOKE, "--set", "geometries=[gd26]", "--out", tmp_path / "x")
    assert r.exit_code == 2 and "use method two_stage_ga" in r.stderr and "Traceback" not in r.stderr
    other = tmp_path / "other"
    other.mkdir()
    (other / "manifest.json").write_text(json.dumps({"command": "drill-config"}))
    r = invoke("sweep", SMOKE, "--out", other)
    assert r.exit_code == 2 and "not a sweep run" in r.stderr and "Traceback" not in r.stderr
