"""Drilling environment throughput: env steps per second, batched, against the single Gymnasium env.

Measured in one run, on the default JAX device and (``--cpu``) on the CPU as well:

* ``mjx_physics``: plain MJX physics of the drilling cell (:mod:`diffcell.mjcf.cell`), the
  environment's scene: the COMAU on its track pressing the drill tip and the 6-sphere pressure
  foot (``--foot-radius``) on the box panel on its compliant 5-joint mount, 2 ms implicitfast
  steps, ``vmap`` over states, ``lax.scan`` over ``--steps``; one row per ``--scenes`` entry
  (``current``: the defaults, the env's; ``mujoco_budget``: the scene before 2026-12-18, MuJoCo's
  100 / 50 solver budget and impratio 10; other keys of ``SCENES``: one cost lever alone, for a same-run
  ratio), every scene at one size before the next size. Rows carry
  the scene's nv, contact and constraint-row counts, solver budget and matmul precision (full
  float32 by default, as the env runs it); ``finite``: the whole batch stayed finite;
* ``mjx_physics[...,warp]``: the same scene on MJX-Warp (``--mjx-impl jax,warp``): MuJoCo Warp
  kernels behind the same ``mjx.step`` (warp-lang; the contacts of the batch in one buffer);
* ``env_reduced`` / ``env_mjx``: the full environment step of ``diffcell/DrillingForce-v0`` with
  the classical controller (controller, CLIK, delay line, physics -- reduced-order or MJX, on
  each ``--mjx-impl`` --, sensor model, observation, reward), ``vmap`` over the batch and
  ``lax.scan`` over the steps;
* ``gym_single``: ``gymnasium.make("diffcell/DrillingForce-v0")``, a Python loop of ``env.step``
  (numpy in/out, one jitted step per call), the baseline (reduced physics).

Rows are appended to the JSON file as they are measured (a timeout loses nothing). The headline
sizes (``--headline``, 16 384 and 32 768) come first for every kind, then one CPU row, then the
sweeps down to batch 1 and the remaining CPU rows; ``--budget-s`` skips whatever is left once the
run has used that much wall time. ``--only`` restricts the kinds. On one H100 (about 5 min including compiles)::

    XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=. python -u bench/drilling_env.py \\
        --out bench/results/drilling_env_h100.json --budget-s 330

    # issue 5, the physics goal (~4 min): the env's scene (10 / 20, impratio 1) against impratio 10
    # and the scene before 2026-12-18 (100 / 50, impratio 10) at 16 384 and 32 768, then the full
    # MJX env step at 16 384, full float32 products as in the env
    XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=. python -u bench/drilling_env.py --no-cpu \\
        --only mjx_physics,env_mjx --scenes current,impratio10,mujoco_budget --mjx-batches "" \\
        --mjx-env-batches "" --repeats 1 --out $OUT/phys.json --budget-s 230
    # MJX-Warp against MJX-JAX on the same scene (~4 min; needs warp-lang): the physics at 16 384
    # and 32 768, then the full env step (DrillingConfig(mjx_impl="warp")) at 16 384
    XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONPATH=. python -u bench/drilling_env.py --no-cpu \\
        --only mjx_physics,env_mjx,gym_single --headline 16384,32768 --scenes current --mjx-impl jax,warp \\
        --mjx-batches "" --mjx-env-batches "" --repeats 2 --out $OUT/phys_warp.json --budget-s 300
    # one lever at a time at 16 384 (~2 min; --mjx-precision default: TF32 products on the GPU)
    ... --only mjx_physics --headline 16384 --scenes current,ls10,impratio10,tip,foot3,pyramidal --mjx-batches ""

    PYTHONPATH=. python -u bench/drilling_env.py --quick      # CPU check, small sizes (~4 min, 2 cores)

Needs mujoco (MJX) for the ``mjx`` rows (``--no-mjx`` skips them) and gymnasium for the baseline.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from diffcell.precision import full_matmul_precision  # noqa: E402

_T0 = time.perf_counter()


class Report:
    """The JSON result, rewritten after every row."""

    def __init__(self, path: Path, header: dict, budget_s: float | None):
        self.path, self.data, self.budget_s = path, {**header, "rows": [], "skipped": []}, budget_s
        path.parent.mkdir(parents=True, exist_ok=True)
        self.flush()

    def over_budget(self) -> bool:
        return self.budget_s is not None and time.perf_counter() - _T0 > self.budget_s

    def add(self, row: dict):
        base = next((r["steps_per_s"] for r in self.data["rows"] if r["kind"] == "gym_single"), None)
        if base:
            row["vs_gym_single"] = row["steps_per_s"] / base
        self.data["rows"].append(row)
        self.flush()

    def skip(self, what: str):
        self.data["skipped"].append(what)
        print(f"  skipped (budget): {what}", flush=True)
        self.flush()

    def flush(self):
        self.data["elapsed_s"] = time.perf_counter() - _T0
        self.path.write_text(json.dumps(self.data, indent=2))


def _time(f, make_args, repeats):
    """(compile + first call s, best of ``repeats`` s, output of the last call)."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(f(*make_args(0)))
    first = time.perf_counter() - t0
    best = float("inf")
    for r in range(repeats):
        args = make_args(r + 1)
        t0 = time.perf_counter()
        out = jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t0)
    return first, best, out


def _row(kind, device, b, steps, first, best, out, **extra):
    finite = bool(np.all(np.isfinite(np.asarray(out))))
    row = {"kind": kind, "device": f"{device.platform}:{device.device_kind}", "batch": b, "steps": steps,
           "seconds": best, "compile_s": max(first - best, 0.0), "steps_per_s": b * steps / best, "finite": finite,
           **extra}
    tag = f"{kind}[{extra['scene']}]" if "scene" in extra else kind + (f"[{extra['impl']}]" if "impl" in extra else "")
    print(f"  {tag:<22} {device.platform:<4} batch {b:>6}: {row['steps_per_s']:.3e} steps/s "
          f"({best:.3f} s timed, {row['compile_s']:.1f} s compile){'' if finite else '  NON-FINITE'}", flush=True)
    return row


# mjx_physics scene variants (CellScene options on top of the defaults). "current" is the
# environment's scene (the CellScene defaults: 10 Newton / 20 line-search iterations =
# diffcell.mjcf.cell.FAST_SOLVER, impratio 1); "mujoco_budget" the whole scene before 2026-12-18
# (MuJoCo's budget, 100 / 50 with ls_tolerance 0.01, and impratio 10), the baseline of the
# same-run ratio; the others change one lever on top of the defaults ("impratio10": the previous
# impratio). On the closed-loop MJX grid (docs/drilling.md) ls10, foot3 and pyramidal each lose a
# hole or exceed the tangential-force limit, tip showed a one-off spike, impratio10 passes.
# (A string names a constant of diffcell.mjcf.cell, resolved when measured: mujoco is optional;
# a tuple merges its parts in order.)
SCENES = {"current": {}, "mujoco_budget": ("MUJOCO_BUDGET", {"impratio": 10.0}),
          "ls10": {"solver_iterations": 20, "ls_iterations": 10, "ls_tolerance": 0.1}, "impratio10": {"impratio": 10.0},
          "tip": {"drill_contact": "tip", "joint_limits": False}, "foot3": {"foot_points": 3},
          "pyramidal": {"cone": "pyramidal", "ls_iterations": 10}}


def bench_mjx_physics(rep: Report, device, batches, steps, repeats, scene="current", foot_radius=0.03,
                      precision="highest", impl="jax"):
    """Plain ``mjx.step`` of the drilling scene, ``vmap`` over states, ``lax.scan`` over steps.

    The scene is the environment's (``physics="mjx"``: pressure foot of ``foot_radius``), the
    panel face 0.5 mm before the TCP so that the tip and the foot press from the first step.
    ``scene``: a key of :data:`SCENES`: ``"current"`` (:class:`~diffcell.mjcf.cell.CellScene`
    defaults, the environment's: 10 Newton / 20 line-search iterations), ``"mujoco_budget"`` (the
    scene before the issue-5 solver change: :data:`~diffcell.mjcf.cell.MUJOCO_BUDGET`, 100 / 50,
    and impratio 10)
    or one lever alone. ``precision``: ``"highest"`` traces the step under
    :func:`~diffcell.precision.full_matmul_precision`, as the environment runs it (full float32
    products); ``"default"``: the backend default (TF32 products on Ampere/Hopper GPUs, how the
    rows before 2026-12-18 were measured). ``finite`` in the row: every state stayed finite.
    ``impl``: MJX's implementation, ``"jax"`` (MJX-JAX, the environment's) or ``"warp"``
    (MJX-Warp, MuJoCo Warp kernels behind the same ``mjx.step``; needs ``warp-lang``; it has no
    XLA products, so ``precision`` does not apply; contacts are allocated for the whole batch:
    ``naconmax`` = batch x the scene's MJX-JAX contact count, ``njmax`` = its constraint rows)."""
    import mujoco
    from mujoco import mjx

    from diffcell.envs.drilling import HOLE, HOME_Q
    from diffcell.mjcf import cell
    from diffcell.mjcf.cell import CellScene, cell_model

    q = np.asarray(HOME_Q["pointing"])
    hole = np.asarray(HOLE["pointing"])
    options = {}
    for part in SCENES[scene] if isinstance(SCENES[scene], tuple) else (SCENES[scene],):
        options.update(getattr(cell, part) if isinstance(part, str) else part)
    m = cell_model(CellScene(panel_point=tuple(hole - 5e-4 * np.array([0.0, 1.0, 0.0])), foot_radius=foot_radius,
                             **options))
    d = mujoco.MjData(m)
    d.qpos[:7] = q
    d.ctrl[:7] = q
    tag = scene if impl == "jax" else f"{scene},{impl}"
    with jax.default_device(device):
        mx = mjx.put_model(m)
        dx0 = mjx.put_data(m, d)
        jimpl = dx0._impl if hasattr(dx0, "_impl") else dx0
        ncon, nefc = int(jimpl.contact.dist.shape[0]), int(jimpl.efc_J.shape[0])
        sizes = {"scene": tag, "impl": impl, "foot_radius": foot_radius, "nv": int(m.nv), "ncon": ncon, "nefc": nefc,
                 "iterations": int(m.opt.iterations),
                 "ls_iterations": int(m.opt.ls_iterations), "tolerance": float(m.opt.tolerance),
                 "ls_tolerance": float(m.opt.ls_tolerance), "impratio": float(m.opt.impratio),
                 "cone": int(m.opt.cone), "matmul_precision": precision if impl == "jax" else "n/a (warp kernels)"}
        if impl == "warp":
            mx = cell.put_mjx_model(m, "warp")  # the env's: solver-budget notices off
        for b in batches:
            if rep.over_budget():
                rep.skip(f"mjx_physics[{tag}] {device.platform} {b}")
                continue
            if impl == "warp":
                # MJX-Warp allocates contacts for the whole batch (naconmax) and rows per world (njmax).
                buffers = cell.warp_buffer_sizes(m, b)
                dx0 = mjx.put_data(m, d, impl="warp", **buffers)
                sizes.update(buffers)

            def program(noise):
                start = lambda e: dx0.replace(qpos=dx0.qpos.at[:7].add(e), ctrl=dx0.ctrl.at[:7].add(e))
                if impl == "warp":  # a batched forward builds the per-world Warp state from the perturbed start
                    dx = jax.vmap(lambda e: mjx.forward(mx, start(e)))(noise)
                else:
                    dx = jax.vmap(start)(noise)

                def step(dx, _):
                    new = jax.vmap(mjx.step, in_axes=(None, 0))(mx, dx)
                    if impl == "warp":
                        return new, None
                    # Under JAX_ENABLE_X64 the collision step returns some index fields (contact.geom)
                    # as int64 while put_data's are int32: cast back so that the scan's carry keeps its types.
                    return jax.tree.map(lambda n, o: n.astype(o.dtype), new, dx), None

                dx, _ = jax.lax.scan(step, dx, None, length=steps)
                # every state entry finite, folded into the output (the row's `finite` flag)
                ok = jnp.all(jnp.isfinite(dx.qpos)) & jnp.all(jnp.isfinite(dx.qvel))
                return jnp.where(ok, dx.sensordata, jnp.nan)

            f = jax.jit(full_matmul_precision(program) if precision == "highest" and impl == "jax" else program)
            noise = lambda r: (jnp.asarray(np.random.default_rng(r).normal(0, 1e-4, (b, 7)), dx0.qpos.dtype),)
            rep.add(_row("mjx_physics", device, b, steps, *_time(f, noise, repeats), **sizes))


def bench_env(rep: Report, device, physics, batches, steps, repeats, impl="jax"):
    from diffcell.control.drilling import ClassicalController
    from diffcell.envs.drilling import DrillingConfig, DrillingEnv, closed_loop

    # Both physics drill the SPEC's misalignment range (the MJX scene has the pressure foot: 7 contacts).
    extra = {"impl": impl} if physics == "mjx" else {}
    tag = f"env_{physics}" + (f"[{impl}]" if impl != "jax" else "")
    with jax.default_device(device):
        for b in batches:
            if rep.over_budget():
                rep.skip(f"{tag} {device.platform} {b}")
                continue
            # MJX-Warp's contact buffer holds the batch (mjx_worlds); one env object per size.
            cfg = DrillingConfig(misalignment_deg=(0.0, 15.0), force_setpoint=(50.0, 200.0), max_steps=10**9,
                                 physics=physics, mjx_impl=impl if physics == "mjx" else "jax", mjx_worlds=b)
            env = DrillingEnv(cfg)
            ctrl = ClassicalController.for_env(cfg)

            def program(keys):
                s = closed_loop(env, ctrl, keys, steps)
                return s.metrics["thrust_N"] + s.reward

            f = jax.jit(program)
            keys = lambda r: (jax.random.split(jax.random.PRNGKey(r), b),)
            # The timed call includes one batched reset (30 CLIK iterations), small against the steps.
            rep.add(_row(f"env_{physics}", device, b, steps, *_time(f, keys, repeats), **extra))


def bench_gym(rep: Report, steps):
    import gymnasium as gym

    import diffcell.envs  # noqa: F401

    env = gym.make("diffcell/DrillingForce-v0", max_steps=10**9)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-0.01, 0.01, (steps, 6)).astype(np.float32)
    env.step(actions[0])  # compile
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    dt = time.perf_counter() - t0
    dev = jax.devices()[0]
    print(f"  gym_single   {dev.platform:<4} batch      1: {steps / dt:.3e} steps/s (Python loop)", flush=True)
    rep.add({"kind": "gym_single", "device": f"{dev.platform}:{dev.device_kind}", "batch": 1, "steps": steps,
             "seconds": dt, "steps_per_s": steps / dt})


def _ints(s):
    return [int(x) for x in s.split(",") if x]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--headline", default="16384,32768",
                    help="sizes measured first for mjx_physics and env_reduced (env_mjx: the first one)")
    ap.add_argument("--batches", default="1,256,4096", help="further env_reduced sizes (device)")
    ap.add_argument("--mjx-batches", default="1,1024,4096", help="further mjx_physics sizes (device)")
    ap.add_argument("--mjx-env-batches", default="1,1024", help="further env_mjx sizes (device)")
    ap.add_argument("--steps", type=int, default=200, help="samples (2 ms) per timed call")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--gym-steps", type=int, default=1000)
    ap.add_argument("--cpu", action=argparse.BooleanOptionalAction, default=True,
                    help="also measure on the CPU when the default device is an accelerator")
    ap.add_argument("--cpu-batches", default="1024,64,1", help="env_reduced on the CPU")
    ap.add_argument("--cpu-mjx-batches", default="16", help="MJX on the CPU is slow: small sizes")
    ap.add_argument("--cpu-steps", type=int, default=50)
    ap.add_argument("--no-mjx", action="store_true")
    ap.add_argument("--scenes", default="current,mujoco_budget",
                    help="mjx_physics scenes (SCENES): current (the env's), mujoco_budget (the scene before the "
                         "issue-5 solver change: 100 / 50, impratio 10), ls10, impratio10, tip, foot3, pyramidal")
    ap.add_argument("--mjx-precision", default="highest", choices=("highest", "default"),
                    help="mjx_physics matmul precision: highest (full float32, as the env runs it) or the "
                         "backend default (TF32 on Ampere/Hopper GPUs)")
    ap.add_argument("--mjx-impl", default="jax",
                    help="MJX implementations of the mjx_physics and env_mjx rows, comma list: jax (MJX-JAX, "
                         "the env's default), warp (MJX-Warp, DrillingConfig(mjx_impl='warp'); needs warp-lang "
                         "and, for speed, an NVIDIA GPU); every scene runs with each")
    ap.add_argument("--foot-radius", type=float, default=0.03, help="mjx_physics pressure foot (m; 0: tip only)")
    ap.add_argument("--only", default=None, help="comma list of kinds to run: gym_single,mjx_physics,env_reduced,env_mjx")
    ap.add_argument("--budget-s", type=float, default=None, help="skip remaining rows after this much wall time")
    ap.add_argument("--quick", action="store_true", help="small CPU check (overrides sizes)")
    ap.add_argument("--out", default=None, help="JSON output (default bench/results/drilling_env_<device>.json)")
    args = ap.parse_args()
    if args.quick:
        args.headline, args.batches, args.mjx_batches, args.mjx_env_batches = "128", "16,1", "256", ""
        args.steps, args.gym_steps, args.repeats = 20, 200, 1
        args.cpu = False
    dev = jax.devices()[0]
    out = Path(args.out or f"bench/results/drilling_env_{'quick_' if args.quick else ''}{dev.platform}.json")
    rep = Report(out, {"device": f"{dev.platform}:{dev.device_kind}", "jax": jax.__version__,
                       "x64": bool(jax.config.read("jax_enable_x64")), "dt_s": 0.002, "steps": args.steps,
                       "quick": args.quick, "args": vars(args)}, args.budget_s)
    print("device", rep.data["device"], "->", out, flush=True)
    head = _ints(args.headline)
    mjx_env_head = head[:1]
    cpu = jax.devices("cpu")[0] if args.cpu and dev.platform != "cpu" else None
    only = set(args.only.split(",")) if args.only else None
    run = lambda kind: (only is None or kind in only) and not (args.no_mjx and "mjx" in kind)
    scenes = [x for x in args.scenes.split(",") if x]
    if set(scenes) - set(SCENES):
        ap.error(f"--scenes: unknown {sorted(set(scenes) - set(SCENES))}; choose from {sorted(SCENES)}")

    impls = [x for x in args.mjx_impl.split(",") if x]
    if set(impls) - {"jax", "warp"}:
        ap.error(f"--mjx-impl: unknown {sorted(set(impls) - {'jax', 'warp'})}; choose from jax, warp")
    if "warp" in impls and (run("mjx_physics") or run("env_mjx")):
        try:
            import warp
        except ImportError:
            ap.error("--mjx-impl warp needs warp-lang (pip install warp-lang)")
        warp.config.quiet = True  # no line per loaded kernel module in the log

    def physics(device, batches, steps, repeats):
        if run("mjx_physics"):
            for b in batches:  # every scene at one size before the next size: same-run ratios first
                for sc in scenes:
                    for im in impls:
                        bench_mjx_physics(rep, device, [b], steps, repeats, sc, args.foot_radius,
                                          args.mjx_precision, im)

    # Headline rows first (the goals), then the sweeps; --budget-s drops what is left.
    if run("gym_single"):
        bench_gym(rep, args.gym_steps)
    physics(dev, head if not args.quick else [], args.steps, args.repeats)
    if run("env_reduced"):
        bench_env(rep, dev, "reduced", head, args.steps, args.repeats)
    if run("env_mjx"):
        for im in impls:
            bench_env(rep, dev, "mjx", [2] if args.quick else mjx_env_head, args.steps, args.repeats, im)
    if cpu is not None and run("env_reduced"):
        bench_env(rep, cpu, "reduced", _ints(args.cpu_batches)[:1], args.cpu_steps, 1)
    physics(dev, _ints(args.mjx_batches), args.steps, args.repeats)
    if run("env_reduced"):
        bench_env(rep, dev, "reduced", _ints(args.batches), args.steps, args.repeats)
    if run("env_mjx"):
        for im in impls:
            bench_env(rep, dev, "mjx", _ints(args.mjx_env_batches), args.steps, args.repeats, im)
    if cpu is not None:
        if run("env_reduced"):
            bench_env(rep, cpu, "reduced", _ints(args.cpu_batches)[1:], args.cpu_steps, 1)
        physics(cpu, _ints(args.cpu_mjx_batches), args.cpu_steps, 1)
    rep.flush()
    print("wrote", out, f"({rep.data['elapsed_s']:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
