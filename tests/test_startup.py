"""What a command imports before it needs it, and what it prints: ``diffcell --help`` and a
sweep's start import no MuJoCo, matplotlib, torch or Brax; MJX's notices about the optional
warp-lang are dropped, everything else printed goes through."""

import io
import subprocess
import sys

from diffcell.mjcf import _DropWarpNotices

HEAVY = ("mujoco", "matplotlib", "torch", "brax", "warp", "stable_baselines3", "cv2")


def test_help_and_a_sweeps_start_import_no_simulator_plotting_or_learning_library():
    code = ("import sys\n"
            "from typer.testing import CliRunner\n"
            "from diffcell.cli import app\n"
            "assert CliRunner().invoke(app, ['--help']).exit_code == 0\n"
            "import diffcell.jobs.sweep, diffcell.jobs.sweep_runs, diffcell.optim\n"
            f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-1] == "[]"


def test_warp_notices_are_dropped_and_other_output_kept():
    sink = io.StringIO()
    out = _DropWarpNotices(sink)
    print("Failed to import warp:", "No module named 'warp'", file=out)
    print("Failed to import mujoco_warp:", ImportError("x"), file=out)
    print("progress", 3, file=out)
    out.write("partial ")
    print("line", file=out)
    assert sink.getvalue() == "progress 3\npartial line\n"
