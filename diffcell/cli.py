"""The ``diffcell`` command line (typer). The only layer that reads configs, writes run
directories, shows progress and turns expected errors into messages with exit code 2."""

from __future__ import annotations

import os
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from diffcell import __version__
from diffcell.config import ConfigError, DrillConfig, HexapodEvaluateConfig, dump_config, load_config
from diffcell.runs import RunDir, RunDirError

app = typer.Typer(
    name="diffcell",
    help="Differentiable, batched models, optimisers and environments for a robotic "
    "aircraft-assembly cell.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
err = Console(stderr=True)
out = Console()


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


def _setup_jax(float64: bool) -> None:
    import jax

    jax.config.update("jax_enable_x64", bool(float64))
    # Compiles dominate short runs: keep them across invocations.
    cache = os.environ.get("DIFFCELL_CACHE_DIR", str(Path.home() / ".cache" / "diffcell" / "jax"))
    try:
        Path(cache).mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", cache)
    except OSError:
        pass  # read-only home: run without the persistent cache


def _fail(message: str) -> None:
    err.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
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


def _start(config: Path, model, command: str, overrides, out_dir):
    """Load and validate the config, create the run directory, write config.yaml, set up JAX."""
    try:
        cfg = load_config(config, model, overrides or [])
        run = RunDir.create(command, out_dir)
    except (ConfigError, RunDirError) as exc:
        _fail(str(exc))
    _setup_jax(getattr(cfg, "float64", False))
    run.write_text("config.yaml", dump_config(cfg))
    return cfg, run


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
            flag = "[green]feasible[/]" if p["feasible"] else "[red]NOT feasible[/]"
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
        flag = "[green]feasible[/]" if result["feasible"] else "[red]NOT feasible[/]"
        out.print(f"{cfg.geometry} case {cfg.case}: {flag}, F = {result['F']:.4f}, W1 = {result['W1']:.2f} N, "
                  f"V_W = {result['V_W'] * 1e3:.3f} L, max force positioning {result['max_force_positioning']:.1f} N, "
                  f"manufacturing {result['max_force_manufacturing']:.1f} N", highlight=False)
    out.print(f"results: {run.path}/result.json, leg_forces.csv", highlight=False)
    out.print(f"figures: {', '.join(str(f) for f in figures)}", highlight=False)


@app.command("evaluate")
def evaluate(
    env: str = typer.Option(..., "--env", help="Environment id, e.g. diffcell/DrillingForce-v0"),
    controller: str = typer.Option("classical", "--controller", help="Controller to evaluate, e.g. classical"),
    config: Path = typer.Option(..., "--config", help="YAML config, e.g. configs/eval/drilling_thesis.yaml"),
    set_: Optional[List[str]] = SetOption,
    out_dir: Optional[Path] = OutOption,
    quiet: bool = QuietOption,
):
    """Evaluate a controller on an environment's scenario grid: metrics.json and figures."""
    from diffcell.jobs.evaluate import resolve

    try:
        run_evaluation, model, controllers = resolve(env)
    except KeyError as exc:
        _fail(str(exc.args[0]))
    if controllers and controller not in controllers:
        _fail(f"unknown controller {controller!r} for {env}; expected one of {list(controllers)}")
    cfg, run = _start(config, model, "evaluate", set_, out_dir)
    with _Stages(quiet) as stages:
        result = run_evaluation(cfg, controller, stages)
        figures = [run.save_figure(name, fig) for name, fig in result.pop("figures").items()]
    run.write_json("metrics.json", {"env": env, "controller": controller, "episodes": result["records"],
                                    "summary": result["summary"]})
    if "design" in result:
        run.write_json("control_design.json", result["design"])
    run.write_csv("metrics.csv", result["records"])
    run.write_manifest(seed=getattr(cfg, "seed", None))
    if not quiet:
        for key, value in result["summary"].items():
            out.print(f"{key}: {value}", highlight=False)
    out.print(f"results: {run.path}/metrics.json, metrics.csv", highlight=False)
    out.print(f"figures: {', '.join(str(f) for f in figures)}", highlight=False)


if __name__ == "__main__":  # pragma: no cover
    app()
