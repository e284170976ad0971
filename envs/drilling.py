"""Drilling without a jig (``diffcell/DrillingForce-v0``): a JAX-native, batched environment core
(``reset(key) -> State``, ``step(state, action) -> State``, Brax / MuJoCo Playground style).

The plant is the reduced-order model the force/moment compensators were designed on (SPEC §1.4),
so that the classical controller and learned policies are compared on the same physics:

* **Robot**: the COMAU on its track (:func:`diffcell.robots.comau_smartsix_track`), kinematics from
  the DH table. The action is a pose correction ``dx = [dp, dphi]`` (TCP frame, m and rad) of the
  nominal pose ``T_nom``; ``T_nom · [Rot(dphi), dp]`` goes through one CLIK iteration per sample
  (:func:`diffcell.control.clik.pose_clik_step`) to joint references ``q_d``, which reach the
  joints through the delay line (``delay_steps``: 4 samples = 8 ms by default, or a range drawn per
  episode) and a second-order joint servo
  (``SERVO_WN``, ``SERVO_ZETA`` of :mod:`diffcell.control.force`, exact zero-order-hold
  discretisation). The position-controlled robot is taken as stiff against the contact forces
  (the identified q_d -> q dynamics do not depend on the load), as in the design model.
* **Panel** (elastic, SPEC §1.4): normal force ``K (penetration) + D (penetration rate)``, never
  pulling; tangential: the tip sticks at an anchor on the surface through a tangential stiffness
  ``K_t`` until ``|f_t| > mu f_n``, when the anchor slides (the distance it slides from the first
  contact point is the *skating*). A flat pressure foot of radius ``r_f`` (*assumed*) resists tilt
  with ``k_rot = K r_f^2 / 4`` (a uniform spring bed under a disc), saturated at ``r_f f_n``
  (edge contact).
* **F/T sensor** at the flange: the reading is the wrench the tool exerts on the sensor (the
  convention of :mod:`diffcell.calibration`): tool weight minus the contact wrench, plus optional
  bias and Gaussian noise. The observation uses the gravity-compensated reading
  (:func:`diffcell.calibration.compensate_payload` with the identified payload) transformed to the
  TCP: ``f_e`` (force the tool exerts on the panel) and the moment about the TCP, TCP axes. Moments
  are referred to the TCP (the end-effector frame) so that they measure the misalignment and
  not the lever arm of the tangential force; ``r x f`` at the flange is the tangential force loop's.
* **Drilling** (a drilling end-effector with its own feed behind a pressure foot, as the source's
  pneumatic unit): from ``cut_start_s`` on, while the foot thrust is at least ``thrust_fraction
  f_d``, the drill advances at ``feed_rate`` inside the end-effector and its cutting thrust
  ``cutting_thrust`` (*assumed*) pushes back on the robot along the drill axis -- a step
  disturbance of the normal loop; the hole is through at ``panel_thickness``: success if the limits
  held.

Episodes start ``approach_gap`` before the panel along the (misaligned) drill axis; the
misalignment between drill axis and panel normal is drawn per episode (axis uniform in the tool
x-y plane). Termination: thrust above ``max_force``, skating beyond ``max_skating``, angularity
beyond ``max_cut_angle_deg`` while cutting, or success; truncation at ``max_steps``.

Everything is pure JAX; batch with ``jax.vmap(env.reset)`` / ``jax.vmap(env.step)``.
Bad actions: NaN/inf entries are replaced by 0 and counted in ``metrics["invalid_action"]``;
finite actions are clipped to [-1, 1].
"""

from __future__ import annotations

import dataclasses
import math
import jax
import jax.numpy as jnp
import numpy as np

from diffcell.calibration import PayloadEstimate, STANDARD_GRAVITY, compensate_payload, payload_wrench
from diffcell.control.clik import pose_clik_step, rotvec_matrix
from diffcell.control.drilling import (ACTION_SIZE, ANGLE_SCALE, FORCE_SCALE, MOMENT_SCALE, OBS_SIZE,
                                       POSITION_SCALE)
from diffcell.control.force import SAMPLE_TIME, SERVO_WN, SERVO_ZETA
from diffcell.precision import full_matmul_precision
from diffcell.robots import comau_smartsix_track, fk, jacobian

__all__ = ["DrillingConfig", "EpisodeParams", "DrillingState", "DrillingEnv", "closed_loop", "OBS_SIZE",
           "ACTION_SIZE", "FORCE_SCALE", "MOMENT_SCALE", "POSITION_SCALE", "ANGLE_SCALE"]

# Drilling configurations found by `diffcell drill-config configs/cell/drill_{pointing,hanging}.yaml`
# (DH joints; the TCP is on the hole, the drill axis along the panel normal +y). The pointing
# optimum puts the track at 0.069 m, 7 cm from its limit; the track runs along the panel normal, so
# the environment moves it to 0.3 m and the hole (panel) 0.231 m further along +y with it: the
# arm pose is the optimum's, and the track keeps room for corrections in both directions.
HOME_Q = {
    "pointing": (0.3, 1.21793693, -0.87675668, -0.7980616, 1.29597988, 0.36725585, 3.2479022),
    "hanging": (0.99866923, -0.41425822, -2.44379673, 0.67689921, -1.65829272, -0.41132681, 6.4419736),
}
HOLE = {"pointing": (0.4, 1.83115256, 1.1), "hanging": (0.4, 1.2, 1.1)}

# The observation layout and scales are shared with the classical controller (a core object).


@dataclasses.dataclass(frozen=True)
class DrillingConfig:
    """Static environment configuration (hashable). SI units; ranges are (low, high) drawn
    uniformly per episode (domain randomisation); a range with low == high is fixed.

    Attributes:
      tool: ``"pointing"`` or ``"hanging"``; home_q: (7,) DH joints putting the TCP on the hole
        with the drill along the panel normal; hole: (3,) hole point (m); normal: (3,) drilling
        direction (into the panel).
      stiffness: panel normal stiffness K (N/m); tangential_ratio: K_t / K; damping_ratio: D / K (s);
        friction: mu; foot_radius: pressure-foot radius (m).
      force_setpoint: thrust set-point f_d (N); misalignment_deg: initial angle between drill axis
        and panel normal (deg).
      delay_steps: command delay (samples of dt): an int, or a range ``(low, high)`` of ints drawn
        uniformly per episode (both ends included). The delay line has the static length ``high``
        (one compiled program for every delay; ``vmap`` over envs with different delays) and the
        episode's delay ``d`` (:attr:`EpisodeParams.delay_steps`) selects which entry reaches the
        servo: the reference commanded ``d`` samples earlier. dt: sample time (s).
      sensor_noise: std of the F/T noise (force N, moment N·m); sensor_bias: max |bias| per axis
        (force N, moment N·m), drawn uniformly per episode and left in the compensated reading.
      tool_mass, tool_cog: payload (kg, m in flange axes) -- weight in the reading, removed by the
        identified payload.
      approach_gap: initial distance to the panel along the drill axis (m).
      cut_start_s, thrust_fraction, feed_rate, cutting_thrust, panel_thickness: drilling phase
        (s, -, m/s, N, m).
      max_force, max_skating, max_cut_angle_deg: termination limits (N, m, deg).
      max_steps: truncation.
      action_position, action_angle: bounds of the pose correction, |dp_i| and |dphi_i| (m, rad).
      residual: the action is a residual on top of the classical controller (scaled by
        ``residual_scale`` of the bounds).
      w_force, w_tangential, w_moment, w_angle, success_bonus, failure_penalty: reward terms.
      nominal_stiffness, nominal_foot_radius: what the classical controller's scaling assumes.
      physics: ``"reduced"`` (default: the reduced-order JAX plant of this module) or ``"mjx"``
        (each step advances the MJX scene of :mod:`diffcell.mjcf.cell`, see
        :mod:`diffcell.envs.mjx_plant`: the same panel and pressure foot built from joints and
        contacts, the servo on heavy joint armatures).
      mjx_impl: MJX's implementation of the ``"mjx"`` physics: ``"jax"`` (default: MJX-JAX,
        differentiable, any backend) or ``"warp"`` (MJX-Warp: MuJoCo Warp kernels behind the same
        ``mjx.step``, several times faster on NVIDIA GPUs, not differentiable; needs
        ``warp-lang``, the ``warp`` extra). mjx_worlds: with ``"warp"``, the most environments
        stepped together (MJX-Warp stores the contacts of the whole batch in one buffer of
        ``mjx_worlds`` x the scene's contact pairs; more envs than that overflow it, which Warp
        reports with a printed warning). The vector env sets it to its ``num_envs``.
    """

    tool: str = "pointing"
    home_q: tuple = HOME_Q["pointing"]
    hole: tuple = HOLE["pointing"]
    normal: tuple = (0.0, 1.0, 0.0)
    stiffness: tuple = (1.0e5, 1.0e5)
    tangential_ratio: float = 0.5
    damping_ratio: float = 2.0e-3
    friction: tuple = (0.5, 0.5)
    foot_radius: float = 0.03
    force_setpoint: tuple = (100.0, 100.0)
    misalignment_deg: tuple = (0.0, 15.0)
    delay_steps: int | tuple = 4
    dt: float = SAMPLE_TIME
    sensor_noise: tuple = (0.0, 0.0)
    sensor_bias: tuple = (0.0, 0.0)
    tool_mass: float = 3.0
    tool_cog: tuple = (0.0, 0.0, 0.12)
    approach_gap: float = 0.0002
    cut_start_s: float = 1.0
    thrust_fraction: float = 0.8
    feed_rate: float = 0.002
    cutting_thrust: float = 30.0
    panel_thickness: float = 0.004
    max_force: float = 600.0
    max_skating: float = 0.002
    max_cut_angle_deg: float = 2.0
    max_steps: int = 2000
    action_position: float = 0.02
    action_angle: float = 0.35
    residual: bool = False
    residual_scale: float = 0.1
    w_force: float = 1.0
    w_tangential: float = 1.0
    w_moment: float = 1.0
    w_angle: float = 1.0
    success_bonus: float = 10.0
    failure_penalty: float = 10.0
    nominal_stiffness: float = 1.0e5
    nominal_foot_radius: float = 0.03
    physics: str = "reduced"
    mjx_impl: str = "jax"
    mjx_worlds: int = 16384

    def __post_init__(self):
        d = self.delay_steps
        if isinstance(d, (list, tuple, np.ndarray)):
            d = tuple(d)
            if len(d) != 2 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in d) \
                    or not 0 <= d[0] <= d[1]:
                raise ValueError(f"DrillingConfig.delay_steps: expected an int >= 0 or a range (low, high) of ints "
                                 f"with 0 <= low <= high, got {self.delay_steps}")
            object.__setattr__(self, "delay_steps", (int(d[0]), int(d[1])))  # hashable, plain ints
        elif not isinstance(d, (int, np.integer)) or isinstance(d, bool):
            raise ValueError(f"DrillingConfig.delay_steps: expected an int >= 0 or a range (low, high) of ints, got {d!r}")
        for name in ("sensor_noise", "sensor_bias"):
            if not all(math.isfinite(v) and v >= 0 for v in getattr(self, name)) or len(getattr(self, name)) != 2:
                raise ValueError(f"DrillingConfig.{name}: expected (force N, moment N·m) >= 0, got {getattr(self, name)}")
        for name in ("stiffness", "friction", "force_setpoint", "misalignment_deg"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"DrillingConfig.{name}: expected a finite range low <= high, got {(lo, hi)}")
        if self.stiffness[0] <= 0 or self.force_setpoint[0] <= 0:
            raise ValueError("DrillingConfig: stiffness and force set-point must be positive")
        if not 0 <= self.misalignment_deg[1] < 45:
            raise ValueError("DrillingConfig.misalignment_deg must lie in [0, 45)")
        if self.delay_range[0] < 0 or self.max_steps < 1:
            raise ValueError("DrillingConfig: delay_steps >= 0 and max_steps >= 1 required")
        if self.physics not in ("reduced", "mjx"):
            raise ValueError(f"DrillingConfig.physics: expected 'reduced' or 'mjx', got {self.physics!r}")
        if self.mjx_impl not in ("jax", "warp"):
            raise ValueError(f"DrillingConfig.mjx_impl: expected 'jax' or 'warp', got {self.mjx_impl!r}")
        if isinstance(self.mjx_worlds, bool) or not isinstance(self.mjx_worlds, (int, np.integer)) \
                or self.mjx_worlds < 1:
            raise ValueError(f"DrillingConfig.mjx_worlds: expected an int >= 1, got {self.mjx_worlds!r}")
        if self.tool not in HOME_Q:
            raise ValueError(f"DrillingConfig.tool: expected 'pointing' or 'hanging', got {self.tool!r}")

    @property
    def delay_range(self) -> tuple[int, int]:
        """(low, high) of the per-episode command delay (samples); low == high for a fixed delay."""
        d = self.delay_steps
        return (int(d), int(d)) if not isinstance(d, tuple) else d

    @property
    def max_delay(self) -> int:
        """Static length of the delay line (samples): the largest delay of the range."""
        return self.delay_range[1]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EpisodeParams:
    """Per-episode randomised values (scalars unless noted)."""

    stiffness: jax.Array  # N/m
    friction: jax.Array
    force_setpoint: jax.Array  # N
    misalignment: jax.Array  # rad
    misalignment_axis: jax.Array  # rad, direction of the tilt axis in the tool x-y plane
    sensor_bias: jax.Array  # (6,) N, N·m
    offset: jax.Array  # (3,) m, lateral start offset from the hole axis (jig insertion; 0 here)
    delay_steps: jax.Array  # () int32, command delay of the episode (samples; <= config.max_delay)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DrillingState:
    """Environment state (a pytree; every leaf gains a leading axis under ``vmap``).

    Attributes:
      q, qd: (7,) joints (DH, rad/m) and rates; q_cmd: (7,) CLIK joint reference;
      delay: (max_delay, 7) joint references in flight (oldest first; ``delay[max_delay - d]`` was
        commanded ``d`` samples ago);
      T_nom: (4, 4) nominal TCP pose; anchor, anchor0: (3,) stick point and first contact point;
      contact_started: () bool; depth: () m drilled; cutting: () bool;
      wrench: (6,) compensated wrench at the TCP (f_e N, mu N·m, TCP axes);
      prev_action: (6,); obs: (24,); reward, done, terminated, truncated: ();
      step: () int; params: :class:`EpisodeParams`; key: PRNG key (noise);
      ctrl: compensator state of the embedded classical controller (residual mode);
      metrics: dict of () arrays (see :meth:`DrillingEnv.metrics_names`);
      phase, phase_t0: () int phase and its start time (s) (JigInsertion's insertion / drilling /
        extraction; always 0 here).
      physics: the ``mjx.Data`` of the MJX scene (``physics="mjx"``), else an empty () array (unused).
    """

    q: jax.Array
    qd: jax.Array
    q_cmd: jax.Array
    delay: jax.Array
    T_nom: jax.Array
    anchor: jax.Array
    anchor0: jax.Array
    contact_started: jax.Array
    depth: jax.Array
    cutting: jax.Array
    wrench: jax.Array
    prev_action: jax.Array
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    step: jax.Array
    params: EpisodeParams
    key: jax.Array
    ctrl: jax.Array
    metrics: dict
    phase: jax.Array
    phase_t0: jax.Array
    physics: object = None


def _servo_matrices(wn: float, zeta: float, dt: float):
    """Exact ZOH discretisation of ``q'' = wn^2 (u - q) - 2 zeta wn q'``: (2, 2), (2,)."""
    from scipy.linalg import expm

    A = np.array([[0.0, 1.0], [-wn * wn, -2 * zeta * wn]])
    B = np.array([0.0, wn * wn])
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = A, B
    E = expm(M * dt)
    return E[:2, :2], E[:2, 2]


def _uniform(key, rng, shape=()):
    lo, hi = rng
    return jax.random.uniform(key, shape, minval=lo, maxval=hi)


class DrillingEnv:
    """JAX-native drilling environment (pure functions of :class:`DrillingState`).

    ``reset(key) -> DrillingState``; ``step(state, action (6,)) -> DrillingState`` (a finished
    state is returned unchanged: reset it). Observation (24,): compensated wrench at the TCP /
    scales (6), set-points / scales (6), TCP pose relative to the nominal pose (position / 1 cm,
    orientation error / 0.1 rad, TCP axes) (6), previous action (6). Action (6,): pose
    correction in [-1, 1], times ``action_position`` (m) and ``action_angle`` (rad).
    """

    def __init__(self, config: DrillingConfig = DrillingConfig(), dtype=jnp.float32):
        self.config = c = config
        self.dtype = dtype
        self.robot = jax.tree_util.tree_map(
            lambda x: jnp.asarray(x, dtype) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) else x,
            comau_smartsix_track(c.tool))
        Ad, Bd = _servo_matrices(SERVO_WN, SERVO_ZETA, c.dt)
        self._Ad, self._Bd = jnp.asarray(Ad, dtype), jnp.asarray(Bd, dtype)
        self._home_q = jnp.asarray(c.home_q, dtype)
        self._hole = jnp.asarray(c.hole, dtype)
        n = np.asarray(c.normal, float)
        self._n = jnp.asarray(n / np.linalg.norm(n), dtype)
        self._T_home = fk(self.robot, self._home_q)
        self._payload = PayloadEstimate(mass=jnp.asarray(c.tool_mass, dtype), center_of_gravity=jnp.asarray(c.tool_cog, dtype),
                                        residual_rms=jnp.asarray(0.0, dtype), condition=jnp.asarray(1.0, dtype))
        self._bounds = jnp.asarray([c.action_position] * 3 + [c.action_angle] * 3, dtype)
        self._plant = None
        if c.physics == "mjx":
            from diffcell.envs.mjx_plant import MjxPlant

            self._plant = MjxPlant.build(c, self.robot, dtype, foot=True)
            self._payload = self._plant.payload  # the model's tool body (an exact identification)
        if c.residual:
            from diffcell.control.drilling import ClassicalController

            self._classical = ClassicalController.for_env(c, dtype)
        else:
            self._classical = None

    # ------------------------------------------------------------------ spaces
    observation_size = OBS_SIZE
    action_size = ACTION_SIZE

    @staticmethod
    def metrics_names() -> tuple[str, ...]:
        return ("force_error_N", "tangential_N", "moment_Nm", "misalignment_deg", "skating_mm", "depth_mm",
                "thrust_N", "success", "invalid_action", "time_s", "in_contact")

    # ------------------------------------------------------------------ physics
    def _params(self, key) -> EpisodeParams:
        c = self.config
        k = jax.random.split(key, 7)
        return EpisodeParams(
            stiffness=_uniform(k[0], c.stiffness).astype(self.dtype),
            friction=_uniform(k[1], c.friction).astype(self.dtype),
            force_setpoint=_uniform(k[2], c.force_setpoint).astype(self.dtype),
            misalignment=jnp.deg2rad(_uniform(k[3], c.misalignment_deg)).astype(self.dtype),
            misalignment_axis=jax.random.uniform(k[4], (), minval=0.0, maxval=2 * jnp.pi).astype(self.dtype),
            sensor_bias=(jax.random.uniform(k[5], (6,), minval=-1.0, maxval=1.0)
                         * jnp.asarray([c.sensor_bias[0]] * 3 + [c.sensor_bias[1]] * 3)).astype(self.dtype),
            offset=self._draw_offset(k[6]),
            delay_steps=self._draw_delay(key),
        )

    def _draw_delay(self, key):
        """The episode's command delay () int32 (samples). Its own key (``fold_in``), so that the
        other draws of a seed are those of a fixed-delay config."""
        lo, hi = self.config.delay_range
        if lo == hi:
            return jnp.asarray(lo, jnp.int32)
        return jax.random.randint(jax.random.fold_in(key, 7), (), lo, hi + 1, jnp.int32)

    def _draw_offset(self, key):
        return jnp.zeros(3, self.dtype)

    def _approach_point(self, params):
        """Point the drill axis aims at when the episode starts (the hole)."""
        return self._hole

    def _contact(self, T, v_tip, anchor, started, cut_thrust, params):
        """Contact wrench on the panel and the new anchor. Returns (f_e (3,) world N,
        m_foot (3,) world N·m moment the tool exerts on the panel about the tip, anchor, in_contact)."""
        c, n = self.config, self._n
        p, z = T[:3, 3], T[:3, 2]
        pen = jnp.dot(p - self._hole, n)
        in_contact = pen > 0
        K = params.stiffness
        f_n = jnp.where(in_contact, jnp.maximum(K * pen + c.damping_ratio * K * jnp.dot(v_tip, n), 0.0), 0.0)
        p_t = p - jnp.dot(p - self._hole, n) * n
        anchor = jnp.where(started, anchor, p_t)
        Kt = c.tangential_ratio * K
        f_t = Kt * (p_t - anchor)  # force the tool exerts on the panel, tangential
        limit = params.friction * f_n
        mag = jnp.sqrt(jnp.sum(f_t**2) + 1e-18)
        slip = mag > limit
        scale = jnp.where(slip, limit / mag, 1.0)
        f_t = f_t * scale
        anchor = jnp.where(slip, p_t - f_t / Kt, anchor)
        f_t = jnp.where(in_contact, f_t, 0.0)
        # Pressure foot: the tool pushes the panel with a moment about the tip that tilts it
        # towards the drill axis (reaction of the restoring moment), bounded by edge contact.
        tilt = jnp.cross(n, z)  # sin(angle) about the axis that takes n to z
        k_rot = K * c.foot_radius**2 / 4.0
        m_foot = k_rot * tilt
        m_mag = jnp.sqrt(jnp.sum(m_foot**2) + 1e-18)
        m_max = c.foot_radius * f_n
        m_foot = jnp.where(in_contact, m_foot * jnp.minimum(1.0, m_max / m_mag), 0.0)
        # The drill's cutting thrust acts along the drill axis on top of the foot force.
        return n * f_n + f_t + z * jnp.where(in_contact, cut_thrust, 0.0), m_foot, anchor, in_contact

    def _measure(self, T, f_e, m_tip, params, key):
        """Compensated wrench at the TCP (6,) from the flange sensor reading (TCP axes)."""
        tool = self.robot.tool
        R = T[:3, :3]
        R_s = R @ tool[:3, :3].T  # flange (sensor) orientation
        r_s = tool[:3, 3]  # TCP in sensor axes
        f_s = R_s.T @ f_e
        mu_s = R_s.T @ m_tip + jnp.cross(r_s, f_s)  # moment the tool exerts about the sensor
        reading = payload_wrench(R_s, self._payload.mass, self._payload.center_of_gravity, STANDARD_GRAVITY) \
            - jnp.concatenate([f_s, mu_s])
        return self._compensated(R_s, reading + self._sensor_error(params, key))

    def _sensor_error(self, params, key):
        """Bias + Gaussian noise of the F/T reading (6,)."""
        c = self.config
        noise = jax.random.normal(key, (6,), self.dtype) * jnp.asarray([c.sensor_noise[0]] * 3 + [c.sensor_noise[1]] * 3, self.dtype)
        return params.sensor_bias + noise

    def _compensated(self, R_s, reading):
        """Gravity-compensated reading (6,) -> contact wrench at the TCP (f_e N, mu N·m, TCP axes)."""
        tool = self.robot.tool
        r_s = tool[:3, 3]  # TCP in sensor axes
        w = -compensate_payload(R_s, reading, self._payload, STANDARD_GRAVITY)  # = contact wrench f_e, mu_e (sensor)
        f, mu = w[:3], w[3:]
        mu_tcp = mu - jnp.cross(r_s, f)
        Rt = tool[:3, :3]
        return jnp.concatenate([Rt.T @ f, Rt.T @ mu_tcp])

    def _observe(self, T, T_nom, wrench, f_d, prev_action):
        dp = T_nom[:3, :3].T @ (T[:3, 3] - T_nom[:3, 3])
        Rrel = T_nom[:3, :3].T @ T[:3, :3]
        dphi = 0.5 * jnp.array([Rrel[2, 1] - Rrel[1, 2], Rrel[0, 2] - Rrel[2, 0], Rrel[1, 0] - Rrel[0, 1]])
        scale_w = jnp.asarray([FORCE_SCALE] * 3 + [MOMENT_SCALE] * 3, self.dtype)
        setpoints = jnp.zeros(6, self.dtype).at[2].set(f_d)
        return jnp.concatenate([wrench / scale_w, setpoints / scale_w, dp / POSITION_SCALE, dphi / ANGLE_SCALE,
                                prev_action]).astype(self.dtype)

    # ------------------------------------------------------------------ API
    @full_matmul_precision
    def reset(self, key, overrides: dict | None = None) -> DrillingState:
        """New episode: randomised parameters, misaligned start pose ``approach_gap`` off the panel.

        ``overrides`` replaces drawn :class:`EpisodeParams` fields (e.g. ``{"force_setpoint": 100.,
        "misalignment": 0.1}``, SI units) -- how a scenario grid is evaluated under ``vmap``.
        """
        c = self.config
        k_par, k_noise, k_next = jax.random.split(key, 3)
        params = self._params(k_par)
        if overrides:
            unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(EpisodeParams)})
            if unknown:
                raise TypeError(f"{type(self).__name__}.reset: unknown override(s) {unknown}")
            params = dataclasses.replace(params, **{k: jnp.asarray(v, getattr(params, k).dtype)
                                                    for k, v in overrides.items()})
        # A delay beyond the line's static length cannot be represented (clipped; under jit no error).
        params = dataclasses.replace(params, delay_steps=jnp.clip(params.delay_steps, 0, c.max_delay))
        a = params.misalignment_axis
        tilt = rotvec_matrix(params.misalignment * jnp.stack([jnp.cos(a), jnp.sin(a), jnp.zeros_like(a)]))
        R0 = self._T_home[:3, :3] @ tilt
        z0 = R0[:, 2]
        gap = c.approach_gap
        if self._plant is not None and self._plant.foot:  # the MJX foot's lowest sphere clears the panel by the gap
            from diffcell.mjcf.cell import FOOT_POINTS

            a_i = 2 * jnp.pi * jnp.arange(FOOT_POINTS) / FOOT_POINTS
            rim = c.foot_radius * jnp.stack([jnp.cos(a_i), jnp.sin(a_i), jnp.zeros_like(a_i)], axis=1).astype(self.dtype)
            gap = gap + jnp.maximum(0.0, jnp.max(rim @ R0.T @ self._n))
        p0 = self._approach_point(params) - gap * z0 / jnp.dot(z0, self._n)
        T_nom = jnp.eye(4, dtype=self.dtype).at[:3, :3].set(R0).at[:3, 3].set(p0)
        q = jax.lax.fori_loop(0, 30, lambda i, q: pose_clik_step(self.robot, q, T_nom), self._home_q)
        T = fk(self.robot, q)
        T_nom = T  # what the robot believes it is aligned with: its actual start pose
        zeros3 = jnp.zeros(3, self.dtype)
        wrench = self._measure(T, zeros3, zeros3, params, k_noise)
        prev = jnp.zeros(ACTION_SIZE, self.dtype)
        metrics = {name: jnp.zeros((), self.dtype) for name in self.metrics_names()}
        metrics["misalignment_deg"] = jnp.rad2deg(jnp.arccos(jnp.clip(jnp.dot(T[:3, 2], self._n), -1.0, 1.0)))
        ctrl = self._classical.init() if self._classical is not None else jnp.zeros((), self.dtype)
        return DrillingState(
            q=q, qd=jnp.zeros_like(q), q_cmd=q, delay=jnp.tile(q, (c.max_delay, 1)), T_nom=T_nom,
            anchor=zeros3, anchor0=zeros3, contact_started=jnp.asarray(False), depth=jnp.zeros((), self.dtype),
            cutting=jnp.asarray(False), wrench=wrench, prev_action=prev,
            obs=self._observe(T, T_nom, wrench, params.force_setpoint, prev),
            reward=jnp.zeros((), self.dtype), done=jnp.asarray(False), terminated=jnp.asarray(False),
            truncated=jnp.asarray(False), step=jnp.zeros((), jnp.int32), params=params, key=k_next, ctrl=ctrl,
            metrics=metrics, phase=jnp.zeros((), jnp.int32), phase_t0=jnp.zeros((), self.dtype),
            physics=self._plant.reset(q) if self._plant is not None else jnp.zeros((), self.dtype))

    def _actuate(self, state: DrillingState, action):
        """Action -> pose correction -> CLIK -> delay line -> servo (reduced order). Returns
        (action used, invalid flag, ctrl state, q_cmd, delay, q, qd)."""
        action, invalid, ctrl, q_cmd, delay, q_ref = self._command(state, action)
        q = self._Ad[0, 0] * state.q + self._Ad[0, 1] * state.qd + self._Bd[0] * q_ref
        qd = self._Ad[1, 0] * state.q + self._Ad[1, 1] * state.qd + self._Bd[1] * q_ref
        return action, invalid, ctrl, q_cmd, delay, q, qd

    def _command(self, state: DrillingState, action):
        """Action -> pose correction -> CLIK -> delay line. Returns
        (action used, invalid flag, ctrl state, q_cmd, delay, q_ref: the joint reference reaching
        the servo this sample)."""
        c = self.config
        action = jnp.asarray(action, self.dtype)
        finite = jnp.isfinite(action)
        invalid = jnp.any(~finite)
        action = jnp.clip(jnp.where(finite, action, 0.0), -1.0, 1.0)
        ctrl = state.ctrl
        if self._classical is not None:
            base, ctrl = self._classical(state.ctrl, state.obs)
            dx = (base + c.residual_scale * action) * self._bounds
        else:
            dx = action * self._bounds
        # Pose correction in the TCP frame -> CLIK -> delay line -> joint servo.
        dT = jnp.eye(4, dtype=self.dtype).at[:3, :3].set(rotvec_matrix(dx[3:])).at[:3, 3].set(dx[:3])
        T_cmd = state.T_nom @ dT
        q_cmd = pose_clik_step(self.robot, state.q_cmd, T_cmd)
        # Delay line: line[max - j] was commanded j samples ago (line[max] = this sample's
        # q_cmd); the episode's delay d picks line[max - d] -- one static length for all delays.
        lo, hi = c.delay_range
        line = jnp.concatenate([state.delay, q_cmd[None]], axis=0)
        if lo == hi:
            q_ref = line[0]
        else:
            q_ref = jax.lax.dynamic_index_in_dim(line, hi - state.params.delay_steps, keepdims=False)
        delay = line[1:]
        return action, invalid, ctrl, q_cmd, delay, q_ref

    @full_matmul_precision
    def step(self, state: DrillingState, action) -> DrillingState:
        """Advance one sample (dt). ``action`` (6,) in [-1, 1]; non-finite entries count as 0."""
        c = self.config
        params = state.params
        cut_thrust = jnp.where(state.cutting & (state.depth < c.panel_thickness), c.cutting_thrust, 0.0)
        key, k_noise = jax.random.split(state.key)
        physics = state.physics
        if self._plant is None:
            action, invalid, ctrl, q_cmd, delay, q, qd = self._actuate(state, action)
            T = fk(self.robot, q)
            v_tip = jacobian(self.robot, q)[:3] @ qd
            f_e, m_tip, anchor, in_contact = self._contact(T, v_tip, state.anchor, state.contact_started, cut_thrust,
                                                           params)
            wrench = self._measure(T, f_e, m_tip, params, k_noise)
        else:
            action, invalid, ctrl, q_cmd, delay, q_ref = self._command(state, action)
            physics, q, qd, T, R_s, reading, shift, in_contact = self._plant.step(
                state.physics, q_ref, cut_thrust, params.stiffness, params.friction)
            q, qd, T, R_s, reading, shift = (x.astype(self.dtype) for x in (q, qd, T, R_s, reading, shift))
            f_e = R_s @ -compensate_payload(R_s, reading, self._payload, STANDARD_GRAVITY)[:3]  # on the panel, world
            # The tip on the panel plane, relative to the panel material (its mount's tangential
            # displacement removed): skating is slip, not the elastic stick displacement.
            p_t = T[:3, 3] - jnp.dot(T[:3, 3] - self._hole, self._n) * self._n
            anchor = p_t - (shift - jnp.dot(shift, self._n) * self._n)
            wrench = self._compensated(R_s, reading + self._sensor_error(params, k_noise))
        first = in_contact & ~state.contact_started
        anchor0 = jnp.where(first, anchor, state.anchor0)
        started = state.contact_started | in_contact
        # Drilling phase: the drill advances while the thrust suffices.
        t = (state.step + 1).astype(self.dtype) * c.dt
        f_n = jnp.dot(f_e, self._n)
        cutting = (t >= c.cut_start_s) & (f_n >= c.thrust_fraction * params.force_setpoint)
        depth = state.depth + jnp.where(cutting, c.feed_rate * c.dt, 0.0)
        angle = jnp.arccos(jnp.clip(jnp.dot(T[:3, 2], self._n), -1.0, 1.0))
        skating = jnp.where(started, jnp.sqrt(jnp.sum((anchor - anchor0) ** 2)), 0.0)
        # Errors, reward, termination.
        f_d = params.force_setpoint
        e_force = jnp.abs(wrench[2] - f_d) * started
        e_tan = jnp.sqrt(wrench[0] ** 2 + wrench[1] ** 2)
        e_mom = jnp.sqrt(wrench[3] ** 2 + wrench[4] ** 2)
        success = depth >= c.panel_thickness
        failed = (f_n > c.max_force) | (skating > c.max_skating) | \
            ((state.cutting | cutting) & (angle > jnp.deg2rad(c.max_cut_angle_deg)))
        terminated = success | failed
        step = state.step + 1
        truncated = (step >= c.max_steps) & ~terminated
        cost = (c.w_force * e_force / f_d + c.w_tangential * e_tan / 10.0 + c.w_moment * e_mom / 1.0
                + c.w_angle * angle / jnp.deg2rad(2.0))
        reward = -cost * c.dt + c.success_bonus * success - c.failure_penalty * (failed & ~success)
        obs = self._observe(T, state.T_nom, wrench, f_d, action)
        metrics = {
            "force_error_N": wrench[2] - f_d, "tangential_N": e_tan, "moment_Nm": e_mom,
            "misalignment_deg": jnp.rad2deg(angle), "skating_mm": skating * 1e3, "depth_mm": depth * 1e3,
            "thrust_N": f_n, "success": success.astype(self.dtype),
            "invalid_action": state.metrics["invalid_action"] + invalid.astype(self.dtype),
            "time_s": t, "in_contact": in_contact.astype(self.dtype),
        }
        metrics = {k: jnp.asarray(v, self.dtype) for k, v in metrics.items()}
        new = DrillingState(
            q=q, qd=qd, q_cmd=q_cmd, delay=delay, T_nom=state.T_nom, anchor=anchor, anchor0=anchor0,
            contact_started=started, depth=depth, cutting=state.cutting | cutting, wrench=wrench,
            prev_action=action, obs=obs, reward=reward.astype(self.dtype), done=terminated | truncated,
            terminated=terminated, truncated=truncated, step=step, params=params, key=key, ctrl=ctrl,
            metrics=metrics, phase=state.phase, phase_t0=state.phase_t0, physics=physics)
        # A finished episode stays put until it is reset (no stepping past the end).
        return select_states(state.done, state, new)


def select_states(done, on_true, on_false):
    """``where(done, on_true, on_false)`` leaf by leaf over two env states (any pytrees of the
    same structure) of ONE environment: ``done`` is a () bool (inside ``vmap`` for a batch:
    ``jax.vmap(select_states)(done (B,), a, b)``). An MJX ``Data`` in the states goes through
    its own ``Data.where``: MJX-Warp keeps the contacts of the whole batch in shared buffers
    that a plain ``where`` would mix up; for MJX-JAX it is the plain ``where``."""
    is_data = lambda x: hasattr(x, "where") and hasattr(x, "qpos")  # noqa: E731  (mjx.Data)
    pick = lambda t, f: f.where(done, t) if is_data(f) else jnp.where(done, t, f)  # noqa: E731
    return jax.tree_util.tree_map(pick, on_true, on_false, is_leaf=is_data)


def closed_loop(env: DrillingEnv, controller, keys, steps: int) -> DrillingState:
    """Reset a batch of envs and step them ``steps`` samples under a policy with state, e.g. the
    :class:`~diffcell.control.drilling.ClassicalController` (``init(batch_shape)``,
    ``(state, obs) -> (action, state)``), all inside one ``lax.scan``.

    Args:
      env: the env (or :class:`~diffcell.envs.jig.JigInsertionEnv`).
      controller: the batched policy.
      keys: (B, 2) PRNG keys, one episode each.
      steps: samples of ``env.dt``.

    Returns:
      The batched final state (episodes that ended stay at their last state).
    """
    s = jax.vmap(env.reset)(keys)
    c = controller.init((keys.shape[0],))

    def body(carry, _):
        s, c = carry
        a, c = controller(c, s.obs)
        return (jax.vmap(env.step)(s, a), c), None

    (s, _), _ = jax.lax.scan(body, (s, c), None, length=steps)
    return s
