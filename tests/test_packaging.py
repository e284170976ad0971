"""Both an editable install and a built wheel provide the four namespaced packages."""

import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = {"diffcell": "diffcell", "diffcell.envs": "envs", "diffcell.optim": "optim",
            "diffcell.training": "training", "diffcell.control": "diffcell/control",
            "diffcell.hexapod": "diffcell/hexapod", "diffcell.mjcf": "diffcell/mjcf",
            "diffcell.jobs": "diffcell/jobs", "diffcell.vision": "diffcell/vision"}


def _modules():
    """Every module in the source tree, named as installed."""
    mods = []
    for pkg, folder in PACKAGES.items():
        for f in sorted((REPO / folder).glob("*.py")):
            mods.append(pkg if f.stem == "__init__" else f"{pkg}.{f.stem}")
    return mods


def test_every_source_folder_is_a_declared_package():
    import tomllib

    declared = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {"diffcell." + str(p.parent.relative_to(REPO / "diffcell")).replace("/", ".")
             for p in (REPO / "diffcell").rglob("__init__.py") if p.parent != REPO / "diffcell"}
    assert found | {"diffcell", "diffcell.envs", "diffcell.optim", "diffcell.training"} == declared


def test_editable_install_maps_the_folders():
    import diffcell
    import diffcell.envs
    import diffcell.optim
    import diffcell.training

    assert Path(diffcell.envs.__file__).resolve() == REPO / "envs" / "__init__.py"
    assert Path(diffcell.optim.__file__).resolve() == REPO / "optim" / "__init__.py"
    assert Path(diffcell.training.__file__).resolve() == REPO / "training" / "__init__.py"
    assert Path(diffcell.__file__).resolve() == REPO / "diffcell" / "__init__.py"


@pytest.mark.slow
def test_built_wheel_imports_all_packages(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "-w", str(tmp_path), str(REPO)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    wheel = next(tmp_path.glob("diffcell-*.whl"))
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    # -S: no site processing, so the editable install's path hooks cannot leak in; the
    # dependencies come from this interpreter's site-packages, placed after the wheel.
    deps = sysconfig.get_paths()["purelib"]
    code = (
        "import sys; sys.path[:0] = [%r, %r]\n"
        "import importlib\n"
        "for m in %r:\n"
        "    mod = importlib.import_module(m)\n"
        "    assert mod.__file__.startswith(%r), (m, mod.__file__)\n"
        "print('ok')\n" % (str(site), deps, _modules(), str(site))
    )
    r = subprocess.run([sys.executable, "-S", "-c", code], capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr[-3000:]
