"""The job behind ``diffcell evaluate --env diffcell/DrillingForce-v0``: a controller over the
source's scenario grid (thrust set-point x initial misalignment, SPEC §1.4), plus the control
design (margins, step responses, Bode and Nichols plots of the five loops).

Pure compute and report assembly; the CLI writes the files. Every grid episode runs in one
``vmap``-ed ``lax.scan`` (one compile).

Metrics per episode (``metrics.json`` records):

* ``max_moment_Nm``, ``max_tangential_N``: largest |mu_xy| (about the TCP) and |f_xy| (TCP axes);
* ``normal_settle_s``: from the first contact until |f_z - f_d| stays within ``normal_band`` f_d,
  and ``tangential_settle_s`` until |f_xy| stays below ``tangential_band_N`` -- both measured
  before the drill starts cutting (``cut_start_s``), whose feed is a ramp disturbance; ``None``
  when the tool never touched or never settled in that window;
* ``final_misalignment_deg``, ``skating_mm``: at the end of the episode; ``success``: drilled
  through within the limits.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.config import DrillingEvaluateConfig, load_config

__all__ = ["CONFIG_MODEL", "CONTROLLERS", "evaluate", "rollout", "episode_metrics"]

CONFIG_MODEL = DrillingEvaluateConfig
CONTROLLERS = ("classical", "none")


def _policy(env, name: str):
    """(init(batch) -> state, apply(state, obs) -> (action, state)) for a controller name."""
    if name == "classical":
        from diffcell.control.drilling import ClassicalController

        ctrl = ClassicalController.for_env(env.config, env.dtype)
        return ctrl.init, ctrl
    if name == "none":  # no correction: the robot holds its nominal pose (baseline)
        return (lambda batch=(): jnp.zeros(batch, env.dtype)), (lambda s, obs: (jnp.zeros(obs.shape[:-1] + (6,), obs.dtype), s))
    if _is_policy(name):  # hook: a learned policy (diffcell.training.policies)
        from diffcell.training.policies import drilling_controller, load_policy

        return drilling_controller(load_policy(name, "diffcell/DrillingForce-v0"))[1:]
    raise ValueError(f"unknown controller {name!r}; expected one of {list(CONTROLLERS)}")


def _is_policy(name: str) -> bool:
    from diffcell.training.policies import is_policy_ref

    return is_policy_ref(name)


def _env_overrides(name: str) -> dict:
    """Env settings a learned policy was trained with (its residual mode); {} otherwise."""
    if not _is_policy(name):
        return {}
    from diffcell.training.policies import drilling_controller, load_policy

    return drilling_controller(load_policy(name, "diffcell/DrillingForce-v0"))[0]


def rollout(env, controller, keys, overrides: dict, steps: int, record: tuple[str, ...] = ()):
    """Run a batch of episodes; returns per-step arrays (E, T) of the metrics, plus wrench (E, T, 6)
    and the episode's plant: ``episode_stiffness`` (E,) N/m, ``episode_friction`` (E,),
    ``episode_delay_s`` (E,) s.

    Args:
      env: a :class:`diffcell.envs.drilling.DrillingEnv` (or a subclass: the jig);
      controller: a name (:data:`CONTROLLERS`, a policy file or ``policy:NAME``) or an
        ``(init, apply)`` pair; keys: (E, 2) PRNG keys;
      overrides: dict of (E,) :class:`EpisodeParams` fields (SI); steps: horizon T;
      record: further :class:`DrillingState` fields returned per step (E, T, ...).
    """
    init, apply = _policy(env, controller) if isinstance(controller, str) else controller

    def one(key, ov):
        s0 = env.reset(key, ov)
        c = init()

        def body(carry, _):
            s, c = carry
            a, c = apply(c, s.obs)
            s = env.step(s, a)
            return (s, c), {**s.metrics, "wrench": s.wrench, "done": s.done, **{f: getattr(s, f) for f in record}}

        traj = jax.lax.scan(body, (s0, c), None, length=steps)[1]
        # The episode's randomised plant, so that records can be read against it.
        p = s0.params
        return {**traj, "episode_stiffness": p.stiffness, "episode_friction": p.friction,
                "episode_delay_s": p.delay_steps * env.config.dt}

    return jax.jit(jax.vmap(one))(keys, overrides)


def _settle(t, err, band, start, end):
    """Time from ``start`` until ``err`` stays within ``band`` over [start, end); None if never."""
    win = (t >= start) & (t < end)
    if not win.any() or t[-1] < end:  # no contact before the cut, or the episode ended first
        return None
    bad = win & (err > band)
    if not bad.any():
        return 0.0
    last = t[bad].max()
    if last >= end - 1e-9 - (t[1] - t[0]):
        return None
    return float(last - start + (t[1] - t[0]))


def episode_metrics(traj: dict, i: int, f_d: float, cfg: DrillingEvaluateConfig) -> dict:
    """The record of episode ``i`` from host arrays of :func:`rollout`."""
    t = traj["time_s"][i]
    contact = traj["in_contact"][i] > 0
    t0 = float(t[contact][0]) if contact.any() else None
    end = cfg.env.cut_start_s
    rec = {
        "max_moment_Nm": float(traj["moment_Nm"][i].max()),
        "max_tangential_N": float(traj["tangential_N"][i].max()),
        "normal_settle_s": None if t0 is None else _settle(t, np.abs(traj["force_error_N"][i]),
                                                            cfg.metrics.normal_band * f_d, t0, end),
        "tangential_settle_s": None if t0 is None else _settle(t, traj["tangential_N"][i],
                                                                cfg.metrics.tangential_band_N, t0, end),
        "final_misalignment_deg": float(traj["misalignment_deg"][i][-1]),
        "skating_mm": float(traj["skating_mm"][i][-1]),
        "success": bool(traj["success"][i][-1] > 0),
        "max_normal_N": float(traj["thrust_N"][i].max()),
        "contact_time_s": t0,
        "episode_time_s": float(t[-1]),
    }
    return rec


def evaluate(config_path_or_model, controller: str = "classical",
             progress: Callable[[str, int, int], None] | None = None) -> dict[str, Any]:
    """Evaluate ``controller`` on the grid. Returns ``{"records": [...], "summary": {...},
    "design": [...], "figures": {filename: matplotlib Figure}}`` (JSON-ready except figures)."""
    from diffcell import plots
    from diffcell.control import force as fc
    from diffcell.envs.drilling import DrillingEnv

    cfg = (config_path_or_model if isinstance(config_path_or_model, DrillingEvaluateConfig)
           else load_config(config_path_or_model, DrillingEvaluateConfig))
    if controller not in CONTROLLERS and not _is_policy(controller):
        raise ValueError(f"unknown controller {controller!r} for diffcell/DrillingForce-v0; "
                         f"expected one of {list(CONTROLLERS)}")
    report = lambda stage, done, total: progress and progress(stage, done, total)
    dtype = jnp.float64 if cfg.float64 else jnp.float32
    grid = [(f, a) for f in cfg.grid.force_setpoints for a in cfg.grid.misalignments_deg
            for _ in range(cfg.grid.episodes)]
    # mjx_worlds: MJX-Warp's contact buffer holds the whole grid (one batch)
    env = DrillingEnv(cfg.env.to_env_config(max_steps=max(cfg.steps, cfg.env.max_steps), mjx_worlds=len(grid),
                                            **_env_overrides(controller)), dtype=dtype)
    report("episodes", 0, 1)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), len(grid))
    overrides = {"force_setpoint": jnp.asarray([g[0] for g in grid], dtype),
                 "misalignment": jnp.deg2rad(jnp.asarray([g[1] for g in grid], dtype))}
    traj = jax.tree_util.tree_map(np.asarray, rollout(env, controller, keys, overrides, cfg.steps))
    report("episodes", 1, 1)
    records = []
    for i, (f_d, a) in enumerate(grid):
        records.append({"force_setpoint_N": float(f_d), "misalignment0_deg": float(a),
                        "stiffness_N_per_m": float(traj["episode_stiffness"][i]),
                        "friction": float(traj["episode_friction"][i]),
                        "delay_ms": 1e3 * float(traj["episode_delay_s"][i]),
                        **episode_metrics(traj, i, f_d, cfg)})

    report("design", 0, 1)
    design = fc.design_report()
    sim_servo = fc.design_report(wn=fc.SERVO_WN, zeta=fc.SERVO_ZETA)
    design_json = [{k: v for k, v in r.items() if k not in ("t", "y")} for r in design]
    for r, s in zip(design_json, sim_servo):
        r["simulated_servo"] = {k: s[k] for k in ("gain_margin_db", "phase_margin_deg", "settling_time_s", "meets_spec")}
    report("design", 1, 1)

    def settle_max(key):
        vals = [r[key] for r in records]
        return None if any(v is None for v in vals) else max(vals)

    summary = {
        "episodes": len(records),
        "success_rate": float(np.mean([r["success"] for r in records])),
        "max_moment_Nm": max(r["max_moment_Nm"] for r in records),
        "max_tangential_N": max(r["max_tangential_N"] for r in records),
        "max_normal_settle_s": settle_max("normal_settle_s"),
        "max_tangential_settle_s": settle_max("tangential_settle_s"),
        "max_final_misalignment_deg": max(r["final_misalignment_deg"] for r in records),
        "max_skating_mm": max(r["skating_mm"] for r in records),
        "spec": {"moment_below_5Nm": max(r["max_moment_Nm"] for r in records) < 5.0,
                 "tangential_below_12N": max(r["max_tangential_N"] for r in records) < 12.0,
                 "design_loops_meet_margins": all(r["meets_spec"] for r in design)},
    }

    report("figures", 0, 1)
    t = (np.arange(cfg.steps) + 1) * env.config.dt  # finished episodes hold their last values
    figures = {
        "forces.png": plots.drilling_series_figure(
            t, grid, {"normal force f_z (N)": traj["thrust_N"], "tangential |f_xy| (N)": traj["tangential_N"]},
            "Forces"),
        "moments.png": plots.drilling_series_figure(t, grid, {"moment |mu_xy| about the TCP (N m)": traj["moment_Nm"]},
                                                    "Moments"),
        "misalignment.png": plots.drilling_series_figure(
            t, grid, {"drill axis vs panel normal (deg)": traj["misalignment_deg"]}, "Misalignment"),
        "step_responses.png": plots.loop_step_figure(design),
        "bode.png": plots.loop_bode_figure([fc.discrete_loop(r["loop"]) for r in design], fc.LOOP_NAMES),
        "nichols.png": plots.loop_nichols_figure([fc.discrete_loop(r["loop"]) for r in design], fc.LOOP_NAMES),
    }
    report("figures", 1, 1)
    return {"env": "diffcell/DrillingForce-v0", "controller": controller, "records": records, "summary": summary,
            "design": design_json, "figures": figures}
