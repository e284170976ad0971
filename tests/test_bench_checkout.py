"""bench/_checkout.py: the bench scripts run from a source checkout that is not installed."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_map_root_packages_without_an_install(tmp_path):
    # A child interpreter that behaves as if diffcell were not installed: a sitecustomize drops
    # the editable install's finder (if any), so only PYTHONPATH=. and the mapping are left.
    (tmp_path / "sitecustomize.py").write_text(
        "import sys\n"
        "sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in str(f)"
        " and 'editable' not in type(f).__module__]\n")
    code = (
        "import importlib.util, sys\n"
        "assert importlib.util.find_spec('diffcell.optim') is None, 'still installed'\n"
        "sys.path.insert(0, 'bench')\n"
        "from _checkout import map_root_packages\n"
        "map_root_packages()\n"
        "import diffcell.optim.ga, diffcell.envs, diffcell.training\n"
        "print(sys.modules['diffcell.optim.ga'].__file__, diffcell.envs.__file__, diffcell.training.__file__)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         env={"PYTHONPATH": f"{tmp_path}:{REPO}", "JAX_PLATFORMS": "cpu",
                              "PATH": "/usr/bin:/bin"}, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    ga, envs, training = out.stdout.split()
    assert Path(ga) == REPO / "optim" / "ga.py"
    assert Path(envs) == REPO / "envs" / "__init__.py"
    assert Path(training) == REPO / "training" / "__init__.py"
