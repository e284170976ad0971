"""Configuration files: YAML read with ``yaml.safe_load`` into strict pydantic models.

Every problem is reported as a :class:`ConfigError` whose message names the file, the key and
the problem (the CLI prints it and exits with code 2). Models forbid unknown keys and
non-finite numbers. ``--set key.sub=value`` overrides are applied to the raw mapping before
validation, the value parsed as YAML (so ``--set clik.starts=20`` gives an int).

Units: SI throughout (m, rad, N); keys that take degrees end in ``_deg``.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal, Sequence, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

__all__ = [
    "ConfigError",
    "StrictModel",
    "load_config",
    "apply_overrides",
    "dump_config",
    "DrillConfig",
    "HexapodEvaluateConfig",
    "DrillingEnvSection",
    "DrillingEvaluateConfig",
    "ThermalEvaluateConfig",
]

M = TypeVar("M", bound=BaseModel)


class ConfigError(Exception):
    """A configuration problem, with a message fit for the user (file, key, problem)."""


class StrictModel(BaseModel):
    """Base of every config section: unknown keys and inf/NaN are errors, instances frozen."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


def _parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. --set clik.starts=20")
    key, raw = item.split("=", 1)
    parts = key.strip().split(".")
    if not key.strip() or any(not p for p in parts):
        raise ConfigError(f"--set {item!r}: empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {item!r}: value is not valid YAML ({exc})") from None
    return parts, value


def apply_overrides(data: dict, overrides: Sequence[str]) -> dict:
    """Return a copy of ``data`` with each ``"a.b.c=value"`` override applied."""
    import copy

    data = copy.deepcopy(data)
    for item in overrides:
        parts, value = _parse_override(item)
        node = data
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            elif not isinstance(child, dict):
                where = ".".join(parts[: i + 1])
                raise ConfigError(f"--set {item!r}: key '{where}' is not a section")
            node = child
        node[parts[-1]] = value
    return data


def _format_location(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


# "key: message" at the start of a section validator's message: the key it is about
_LEADING_KEY = re.compile(r"^([A-Za-z_][\w]*(?:\.[\w]+|\[\d+\])*): (.*)$", re.S)


def format_validation_error(source: str, exc: ValidationError, origin=None) -> str:
    """One line per error: ``SOURCE: key 'a.b[1]': message``. A cross-field check of a section
    (no location of its own) that names its key first (``"ga: ..."``) is placed at that key;
    ``origin(location) -> source`` (optional) names where a key came from (a ``--set``)."""
    lines = []
    for err in exc.errors():
        loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-")))
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
            m = _LEADING_KEY.match(msg)
            if m:
                prefix = _format_location(loc) if loc else ""
                key = m.group(1)
                if prefix and (key == prefix or key.startswith(prefix + ".")):
                    prefix = ""  # the message names the whole path already
                    loc = ()
                loc = tuple(loc) + tuple(p.strip("[]") if p.startswith("[") else p
                                         for p in re.split(r"\.|(?=\[)", key) if p)
                msg = m.group(2)
                label = (prefix + "." if prefix else "") + key
                src = origin(loc) if origin else source
                lines.append(f"{src}: key '{label}': {msg}")
                continue
        src = origin(loc) if origin else source
        lines.append(f"{src}: key '{_format_location(loc)}': {msg}")
    return "\n".join(lines)


def load_config(path: str | Path, model: type[M], overrides: Sequence[str] = ()) -> M:
    """Read ``path`` (YAML), apply ``overrides`` and validate into ``model``.

    Raises:
      ConfigError: missing/unreadable file, invalid YAML, a top level that is not a mapping,
        a malformed override, or any validation failure (unknown key, wrong type, inverted
        bounds, non-finite number, ...). The message names the file and the key.
    """
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a directory, not a config file (give a YAML file, e.g. "
                          "configs/sweeps/thesis.yaml)")
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read config file ({exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML ({exc})") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of keys, got {type(data).__name__}")
    data = apply_overrides(data, overrides)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(
            str(path), exc, origin=_origin(str(path), overrides))) from None


def _origin(source: str, overrides: Sequence[str]):
    """``location -> source`` of a validation error: the last ``--set`` whose key lies on the
    location's path (it set that value, or a value inside that section), else the file."""
    sets = [(_parse_override(item)[0], item) for item in overrides]

    def origin(loc) -> str:
        keys = [str(p) for p in loc if not isinstance(p, int)]
        for parts, item in reversed(sets):
            n = min(len(parts), len(keys))
            if n and parts[:n] == keys[:n]:
                return f"--set {item!r}"
        return source

    return origin


def dump_config(config: BaseModel) -> str:
    """The resolved config as YAML (round-trips through :func:`load_config`)."""
    return yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)


# --------------------------------------------------------------------------- value types

Vec3 = tuple[float, float, float]
PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]
PositiveInt = Annotated[int, Field(gt=0)]
# A PRNG seed: what jax.random.PRNGKey and NumPy take (a larger one overflows deep inside).
Seed = Annotated[int, Field(ge=0, lt=2**32, description="PRNG seed, 0 <= seed < 2**32")]


def _check_range(value: tuple[float, float], name: str) -> tuple[float, float]:
    lo, hi = value
    if not lo < hi:
        raise ValueError(f"inverted or empty {name} range [{lo}, {hi}]: the lower bound must be below the upper")
    return value


# --------------------------------------------------------------------------- drill-config


class DrillRobotSection(StrictModel):
    """The drilling robot: COMAU SmartSix on its track."""

    tool: Literal["pointing", "hanging"] = "pointing"
    track_range: tuple[float, float] = Field((0.0, 3.0), description="track limits (m)")

    @field_validator("track_range")
    @classmethod
    def _track(cls, v):
        return _check_range(v, "track")


class PanelSection(StrictModel):
    """A flat rectangular panel: centre (m, robot base frame), drilling normal, size (m)."""

    center: Vec3
    normal: Vec3 = (0.0, 1.0, 0.0)
    width: PositiveFloat = 1.0
    height: PositiveFloat = 1.0
    thickness: PositiveFloat = 0.010

    @field_validator("normal")
    @classmethod
    def _normal(cls, v):
        if math.sqrt(sum(c * c for c in v)) < 1e-9:
            raise ValueError("the panel normal must be a non-zero vector")
        return v


class ClikSection(StrictModel):
    """CLIK and multi-start settings (SPEC §1.2-1.3)."""

    starts: PositiveInt = 10
    iterations: PositiveInt = 100
    k1: Annotated[float, Field(gt=0, le=1)] = 0.5
    k2: NonNegativeFloat = 0.3
    tolerance: PositiveFloat = 1e-3
    task_tolerance: PositiveFloat = 1e-4
    max_step: PositiveFloat = 0.2
    damping: NonNegativeFloat = 1e-2
    spread: Annotated[float, Field(gt=0, le=1)] = 0.5


class WeightsSection(StrictModel):
    """Weights of W = -k3 W1 + k4 W2 + k5 W3 (assumed: the source gives none)."""

    k3: NonNegativeFloat = 1.0
    k4: NonNegativeFloat = 1.0
    k5: NonNegativeFloat = 1.0


class CapabilityMapSection(StrictModel):
    """A grid of holes over the panel for the force-capability map."""

    enabled: bool = True
    columns: Annotated[int, Field(ge=1, le=200)] = 9
    rows: Annotated[int, Field(ge=1, le=200)] = 7
    edge_margin: NonNegativeFloat = Field(0.04, description="hole distance from the panel edge (m)")
    batch: Annotated[int, Field(ge=1)] = 16


class DrillConfig(StrictModel):
    """``diffcell drill-config``: drilling-configuration optimisation (SPEC §1.3)."""

    robot: DrillRobotSection = DrillRobotSection()
    panel: PanelSection
    points: list[Vec3] = Field(min_length=1, description="holes to drill (m, robot base frame)")
    clik: ClikSection = ClikSection()
    weights: WeightsSection = WeightsSection()
    capability_map: CapabilityMapSection = CapabilityMapSection()
    seed: Seed = 0
    float64: bool = True

    @model_validator(mode="after")
    def _points_on_panel(self):
        import numpy as np

        p = self.panel
        n = np.asarray(p.normal) / np.linalg.norm(p.normal)
        u, v = panel_axes(n)
        for i, point in enumerate(self.points):
            d = np.asarray(point) - np.asarray(p.center)
            off = abs(d @ n)
            if off > p.thickness / 2 + 1e-9:
                raise ValueError(
                    f"points[{i}] {list(point)} is {off * 1000:.1f} mm off the panel plane "
                    f"(half thickness {p.thickness * 500:.1f} mm)")
            if abs(d @ u) > p.width / 2 or abs(d @ v) > p.height / 2:
                raise ValueError(f"points[{i}] {list(point)} lies outside the panel")
        if self.capability_map.enabled:
            m = self.capability_map.edge_margin
            if 2 * m >= min(p.width, p.height):
                raise ValueError(f"capability_map.edge_margin {m} m leaves no panel area to map")
        return self


def panel_axes(normal):
    """In-plane unit axes (u horizontal, v 'up') of a panel with unit ``normal`` (numpy)."""
    import numpy as np

    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    up = np.array([0.0, 0.0, 1.0])
    u = np.cross(n, up)
    if np.linalg.norm(u) < 1e-6:  # horizontal panel: pick x as the width axis
        u = np.cross(n, np.array([0.0, 1.0, 0.0]))
    u = u / np.linalg.norm(u)
    v = np.cross(u, n)
    return u, v


# --------------------------------------------------------------------------- hexapod


class PayloadSection(StrictModel):
    """The work-object welded to the top plate (box; SPEC §2.2, size assumed)."""

    mass: NonNegativeFloat = 50.0
    size: tuple[NonNegativeFloat, NonNegativeFloat, NonNegativeFloat] = (0.25, 0.25, 0.185)
    com: Vec3 = (0.0, 0.0, 0.10)


class WorkspaceSection(StrictModel):
    """Workspace integration: slices of the exact method, grid of the cross-check figure."""

    n_slices: Annotated[int, Field(ge=4, le=1024)] = 48
    grid_resolution: Annotated[int, Field(ge=8, le=256)] = 48
    floor: Literal["shell_centres", "base_plane"] = Field(
        "base_plane", description="the workspace's floor: the base frame's plane p_z >= 0 (the "
        "thesis's volumes; diffcell.hexapod.workspace.DEFAULT_FLOOR), or the shells' centre plane")


class HexapodEvaluateConfig(StrictModel):
    """``diffcell hexapod evaluate``: one design of one family along a case study."""

    geometry: Literal["sg4", "sg8", "oa12", "gd26", "gd26u", "msp6"] = "sg4"
    params: dict[str, float] | list[float] | None = Field(
        None, description="design variables (SI, rad): a name->value mapping, a list, or null for x0")
    case: Literal["I", "II", "traj2", "robust"] = "II"
    k1: NonNegativeFloat = 0.1
    k2: NonNegativeFloat = 100.0
    dt: Annotated[float, Field(gt=0, le=0.1)] = 0.01
    leg_length_range: tuple[PositiveFloat, PositiveFloat] = (0.45, 0.70)
    payload: PayloadSection = PayloadSection()
    workspace: WorkspaceSection = WorkspaceSection()
    float64: bool = True

    @field_validator("leg_length_range")
    @classmethod
    def _legs(cls, v):
        return _check_range(v, "leg length")

    @model_validator(mode="after")
    def _params_fit_geometry(self):
        from diffcell.hexapod.geometry import geometry

        g = geometry(self.geometry)
        p = self.params
        if p is None:
            return self
        if isinstance(p, dict):
            unknown = sorted(set(p) - set(g.names))
            missing = [n for n in g.names if n not in p]
            if unknown:
                raise ValueError(f"unknown {self.geometry} variable(s) {unknown}; expected {list(g.names)}")
            if missing:
                raise ValueError(f"missing {self.geometry} variable(s) {missing}")
            values = [p[n] for n in g.names]
        else:
            values = list(p)
        g.check(values)  # ValueError names the variables outside their bounds
        return self

    def design_vector(self):
        """The design (k,) in the family's variable order (x0 when ``params`` is null)."""
        import numpy as np

        from diffcell.hexapod.geometry import geometry

        g = geometry(self.geometry)
        if self.params is None:
            return np.asarray(g.x0, float)
        if isinstance(self.params, dict):
            return np.array([self.params[n] for n in g.names], float)
        return np.asarray(self.params, float)


# --------------------------------------------------------------------------- drilling environments


Range = tuple[float, float]


class DrillingEnvSection(StrictModel):
    """The drilling environment (``diffcell.envs.drilling.DrillingConfig``); SI units, ranges
    ``[low, high]`` are drawn per episode (domain randomisation), ``low == high`` fixes a value."""

    tool: Literal["pointing", "hanging"] = "pointing"
    stiffness: Range = Field((1.0e5, 1.0e5), description="panel normal stiffness range (N/m)")
    tangential_ratio: PositiveFloat = 0.5
    friction: Range = (0.5, 0.5)
    foot_radius: PositiveFloat = 0.03
    sensor_noise: tuple[NonNegativeFloat, NonNegativeFloat] = (0.0, 0.0)
    sensor_bias: tuple[NonNegativeFloat, NonNegativeFloat] = (0.0, 0.0)
    delay_steps: Annotated[int, Field(ge=0, le=50)] | tuple[Annotated[int, Field(ge=0, le=50)],
                                                           Annotated[int, Field(ge=0, le=50)]] = Field(
        4, description="command delay (samples of 2 ms): a value, or [low, high] drawn per episode")
    approach_gap: NonNegativeFloat = 0.0002
    cut_start_s: NonNegativeFloat = 1.0
    thrust_fraction: Annotated[float, Field(gt=0, le=1)] = 0.8
    feed_rate: PositiveFloat = 0.002
    cutting_thrust: NonNegativeFloat = 30.0
    panel_thickness: PositiveFloat = 0.004
    max_force: PositiveFloat = 600.0
    max_skating: PositiveFloat = 0.002
    max_cut_angle_deg: PositiveFloat = 2.0
    max_steps: Annotated[int, Field(ge=1)] = 2000
    physics: Literal["reduced", "mjx"] = Field("reduced", description="reduced-order JAX plant or the MJX scene")
    mjx_impl: Literal["jax", "warp"] = Field("jax", description="MJX implementation of physics: mjx (warp: MJX-Warp, "
                                                                "needs warp-lang; faster on NVIDIA GPUs)")

    @field_validator("delay_steps")
    @classmethod
    def _delay_range(cls, v):
        if isinstance(v, tuple) and v[0] > v[1]:
            raise ValueError(f"delay_steps: expected [low, high] with low <= high, got {list(v)}")
        return v

    @field_validator("stiffness", "friction")
    @classmethod
    def _ranges(cls, v, info):
        if not 0 < v[0] <= v[1]:
            raise ValueError(f"{info.field_name}: expected 0 < low <= high, got {list(v)}")
        return v

    def to_env_config(self, **extra):
        """The environment's frozen dataclass (home pose and hole of the chosen tool)."""
        from diffcell.envs.drilling import HOLE, HOME_Q, DrillingConfig

        d = {k: tuple(v) if isinstance(v, list) else v for k, v in self.model_dump().items()}
        d.update(extra)
        return DrillingConfig(home_q=HOME_Q[self.tool], hole=HOLE[self.tool], **d)


class DrillingGridSection(StrictModel):
    """The source's scenario grid (SPEC §1.4): thrust set-points x initial misalignments."""

    force_setpoints: list[PositiveFloat] = Field([50.0, 100.0, 200.0], min_length=1, description="N")
    misalignments_deg: list[Annotated[float, Field(ge=0, lt=45)]] = Field([0.0, 5.0, 10.0, 15.0], min_length=1)
    episodes: PositiveInt = Field(1, description="episodes per grid point (other parameters randomised)")


class DrillingMetricsSection(StrictModel):
    """Bands of the settling times (where the source is silent)."""

    normal_band: Annotated[float, Field(gt=0, lt=1)] = Field(0.05, description="fraction of f_d")
    tangential_band_N: PositiveFloat = 2.0


class DrillingEvaluateConfig(StrictModel):
    """``diffcell evaluate --env diffcell/DrillingForce-v0``: a controller over the scenario grid."""

    env: DrillingEnvSection = DrillingEnvSection()
    grid: DrillingGridSection = DrillingGridSection()
    metrics: DrillingMetricsSection = DrillingMetricsSection()
    steps: Annotated[int, Field(ge=10)] = 2000
    seed: Seed = 0
    float64: bool = False


# --------------------------------------------------------------------------- thermal monitoring


class ThermalControllerSection(StrictModel):
    """Gains of the classical monitoring law (SPEC §4.4; K_pos and the dampings *assumed*)."""

    gamma: PositiveFloat = 3.0
    k_opt: PositiveFloat = 0.5
    k_pos: PositiveFloat = 2.0
    v_max: PositiveFloat = 0.2
    alpha_d: PositiveFloat = 50.0
    c_d: PositiveFloat = 0.4
    alpha_T: PositiveFloat = 0.2
    t_switch: float = 45.0
    oa_mapping: Literal["dls", "transpose"] = "dls"
    priority: Literal["exact", "sr"] = "exact"
    oa_damping: PositiveFloat = 0.1
    oa_smoothing: NonNegativeFloat = 0.01
    damping: PositiveFloat = 0.05


class ThermalEvaluateConfig(StrictModel):
    """Evaluation of a controller on ``diffcell/ThermalMonitoring-v0`` (SPEC §4.4).

    ``cases``: the source's named cases (``link3``: obstacle near link 3, ``link6``: near link 6)
    and/or ``random`` obstacle paths (``random_episodes`` of them). ``max_lost_time`` defaults to
    the episode length: the source's cases run to the end whatever the view. ``float64`` is for
    the CLI to apply (``jax_enable_x64``) before calling the job, as for the other configs; the job
    itself never flips global flags.
    """

    env: Literal["diffcell/ThermalMonitoring-v0"] = "diffcell/ThermalMonitoring-v0"
    cases: list[Literal["link3", "link6", "random"]] = Field(default_factory=lambda: ["link3", "link6"], min_length=1)
    random_episodes: PositiveInt = 8
    seed: Seed = 0
    dt: Annotated[float, Field(gt=0, le=0.1)] = 0.01
    episode_time: PositiveFloat = 20.0
    camera: Literal["sim", "pi450"] = "sim"
    render_image: bool = False
    safety_radius: NonNegativeFloat = 0.10
    obstacle_radius: NonNegativeFloat = 0.05
    max_lost_time: PositiveFloat | None = None
    controller: ThermalControllerSection = ThermalControllerSection()
    float64: bool = True

    @model_validator(mode="after")
    def _times(self):
        if self.episode_time < self.dt:
            raise ValueError("episode_time must be at least one step (dt)")
        return self


# --------------------------------------------------------------------------- optimise / sweep

GeometryName = Literal["sg4", "sg8", "oa12", "gd26", "gd26u", "msp6"]
CaseName = Literal["I", "II", "traj2", "robust"]
# Methods a sweep or ``diffcell optimize`` can run (see diffcell.optim.minimize).
OPTIMIZE_METHODS = ("ga", "two_stage_ga", "nsga2", "adam", "lbfgs", "sqp", "multistart",
                    "global_search", "cma_es", "de", "pso")
MethodName = Literal["ga", "two_stage_ga", "nsga2", "adam", "lbfgs", "sqp", "multistart",
                     "global_search", "cma_es", "de", "pso"]


def _ga_settings(values: dict, where: str):
    """Validate a mapping of GA settings by building :class:`diffcell.optim.GASettings` on top
    of :meth:`~diffcell.optim.GASettings.thesis` (what the sweeps run)."""
    import dataclasses as _dc

    from diffcell.optim import GASettings

    valid = [f.name for f in _dc.fields(GASettings)]
    unknown = sorted(set(values) - set(valid))
    if unknown:
        raise ValueError(f"{where}: unknown setting(s) {unknown}; valid: {valid}")
    try:
        return GASettings.thesis(**values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


class ModelSection(StrictModel):
    """How a design is evaluated (SPEC §2.2): evaluator, sampling, workspace slices, limits."""

    evaluator: Literal["analytic", "mjx"] = Field(
        "analytic", description="analytic models (fast) or MJX forward simulation of the leg forces")
    dt: Annotated[float, Field(gt=0, le=0.1)] = Field(0.01, description="case-study sample interval (s)")
    n_slices: Annotated[int, Field(ge=4, le=1024)] = 48
    leg_length_range: tuple[PositiveFloat, PositiveFloat] = (0.45, 0.70)
    min_inverse_condition: Annotated[float, Field(gt=0, lt=1)] = 1e-3
    workspace_floor: Literal["shell_centres", "base_plane"] = Field(
        "base_plane", description="the workspace volume's floor: the base frame's plane p_z >= 0 "
        "(the thesis's volumes; diffcell.hexapod.workspace.DEFAULT_FLOOR), or the shells' centre plane")

    @field_validator("leg_length_range")
    @classmethod
    def _legs(cls, v):
        return _check_range(v, "leg length")

    def options(self, evaluator: str | None = None) -> dict:
        """Keyword arguments of :func:`diffcell.hexapod.problem.hexapod_model`."""
        return {"evaluator": evaluator or self.evaluator, "dt": self.dt, "n_slices": self.n_slices,
                "leg_range": tuple(self.leg_length_range),
                "min_inverse_condition": self.min_inverse_condition,
                "workspace_floor": self.workspace_floor}


class TwoStageSection(StrictModel):
    """The source's GD2+6 two-stage GA: outer GA over the sides, inner GA over the edge points."""

    outer: dict[str, Any] = Field(default_factory=dict, description="GASettings of the outer GA")
    inner: dict[str, Any] = Field(default_factory=dict,
                                  description="GASettings of the inner GA (default 10 k, 30 generations)")

    @model_validator(mode="after")
    def _settings(self):
        _ga_settings(self.outer, "two_stage.outer")
        _ga_settings(self.inner, "two_stage.inner")
        return self


def _check_method_options(options: dict[str, dict]) -> None:
    """Every ``options.<method>`` names a method and only options that method accepts."""
    import inspect

    from diffcell import optim

    fns = {"sqp": optim.sqp, "multistart": optim.multistart_sqp, "global_search": optim.global_search,
           "adam": optim.multistart, "lbfgs": optim.multistart, "nsga2": optim.nsga2,
           "cma_es": optim.evosax_minimize, "de": optim.evosax_minimize, "pso": optim.evosax_minimize}
    reserved = {"problem", "key", "x0", "settings", "optimizer", "strategy"}
    for method, opts in options.items():
        if method in ("ga", "two_stage_ga"):
            raise ValueError(f"options.{method}: set the GA in the 'ga' / 'two_stage' sections")
        if method not in fns:
            raise ValueError(f"options.{method}: unknown method; expected one of {sorted(fns)}")
        params = inspect.signature(fns[method]).parameters
        valid = sorted(n for n, p in params.items() if n not in reserved
                       and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY))
        unknown = sorted(set(opts) - set(valid))
        if unknown:
            raise ValueError(f"options.{method}: unknown option(s) {unknown}; valid: {valid}")
        for name, value in list(opts.items()):
            opts[name] = _checked_option(f"options.{method}.{name}", params[name], value)


def _checked_option(key: str, param, value):
    """A method option's ``value`` (:func:`checked_parameter`; counts and caps are >= 1)."""
    return checked_parameter(key, param, value, int_minimum=1)


def checked_parameter(key: str, param, value, int_minimum: int | None = None,
                      bounds: tuple | None = None):
    """``value`` for the parameter ``param`` (an ``inspect.Parameter``) of a function a config
    passes keywords to, checked against its annotation, with the dotted ``key`` in the message:
    an ``int`` parameter takes a whole number (>= ``int_minimum`` if given), a ``float`` one (or
    ``float | Callable``: YAML gives no callables) a finite number; a YAML string that reads as a
    number (``3e3``) counts as one. ``bounds`` ``(low, high)`` (either None) bounds the number.
    Other annotations pass the value through."""
    ann = param.annotation
    text = (ann if isinstance(ann, str) else getattr(ann, "__name__", str(ann)))
    text = text.replace(" ", "").replace("collections.abc.", "").replace("typing.", "")
    optional = "None" in text
    if value is None:
        if optional or param.default is None:
            return None
        raise ValueError(f"{key}: must be given (null is not accepted)")
    plain = text.replace("|None", "")
    kind = ("int" if plain == "int" else
            "float" if plain == "float" or (plain.startswith("float|Callable") and "str" not in plain)
            else None)
    if kind is None:
        return value
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise ValueError(f"{key}: expected a number, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{key}: expected a finite number, got {value!r}")
    if kind == "int":
        if float(value) != int(value):
            raise ValueError(f"{key}: expected a whole number, got {value!r}")
        value = int(value)
        if int_minimum is not None and value < int_minimum:
            raise ValueError(f"{key}: must be >= {int_minimum}, got {value}")
    else:
        value = float(value)
    if bounds is not None:
        low, high = bounds
        if (low is not None and value < low) or (high is not None and value > high):
            raise ValueError(f"{key}: must be in [{'-inf' if low is None else low}, "
                             f"{'inf' if high is None else high}], got {value}")
    return value


class ExecutionSection(StrictModel):
    """How a sweep or optimisation is executed (:class:`diffcell.jobs.sweep_runs.SweepExecution`):
    choices of speed, not of results. A null picks the platform's choice
    (:meth:`~diffcell.jobs.sweep_runs.SweepExecution.recommended`, docs/optim.md)."""

    workers: PositiveInt | None = Field(
        None, description="lanes optimised concurrently (null: the host's cores, at most 4; "
        "1: one after another)")
    ga_layout: Literal["engine", "batched", "per_run"] = Field(
        "engine", description="engine: every GA and NSGA-II run advances together through one "
        "shared evaluation; batched / per_run: a compiled while_loop per group or run")
    evaluation_rows: PositiveInt | None = Field(
        None, description="rows per call of the engine's shared evaluation (null: 19 on a CPU, "
        "whose calls go to a thread per core, 1024 on an accelerator: one call a step)")
    evaluation_layout: Literal["fused", "shared"] | None = Field(
        None, description="the two-stage GA's, SciPy baselines' and analytic re-evaluation's "
        "evaluation (null: shared on a CPU, fused elsewhere)")
    reevaluate_layout: Literal["per_design", "chunked", "host", "mujoco"] | None = Field(
        None, description="the MJX re-evaluation (null: mujoco, its model stepped by MuJoCo's C "
        "engine on the host's cores; per_design / chunked / host: the MJX program)")
    local_solves: Literal["sequential", "lockstep", "host_threads"] | None = Field(
        None, description="the SciPy baselines' evaluations where options.<method> does not set "
        "them (null: sequential on a CPU, lockstep elsewhere; host_threads: the solves side by "
        "side on the host's cores)")
    polish_gradients: Literal["central_differences", "autodiff"] | None = Field(
        None, description="the extended GA's SLSQP polish (null: central_differences, through the "
        "shared program: nothing to compile; autodiff: three programs per family and case)")
    polish_solves: Literal["threads", "lockstep"] | None = Field(
        None, description="the polishes' evaluations (null: threads on a CPU, two polishes at a "
        "time; lockstep elsewhere, every polish in flight answered by one shared call a round)")

    def sweep_execution(self, platform: str = "cpu"):
        """The :class:`~diffcell.jobs.sweep_runs.SweepExecution` of this section; ``platform``
        (the device kind the run uses, ``"cpu"``, ``"gpu"``, ...) fills the choices left
        null (:meth:`~diffcell.jobs.sweep_runs.SweepExecution.recommended`)."""
        from diffcell.jobs.sweep_runs import SweepExecution

        return SweepExecution.recommended(platform, **self.model_dump())


class _OptimizerSections(StrictModel):
    """Shared by ``optimize`` and ``sweep``: model, GA settings, per-method options."""

    execution: ExecutionSection = ExecutionSection()
    model: ModelSection = ModelSection()
    ga: dict[str, Any] = Field(default_factory=dict,
                               description="GASettings (population null = 15 x variables)")
    two_stage: TwoStageSection = TwoStageSection()
    options: dict[str, dict[str, Any]] = Field(
        default_factory=dict, description="keyword options per method, e.g. {sqp: {max_evaluations: 3000}}")
    reevaluate: bool = Field(True, description="re-evaluate the optima with the other evaluator")
    off_task: bool = Field(True, description="tables of the optima off their task: case-I designs on "
                           "case II, every design under the -y robustness load")
    figures: bool = True
    float64: bool = True

    @model_validator(mode="after")
    def _sections(self):
        _ga_settings(self.ga, "ga")
        _check_method_options(self.options)
        return self


def _check_method_geometry(method: str, geometry: str, where: str) -> None:
    if geometry == "gd26" and method != "two_stage_ga":
        raise ValueError(f"{where}: geometry gd26 has side-dependent bounds; use method two_stage_ga "
                         f"for it, or geometry gd26u (fixed-bounds reparameterisation) with {method}")
    if method == "two_stage_ga" and geometry != "gd26":
        raise ValueError(f"{where}: method two_stage_ga is the GD2+6 scheme (outer GA over the sides); "
                         f"it needs geometry gd26, got {geometry}")


class OptimizeConfig(_OptimizerSections):
    """``diffcell optimize``: one design problem (family, case, weights) and one method."""

    geometry: GeometryName = "sg4"
    case: CaseName = "I"
    k1: NonNegativeFloat = 0.1
    k2: NonNegativeFloat = 100.0
    method: MethodName = "ga"
    seed: Seed = 0

    @model_validator(mode="after")
    def _method_fits(self):
        _check_method_geometry(self.method, self.geometry, "method")
        return self


def _unique(values: list, name: str) -> list:
    if len(set(values)) != len(values):
        raise ValueError(f"{name}: lists a value twice: {values}")
    return values


class ComparisonSection(StrictModel):
    """SPEC §2.3's optimiser comparison: SG4, case I, k1 = 0.1, k2 = 100, the same x0, function
    tolerance 1e-6, GA and SQP capped at 3000 evaluations; F and evaluation counts per method."""

    enabled: bool = True
    geometry: GeometryName = "sg4"
    case: CaseName = "I"
    k1: NonNegativeFloat = 0.1
    k2: NonNegativeFloat = 100.0
    methods: list[MethodName] = Field(default_factory=lambda: ["ga", "sqp", "multistart", "global_search"],
                                      min_length=1)
    max_evaluations: PositiveInt = Field(3000, description="evaluation cap of the GA and SQP")
    seed: Seed = 0

    @model_validator(mode="after")
    def _methods(self):
        _unique(self.methods, "comparison.methods")
        for m in self.methods:
            _check_method_geometry(m, self.geometry, "comparison.methods")
        return self


class GDComparisonSection(StrictModel):
    """GD2+6: the source's two-stage GA (gd26) against a single-stage GA on gd26u."""

    enabled: bool = True
    case: CaseName = "I"
    k1: NonNegativeFloat = 0.1
    k2: NonNegativeFloat = 100.0
    seed: Seed = 0


class ParetoSection(StrictModel):
    """NSGA-II fronts of (W1, V_W), with the weighted-sum optima of the grid marked on them."""

    enabled: bool = True
    geometries: list[GeometryName] = Field(default_factory=lambda: ["sg4"])
    cases: list[CaseName] = Field(default_factory=lambda: ["I"])
    population: Annotated[int, Field(ge=4)] = 100
    generations: Annotated[int, Field(ge=0)] = 50
    seed: Seed = 0

    @model_validator(mode="after")
    def _lists(self):
        _unique(self.geometries, "pareto.geometries")
        _unique(self.cases, "pareto.cases")
        for g in self.geometries:
            _check_method_geometry("nsga2", g, "pareto.geometries")
        return self


class HybridSection(StrictModel):
    """MATLAB ``ga``'s ``HybridFcn``: a local solve from the GA's best design when it stops
    (:func:`diffcell.optim.hybrid_polish`)."""

    method: Literal["sqp"] = Field("sqp", description="the local solver: SciPy SLSQP")
    max_evaluations: PositiveInt = Field(200, description="its budget of cost-and-gradient calls")
    tolerance: Annotated[float, Field(gt=0, lt=1)] = Field(1e-9, description="SLSQP's ftol")


class ExtendedSection(StrictModel):
    """The GA with what MATLAB's ``ga`` offers and the thesis did not use: a stall rule that
    needs real stagnation, several seeds and the hybrid SLSQP polish. It runs every cell of the
    grid (geometry x case x k1 x k2) next to the thesis protocol, and its best seed is the
    cell's reported optimum."""

    enabled: bool = True
    seeds: list[Seed] = Field(default_factory=lambda: [0, 1, 2], min_length=1)
    ga: dict[str, Any] = Field(default_factory=lambda: {"stall_generations": 5, "tolerance": 1e-3},
                               description="GASettings on top of the sweep's ga section")
    hybrid: HybridSection = HybridSection()

    @field_validator("seeds", mode="before")
    @classmethod
    def _scalar_seeds(cls, v):
        return [v] if isinstance(v, int) and not isinstance(v, bool) else v

    @model_validator(mode="after")
    def _settings(self):
        _unique(list(self.seeds), "extended.seeds")
        return self


class SweepConfig(_OptimizerSections):
    """``diffcell sweep``: the grid geometry x case x (k1, k2) x method x seed, plus the
    optimiser comparison, the GD2+6 comparison, Pareto fronts and the extended GA."""

    name: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")] = "sweep"
    geometries: list[GeometryName] = Field(min_length=1)
    cases: list[CaseName] = Field(default_factory=lambda: ["I", "II"], min_length=1)
    k1: list[NonNegativeFloat] = Field(default_factory=lambda: [0.1], min_length=1)
    k2: list[NonNegativeFloat] = Field(default_factory=lambda: [100.0, 10.0], min_length=1)
    methods: list[MethodName] = Field(default_factory=lambda: ["ga"], min_length=1)
    seeds: list[Seed] = Field(default_factory=lambda: [0], min_length=1)
    comparison: ComparisonSection = ComparisonSection(enabled=False)
    gd_comparison: GDComparisonSection = GDComparisonSection(enabled=False)
    pareto: ParetoSection = ParetoSection(enabled=False)
    extended: ExtendedSection = ExtendedSection(enabled=False)

    @field_validator("k1", "k2", "seeds", mode="before")
    @classmethod
    def _scalar_to_list(cls, v):
        return [v] if isinstance(v, (int, float)) and not isinstance(v, bool) else v

    @model_validator(mode="after")
    def _grid(self):
        for name in ("geometries", "cases", "k1", "k2", "methods", "seeds"):
            _unique(list(getattr(self, name)), name)
        for m in self.methods:
            for g in self.geometries:
                if m == "nsga2":
                    raise ValueError("methods: nsga2 is multi-objective; use the pareto section")
                _check_method_geometry(m, g, f"methods: {m} on {g}")
        if self.extended.enabled:
            _ga_settings({**self.ga, **self.extended.ga}, "extended.ga")
            for g in self.geometries:
                _check_method_geometry("ga", g, f"extended: the GA on {g}")
        return self
