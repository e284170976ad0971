"""``diffcell/ThermalMonitoring-v0``: thermographic monitoring of drilling by visual servoing
(SPEC §4.4), as a JAX-native core and thin Gymnasium adapters.

Core (:class:`ThermalMonitoring`): pure ``reset(key) -> ThermalState`` and
``step(state, action) -> ThermalState`` (Brax / MuJoCo Playground style), ``jit``/``vmap``-able.

* Robot: the Yaskawa SIA5F (``diffcell.robots.yaskawa_sia5f``), base 0.81 m above the world
  origin, camera frame = flange frame. Kinematic model: the joint-velocity command is tracked
  exactly (first-order integration ``q+ = q + dt q'``), as for a robot under a fast joint-velocity
  servo. The SIA5F datasheet limits assumed in ``robots.py`` are *not* enforced: SPEC's own
  desired configuration has U = 135 deg (> 130 deg) and its start pose needs B = 157 deg; the
  env reports ``joint_limit_violation`` in ``info`` instead.
* Action (7,) in [-1, 1]: joint velocities as fractions of the 200 deg/s limits (clipped).
* Observation (``OBS_SIZE`` = 36,): ellipse (5, normalised), three points (6, px), FOV mean (2, px)
  and variance (2, px^2), visible flag, maximum temperature (degC), q (7), q' (7), obstacle
  distance (m), obstacle centre (3, world m), time (s); see
  :data:`diffcell.control.servoing.OBS_FIELDS`. With ``render_image`` the features come from the
  synthetic thermal image processed by the JAX pipeline, and the state also carries the image.
* Features without rendering are the exact image of the ring (the heated region's nominal
  isotherm, a 3-D circle) -- present whatever the temperature, as a tracker would hold them; the
  maximum temperature is the spot's temperature while the hole is in view, ambient otherwise.
  With rendering they exist only while the spot is hotter than ambient by ``contrast_k``.
* Reward: ``-w_feature (|s_m - s_m*| / 100 px + |s_v - s_v*| / s_v*) - w_axis angle (rad)
  - w_clearance max(0, 1 - d / clearance) - w_smooth |a - a_prev|^2 - w_lost (1 - in view)
  - w_collision [collision]`` (weights *assumed*, :class:`ThermalParams`).
* Termination: collision (obstacle distance below ``safety_radius``) or the ring out of view
  longer than ``max_lost_time`` after ``lost_grace`` s (the start trajectory, during which the
  ring may be outside the narrow PI450 view); truncation at ``episode_time``.
* Obstacle: a sphere approaching, passing and leaving a point of the arm (:class:`ObstaclePath`),
  closest at ``t_c``. Scenarios: ``"link3"`` (case 1, the upper arm), ``"link6"`` (case 2, the
  wrist), ``"random"`` (random link point, side, direction, miss distance, retreat, period, speed
  and timing,
  for training).

Gymnasium: :class:`ThermalMonitoringEnv` (single env, numpy in and out) and
:class:`ThermalMonitoringVectorEnv` (the batched core, ``vector_entry_point``; next-step
autoreset).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from diffcell.control import servoing as sv
from diffcell.control import tasks
from diffcell.precision import full_matmul_precision
from diffcell.robots import SerialRobot, fk, joint_frames, within_limits, yaskawa_sia5f
from diffcell.vision import camera as vcam
from diffcell.vision import image as vimg
from diffcell.vision import thermal as vth

__all__ = ["ThermalParams", "ObstaclePath", "ThermalState", "ThermalMonitoring", "SCENARIOS",
           "ThermalMonitoringEnv", "ThermalMonitoringVectorEnv"]

SCENARIOS = ("link3", "link6", "random")


@dataclasses.dataclass(frozen=True)
class ThermalParams:
    """Static settings of the monitoring env (SI; *assumed* where SPEC is silent)."""

    scenario: str = "link3"
    dt: float = 0.01
    episode_time: float = 20.0
    camera: str = "sim"  # "sim" (1024 x 1024, f = 800) or "pi450" (382 x 288)
    render_image: bool = False
    grey_range: tuple[float, float] = (15.0, 70.0)  # degC, the camera's fixed radiometric span
    contrast_k: float = 5.0
    safety_radius: float = 0.10
    obstacle_radius: float = 0.05
    max_lost_time: float = 2.0
    lost_grace: float = 3.0  # s: the start trajectory; the ring may be out of the PI450's view
    init_noise: float = 0.0
    w_feature: float = 1.0
    w_axis: float = 1.0
    w_clearance: float = 1.0
    clearance: float = 0.3
    w_smooth: float = 0.01
    w_lost: float = 1.0
    w_collision: float = 100.0
    heat: vth.HeatModel = vth.HeatModel()

    def __post_init__(self):
        if self.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {self.scenario!r}; expected one of {SCENARIOS}")
        if self.camera not in ("sim", "pi450"):
            raise ValueError(f"unknown camera {self.camera!r}; expected 'sim' or 'pi450'")
        if not (0 < self.dt <= 0.1) or self.episode_time < self.dt:
            raise ValueError("need 0 < dt <= 0.1 s and episode_time >= dt")
        if self.safety_radius < 0 or self.obstacle_radius < 0 or self.max_lost_time <= 0:
            raise ValueError("safety_radius and obstacle_radius must be >= 0, max_lost_time > 0")

    @property
    def max_steps(self) -> int:
        return int(round(self.episode_time / self.dt))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ObstaclePath:
    """Sphere path: an approach-and-retreat along ``n`` plus a constant-velocity pass along ``w``,

    ``O(t) = target + (miss + retreat (1 - cos(2 pi (t - t_closest) / period))) n
    + speed (t - t_closest) w``.

    ``n`` (3,) unit, the side the obstacle comes from; ``w`` (3,) unit, orthogonal to ``n``; the
    centre is ``miss`` m from ``target`` at ``t_closest`` s and up to ``2 retreat`` m farther away
    along ``n`` half a period before and after.
    """

    target: jax.Array
    normal: jax.Array
    miss: jax.Array
    retreat: jax.Array
    period: jax.Array
    sweep: jax.Array
    speed: jax.Array
    t_closest: jax.Array

    def position(self, t):
        tau = t - self.t_closest
        r = self.miss + self.retreat * (1.0 - jnp.cos(2 * jnp.pi * tau / self.period))
        return self.target + r * self.normal + self.speed * tau * self.sweep


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ThermalState:
    """Env state (a pytree). ``obs`` (OBS_SIZE,), ``image`` (H, W) degC or (0, 0), ``info`` metrics."""

    q: jax.Array
    qd: jax.Array
    time: jax.Array
    step_count: jax.Array
    heat: jax.Array
    path: ObstaclePath
    lost_time: jax.Array
    prev_action: jax.Array
    key: jax.Array
    obs: jax.Array
    image: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    info: dict


class ThermalMonitoring:
    """JAX-native core. ``reset(key)`` and ``step(state, action)`` are pure; jit/vmap them."""

    def __init__(self, params: ThermalParams = ThermalParams(), robot: SerialRobot | None = None):
        self.params = params
        self.robot = robot or yaskawa_sia5f()
        self.camera = vcam.sim_camera() if params.camera == "sim" else vcam.pi450()
        self.scene = sv.thesis_scene(self.robot, self.camera)
        self.Ad, self.Bd = vth.heat_filter_matrices(params.heat, params.dt)
        self.q_start = sv.pose_ik(self.robot, self.scene.x_start, self.scene.q_desired)
        frames = joint_frames(self.robot, self.scene.q_desired)[:, :3, 3]
        self._link_points = {"link3": 0.5 * (frames[2] + frames[3]), "link6": frames[6]}
        self._segments = jnp.stack([frames[:-1], frames[1:]], 1)
        self.observation_size = sv.OBS_SIZE
        self.action_size = self.robot.dof

    # ------------------------------------------------------------------ scenarios
    def obstacle_path(self, key, scenario: str | None = None) -> ObstaclePath:
        """The obstacle path of a named case, or a random one (``key`` used for ``"random"``)."""
        scenario = scenario or self.params.scenario
        p = self.params
        dtype = self.scene.hole.dtype
        a = lambda x: jnp.asarray(np.asarray(x, float) / (np.linalg.norm(x) if np.ndim(x) else 1.0), dtype)
        # the centre passes 3 cm outside the obstacle radius from the arm's skeleton at q_d (the
        # surface would come within 3 cm, below the safety radius, if the arm did not react)
        miss = p.obstacle_radius + 0.03
        # The named cases approach and retreat (peak speed pi 0.3 / 12 = 0.08 m/s), closest at 13.5 s,
        # during the second drilling pulse, 0.68 m away at the start.
        if scenario in ("link3", "link6"):
            side = a([0.0, 1.0, 0.0]) if scenario == "link3" else a([0.0, 1.0, -1.0])
            return ObstaclePath(self._link_points[scenario], side, a(miss), a(0.3), a(24.0),
                                a([1.0, 0.0, 0.0]), a(0.0), a(13.5))
        k = jax.random.split(key, 9)
        seg = self._segments[jax.random.choice(k[0], jnp.array([2, 4, 6]))]
        target = seg[0] + jax.random.uniform(k[1], (), dtype) * (seg[1] - seg[0])
        n = jax.random.normal(k[2], (3,), dtype)
        n = n.at[0].set(-jnp.abs(n[0]))  # come from the robot's side of the panel
        n = n / jnp.linalg.norm(n)
        w = jax.random.normal(k[3], (3,), dtype)
        w = w - (w @ n) * n
        w = w / jnp.linalg.norm(w)
        speed = jax.random.uniform(k[4], (), dtype, 0.0, 0.08)
        tc = jax.random.uniform(k[5], (), dtype, 4.0, 18.0)
        miss_r = p.obstacle_radius + jax.random.uniform(k[6], (), dtype, 0.0, 0.1)
        retreat = jax.random.uniform(k[7], (), dtype, 0.1, 0.4)
        period = jax.random.uniform(k[8], (), dtype, 16.0, 40.0)
        return ObstaclePath(target, n, miss_r, retreat, period, w, speed, tc)

    # ------------------------------------------------------------------ observation
    def _observe(self, q, qd, t, heat, obstacle, key):
        p, sc, cam = self.params, self.scene, self.camera
        T = fk(self.robot, q)
        rf = sv.ring_features(cam, T, sc.hole, sc.panel_normal, sc.ring_radius)
        if p.render_image:
            img = vth.render_thermal_image(p.heat, cam, T, sc.panel_point, sc.panel_normal, sc.hole, heat[0],
                                           vth.spot_sigma(p.heat, t), key)
            out = vimg.process_thermal_image(img, cam, *p.grey_range)
            t_max = out["t_max"]
            visible = out["ellipse_valid"] & (t_max - p.heat.ambient > p.contrast_k)
            s_e = jnp.where(visible, out["ellipse"], 0.0)
            points = jnp.where(visible, cam_points(cam, s_e), 0.0)
            mean, var = jnp.where(visible, out["mean"], 0.0), jnp.where(visible, out["variance"], 0.0)
        else:
            img = jnp.zeros((0, 0), q.dtype)
            visible = rf["visible"]
            s_e, points, mean, var = rf["ellipse"], rf["points"].reshape(-1), rf["mean"], rf["variance"]
            t_max = jnp.where(rf["hole_in_view"], heat[0], p.heat.ambient)
        _, _, dist = tasks.closest_link_point(self.robot, q, obstacle, p.obstacle_radius)
        obs = sv.join_observation({"ellipse": s_e, "points": points, "mean": mean, "variance": var,
                                   "visible": visible.astype(q.dtype), "t_max": t_max, "q": q, "qd": qd,
                                   "distance": dist, "obstacle": obstacle, "time": t})
        axis_deg = jnp.degrees(jnp.arccos(jnp.clip(-(T[:3, 2] @ sc.panel_normal), -1.0, 1.0)))
        metrics = {"distance": dist, "in_view": rf["visible"],
                   "feature_error_px": jnp.where(rf["visible"], jnp.linalg.norm(rf["mean"] - sc.s_m_des), 0.0),
                   "variance_error_px2": jnp.where(rf["visible"], jnp.linalg.norm(rf["variance"] - sc.s_v_des), 0.0),
                   "optical_axis_deg": axis_deg, "drilling": heat[0] > sv_switch(),
                   "joint_speed_deg_s": jnp.degrees(jnp.max(jnp.abs(qd))), "temperature": heat[0],
                   "joint_limit_violation": ~within_limits(self.robot, q)}
        return obs, img, metrics

    def _reward(self, obs, metrics, action, prev_action, collided):
        p, sc = self.params, self.scene
        o = sv.split_observation(obs)
        vis = o["visible"]
        feat = vis * (jnp.linalg.norm(o["mean"] - sc.s_m_des) / 100.0
                      + jnp.linalg.norm(o["variance"] - sc.s_v_des) / jnp.linalg.norm(sc.s_v_des))
        return (-p.w_feature * feat - p.w_axis * jnp.radians(metrics["optical_axis_deg"])
                - p.w_clearance * jnp.maximum(0.0, 1.0 - metrics["distance"] / p.clearance)
                - p.w_smooth * jnp.sum((action - prev_action) ** 2)
                - p.w_lost * (1.0 - metrics["in_view"]) - p.w_collision * collided)

    # ------------------------------------------------------------------ core API
    @full_matmul_precision
    def reset(self, key, path: ObstaclePath | None = None) -> ThermalState:
        """Initial state; ``path`` overrides the scenario's obstacle path (one compiled program
        can then run every case)."""
        p = self.params
        dtype = self.scene.hole.dtype
        k_path, k_q, k_obs, k_next = jax.random.split(key, 4)
        path = self.obstacle_path(k_path) if path is None else path
        q = self.q_start + p.init_noise * jax.random.normal(k_q, (self.robot.dof,), dtype)
        qd = jnp.zeros_like(q)
        t = jnp.zeros((), dtype)
        heat = jnp.array([p.heat.ambient, 0.0], dtype)
        obs, img, metrics = self._observe(q, qd, t, heat, path.position(t), k_obs)
        z = jnp.zeros((), dtype)
        metrics["collided"] = metrics["distance"] < p.safety_radius
        return ThermalState(q=q, qd=qd, time=t, step_count=jnp.zeros((), jnp.int32), heat=heat, path=path,
                            lost_time=z, prev_action=jnp.zeros_like(q), key=k_next, obs=obs, image=img,
                            reward=z, terminated=jnp.zeros((), bool), truncated=jnp.zeros((), bool),
                            info=metrics)

    @full_matmul_precision
    def step(self, state: ThermalState, action) -> ThermalState:
        p = self.params
        a = jnp.clip(jnp.nan_to_num(jnp.asarray(action, state.q.dtype)), -1.0, 1.0)
        qd = a * self.robot.qd_max
        q = state.q + p.dt * qd
        heat = vth.heat_step(p.heat, self.Ad, self.Bd, state.heat, state.time)
        t = state.time + p.dt
        key, k_obs = jax.random.split(state.key)
        obs, img, metrics = self._observe(q, qd, t, heat, state.path.position(t), k_obs)
        collided = metrics["distance"] < p.safety_radius
        lost = jnp.where(metrics["in_view"] | (t <= p.lost_grace), 0.0, state.lost_time + p.dt)
        metrics["collided"] = collided
        reward = self._reward(obs, metrics, a, state.prev_action, collided)
        steps = state.step_count + 1
        terminated = collided | (lost > p.max_lost_time)
        return ThermalState(q=q, qd=qd, time=t, step_count=steps, heat=heat, path=state.path, lost_time=lost,
                            prev_action=a, key=key, obs=obs, image=img, reward=reward, terminated=terminated,
                            truncated=(steps >= p.max_steps) & ~terminated, info=metrics)

    def controller(self, **overrides) -> sv.MonitoringController:
        """The classical law for this env's robot, camera and scene (``overrides``: gains)."""
        return sv.monitoring_controller(self.robot, self.camera, self.scene,
                                        obstacle_radius=self.params.obstacle_radius, **overrides)

    def rollout(self, policy, key, steps: int | None = None, path: ObstaclePath | None = None):
        """``lax.scan`` of ``policy(obs) -> action`` from ``reset(key, path)``; returns the initial
        and the stacked states (the episode continues past termination: mask with ``terminated``)."""
        steps = steps or self.params.max_steps
        s0 = self.reset(key, path)

        def body(s, _):
            s2 = self.step(s, policy(s.obs))
            return s2, s2

        _, traj = jax.lax.scan(body, s0, None, length=steps)
        return s0, traj


def sv_switch() -> float:
    """Temperature (degC) above which the drilling phase is counted (SPEC's 45 degC switch)."""
    return 45.0


def cam_points(camera, s):
    """(6,) px: the three ray points of :func:`diffcell.control.servoing.ray_points_on_ellipse`."""
    return vcam.to_pixels(camera, sv.ray_points_on_ellipse(s)).reshape(-1)


# ---------------------------------------------------------------------- Gymnasium adapters


def _spaces(core: ThermalMonitoring):
    feat = gym.spaces.Box(-np.inf, np.inf, (core.observation_size,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (core.action_size,), np.float32)
    if core.params.render_image:
        h, w = core.camera.height, core.camera.width
        obs = gym.spaces.Dict({"features": feat, "image": gym.spaces.Box(-np.inf, np.inf, (h, w), np.float32)})
    else:
        obs = feat
    return obs, act


def _make_params(kwargs) -> ThermalParams:
    heat = kwargs.pop("heat", None)
    p = ThermalParams(**kwargs)
    if heat is not None:
        p = dataclasses.replace(p, heat=heat if isinstance(heat, vth.HeatModel) else vth.HeatModel(**heat))
    return p


def _info_numpy(info, index=None):
    return {k: (np.asarray(v) if index is None else np.asarray(v)[index]) for k, v in info.items()}


def _observation(core, s):
    """Numpy observation of a (batched) state: the features, plus the image when rendered."""
    f = np.asarray(s.obs, np.float32)
    if core.params.render_image:
        return {"features": f, "image": np.asarray(s.image, np.float32)}
    return f


class ThermalMonitoringEnv(gym.Env):
    """Single Gymnasium env over the JAX core (numpy float32 in and out)."""

    metadata = {"render_modes": []}
    config_class = ThermalParams  # the keyword settings, as a config's env_kwargs gives them

    def __init__(self, **kwargs: Any):
        self.core = ThermalMonitoring(_make_params(dict(kwargs)))
        self.observation_space, self.action_space = _spaces(self.core)
        self._reset = jax.jit(self.core.reset)
        self._step = jax.jit(self.core.step)
        self._state = None

    def _obs(self, s):
        return _observation(self.core, s)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        key = jax.random.PRNGKey(int(self.np_random.integers(0, 2**31 - 1)))
        self._state = self._reset(key)
        return self._obs(self._state), _info_numpy(self._state.info)

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        self._state = self._step(self._state, jnp.asarray(action))
        s = self._state
        return self._obs(s), float(s.reward), bool(s.terminated), bool(s.truncated), _info_numpy(s.info)


class ThermalMonitoringVectorEnv(gym.vector.VectorEnv):
    """Batched core (``jax.vmap``) as a Gymnasium vector env; next-step autoreset."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}
    config_class = ThermalParams

    def __init__(self, num_envs: int = 1, **kwargs: Any):
        self.core = ThermalMonitoring(_make_params(dict(kwargs)))
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces(self.core)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        core = self.core

        def step(states, actions, keys):
            done = states.terminated | states.truncated
            stepped = jax.vmap(core.step)(states, actions)
            fresh = jax.vmap(core.reset)(keys)
            pick = lambda a, b: jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b)
            return jax.tree_util.tree_map(pick, fresh, stepped)

        self._reset = jax.jit(jax.vmap(core.reset))
        self._step = jax.jit(step)
        self._state = None
        self._key = None

    def _obs(self, s):
        return _observation(self.core, s)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._key = jax.random.PRNGKey(0 if seed is None else int(seed))
        self._key, k = jax.random.split(self._key)
        self._state = self._reset(jax.random.split(k, self.num_envs))
        return self._obs(self._state), _info_numpy(self._state.info)

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        self._key, k = jax.random.split(self._key)
        self._state = self._step(self._state, jnp.asarray(actions), jax.random.split(k, self.num_envs))
        s = self._state
        return (self._obs(s), np.asarray(s.reward, np.float32), np.asarray(s.terminated), np.asarray(s.truncated),
                _info_numpy(s.info))
