"""The ``diffcell`` command line (typer). The only layer that reads configs, writes run
directories, shows progress and turns expected errors into messages with exit code 2."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from diffcell import __version__
from diffcell.config import (ConfigError, DrillConfig, HexapodEvaluateConfig, OptimizeConfig, SweepConfig,
                             dump_config, load_config)
from diffcell.runs import RunDir, RunDirError

app = typer.Typer(
    name="diffcell",
    help="Differentiable, batched models, optimisers and environments for a robotic "
    "aircraft-assembly cell.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
# markup off: messages carry user text (paths, keys, values) that must print as it is
err = Console(stderr=True, markup=False)
out = Console(markup=False)


def _version(value: bool):
    if value:
        typer.echo(f"diffcell {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
):
    """diffcell: robotised drilling, Stewart-platform design, thermographic monitoring."""


def _setup_jax(float64: bool, gpu_autotune: bool = True) -> None:
    """x64 and the persistent compilation cache; ``gpu_autotune=False`` (the design searches)
    also turns XLA's GPU autotuning off unless ``XLA_FLAGS`` already sets its level."""
    import jax

    jax.config.update("jax_enable_x64", bool(float64))
    flags = os.environ.get("XLA_FLAGS", "")
    if not gpu_autotune and "xla_gpu_autotune_level" not in flags:
        # Why, for the sweeps: XLA times candidate kernels of every program while compiling it.
        # The thesis sweep compiles ~200 programs, eight lanes at once, and on an H100 the
        # autotuning took 17 of its 83 s first pass (BENCHMARKS.md) for no gain after compilation
        # (the cost is element-wise; 7.74 s against 8.09 s); and timing-based choices can pick
        # other kernels in another process, i.e. other float32 round-off. Read when the backend
        # starts, so this must run before any array exists (as the float64 switch).
        os.environ["XLA_FLAGS"] = (flags + " --xla_gpu_autotune_level=0").strip()
    # Compiles dominate short runs: keep them across invocations.
    cache = os.environ.get("DIFFCELL_CACHE_DIR", str(Path.home() / ".cache" / "diffcell" / "jax"))
    try:
        Path(cache).mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", cache)
        # JAX caches only programs that took >= 1 s to compile by default; a sweep has hundreds of
        # 0.05-1 s ones (10-12 s in all on the 2-core CPU) that would be recompiled every run.
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        # and no size floor either (-1: no minimum, and JAX's filesystem-specific override of
        # its default 0 is off), so a warm run finds every program of the cold one.
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    except OSError:
        pass  # read-only home: run without the persistent cache


def _fail(message: str, run: RunDir | None = None, seed: int | None = None) -> None:
    """Print ``error: message`` and exit with code 2; with ``run``, its manifest first ends as
    ``failed`` with the message."""
    from rich.text import Text

    if run is not None:
        run.write_manifest(seed=seed, status="failed", extra={"error": str(message)})
    err.print(Text.assemble(("error:", "bold red"), " ", str(message)), highlight=False, soft_wrap=True)
    from diffcell.runs import release_all

    release_all()  # the command ends here: its run directory is free for the next writer
    raise typer.Exit(2)


class _Stages:
    """rich progress bars keyed by stage name (silent when quiet)."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.progress = Progress(TextColumn("{task.description:<16}"), BarColumn(),
                                 MofNCompleteColumn(), TimeElapsedColumn(), console=err,
                                 disable=quiet, transient=False)
        self.tasks: dict[str, int] = {}

    def __enter__(self):
        self.progress.__enter__()
        return self

    def __exit__(self, *exc):
        return self.progress.__exit__(*exc)

    def __call__(self, stage: str, done: int, total: int):
        if stage not in self.tasks:
            self.tasks[stage] = self.progress.add_task(stage, total=total)
        self.progress.update(self.tasks[stage], completed=done, total=total)


def _start(config: Path, model, command: str, overrides, out_dir, gpu_autotune: bool = True):
    """Load and validate the config, create the run directory, write config.yaml and a
    ``running`` manifest, set up JAX."""
    try:
        cfg = load_config(config, model, overrides or [])
        run = RunDir.create(command, out_dir)
    except (ConfigError, RunDirError) as exc:
        _fail(str(exc))
    _setup_jax(getattr(cfg, "float64", False), gpu_autotune)
    run.write_text("config.yaml", dump_config(cfg))
    run.write_manifest(seed=getattr(cfg, "seed", None), status="running")
    return cfg, run


@contextlib.contextmanager
def _recorded(run: RunDir, seed: int | None = None):
    """The body of a command that writes into ``run``: if it stops on an error, the manifest
    ends as ``failed`` with the error (``_fail`` records its own message), or as
    ``interrupted`` on Ctrl-C; the error then goes on as it is."""
    try:
        yield
    except typer.Exit:
        raise
    except KeyboardInterrupt:
        run.write_manifest(seed=seed, status="interrupted")
        raise
    except Exception as exc:  # recorded, then shown as it is (a bug to report)
        run.write_manifest(seed=seed, status="failed", extra={"error": f"{type(exc).__name__}: {exc}"})
        raise


SetOption = typer.Option(None, "--set", metavar="KEY=VALUE",
                         help="Override a config key, e.g. --set clik.starts=20 (repeatable).")
OutOption = typer.Option(None, "--out", help="Run directory (default runs/<command>-<time>-<id>).")
QuietOption = typer.Option(False, "--quiet", "-q", help="No progress bars.")


@app.command("drill-config")
def drill_config(
    config: Path = typer.Argument(..., help="YAML config, e.g. configs/cell/drill_pointing.yaml"),
    set_: Optional[List[str]] = SetOption,
    out_dir: Optional[Path] = OutOption,
    quiet: bool = QuietOption,
):
    """Optimise the drilling robot's configuration for force capability along the drill axis.

    CLIK with null-space motion (SPEC §1.3), per hole and as a map over the panel.
    """
    cfg, run = _start(config, DrillConfig, "drill-config", set_, out_dir)
    with _recorded(run, cfg.seed):
        from diffcell import plots
        from diffcell.config import panel_axes
        from diffcell.jobs.drill_config import run_drill_config

        import numpy as np

        with _Stages(quiet) as stages:
            result = run_drill_config(cfg, progress=stages)
            arrays = result.pop("_arrays")
            stages("figures", 0, 1)
            n = np.asarray(cfg.panel.normal, float) / np.linalg.norm(cfg.panel.normal)
            u, v = panel_axes(n)
            panel = {"center": cfg.panel.center, "u": u, "v": v, "width": cfg.panel.width,
                     "height": cfg.panel.height}
            figures = []
            for i, pt in enumerate(result["points"][:8]):
                lengths, axes = arrays["ellipsoids"][i]
                fig = plots.force_ellipsoid_figure(
                    arrays["frames"][i], arrays["tcp"][i], lengths, axes, n, panel,
                    title=f"point {i}: beta(a) = {pt['force_transmission_ratio']:.3f} 1/m, "
                    f"track {pt['track_position_m']:.3f} m")
                figures.append(run.save_figure(f"force_ellipsoid_point{i}.png", fig))
            figures.append(run.save_figure("clik_history.png", plots.clik_history_figure(result["points"])))
            if result["capability_map"] is not None:
                uv = [((np.asarray(p) - cfg.panel.center) @ u, (np.asarray(p) - cfg.panel.center) @ v)
                      for p in cfg.points]
                figures.append(run.save_figure("capability_map.png",
                                               plots.capability_map_figure(result["capability_map"], uv)))
            stages("figures", 1, 1)

        run.write_json("report.json", result)
        rows = [{k: v for k, v in p.items() if not isinstance(v, list) or k in ("point_m",)}
                for p in result["points"]]
        for row, p in zip(rows, result["points"]):
            row["point_m"] = " ".join(f"{x:.4f}" for x in p["point_m"])
            row.update({f"q{j + 1}_dh": val for j, val in enumerate(p["q_dh_rad"])})
        run.write_csv("points.csv", rows)
        if result["capability_map"] is not None:
            cap = result["capability_map"]
            cap_rows = []
            for r_i, v_m in enumerate(cap["v_m"]):
                for c_i, u_m in enumerate(cap["u_m"]):
                    cap_rows.append({"u_m": u_m, "v_m": v_m,
                                     "force_transmission_ratio": cap["force_transmission_ratio"][r_i][c_i],
                                     "feasible": cap["feasible"][r_i][c_i],
                                     "track_position_m": cap["track_position_m"][r_i][c_i]})
            run.write_csv("capability_map.csv", cap_rows)
        run.write_manifest(seed=cfg.seed)

        if not quiet:
            for i, p in enumerate(result["points"]):
                flag = "feasible" if p["feasible"] else "NOT feasible"
                out.print(f"point {i} {p['point_m']}: {flag}, beta(a) = {p['force_transmission_ratio']:.4f} 1/m, "
                          f"track = {p['track_position_m']:.3f} m, "
                          f"CLIK error {p['clik_task_error_history'][-1]:.2e}", highlight=False)
        out.print(f"results: {run.path}/report.json, points.csv"
                  + (", capability_map.csv" if result["capability_map"] is not None else ""), highlight=False)
        out.print(f"figures: {', '.join(str(f) for f in figures)}", highlight=False)


hexapod_app = typer.Typer(help="Stewart-platform models: evaluate designs (SPEC §2).",
                          no_args_is_help=True)
app.add_typer(hexapod_app, name="hexapod")


@hexapod_app.command("evaluate")
def hexapod_evaluate(
    config: Path = typer.Argument(..., help="YAML config, e.g. configs/hexapod/evaluate_sg4_initial.yaml"),
    set_: Optional[List[str]] = SetOption,
    out_dir: Optional[Path] = OutOption,
    quiet: bool = QuietOption,
):
    """Evaluate one hexapod design: cost, leg forces, workspace, feasibility, figures."""
    cfg, run = _start(config, HexapodEvaluateConfig, "hexapod-evaluate", set_, out_dir)
    with _recorded(run, None):
        from diffcell import plots
        from diffcell.jobs.hexapod_evaluate import FIGURE_CASES, run_hexapod_evaluate

        titles = {"I": "trajectory 1", "traj2": "trajectory 2", "II": "trajectory 1 + 500 N along +x",
                  "robust": "trajectory 1 + 500 N along -y"}
        with _Stages(quiet) as stages:
            result = run_hexapod_evaluate(cfg, progress=stages)
            arr = result.pop("_arrays")
            stages("figures", 0, 1)
            figures = [
                run.save_figure("attachment_points.png", plots.attachment_points_figure(
                    arr["A0"], arr["B0"], arr["A"], arr["B"], title=f"{cfg.geometry}: initial vs this design")),
                run.save_figure("workspace.png", plots.workspace_figure(
                    arr["zs"], arr["areas"], arr["sections"], result["V_W"], result["V_W_grid"])),
                run.save_figure("leg_forces.png", plots.leg_forces_figure(
                    [arr["t"][c] for c in FIGURE_CASES], [arr["forces"][c] for c in FIGURE_CASES],
                    [titles[c] for c in FIGURE_CASES])),
                run.save_figure("leg_lengths.png", plots.leg_lengths_figure(
                    [arr["t"][c] for c in ("I", "traj2")], [arr["lengths"][c] for c in ("I", "traj2")],
                    [titles[c] for c in ("I", "traj2")], arr["leg_range"])),
            ]
            stages("figures", 1, 1)
        run.write_json("result.json", result)
        rows = []
        for c in FIGURE_CASES:
            for t, f in zip(arr["t"][c], arr["forces"][c]):
                rows.append({"case": c, "t_s": float(t), **{f"leg{i + 1}_N": float(x) for i, x in enumerate(f)}})
        run.write_csv("leg_forces.csv", rows)
        run.write_manifest(seed=None)
        if not quiet:
            flag = "feasible" if result["feasible"] else "NOT feasible"
            out.print(f"{cfg.geometry} case {cfg.case}: {flag}, F = {result['F']:.4f}, W1 = {result['W1']:.2f} N, "
                      f"V_W = {result['V_W'] * 1e3:.3f} L, max force positioning {result['max_force_positioning']:.1f} N, "
                      f"manufacturing {result['max_force_manufacturing']:.1f} N", highlight=False)
        out.print(f"results: {run.path}/result.json, leg_forces.csv", highlight=False)
        out.print(f"figures: {', '.join(str(f) for f in figures)}", highlight=False)


@app.command("evaluate")
def evaluate(
    env: str = typer.Option(..., "--env", help="Environment id, e.g. diffcell/DrillingForce-v0"),
    controller: str = typer.Option("classical", "--controller", help="Controller(s) to evaluate, comma-separated: "
                                   "classical, a policy file (SB3 .zip, Brax .msgpack) or policy:NAME (policies/); "
                                   "files are read as tensors and JSON only, no code from them runs"),
    config: Path = typer.Option(..., "--config", help="YAML config, e.g. configs/eval/drilling_thesis.yaml"),
    set_: Optional[List[str]] = SetOption,
    out_dir: Optional[Path] = OutOption,
    quiet: bool = QuietOption,
):
    """Evaluate controllers on an environment's scenarios: metrics.json (per episode, means with 95 %
    confidence intervals, success rates), metrics.csv and figures (comparison.png across controllers)."""
    from diffcell.jobs.evaluate import resolve
    from diffcell.training.evaluate import split_controllers
    from diffcell.training.policies import PolicyError, is_policy_ref

    try:
        run_evaluation, model, controllers = resolve(env)
    except KeyError as exc:
        _fail(str(exc.args[0]))
    names = split_controllers(controller)
    if not names:
        _fail("--controller is empty")
    for name in names:
        if controllers and name not in controllers and not is_policy_ref(name):
            _fail(f"unknown controller {name!r} for {env}; expected one of {list(controllers)}, "
                  "a policy file (.zip SB3, .msgpack Brax) or policy:NAME")
        if is_policy_ref(name):  # a missing or corrupt file fails before the run directory exists
            from diffcell.training.policies import load_policy

            try:
                load_policy(name, env)
            except PolicyError as exc:
                _fail(str(exc))
    cfg, run = _start(config, model, "evaluate", set_, out_dir)
    with _recorded(run, getattr(cfg, "seed", None)):
        with _Stages(quiet) as stages:
            # every controller on the same scenarios; statistics (means, 95 % CIs) and comparison plots
            from diffcell.training.evaluate import evaluate_controllers

            try:
                result = evaluate_controllers(run_evaluation, cfg, names, env, stages)
            except PolicyError as exc:
                _fail(str(exc), run, getattr(cfg, "seed", None))
            figures = [run.save_figure(name, fig) for name, fig in result.pop("figures").items()]
        run.write_json("metrics.json", {"env": env, "controller": controller, "episodes": result["records"],
                                        "summary": result["summary"]})
        if "design" in result:
            run.write_json("control_design.json", result["design"])
        run.write_csv("metrics.csv", result["records"])
        run.write_manifest(seed=getattr(cfg, "seed", None))
        if not quiet:
            for key, value in result["summary"].items():
                if isinstance(value, dict) and "statistics" in value:  # one entry per compared controller
                    value = {k: v for k, v in value.items() if k != "statistics"}
                if key != "statistics":
                    out.print(f"{key}: {value}", highlight=False)
        out.print(f"results: {run.path}/metrics.json, metrics.csv", highlight=False)
        out.print(f"figures: {', '.join(str(f) for f in figures)}", highlight=False)


def _check_env_kwargs(cfg) -> None:
    """The training config's env settings, checked by building the env (``make_task``, cached:
    the run then uses this one); a bad one is a :class:`ConfigError` naming ``env_kwargs``."""
    import dataclasses
    import inspect

    import diffcell.envs  # noqa: F401  (registers the ids)
    from gymnasium.envs.registration import load_env_creator, registry

    from diffcell.config import checked_parameter
    from diffcell.training.envs import make_task

    # the settings' names and types from the env's config dataclass (every registered env has
    # one), with the dotted key; then the env itself checks the rest by being built
    config_class = getattr(load_env_creator(registry[cfg.env].vector_entry_point), "config_class", None)
    if config_class is not None and dataclasses.is_dataclass(config_class):
        fields = {f.name: f for f in dataclasses.fields(config_class)}
        for name, value in list(cfg.env_kwargs.items()):
            if name not in fields:
                raise ConfigError(f"env_kwargs.{name}: not a setting of {cfg.env}; expected one of "
                                  f"{sorted(fields)}")
            f = fields[name]
            param = inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=f.type,
                                      default=None if f.default is dataclasses.MISSING else f.default)
            try:
                cfg.env_kwargs[name] = checked_parameter(f"env_kwargs.{name}", param, value)
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
    try:
        make_task(cfg.env, cfg.env_kwargs, cfg.residual)
    except (TypeError, ValueError) as exc:
        text = str(exc).removeprefix(f"env_kwargs for {cfg.env}: ")
        raise ConfigError(f"{_env_kwargs_culprit(cfg.env, cfg.env_kwargs, cfg.residual)}: {text}") from None


def _env_kwargs_culprit(env: str, env_kwargs: dict, residual) -> str:
    """The dotted key of the one setting the env rejects (each tried alone over the env's
    defaults), or ``env_kwargs`` when none fails alone (a combination does)."""
    from diffcell.training.envs import make_task

    for name, value in env_kwargs.items():
        try:
            make_task(env, {name: value}, residual)
        except (TypeError, ValueError):
            return f"env_kwargs.{name}"
    return "env_kwargs"


@app.command("train")
def train(
    config: Optional[Path] = typer.Argument(None, help="YAML config, e.g. configs/train/drilling_sb3_ppo.yaml "
                                            "(omit with --resume: the run directory's config.yaml)"),
    set_: Optional[List[str]] = SetOption,
    out_dir: Optional[Path] = OutOption,
    resume: Optional[Path] = typer.Option(None, "--resume", help="Continue the run in this directory from its "
                                          "last checkpoint (--set may change e.g. total_timesteps)."),
    quiet: bool = QuietOption,
):
    """Train a learned controller (SB3 PPO / SAC on the CPU, Brax PPO on the JAX device).

    Writes TensorBoard logs (tb/), evaluations.jsonl, checkpoints/ and the policy file into the run
    directory; `diffcell evaluate --controller RUN/<name>.zip` (or .msgpack) evaluates it.
    """
    import shlex
    import sys
    import time

    from diffcell.training.config import TrainConfig

    if resume is not None and out_dir is not None:
        _fail("--resume and --out both name a run directory; give one")
    if resume is None and config is None:
        _fail("missing CONFIG (or --resume RUN_DIR)")
    try:
        if resume is not None:
            stored = resume / "config.yaml"
            if config is None and not stored.is_file():
                raise RunDirError(f"{resume}: no config.yaml: not a training run directory")
            cfg = load_config(config or stored, TrainConfig, set_ or [])
            run = RunDir.resume("train", resume)
        else:
            cfg = load_config(config, TrainConfig, set_ or [])
            _setup_jax(cfg.float64)
            _check_env_kwargs(cfg)  # before the run directory exists
            run = RunDir.create("train", out_dir)
    except (ConfigError, RunDirError) as exc:
        _fail(str(exc))
    _setup_jax(cfg.float64)
    run.write_text("config.yaml", dump_config(cfg))
    from diffcell.jobs.train import run_train
    from diffcell.training.runlog import versions

    rerun = f"diffcell train {shlex.quote(str(run.path / 'config.yaml'))} --out NEW_DIR"
    extra = {"training_versions": versions(), "algorithm": cfg.algorithm, "env": cfg.env,
             "rerun_command": rerun, "resume_command": f"diffcell train --resume {shlex.quote(str(run.path))}"}
    run.write_manifest(seed=cfg.seed, status="running", extra=extra)
    echo = (lambda s: None) if quiet else (lambda s: err.print(s, highlight=False, soft_wrap=True))
    t0 = time.perf_counter()
    try:
        with _Stages(quiet) as stages:
            summary = run_train(cfg, run.path, resume=resume is not None, progress=stages, echo=echo)
    except (ValueError, FileNotFoundError) as exc:
        run.write_manifest(seed=cfg.seed, status="failed", extra={**extra, "error": str(exc)})
        _fail(str(exc))
    except KeyboardInterrupt:
        run.write_manifest(seed=cfg.seed, status="interrupted", extra=extra)
        _fail(f"interrupted; continue with: diffcell train --resume {run.path}")
    run.write_json("train_summary.json", summary)
    run.write_manifest(seed=cfg.seed, extra={**extra, "session_wall_s": time.perf_counter() - t0,
                                             "steps": summary["steps"], "argv": sys.argv})
    f, c = summary["final_evaluation"], summary["classical"]
    line = f"{cfg.algorithm} on {cfg.env}: {summary['steps']} steps, {summary['wall_s']:.1f} s"
    if f:
        line += f"; evaluation return {f['return_mean']:.3f}, success {f['success_rate']:.2f}"
    if c:
        line += f" (classical controller: {c['return_mean']:.3f}, {c['success_rate']:.2f})"
    out.print(line, highlight=False)
    out.print(f"policy: {summary['policy']}; logs: {run.path}/tb, evaluations.jsonl", highlight=False)


def _changed_config_keys(run: RunDir, cfg) -> list[str]:
    """The top-level keys in which ``cfg`` differs from the config a run directory holds
    (``config.yaml``), the ``execution`` section aside (choices of speed, not of results); none
    for a new directory or an unreadable file."""
    import yaml

    try:
        before = yaml.safe_load((run.path / "config.yaml").read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError):
        return []
    if not isinstance(before, dict):
        return []
    now = yaml.safe_load(dump_config(cfg))
    return sorted(k for k in set(before) | set(now)
                  if k != "execution" and before.get(k) != now.get(k))


def _stored_records(run: RunDir, specs, prefix: str, notes: list | None = None) -> dict:
    """Results already in the run directory: ``{run id: record}``. A result file that cannot be
    read as this run's record is set aside (renamed ``result.json.corrupt``) and the run is
    redone; ``notes`` gets a line for each such file."""
    import json

    done = {}
    for s in specs:
        path = run.path / prefix / s.id / "result.json" if prefix else run.path / "result.json"
        if not path.exists():
            continue
        try:
            rec = json.loads(path.read_text(encoding="utf-8"))
            ok = isinstance(rec, dict) and rec.get("run_id") == s.id
        except (OSError, ValueError):
            ok = False
        if ok:
            done[s.id] = rec
            continue
        if notes is None:  # only counting: the run that redoes it sets it aside and says so
            continue
        aside = path.with_name("result.json.corrupt")
        try:
            path.replace(aside)
        except OSError:
            aside = path
        notes.append(f"{path}: not a readable result of run {s.id}; set aside as {aside.name}, "
                     "run again")
    return done


def _stale_notes(run: RunDir, specs, prefix: str) -> list[str]:
    """Lines naming the stored results of these runs computed under other settings (not
    reused: their run ids differ), from ``diffcell.jobs.sweep.stale_runs``."""
    import json

    from diffcell.jobs.sweep import stale_runs

    stored = {}
    for path in sorted((run.path / prefix).glob("*/result.json")):
        try:
            stored[path.parent.name] = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
    lines = stale_runs(stored, specs)
    if lines:
        lines.insert(0, f"{len(lines)} stored result(s) were computed under other settings and are "
                        "not reused (run again with the current ones):")
    return lines


class _Figures:
    """Figures rendered in worker processes while the caller goes on (the sweep's compute
    runs meanwhile): matplotlib's drawing and PNG encoding hold the GIL, so threads alone would
    not overlap them with the JAX work. Each worker is a plain ``python`` subprocess running
    :func:`diffcell.plots.serve` (it imports only matplotlib and NumPy), fed by one thread of a
    pool here. Files are written here, atomically. Without workers (``workers=0``) or when one
    fails, a job is rendered in this process."""

    def __init__(self, run: RunDir, workers: int = 2):
        import threading
        from concurrent.futures import ThreadPoolExecutor

        self.run, self.paths, self.pending, self.procs = run, [], [], []
        self.pool = ThreadPoolExecutor(max_workers=workers) if workers > 0 else None
        self.local, self.lock = threading.local(), threading.Lock()

    @staticmethod
    def _local(name: str, args) -> dict:
        from diffcell import plots  # matplotlib: imported only where a figure is drawn here

        return getattr(plots, name)(*args)

    def _remote(self, name: str, args):
        import pickle
        import subprocess
        import sys

        proc = getattr(self.local, "proc", None)
        if proc is None or proc.poll() is not None:
            proc = subprocess.Popen([sys.executable, "-c", "from diffcell.plots import serve; serve()"],
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE)
            self.local.proc = proc
            with self.lock:
                self.procs.append(proc)
        pickle.dump((name, args), proc.stdin)
        proc.stdin.flush()
        ok, answer = pickle.load(proc.stdout)
        if not ok:
            raise RuntimeError(answer)
        return answer

    def submit(self, name: str, *args) -> None:
        """Queue ``plots.<name>(*args) -> {file name: PNG bytes}`` (a function of
        ``diffcell.plots``, named, so that this process need not import matplotlib)."""
        if self.pool is None:
            self._write(self._local(name, args))
            return
        self.pending.append((self.pool.submit(self._remote, name, args), name, args))
        keep = []
        for job in self.pending:
            if job[0].done():
                self._write(self._result(*job))
            else:
                keep.append(job)
        self.pending = keep

    def _write(self, pngs: dict) -> None:
        for name, data in pngs.items():
            self.paths.append(self.run.write_bytes(name, data))

    @classmethod
    def _result(cls, fut, name, args) -> dict:
        try:
            return fut.result()
        except Exception:  # noqa: BLE001  a worker that failed or died: render here
            return cls._local(name, args)

    def close(self, progress=None) -> list:
        """Wait for every job, write its files, stop the workers; the paths written."""
        total = len(self.pending)
        for i, job in enumerate(self.pending):
            self._write(self._result(*job))
            if progress:
                progress(i + 1, total)
        self.pending = []
        if self.pool is not None:
            self.pool.shutdown()
        for proc in self.procs:
            proc.stdin.close()
            proc.wait()
        return self.paths


def _design_figures(figures: _Figures, folder: str, rec: dict, data: dict) -> None:
    from diffcell.jobs.sweep import FIGURE_CASES, FIGURE_TITLES

    where = f"{folder}/{rec['run_id']}/" if folder else ""
    label = f"{rec['geometry']} case {rec['case']}, k1 = {rec['k1']:g}, k2 = {rec['k2']:g}, {rec['method']}"
    figures.submit("design_figures_png", where, data, label, {c: FIGURE_TITLES[c] for c in FIGURE_CASES})


def _run_figures(run: RunDir, folder: str, records, data) -> list:
    figures = _Figures(run, workers=0)
    for rec, arr in zip(records, data):
        _design_figures(figures, folder, rec, arr)
    return figures.close()


def _execute(cfg, specs, run: RunDir, folder: str, stages, on_record=None) -> dict:
    """Run the specs not stored yet, writing each result.json as soon as it exists (then
    ``on_record(spec, record)``)."""
    import jax

    from diffcell.jobs.sweep_runs import run_sweep

    notes: list = []
    records = _stored_records(run, specs, folder, notes)
    if folder:
        notes += _stale_notes(run, specs, folder)
    for line in notes:
        err.print(f"warning: {line}", highlight=False, soft_wrap=True)
    try:
        for spec, rec in run_sweep(specs, done=records, reevaluate_other=cfg.reevaluate, progress=stages,
                                   execution=cfg.execution.sweep_execution(jax.default_backend())):
            run.write_json(f"{folder}/{spec.id}/result.json" if folder else "result.json", rec)
            records[spec.id] = rec
            if on_record is not None:
                on_record(spec, rec)
    except ValueError as exc:  # an option value an optimiser rejects
        run.write_manifest(seed=getattr(cfg, "seed", None), status="failed", extra={"error": str(exc)})
        _fail(str(exc))
    except KeyboardInterrupt:
        run.write_manifest(seed=getattr(cfg, "seed", None), status="interrupted")
        raise
    except Exception as exc:  # recorded, then shown as it is (a bug to report)
        run.write_manifest(seed=getattr(cfg, "seed", None), status="failed",
                           extra={"error": f"{type(exc).__name__}: {exc}"})
        raise
    return records


def _tables(run: RunDir, name: str, rows, title: str) -> str:
    from diffcell.jobs.sweep_runs import markdown_table

    run.write_csv(f"{name}.csv", rows)
    text = f"## {title}\n\n" + markdown_table(rows)
    run.write_text(f"{name}.md", text)
    return text


@app.command("optimize")
def optimize(
    config: Path = typer.Argument(..., help="YAML config, e.g. configs/optimize/sg4_case_I.yaml"),
    set_: Optional[List[str]] = SetOption,
    out_dir: Optional[Path] = OutOption,
    quiet: bool = QuietOption,
):
    """Optimise one hexapod design problem (family, case study, weights) with one method."""
    cfg, run = _start(config, OptimizeConfig, "optimize", set_, out_dir, gpu_autotune=False)
    with _recorded(run, cfg.seed):
        from diffcell.jobs.sweep import figure_data, optimize_specs

        specs = optimize_specs(cfg)
        with _Stages(quiet) as stages:
            records = _execute(cfg, specs, run, "", stages)
            rec = records[specs[0].id]
            figures = []
            if cfg.figures:
                stages("figures", 0, 1)
                figures = _run_figures(run, "", [rec], figure_data([rec], cfg.model.options()))
                stages("figures", 1, 1)
        run.write_manifest(seed=cfg.seed)
        if not quiet:
            flag = "feasible" if rec["feasible"] else "NOT feasible"
            out.print(f"{rec['geometry']} case {rec['case']} {rec['method']}: {flag}, F = {rec['F']:.4f}, "
                      f"V_W = {rec['V_W'] * 1e3:.3f} L, max force positioning {rec['max_force_positioning']:.1f} N, "
                      f"manufacturing {rec['max_force_manufacturing']:.1f} N, {rec['evaluations']} evaluations, "
                      f"{rec['termination']}", highlight=False)
        out.print(f"results: {run.path}/result.json", highlight=False)
        if figures:
            out.print(f"figures: {', '.join(str(f) for f in figures)}", highlight=False)


@app.command("sweep")
def sweep(
    config: Path = typer.Argument(..., help="YAML config, e.g. configs/sweeps/thesis.yaml"),
    set_: Optional[List[str]] = SetOption,
    out_dir: Optional[Path] = typer.Option(
        None, "--out", help="Sweep directory (default runs/sweep-<name>); rerunning into it resumes."),
    quiet: bool = QuietOption,
    force_new: bool = typer.Option(
        False, "--force-new", help="Continue a sweep directory that holds a sweep of another "
        "config (its stored runs of other settings are not reused)."),
):
    """Run a resumable grid of hexapod design optimisations: geometry x case x weights x method x seed.

    Each run writes runs/<id>/result.json as soon as it finishes; rerunning the same command skips
    stored runs. Then: summary tables (CSV + Markdown), the optimiser comparison, figures.
    """
    import time

    try:
        cfg = load_config(config, SweepConfig, set_ or [])
        run = RunDir.resume("sweep", out_dir or Path("runs") / f"sweep-{cfg.name}")
    except (ConfigError, RunDirError) as exc:
        _fail(str(exc))
    changed = _changed_config_keys(run, cfg)
    if changed and not force_new:
        _fail(f"{run.path}: holds a sweep of another config (it differs in {', '.join(changed)}); "
              "choose another --out, or give --force-new to continue there with this one (its "
              "stored runs of other settings are not reused)")
    _setup_jax(cfg.float64, gpu_autotune=False)
    run.write_text("config.yaml", dump_config(cfg))
    from diffcell.jobs import sweep as job
    from diffcell.jobs.sweep_runs import comparison_rows, summary_rows

    t0 = time.perf_counter()
    specs = job.sweep_specs(cfg)
    n_stored = len(_stored_records(run, specs, "runs"))
    model = cfg.model.options()
    figs = _Figures(run) if cfg.figures else None
    drawn = set()

    def draw(spec, rec):  # a finished run's figures, rendered while the sweep goes on
        # (a record yielded again with its deferred MJX numbers has its figures already)
        # (the extended GA's seeds have none: its optima are in the tables)
        if figs is not None and spec.method != "nsga2" and spec.study != "extended" and spec.id not in drawn:
            _design_figures(figs, "runs", rec, job.figure_data([rec], model)[0])
            drawn.add(spec.id)

    with _Stages(quiet) as stages:
        records = _execute(cfg, specs, run, "runs", stages, on_record=draw)
        t_runs = time.perf_counter() - t0
        by_study = job.studies(cfg, records)
        grid = by_study.get("grid", [])
        stages("tables", 0, 4)
        text = [f"# Sweep {cfg.name}\n"]
        text.append(_tables(run, "summary", summary_rows(grid + by_study.get("extended", [])),
                            "Optimised designs (source results-table columns; protocol: thesis = the "
                            "source's GA settings, extended = stall window, hybrid SLSQP polish)"))
        cells = [(g, c, k1, k2) for g in cfg.geometries for c in cfg.cases for k1 in cfg.k1 for k2 in cfg.k2]
        every = list({r["run_id"]: r for rs in by_study.values() for r in rs}.values())  # a run once
        text.append(_tables(run, "cells", job.cell_rows(every, cells),
                            "Best-known F per cell (any method and seed of the sweep) against each GA protocol"))
        trend = job.trend_rows(every, cells)
        if trend:
            text.append(_tables(run, "trend", trend, "Weighting trend: the smaller k2 gives the smaller V_W and W1"))
        if "comparison" in by_study:
            text.append(_tables(run, "comparison", comparison_rows(by_study["comparison"]),
                                "Optimiser comparison (SPEC §2.3)"))
        if "gd_comparison" in by_study:
            text.append(_tables(run, "gd_comparison", job.gd_comparison_rows(by_study["gd_comparison"]),
                                "GD2+6: two-stage GA (gd26) vs single-stage GA (gd26u)"))
        stages("tables", 2, 4)
        # the off-task evaluations through the sweep's evaluation layout (on a CPU the
        # program the optimisers shared, compiled already)
        import jax

        off_task = dict(model, evaluation=cfg.execution.sweep_execution(jax.default_backend()).evaluation_layout)
        cross = job.cross_case_rows(grid, off_task) if cfg.off_task else []
        # the -y load on the grid's optima and on each cell's reported (extended) optimum
        reported = job.reported_optima(by_study.get("extended", []), cells)
        robust = job.robustness_rows(grid + reported, off_task) if cfg.off_task else []
        if cross:
            text.append(_tables(run, "case_I_on_II", cross, "Designs optimised for case I, evaluated on case II"))
        if robust:
            text.append(_tables(run, "robustness", robust, "Robustness: 500 N along -y against +x"))
        if "sg4" in cfg.geometries and "I" in cfg.cases:
            initial = job.initial_design("sg4", "I", off_task)
            text.append(_tables(run, "thesis", job.thesis_rows(every, initial, robust,
                                                               by_study.get("comparison", [])),
                                "Side by side with the thesis (the numbers of its Tables 3.7, 3.8 and "
                                "§3.2.5.3 that the reference material quotes)"))
        run.write_text("tables.md", "\n".join(text))
        stages("tables", 4, 4)
        figures = []
        if figs is not None:
            if cross:
                figs.submit("render_png", "case_I_on_II.png", "grouped_bars_figure",
                            [f"{r['geometry']}-k2={r['k2']:g}" for r in cross],
                            {"case-I optimum on case II": [r["F_caseI_design_on_II"] for r in cross],
                             "case-II optimum": [r["F_caseII_optimum"] for r in cross]},
                            "F on case II", "designs optimised for case I, evaluated on case II")
            if robust:
                bar_labels = [f"{r['geometry']}-{r['case']}-k2={r['k2']:g}"
                              + ("" if r["protocol"] == "thesis" else f" ({r['protocol']})") for r in robust]
                figs.submit("render_png", "robustness.png", "grouped_bars_figure", bar_labels,
                            {"+x (case II)": [r["max_force_manufacturing_N_plus_x"] for r in robust],
                             "-y (robustness)": [r["max_force_manufacturing_N_minus_y"] for r in robust]},
                            "max leg force while the 500 N force acts [N]", "robustness: -y load")
            for p in job.pareto_sets(by_study.get("pareto", []), grid):
                figs.submit("render_png", f"pareto_{p['geometry']}_case{p['case']}.png", "pareto_figure",
                            p["W1"], p["V_W"], p["optima"], f"{p['geometry']} case {p['case']}: Pareto front (NSGA-II)")
            if "comparison" in by_study:
                figs.submit("render_png", "comparison_convergence.png", "convergence_figure",
                            {r["method"]: r["history"] for r in by_study["comparison"]}, "optimiser comparison")
            # runs stored by an earlier invocation: their figures are rebuilt too
            ordered = [records[s.id] for s in specs if s.id in records and s.method != "nsga2"
                       and s.study != "extended" and s.id not in drawn]
            for rec, arr in zip(ordered, job.figure_data(ordered, model)):
                _design_figures(figs, "runs", rec, arr)
            figures = figs.close(lambda done, total: stages("figures", done, total))
    run.write_manifest(seed=None, extra={"runs": len(specs), "runs_skipped": n_stored,
                                         "runs_time_s": t_runs, "total_time_s": time.perf_counter() - t0})
    if not quiet:
        out.print(f"{len(specs)} runs ({n_stored} already stored), {time.perf_counter() - t0:.1f} s", highlight=False)
        out.print(f"tables: {run.path}/tables.md, summary.csv", highlight=False)
        out.print(f"results: {run.path}/runs/<run id>/result.json; {len(figures)} figures", highlight=False)


if __name__ == "__main__":  # pragma: no cover
    app()
