"""The command line end to end: run directories, figures, clear errors, exit codes."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
POINTING = REPO / "configs" / "cell" / "drill_pointing.yaml"


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "diffcell.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=600)


def _invoke(*args):
    """The CLI in this process (typer's CliRunner): for runs that stop before any JAX work (help,
    version, rejected input), where a subprocess would cost a Python and JAX start (~3 CPU-s)
    each. Runs that compute go through ``_cli``: a subprocess loads its programs from DIFFCELL's
    persistent compilation cache, and an in-process run would leave that cache and the config's
    JAX settings switched on for the tests after it on this worker."""
    from typer.testing import CliRunner

    from diffcell.cli import app

    r = CliRunner().invoke(app, list(map(str, args)))
    # an exit code from the CLI itself (typer.Exit / click's usage errors), never an exception
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    return r


def test_help_and_version():
    r = _invoke("--help")
    assert r.exit_code == 0 and "drill-config" in r.stdout
    r = _invoke("--version")
    assert r.exit_code == 0 and r.stdout.startswith("diffcell ")


@pytest.mark.slow
def test_drill_config_writes_a_complete_run_directory(tmp_path):
    # No --out: the default run directory, runs/drill-config-<time>-<id> under the working
    # directory (formerly a test of its own, with a run of its own). capability_map.batch=1: the
    # map's chunks are single points, the program of the drill point (one compile for the run).
    r = _cli("drill-config", POINTING, "--quiet", "--set", "clik.starts=4",
             "--set", "capability_map.columns=3", "--set", "capability_map.rows=2",
             "--set", "capability_map.batch=1", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    runs = list((tmp_path / "runs").iterdir())
    assert len(runs) == 1 and runs[0].name.startswith("drill-config-")
    out = runs[0]
    for name in ("config.yaml", "manifest.json", "report.json", "points.csv", "capability_map.csv",
                 "force_ellipsoid_point0.png", "clik_history.png", "capability_map.png"):
        assert (out / name).is_file(), name
        assert (out / name).stat().st_size > 0
    assert not list(out.glob(".*.tmp"))  # atomic writes leave no temporaries
    report = json.loads((out / "report.json").read_text())
    p = report["points"][0]
    assert p["feasible"] and p["tcp_position_error_m"] < 1e-3 and p["drill_axis_error_deg"] < 0.05
    assert len(p["clik_task_error_history"]) == 100 and len(p["q_dh_rad"]) == 7
    beta_grid = np.asarray(report["capability_map"]["force_transmission_ratio"])
    assert beta_grid.shape == (2, 3)
    manifest = json.loads((out / "manifest.json").read_text())
    for key in ("versions", "devices", "seed", "start_time", "end_time", "git"):
        assert key in manifest
    assert manifest["versions"]["jax"] and manifest["versions"]["mujoco"]
    assert "results:" in r.stdout and str(out.relative_to(tmp_path)) in r.stdout
    # The resolved config re-runs.
    again = _cli("drill-config", out / "config.yaml", "--out", tmp_path / "again", "--quiet",
                 "--set", "capability_map.enabled=false")
    assert again.returncode == 0, again.stderr
    # The same seed gives the same optimum.
    rep2 = json.loads((tmp_path / "again" / "report.json").read_text())
    np.testing.assert_allclose(rep2["points"][0]["q_dh_rad"], p["q_dh_rad"], atol=1e-12)
    # A second run into the same directory is refused rather than overwriting results.
    r3 = _invoke("drill-config", POINTING, "--out", out, "--quiet")
    assert r3.exit_code == 2 and "already holds a run" in r3.stderr


@pytest.mark.parametrize("args, message", [
    (["missing.yaml"], "config file not found"),
    ([POINTING, "--set", "clik.starts=-1"], "clik.starts"),
    ([POINTING, "--set", "robot.track_range=[3, 1]"], "inverted"),
    ([POINTING, "--set", "clik.k2=.inf"], "finite"),
    ([POINTING, "--set", "bogus=1"], "unknown key"),
])
def test_bad_input_gives_a_message_and_exit_code_2(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    r = _invoke("drill-config", *args)
    assert r.exit_code == 2
    assert message in r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    assert not (tmp_path / "runs").exists()  # rejected before a run directory exists


@pytest.mark.parametrize("command, args, message", [
    # a seed JAX cannot take: refused with its key (it overflowed deep inside before)
    ("optimize", [REPO / "configs" / "optimize" / "sg4_case_I.yaml", "--set", f"seed={10**23}"],
     "key 'seed': Input should be less than 4294967296"),
    ("sweep", [REPO / "configs" / "sweeps" / "smoke.yaml", "--set", "seeds=[0, -1]"],
     "--set 'seeds=[0, -1]': key 'seeds[1]': Input should be greater than or equal to 0"),
    # user text with rich markup in it is printed as it is, not interpreted (or swallowed)
    ("sweep", [REPO / "configs" / "sweeps" / "smoke.yaml", "--set", "[/x]"], "--set '[/x]': expected KEY=VALUE"),
    ("optimize", ["[lo].yaml"], "[lo].yaml: config file not found"),
    ("sweep", [REPO / "configs"], "is a directory, not a config file"),
])
def test_bad_seeds_and_markup_in_messages(tmp_path, monkeypatch, command, args, message):
    monkeypatch.chdir(tmp_path)
    r = _invoke(command, *args)
    assert r.exit_code == 2, r.stdout + r.stderr
    assert message in r.stderr
    assert "Traceback" not in r.stderr + r.stdout


def test_result_files_get_the_usual_mode(tmp_path):
    """Atomic writes go through a temporary file, which ``mkstemp`` makes 0600: the result gets
    the mode of any new file under the process's umask instead."""
    import os

    from diffcell.runs import atomic_write_bytes

    mask = os.umask(0o022)
    os.umask(mask)
    atomic_write_bytes(tmp_path / "r.json", b"{}")
    assert (tmp_path / "r.json").stat().st_mode & 0o777 == 0o666 & ~mask


def test_bad_cli_argument_is_a_usage_error():
    r = _invoke("drill-config", POINTING, "--no-such-flag")
    assert r.exit_code == 2 and "Traceback" not in r.stderr


def test_evaluate_drilling_writes_metrics_and_figures(tmp_path):
    cfg = tmp_path / "eval.yaml"
    cfg.write_text("grid: {force_setpoints: [100], misalignments_deg: [5]}\nsteps: 150\n"
                   "env: {stiffness: [6.0e+4, 6.0e+4], friction: [0.4, 0.4], delay_steps: [5, 5]}\n")
    out = tmp_path / "run"
    r = _cli("evaluate", "--env", "diffcell/DrillingForce-v0", "--controller", "classical", "--config", cfg,
             "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    rec = metrics["episodes"][0]
    for key in ("force_setpoint_N", "misalignment0_deg", "max_moment_Nm", "max_tangential_N", "normal_settle_s",
                "tangential_settle_s", "final_misalignment_deg", "skating_mm", "success"):
        assert key in rec, key
    assert rec["force_setpoint_N"] == 100 and rec["misalignment0_deg"] == 5
    # the episode's drawn plant is recorded (degenerate ranges: the draw is the value; 5 x 2 ms)
    assert rec["stiffness_N_per_m"] == 6.0e4 and abs(rec["friction"] - 0.4) < 1e-6
    assert abs(rec["delay_ms"] - 10.0) < 1e-6
    for name in ("forces.png", "moments.png", "misalignment.png", "bode.png", "nichols.png", "step_responses.png"):
        assert (out / name).stat().st_size > 0, name
    r = _invoke("evaluate", "--env", "diffcell/Nope-v0", "--config", cfg, "--out", tmp_path / "x")
    assert r.exit_code == 2 and "no evaluator" in r.stderr
    r = _invoke("evaluate", "--env", "diffcell/DrillingForce-v0", "--controller", "magic", "--config", cfg,
                "--out", tmp_path / "y")
    assert r.exit_code == 2 and "unknown controller" in r.stderr


def test_setup_jax_turns_gpu_autotuning_off_for_the_design_searches_only(tmp_path, monkeypatch):
    """``diffcell sweep`` / ``optimize`` ask for ``--xla_gpu_autotune_level=0``, keeping the
    user's other XLA flags and never overriding a level the user chose; other commands keep
    XLA's default. (The variable is read when a backend starts; here one has already.)"""
    import os

    import jax

    from diffcell.cli import _setup_jax

    names = ("jax_enable_x64", "jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
             "jax_persistent_cache_min_entry_size_bytes")
    before = {n: getattr(jax.config, n) for n in names}
    monkeypatch.setenv("DIFFCELL_CACHE_DIR", str(tmp_path / "cache"))
    try:
        monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=/tmp/x")
        _setup_jax(True)
        assert os.environ["XLA_FLAGS"] == "--xla_dump_to=/tmp/x"
        _setup_jax(True, gpu_autotune=False)
        assert os.environ["XLA_FLAGS"] == "--xla_dump_to=/tmp/x --xla_gpu_autotune_level=0"
        monkeypatch.setenv("XLA_FLAGS", "--xla_gpu_autotune_level=4")
        _setup_jax(True, gpu_autotune=False)
        assert os.environ["XLA_FLAGS"] == "--xla_gpu_autotune_level=4"
        monkeypatch.delenv("XLA_FLAGS")
        _setup_jax(True, gpu_autotune=False)
        assert os.environ["XLA_FLAGS"] == "--xla_gpu_autotune_level=0"
    finally:
        for n, v in before.items():
            jax.config.update(n, v)


def test_setup_jax_keeps_every_compiled_program(tmp_path, monkeypatch):
    """The persistent cache settings of every CLI run: the cache directory from
    DIFFCELL_CACHE_DIR, and neither a compile-time nor a size floor (JAX's defaults, 1 s and a
    filesystem-chosen size, would leave most of a sweep's programs out of a warm run)."""
    import jax

    from diffcell.cli import _setup_jax

    names = ("jax_enable_x64", "jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
             "jax_persistent_cache_min_entry_size_bytes")
    before = {n: getattr(jax.config, n) for n in names}
    monkeypatch.setenv("DIFFCELL_CACHE_DIR", str(tmp_path / "cache"))
    try:
        _setup_jax(True)
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "cache")
        assert (tmp_path / "cache").is_dir()
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.0
        assert jax.config.jax_persistent_cache_min_entry_size_bytes == -1
    finally:
        for n, v in before.items():
            jax.config.update(n, v)


def test_one_writer_per_run_directory_and_a_dead_holder_is_taken_over(tmp_path):
    """A second process writing into a run directory is refused, with the holder's pid; once
    the holder is gone (here: SIGKILL, no clean-up), its lock goes with it."""
    import signal

    from diffcell.runs import RunDir, RunDirError

    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from diffcell.runs import RunDir; "
         f"r = RunDir.resume('sweep', {str(tmp_path / 'out')!r}); print('held', flush=True); "
         "time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunDirError, match=f"another diffcell process \\(pid {holder.pid}\\)"):
            RunDir.resume("sweep", tmp_path / "out")
        r = _invoke("sweep", REPO / "configs" / "sweeps" / "smoke.yaml", "--out", tmp_path / "out")
        assert r.exit_code == 2 and f"pid {holder.pid}" in r.stderr
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    run = RunDir.resume("sweep", tmp_path / "out")  # the dead holder's lock is taken over
    assert (tmp_path / "out" / ".lock.pid").read_text() == str(__import__("os").getpid())
    run.release()


def test_a_failed_run_leaves_a_failed_manifest(tmp_path):
    """An option value the optimiser itself rejects (GlobalSearch's speculative solves need the
    side-by-side local solves): exit code 2, the message, and the manifest says ``failed`` with
    the error rather than staying unfinished."""
    out = tmp_path / "opt"
    r = _cli("optimize", REPO / "configs" / "optimize" / "sg4_case_I.yaml", "--out", out, "--quiet",
             "--set", "method=global_search", "--set", "options.global_search.speculative_solves=5",
             "--set", "model.dt=0.1", "--set", "model.n_slices=16", "--set", "figures=false")
    assert r.returncode == 2, r.stderr[-2000:]
    assert "speculative_solves" in r.stderr and "Traceback" not in r.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "failed" and "speculative_solves" in manifest["error"]


def test_resuming_a_sweep_of_another_config_is_refused_unless_forced(tmp_path, monkeypatch):
    """A sweep directory holds one config: resuming it with other settings (here float32) is
    refused, naming the keys that differ; the execution section (speed, not results) may
    change. Nothing is computed here: the refusal comes before any run."""
    from diffcell.config import SweepConfig, dump_config, load_config

    smoke = REPO / "configs" / "sweeps" / "smoke.yaml"
    out = tmp_path / "sweep"
    out.mkdir()
    (out / "config.yaml").write_text(dump_config(load_config(smoke, SweepConfig, [])))
    r = _invoke("sweep", smoke, "--out", out, "--set", "float64=false", "--set", "seeds=[0, 3]")
    assert r.exit_code == 2
    assert "holds a sweep of another config (it differs in float64, seeds)" in r.stderr
    assert "--force-new" in r.stderr
    from diffcell.cli import _changed_config_keys
    from diffcell.runs import RunDir

    run = RunDir.resume("sweep", out)
    assert _changed_config_keys(run, load_config(smoke, SweepConfig, ["execution.workers=1"])) == []
    run.release()


def test_bad_env_settings_of_a_training_run_are_refused_before_its_directory_exists(tmp_path):
    out = tmp_path / "train"
    r = _cli("train", REPO / "configs" / "train" / "drilling_sb3_ppo.yaml", "--out", out,
             "--set", "env_kwargs.max_steps=abc")
    assert r.returncode == 2 and "env_kwargs.max_steps: expected a number, got 'abc'" in r.stderr
    assert "Traceback" not in r.stderr and not out.exists()


@pytest.mark.parametrize("args, message", [
    (["sweep", REPO / "configs" / "sweeps" / "smoke.yaml", "--set", f"seeds=[{2**40}]"], "seeds[0]"),
    (["optimize", REPO / "configs" / "optimize" / "sg4_case_I.yaml", "--set", "case=[x]"], "key 'case'"),
    (["sweep", REPO / "configs" / "sweeps" / "smoke.yaml", "--set", "options.sqp.max_iterations=-1"],
     "key 'options.sqp.max_iterations': must be >= 1"),
    (["train", REPO / "configs" / "train" / "drilling_sb3_ppo.yaml", "--set", "hyperparameters.gamma=-5"],
     "key 'hyperparameters.gamma': must be in [0.0, 1.0]"),
    (["train", REPO / "configs" / "train" / "drilling_sb3_ppo.yaml", "--set", "hyperparameters.learning_rate=fast"],
     "key 'hyperparameters.learning_rate': expected a number"),
    (["hexapod", "evaluate", REPO / "configs"], "is a directory, not a config file"),
    (["sweep", REPO / "configs" / "sweeps" / "smoke.yaml", "--set", "nosuch.key=[1"], "--set 'nosuch.key=[1'"),
    (["evaluate", "--env", "diffcell/DrillingForce-v0", "--controller", "[bold]x.zip[/]",
      "--config", REPO / "configs" / "eval" / "drilling_thesis.yaml"], "[bold]x.zip[/]"),
])
def test_bad_input_of_every_class_is_one_clear_message(tmp_path, monkeypatch, args, message):
    """One case of each class of bad input (seed range, markup in user text, a method option's
    value, a learner's hyperparameter type and range, a directory for a config, a bad --set, a
    policy path): exit code 2, the message names the key or the input as given, no traceback,
    no run directory."""
    monkeypatch.chdir(tmp_path)
    r = _invoke(*args)
    assert r.exit_code == 2, r.stdout + r.stderr
    assert message in r.stderr, r.stderr
    assert "Traceback" not in r.stdout + r.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("command, target, error", [
    (["drill-config", POINTING], "diffcell.jobs.drill_config.run_drill_config", RuntimeError),
    (["hexapod", "evaluate", REPO / "configs" / "hexapod" / "evaluate_sg4_initial.yaml"],
     "diffcell.jobs.hexapod_evaluate.run_hexapod_evaluate", RuntimeError),
    (["evaluate", "--env", "diffcell/DrillingForce-v0", "--config", REPO / "configs" / "eval" / "drilling_thesis.yaml"],
     "diffcell.training.evaluate.evaluate_controllers", KeyboardInterrupt),
])
def test_an_unexpected_stop_ends_every_commands_manifest(tmp_path, monkeypatch, command, target, error):
    """drill-config, hexapod evaluate and evaluate write a ``running`` manifest when their run
    directory is made; a job that stops on an unexpected error leaves it ``failed`` with the
    error, Ctrl-C leaves it ``interrupted``, and the error goes on as it is (the job is replaced
    by one that raises at once: this tests the shell's bookkeeping, not the job)."""
    import importlib

    from typer.testing import CliRunner

    import diffcell.cli as cli

    module, name = target.rsplit(".", 1)

    def stop(*args, **kwargs):
        raise error("stopped on purpose")

    monkeypatch.setattr(importlib.import_module(module), name, stop)
    monkeypatch.setattr(cli, "_setup_jax", lambda *a, **k: None)  # this worker's JAX stays as it is
    out = tmp_path / "run"
    r = CliRunner().invoke(cli.app, [*map(str, command), "--out", str(out), "--quiet"])
    if error is KeyboardInterrupt:  # click ends the command with exit code 130
        assert isinstance(r.exception, SystemExit) and r.exit_code == 130, r.output
    else:
        assert isinstance(r.exception, error), r.output
    manifest = json.loads((out / "manifest.json").read_text())
    if error is KeyboardInterrupt:
        assert manifest["status"] == "interrupted"
    else:
        assert manifest["status"] == "failed" and manifest["error"] == "RuntimeError: stopped on purpose"


@pytest.mark.parametrize("setting, message", [
    ("env_kwargs.scenario=link9", "env_kwargs.scenario: unknown scenario 'link9'"),
    ("env_kwargs.dt=fast", "env_kwargs.dt: expected a number, got 'fast'"),
    ("env_kwargs.nosuch=1", "env_kwargs.nosuch: not a setting of diffcell/ThermalMonitoring-v0"),
])
def test_bad_thermal_env_settings_name_their_key(setting, message):
    """The thermal env's settings are typed by its config dataclass, an unknown one is named, and
    a value the env rejects when it is built is blamed on its own key."""
    from diffcell.cli import _check_env_kwargs
    from diffcell.config import ConfigError, load_config
    from diffcell.training.config import TrainConfig

    cfg = load_config(REPO / "configs" / "train" / "thermal_sb3_ppo.yaml", TrainConfig, [setting])
    with pytest.raises(ConfigError) as info:
        _check_env_kwargs(cfg)
    assert str(info.value).startswith(message), str(info.value)
