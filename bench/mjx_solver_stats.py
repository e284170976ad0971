"""Newton and line-search iterations the MJX solver spends on the drilling bench's press.

The scene and initial state of ``bench/drilling_env.py --only mjx_physics`` (the environment's
scene, panel face 0.5 mm before the TCP: tip and foot press from the first step), ``vmap`` over
``--batch`` envs, ``lax.scan`` over ``--steps`` 2 ms steps, with an instrumented copy of MJX's
``solver.py`` (text-patched at import: the Newton count and the longest line search of each step
are returned in ``solver_niter``). Per scene (JSON ``CellScene`` options per line of output):
Newton iterations (mean over envs and steps, the slowest env per step averaged over steps, max),
line-search iterations (mean, p99, max), finiteness and the mean F/T reading at the end (N, N·m).
``--x64``: float64; ``--tf32``: emulate TF32 matrix products on the CPU (dot inputs rounded to
10 mantissa bits, the GPU's default precision for float32). ``--save DIR``: the sensor
trajectories (steps, batch, 6) as ``.npz`` per scene, to compare against a float64 run.
Diagnostic for docs/drilling.md ("Cost of an MJX step"), CPU-sized (32 envs x 200 steps: 1-2 min
per scene on 2 cores, mostly the compile)::

    PYTHONPATH=. python bench/mjx_solver_stats.py '{}' '{"solver_iterations": 100, "ls_iterations": 50}'
    PYTHONPATH=. python bench/mjx_solver_stats.py --x64 '{}'
"""

from __future__ import annotations

import argparse
import json
import os
import time
import types

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402


def _patch_solver():
    """Swap MJX's solver module for a copy that reports iteration counts (see the docstring)."""
    from mujoco.mjx._src import forward, solver

    src = open(solver.__file__).read()
    edits = [("  h: jax.Array\n\n  @classmethod", "  h: jax.Array\n  ls_max: jax.Array\n\n  @classmethod"),
             ("        h=0.0,\n    )", "        h=0.0,\n        ls_max=0,\n    )"),
             ("  ctx = ctx.replace(qacc=qacc, Ma=ma, Jaref=jaref)\n",
              "  ctx = ctx.replace(qacc=qacc, Ma=ma, Jaref=jaref, ls_max=jp.maximum(ctx.ls_max, ls_ctx.ls_iter))\n"),
             ("      '_impl.efc_force': ctx.efc_force,\n  })",
              "      '_impl.efc_force': ctx.efc_force,\n      '_impl.solver_niter': ctx.solver_niter + 1000 * ctx.ls_max,\n  })")]
    for old, new in edits:
        if src.count(old) != 1:
            raise RuntimeError(f"mjx_solver_stats: this MJX's solver.py differs from the one the patch was written for "
                               f"(mujoco 4.1.0): {old.strip()[:40]!r}")
        src = src.replace(old, new)
    mod = types.ModuleType("mjx_solver_instrumented")
    mod.__file__ = solver.__file__
    # dont_inherit: this file's `from __future__ import annotations` must not reach MJX's dataclasses
    exec(compile(src, solver.__file__, "exec", dont_inherit=True), mod.__dict__)
    forward.solver = mod


def _tf32_products():
    """Round the float32 inputs of every default-precision dot to TF32 (10 mantissa bits)."""
    from jax._src.lax import lax as _lax

    dot = _lax.dot_general

    def tf32(x):
        if getattr(x, "dtype", None) != jnp.float32:
            return x
        b = jax.lax.bitcast_convert_type(x, jnp.uint32)
        b = (b + jnp.uint32(0x0FFF) + ((b >> 13) & jnp.uint32(1))) & jnp.uint32(0xFFFFE000)  # round to nearest even
        return jax.lax.bitcast_convert_type(b, jnp.float32)

    def dot_tf32(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None, **kw):
        if precision is None or precision == jax.lax.Precision.DEFAULT:
            lhs, rhs = tf32(lhs), tf32(rhs)
        return dot(lhs, rhs, dimension_numbers, precision=precision, preferred_element_type=preferred_element_type, **kw)

    _lax.dot_general = dot_tf32


def stats(options: dict, batch: int, steps: int, save: str | None = None) -> dict:
    import mujoco
    from mujoco import mjx

    from diffcell.envs.drilling import HOLE, HOME_Q
    from diffcell.mjcf.cell import CellScene, cell_model

    q, hole = np.asarray(HOME_Q["pointing"]), np.asarray(HOLE["pointing"])
    m = cell_model(CellScene(panel_point=tuple(hole - 5e-4 * np.array([0.0, 1.0, 0.0])), foot_radius=0.03, **options))
    d = mujoco.MjData(m)
    d.qpos[:7] = d.ctrl[:7] = q
    mx, dx0 = mjx.put_model(m), mjx.put_data(m, d)
    noise = jnp.asarray(np.random.default_rng(0).normal(0, 1e-4, (batch, 7)), dx0.qpos.dtype)

    def program(noise):
        dx = jax.vmap(lambda e: dx0.replace(qpos=dx0.qpos.at[:7].add(e), ctrl=dx0.ctrl.at[:7].add(e)))(noise)

        def body(dx, _):
            # (the cast keeps the scan carry's integer dtypes under x64)
            dx = jax.tree.map(lambda a, b: b.astype(a.dtype), dx, jax.vmap(mjx.step, in_axes=(None, 0))(mx, dx))
            n = dx._impl.solver_niter
            return dx, (n % 1000, n // 1000, jnp.all(jnp.isfinite(dx.qpos), axis=-1), dx.sensordata)

        return jax.lax.scan(body, dx, None, length=steps)[1]

    f = jax.jit(program)
    t0 = time.perf_counter()
    jax.block_until_ready(f(noise))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    niter, ls, finite, sens = map(np.asarray, jax.block_until_ready(f(noise)))
    run_s = time.perf_counter() - t0
    if save:
        os.makedirs(save, exist_ok=True)
        tag = "_".join(f"{k}{v}" for k, v in sorted(options.items())) or "defaults"
        np.savez(os.path.join(save, f"{tag}_{'f64' if jax.config.read('jax_enable_x64') else 'f32'}.npz"), sens=sens)
    end = np.nanmean(sens[-1], 0)
    return {"options": options, "batch": batch, "steps": steps, "x64": bool(jax.config.read("jax_enable_x64")),
            "finite": bool(finite.all()), "newton_mean": float(niter.mean()),
            "newton_slowest_env_per_step_mean": float(niter.max(1).mean()), "newton_max": int(niter.max()),
            "ls_mean": float(ls.mean()), "ls_p99": float(np.percentile(ls, 99)), "ls_max": int(ls.max()),
            "force_end_N": end[:3].round(2).tolist(), "torque_end_Nm": end[3:6].round(3).tolist(),
            "compile_s": round(compile_s, 1), "run_s": round(run_s, 2)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="+", help="JSON CellScene options per scene, e.g. '{}' (the defaults)")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--x64", action="store_true")
    ap.add_argument("--tf32", action="store_true")
    ap.add_argument("--save", default=None)
    args = ap.parse_args()
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    if args.tf32:
        _tf32_products()
    _patch_solver()
    for s in args.scenes:
        print(json.dumps(stats(json.loads(s), args.batch, args.steps, args.save)), flush=True)


if __name__ == "__main__":
    main()
