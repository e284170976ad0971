"""Latency of the sweep's two slowest programs after compilation on a GPU, per XLA_FLAGS (issue 4).

After compilation the thesis sweep on a GPU spends its time in two latency-bound programs
(``bench/sweep_after_compile.py``): the MJX re-evaluation (8 000 sequential 1 ms steps of the
closed-chain hexapod, one call for all optima) and GlobalSearch's local solves (thousands of
sequential single-design value-gradient-constraint calls). Both launch many small kernels per
step; XLA can put whole loops into CUDA graphs ("command buffers") when asked to, which this
measures: each variant in its own process (XLA_FLAGS is read once), all side by side, float32 as
the sweep on a GPU.

    python -u bench/gpu_command_buffers.py            # GPU; bench/results/gpu_command_buffers_<device>.json
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
VARIANTS = {
    "default": "",
    "command_buffer_while_conditional":
        "--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,CONDITIONAL,WHILE",
}

CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
from bench._checkout import map_root_packages
map_root_packages()
import jax, jax.numpy as jnp, numpy as np
from diffcell.hexapod.problem import hexapod_model, hexapod_problem, joints_of, _row_program
from diffcell.optim.baselines import lockstep_program, LOCKSTEP_ROWS

def timed(fn, *args, repeats=3):
    t = time.perf_counter(); jax.block_until_ready(fn(*args)); first = time.perf_counter() - t
    ts = []
    for _ in range(repeats):
        t = time.perf_counter(); jax.block_until_ready(fn(*args)); ts.append(time.perf_counter() - t)
    return first, min(ts)

out = {}
m = hexapod_model("joints", "II", evaluator="mjx", dt=0.02, n_slices=48)
g = hexapod_model("sg4", "I", dt=0.02).geometry
J, _ = joints_of("sg4", np.repeat(np.asarray(g.x0)[None], 32, 0))
rows = _row_program(m.evaluate_case)
ca = jax.tree_util.tree_map(lambda a: jnp.stack([a] * 32), m.case_args)
first, best = timed(rows, jnp.asarray(J, jnp.float32), jnp.full(32, 0.1, jnp.float32), jnp.full(32, 100.0, jnp.float32), ca, repeats=2)
out["mjx_reevaluation_32_rows"] = {"first_call_s": first, "call_s": best}
p = hexapod_problem("sg4", "I", 0.1, 100.0, dt=0.02, n_slices=48)
prog = lockstep_program(p)
X = jnp.asarray(np.repeat(np.asarray(p.x0)[None], LOCKSTEP_ROWS, 0), jnp.float32)
first, best = timed(prog, X, repeats=20)
out["lockstep_value_grad_constraints"] = {"first_call_s": first, "call_s": best}
print(json.dumps(out))
"""


def main() -> None:
    import jax

    dev = jax.devices()[0]
    result = {"benchmark": "gpu_command_buffers", "device": getattr(dev, "device_kind", str(dev)),
              "platform": dev.platform, "jax": jax.__version__,
              "command": "python -u bench/gpu_command_buffers.py", "variants": {}}
    out = REPO / "bench" / "results" / f"gpu_command_buffers_{dev.platform}.json"
    if len(sys.argv) > 1:
        out = Path(sys.argv[1])
    # The variants run side by side (their compiles take minutes, the host has the cores),
    # each with a share of the GPU's memory; the timed calls are latency-bound, so they barely
    # disturb each other -- but compare the variants of one run only.
    share = f"{0.9 / len(VARIANTS):.2f}"
    procs = {}
    for name, flags in VARIANTS.items():
        env = dict(os.environ, XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") + " " + flags).strip(),
                   XLA_PYTHON_CLIENT_MEM_FRACTION=share)
        procs[name] = (time.perf_counter(), flags, subprocess.Popen(
            [sys.executable, "-c", CHILD, str(REPO)], env=env, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True))
    for name, (t0, flags, proc) in procs.items():
        try:
            stdout, stderr = proc.communicate(timeout=400)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            result["variants"][name] = {"xla_flags": flags, "error": stderr[-1500:], "wall_s": wall}
        else:
            result["variants"][name] = {"xla_flags": flags, "wall_s": wall,
                                        **json.loads(stdout.strip().splitlines()[-1])}
        print(name, json.dumps(result["variants"][name])[:600], flush=True)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
