"""Config loading: clear errors naming the file, the key and the problem."""

import math
import re
from pathlib import Path

import pytest
import yaml

from diffcell.config import ConfigError, DrillConfig, dump_config, load_config

REPO = Path(__file__).resolve().parent.parent
POINTING = REPO / "configs" / "cell" / "drill_pointing.yaml"


def _write(tmp_path, data, name="c.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return p


def _base():
    return yaml.safe_load(POINTING.read_text())


@pytest.mark.parametrize("name", ["drill_pointing.yaml", "drill_hanging.yaml"])
def test_shipped_configs_load_and_round_trip(tmp_path, name):
    cfg = load_config(REPO / "configs" / "cell" / name, DrillConfig)
    again = load_config(_write(tmp_path, dump_config(cfg)), DrillConfig)
    assert again == cfg


def test_unknown_key(tmp_path):
    d = _base()
    d["clik"]["stars"] = 3
    with pytest.raises(ConfigError) as e:
        load_config(_write(tmp_path, d), DrillConfig)
    assert "c.yaml" in str(e.value) and "clik.stars" in str(e.value) and "unknown key" in str(e.value)


def test_wrong_type(tmp_path):
    d = _base()
    d["clik"]["starts"] = "many"
    with pytest.raises(ConfigError, match=r"key 'clik.starts'.*integer"):
        load_config(_write(tmp_path, d), DrillConfig)


def test_inverted_bounds(tmp_path):
    d = _base()
    d["robot"]["track_range"] = [2.0, 1.0]
    with pytest.raises(ConfigError, match=r"key 'robot.track_range'.*inverted"):
        load_config(_write(tmp_path, d), DrillConfig)


@pytest.mark.parametrize("value", [".nan", ".inf", "-.inf"])
def test_non_finite_numbers(tmp_path, value):
    text = POINTING.read_text().replace("k1: 0.5", f"k1: {value}")
    with pytest.raises(ConfigError, match=r"key 'clik.k1'.*finite"):
        load_config(_write(tmp_path, text), DrillConfig)
    text = POINTING.read_text().replace("[0.400, 1.600, 1.100]", f"[0.400, {value}, 1.100]")
    with pytest.raises(ConfigError, match=r"key 'points\[0\]\[1\]'.*finite"):
        load_config(_write(tmp_path, text), DrillConfig)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.yaml", DrillConfig)


def test_invalid_yaml_and_non_mapping(tmp_path):
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_config(_write(tmp_path, "a: [1, 2"), DrillConfig)
    with pytest.raises(ConfigError, match="mapping"):
        load_config(_write(tmp_path, "- 1\n- 2\n"), DrillConfig)


def test_point_off_the_panel(tmp_path):
    d = _base()
    d["points"] = [[0.4, 1.3, 1.1]]
    with pytest.raises(ConfigError, match=r"points\[0\].*off the panel plane"):
        load_config(_write(tmp_path, d), DrillConfig)


def test_overrides(tmp_path):
    cfg = load_config(POINTING, DrillConfig, ["clik.starts=3", "robot.tool=hanging",
                                              "capability_map.enabled=false"])
    assert cfg.clik.starts == 3 and cfg.robot.tool == "hanging" and not cfg.capability_map.enabled
    with pytest.raises(ConfigError, match="clik.nope.*unknown key"):
        load_config(POINTING, DrillConfig, ["clik.nope=1"])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        load_config(POINTING, DrillConfig, ["clik.starts"])
    with pytest.raises(ConfigError, match="not a section"):
        load_config(POINTING, DrillConfig, ["seed.x=1"])
    with pytest.raises(ConfigError, match="clik.k1.*finite"):
        load_config(POINTING, DrillConfig, ["clik.k1=.nan"])
    assert not math.isnan(load_config(POINTING, DrillConfig).clik.k1)


def test_method_options_are_checked_by_their_parameters_before_any_run():
    """Method options are checked against the optimiser's parameters when the config loads (so
    before a run directory exists), the dotted key in the message; a YAML scalar that reads as
    a number (``3e3``, a string to YAML) counts as one."""
    from diffcell.config import ConfigError, SweepConfig, load_config

    smoke = Path(__file__).resolve().parent.parent / "configs" / "sweeps" / "smoke.yaml"
    cfg = load_config(smoke, SweepConfig, ["options.sqp.max_evaluations=3e3",
                                           "options.sqp.tolerance=1e-7"])
    assert cfg.options["sqp"]["max_evaluations"] == 3000
    assert isinstance(cfg.options["sqp"]["max_evaluations"], int)
    for override, message in (("options.sqp.max_iterations=-1",
                               "--set 'options.sqp.max_iterations=-1': key 'options.sqp.max_iterations': must be >= 1"),
                              ("options.sqp.max_iterations=abc",
                               "key 'options.sqp.max_iterations': expected a number"),
                              ("options.sqp.max_iterations=2.5", "expected a whole number"),
                              ("options.multistart.n_points=.nan", "expected a finite number")):
        with pytest.raises(ConfigError, match=re.escape(message)):
            load_config(smoke, SweepConfig, [override])


def test_hyperparameters_are_checked_by_the_learners_signatures_and_ranges():
    """A learner's hyperparameters are checked when the config loads, before any run: their
    types from SB3's / Brax's own signatures (``learning_rate=fast`` is no number), their ranges
    where they mean something (a discount in [0, 1]); numbers given as YAML strings count."""
    from diffcell.config import ConfigError, load_config
    from diffcell.training.config import TrainConfig

    sb3 = REPO / "configs" / "train" / "drilling_sb3_ppo.yaml"
    brax = REPO / "configs" / "train" / "drilling_brax_ppo.yaml"
    ok = load_config(sb3, TrainConfig, ["hyperparameters.gamma=0.95", "hyperparameters.n_epochs=4"])
    assert ok.hyperparameters["gamma"] == 0.95 and ok.hyperparameters["n_epochs"] == 4
    for path, override, message in (
            (sb3, "hyperparameters.learning_rate=fast", "key 'hyperparameters.learning_rate': expected a number"),
            (sb3, "hyperparameters.gamma=-5", "key 'hyperparameters.gamma': must be in [0.0, 1.0]"),
            (sb3, "hyperparameters.n_epochs=0", "key 'hyperparameters.n_epochs': must be in [1, inf]"),
            (brax, "hyperparameters.discounting=2", "key 'hyperparameters.discounting': must be in [0.0, 1.0]")):
        with pytest.raises(ConfigError, match=re.escape(message)):
            load_config(path, TrainConfig, [override])


def test_the_workspace_floor_is_a_model_setting():
    """``model.workspace_floor`` reaches the model options (and so every evaluation and the run
    id); ``hexapod evaluate`` has it as ``workspace.floor``; another value names the choices."""
    from diffcell.config import HexapodEvaluateConfig, SweepConfig

    thesis = REPO / "configs" / "sweeps" / "thesis.yaml"
    from diffcell.hexapod.workspace import DEFAULT_FLOOR

    cfg = load_config(thesis, SweepConfig, ["model.workspace_floor=shell_centres"])
    assert cfg.model.options()["workspace_floor"] == "shell_centres"
    # the configs' default is the library's (the thesis's floor)
    assert load_config(thesis, SweepConfig).model.options()["workspace_floor"] == DEFAULT_FLOOR == "base_plane"
    with pytest.raises(ConfigError, match=r"model\.workspace_floor.*'shell_centres' or 'base_plane'"):
        load_config(thesis, SweepConfig, ["model.workspace_floor=ground"])
    ev = load_config(REPO / "configs" / "hexapod" / "evaluate_sg4_initial.yaml", HexapodEvaluateConfig,
                     ["workspace.floor=shell_centres"])
    assert ev.workspace.floor == "shell_centres"
    assert HexapodEvaluateConfig().workspace.floor == DEFAULT_FLOOR
