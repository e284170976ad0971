# Two commands on a fresh machine (Python >= 3.11 and pip):
#   make run   -- set up .venv, run the main job: the thesis sweep of hexapod designs
#                 (resumable: rerunning continues in runs/sweep-thesis/)
#   make test  -- set up .venv, run the whole test suite (pytest-xdist: one worker per core, at
#                 most 4; a file's tests stay on one worker, so their compiled fixtures are shared)
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.diffcell-installed
# make test also installs the warp extra (warp-lang, for the MJX-Warp tests); make run does not:
# with warp-lang installed, every `import mujoco.mjx` defines MuJoCo Warp's kernels (~5 s a process).
WARP_STAMP = $(VENV)/.diffcell-warp-installed

.PHONY: run test setup clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "diffcell needs Python >= 3.11, found " + sys.version.split()[0] + " (set PYTHON=...)")'
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $(STAMP)

$(WARP_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[test,warp]'
	@touch $(WARP_STAMP)

setup: $(STAMP)

# The drilling-configuration job, make run's former target:
#   $(BIN)/diffcell drill-config configs/cell/drill_pointing.yaml
run: $(STAMP)
	$(BIN)/diffcell sweep configs/sweeps/thesis.yaml

test: $(WARP_STAMP)
	$(BIN)/python -m pytest -n auto --maxprocesses 4 --dist loadfile

clean:
	rm -rf $(VENV) build *.egg-info
