"""The job behind ``diffcell evaluate --env diffcell/JigInsertion-v0``: a controller over a grid of
jig-drilling scenarios (thrust set-point x lateral start offset x axis misalignment, both beyond
the bush clearance; SPEC §1.4, drilling with a jig): insertion, drilling, extraction.

Pure compute and report assembly; the CLI writes the files. Every episode runs in one
``vmap``-ed ``lax.scan`` (one compile); the figures reuse :mod:`diffcell.plots`' drilling series.

Metrics per episode (``metrics.json`` records; forces and moments are the *measured* wrench at
the TCP, as the cell's F/T log shows it, bias and noise included):

* scenario: ``force_setpoint_N``, ``offset0_mm`` (lateral start offset of the collet from the bush
  axis), ``misalignment0_deg``;
* ``max_force_N``, ``max_moment_Nm`` (|f|, |mu_xy| over the episode) and per phase
  ``max_tangential_{insertion,drilling,extraction}_N``, ``max_moment_{...}_Nm`` (``None`` for a
  phase never reached);
* ``inserted`` (the collet reached the panel through the bush), ``drilled`` (the hole is through),
  ``extracted`` = ``success`` (the collet is out of the bush again, every limit held);
* ``lateral_offset_drilling_mm``: largest offset of the collet nose from the bush axis while
  drilling (the clearance is ``bush_radius - collet_radius``); ``max_cut_misalignment_deg``: largest
  axis angle while cutting (limit 2 deg); ``insertion_time_s``, ``episode_time_s``.
"""

from __future__ import annotations

from typing import Annotated, Any, Callable, Literal

import jax
import jax.numpy as jnp
import numpy as np
from pydantic import Field, NonNegativeFloat, PositiveFloat, PositiveInt, model_validator

from diffcell.config import DrillingEnvSection, StrictModel, load_config
from diffcell.jobs.drilling_evaluate import rollout as drilling_rollout

__all__ = ["CONFIG_MODEL", "CONTROLLERS", "ENV_ID", "JigEnvSection", "JigGridSection", "JigEvaluateConfig",
           "evaluate", "rollout", "episode_metrics"]

ENV_ID = "diffcell/JigInsertion-v0"
# classical: the jig's classical controller (force/moment scheme behind the sensor tare,
# diffcell.control.jig); classical_untared: the same scheme without the tare (the baseline that
# shows why the tare is there); none: hold the start pose.
CONTROLLERS = ("classical", "classical_untared", "none")
PHASES = ("insertion", "drilling", "extraction")


class JigEnvSection(DrillingEnvSection):
    """The jig environment (``diffcell.envs.jig.JigConfig``): the drilling env's settings plus the
    jig (SI units; the grid sets the thrust set-point, the offset and the misalignment)."""

    tool: Literal["pointing", "hanging"] = "hanging"
    cut_start_s: NonNegativeFloat = 0.0
    max_steps: Annotated[int, Field(ge=1)] = 5000
    jig_thickness: PositiveFloat = 0.008
    bush_radius: PositiveFloat = 0.00605
    collet_radius: PositiveFloat = 0.006
    chamfer: PositiveFloat = 0.001
    insertion_force: PositiveFloat = 50.0
    extraction_force: PositiveFloat = 50.0
    dwell_s: NonNegativeFloat = 0.3
    physics: Literal["reduced"] = Field("reduced", description="the bush exists in the reduced-order plant only")

    def to_env_config(self, **extra):
        from diffcell.envs.drilling import HOLE, HOME_Q
        from diffcell.envs.jig import JigConfig

        d = {k: tuple(v) if isinstance(v, list) else v for k, v in self.model_dump().items()}
        d.update(extra)
        return JigConfig(home_q=HOME_Q[self.tool], hole=HOLE[self.tool], **d)


class JigGridSection(StrictModel):
    """Scenario grid: thrust set-points x lateral offsets x misalignments (x episodes each)."""

    force_setpoints: list[PositiveFloat] = Field([100.0], min_length=1, description="N")
    offsets_mm: list[NonNegativeFloat] = Field([0.2, 0.4, 0.6], min_length=1,
                                               description="lateral start offset from the bush axis (mm)")
    misalignments_deg: list[Annotated[float, Field(ge=0, lt=45)]] = Field([0.0, 1.0, 2.0], min_length=1)
    episodes: PositiveInt = Field(1, description="episodes per grid point (other parameters randomised)")


class JigEvaluateConfig(StrictModel):
    """``diffcell evaluate --env diffcell/JigInsertion-v0``: a controller over the jig scenario grid."""

    env: JigEnvSection = JigEnvSection()
    grid: JigGridSection = JigGridSection()
    tare_s: NonNegativeFloat = Field(0.5, description="sensor tare window of the classical controller (s)")
    steps: Annotated[int, Field(ge=10)] = 4000
    seed: int = 0
    float64: bool = False

    @model_validator(mode="after")
    def _offsets_reach_the_chamfer(self):
        e = self.env
        if not 0 < e.collet_radius < e.bush_radius:
            raise ValueError("env: need 0 < collet_radius < bush_radius")
        limit = (e.chamfer + e.bush_radius - e.collet_radius) * 1e3
        bad = [o for o in self.grid.offsets_mm if o >= limit]
        if bad:
            raise ValueError(f"grid.offsets_mm {bad}: must stay below chamfer + clearance = {limit:.3g} mm "
                             "(beyond, the collet lands on the flat jig face and force control cannot find the bush)")
        return self


CONFIG_MODEL = JigEvaluateConfig


def _is_policy(name: str) -> bool:
    from diffcell.training.policies import is_policy_ref

    return is_policy_ref(name)


def _controller(env, name: str, tare_s: float):
    """(init(batch) -> state, apply(state, obs) -> (action, state)) of a controller name."""
    if name == "classical":
        from diffcell.control.jig import JigController

        ctrl = JigController.for_env(env.config, env.dtype, tare_s=tare_s)
        return ctrl.init, ctrl
    if name == "classical_untared":
        from diffcell.control.drilling import ClassicalController

        ctrl = ClassicalController.for_env(env.config, env.dtype)
        return ctrl.init, ctrl
    if name == "none":
        return (lambda batch=(): jnp.zeros(batch, env.dtype)), \
            (lambda s, obs: (jnp.zeros(obs.shape[:-1] + (6,), obs.dtype), s))
    if _is_policy(name):
        from diffcell.training.policies import drilling_controller, load_policy

        return drilling_controller(load_policy(name, ENV_ID))[1:]
    raise ValueError(f"unknown controller {name!r} for {ENV_ID}; expected one of {list(CONTROLLERS)}")


def _env_overrides(name: str) -> dict:
    """Env settings a learned policy was trained with (its residual mode); {} otherwise."""
    if not _is_policy(name):
        return {}
    from diffcell.training.policies import drilling_controller, load_policy

    return drilling_controller(load_policy(name, ENV_ID))[0]


def rollout(env, init, apply, keys, overrides: dict, steps: int):
    """Run a batch of episodes under ``(init, apply)``: :func:`diffcell.jobs.drilling_evaluate.rollout`
    with the ``cutting`` flag recorded too (per-step arrays (E, T), ``wrench`` (E, T, 6)).

    Args:
      env: a :class:`diffcell.envs.jig.JigInsertionEnv`; keys: (E, 2) PRNG keys;
      overrides: dict of (E, ...) :class:`EpisodeParams` fields (SI); steps: horizon T.
    """
    return drilling_rollout(env, (init, apply), keys, overrides, steps, record=("cutting",))


def _max(x, mask):
    return float(x[mask].max()) if mask.any() else None


def episode_metrics(traj: dict, i: int) -> dict:
    """The record of episode ``i`` from host arrays of :func:`rollout` (scenario fields excluded)."""
    t = traj["time_s"][i]
    phase = traj["phase"][i]
    alive = np.concatenate([[True], ~traj["done"][i][:-1]])  # steps up to and including the last one
    f = np.linalg.norm(traj["wrench"][i][:, :3], axis=-1)
    tan, mom = traj["tangential_N"][i], traj["moment_Nm"][i]
    rec: dict[str, Any] = {"max_force_N": _max(f, alive), "max_moment_Nm": _max(mom, alive)}
    for k, name in enumerate(PHASES):
        m = alive & (phase == k)
        rec[f"max_tangential_{name}_N"] = _max(tan, m)
        rec[f"max_moment_{name}_Nm"] = _max(mom, m)
    drilling = alive & (phase == 1)
    cutting = alive & (traj["cutting"][i] > 0)
    success = bool(traj["success"][i][-1] > 0)
    rec.update({
        "inserted": bool((phase >= 1).any()),
        "drilled": bool((phase >= 2).any()),
        "extracted": success,
        "success": success,
        "lateral_offset_drilling_mm": _max(traj["lateral_offset_mm"][i], drilling),
        "max_cut_misalignment_deg": _max(traj["misalignment_deg"][i], cutting),
        "insertion_time_s": float(t[np.argmax(phase >= 1)]) if (phase >= 1).any() else None,
        "episode_time_s": float(t[alive][-1]),
    })
    return rec


def _insertion_figure(t, traj, labels, clearance_mm):
    """Nose depth below the jig face and lateral offset from the bush axis over time, all episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    for e, lab in enumerate(labels):
        axes[0].plot(t, traj["insertion_depth_mm"][e], lw=0.8)
        axes[1].plot(t, traj["lateral_offset_mm"][e], lw=0.8)
        axes[2].plot(t, traj["phase"][e], lw=0.8)
    axes[0].set_ylabel("nose depth below the jig face (mm)")
    axes[1].set_ylabel("lateral offset (mm)")
    axes[1].axhline(clearance_mm, color="k", ls="--", lw=0.8, label=f"clearance {clearance_mm:g} mm")
    axes[1].set_yscale("symlog", linthresh=0.05)
    axes[1].legend(fontsize=8)
    axes[2].set_ylabel("phase")
    axes[2].set_yticks([0, 1, 2], ["insertion", "drilling", "extraction"])
    axes[2].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title(f"Jig insertion, drilling, extraction ({len(labels)} episodes)")
    fig.tight_layout()
    return fig


def evaluate(config_path_or_model, controller: str = "classical",
             progress: Callable[[str, int, int], None] | None = None) -> dict[str, Any]:
    """Evaluate ``controller`` on the jig grid. Returns ``{"records": [...], "summary": {...},
    "figures": {filename: matplotlib Figure}}`` (JSON-ready except the figures)."""
    from diffcell import plots
    from diffcell.envs.jig import JigInsertionEnv

    cfg = (config_path_or_model if isinstance(config_path_or_model, JigEvaluateConfig)
           else load_config(config_path_or_model, JigEvaluateConfig))
    if controller not in CONTROLLERS and not _is_policy(controller):
        raise ValueError(f"unknown controller {controller!r} for {ENV_ID}; expected one of {list(CONTROLLERS)}")
    report = lambda stage, done, total: progress and progress(stage, done, total)
    dtype = jnp.float64 if cfg.float64 else jnp.float32
    g = cfg.grid
    offsets = np.asarray(g.offsets_mm) * 1e-3
    env_cfg = cfg.env.to_env_config(max_steps=max(cfg.steps, cfg.env.max_steps),
                                    offset_mm=(float(offsets.min() * 1e3),) * 2, **_env_overrides(controller))
    env = JigInsertionEnv(env_cfg, dtype=dtype)
    grid = [(f, o, a) for f in g.force_setpoints for o in g.offsets_mm for a in g.misalignments_deg
            for _ in range(g.episodes)]
    k_ep, k_dir = jax.random.split(jax.random.PRNGKey(cfg.seed))
    keys = jax.random.split(k_ep, len(grid))
    direction = jax.random.uniform(k_dir, (len(grid),), minval=0.0, maxval=2 * jnp.pi)
    overrides = {"force_setpoint": jnp.asarray([x[0] for x in grid], dtype),
                 "offset": env.offset_vector(jnp.asarray([x[1] * 1e-3 for x in grid], dtype), direction),
                 "misalignment": jnp.deg2rad(jnp.asarray([x[2] for x in grid], dtype))}
    init, apply = _controller(env, controller, cfg.tare_s)
    report("episodes", 0, 1)
    traj = jax.tree_util.tree_map(np.asarray, rollout(env, init, apply, keys, overrides, cfg.steps))
    report("episodes", 1, 1)
    clearance_mm = (env_cfg.bush_radius - env_cfg.collet_radius) * 1e3
    records = [{"force_setpoint_N": float(f), "offset0_mm": float(o), "misalignment0_deg": float(a),
                **episode_metrics(traj, i)} for i, (f, o, a) in enumerate(grid)]

    def rate(key):
        return float(np.mean([bool(r[key]) for r in records]))

    def worst(key):
        vals = [r[key] for r in records if r[key] is not None]
        return max(vals) if vals else None

    summary = {"episodes": len(records), "clearance_mm": clearance_mm,
               **{f"{k}_rate": rate(k) for k in ("inserted", "drilled", "success")},
               **{k: worst(k) for k in ("max_force_N", "max_moment_Nm", "lateral_offset_drilling_mm",
                                        "max_cut_misalignment_deg")},
               **{f"max_{q}_{p}_{u}": worst(f"max_{q}_{p}_{u}") for p in PHASES
                  for q, u in (("tangential", "N"), ("moment", "Nm"))}}

    report("figures", 0, 1)
    t = (np.arange(cfg.steps) + 1) * env_cfg.dt  # finished episodes hold their last values
    series_grid = [(f, a) for f, _, a in grid]  # columns: set-point; colour: misalignment (offsets overlap)
    force_norm = np.linalg.norm(traj["wrench"][..., :3], axis=-1)
    figures = {
        "forces.png": plots.drilling_series_figure(
            t, series_grid, {"|f| (N)": force_norm, "thrust along the bush axis (N)": traj["thrust_N"],
                             "tangential |f_xy| (N)": traj["tangential_N"]}, "Jig forces"),
        "moments.png": plots.drilling_series_figure(
            t, series_grid, {"moment |mu_xy| about the TCP (N m)": traj["moment_Nm"]}, "Jig moments"),
        "misalignment.png": plots.drilling_series_figure(
            t, series_grid, {"collet axis vs bush axis (deg)": traj["misalignment_deg"]}, "Jig misalignment"),
        "insertion.png": _insertion_figure(t, traj, grid, clearance_mm),
    }
    report("figures", 1, 1)
    return {"env": ENV_ID, "controller": controller, "records": records, "summary": summary, "figures": figures}
