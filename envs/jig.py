"""Drilling with a jig (``diffcell/JigInsertion-v0``): insert the collet into the jig's bush despite
a lateral offset and an axis misalignment larger than the clearance, drill, extract (SPEC §1.4,
the source's phases). JAX-native core on the same robot, actuation, sensor and observation as
:class:`diffcell.envs.drilling.DrillingEnv` (so the classical controller drives both).

Contact model (reduced order, *assumed* numbers in :class:`JigConfig`): the jig plate of thickness
``jig_thickness`` lies on the panel; its bush is a bore of radius ``bush_radius`` with a 45 deg entry
chamfer ``chamfer`` wide; the collet (radius ``collet_radius``, its nose = the TCP) enters it. With
``s`` the nose depth below the jig face and ``rho = |e| + r_c`` the radial position of the collet
rim (``e`` the lateral offset of the nose from the bush axis):

* outside the chamfer (``rho >= R_b + w``) and at most ``w`` deep: the nose presses the jig face,
  ``K s`` along the normal (deeper, the nose is in the bore: the wall springs below);
* on the chamfer: penetration ``(s + rho - R_b - w) / sqrt 2`` normal to the 45 deg surface, which
  pushes the collet towards the axis -- the lateral force the tangential loops comply with;
* in the bore (``s > w``): the nose and the collet section at the bore entry each touch the wall
  when their rim passes ``R_b`` (radial springs ``K``); two-point contact of a tilted collet makes
  the moment that the moment loops null (they align the collet with the bush);
* at ``s > jig_thickness`` the nose presses the panel (``K``), and the drilling unit's cutting
  thrust acts while it drills.

Contacts are frictionless (the bush is lubricated); the drilling phase's feed and termination are
those of ``DrillingForce-v0``. The classical controller of this env is
:class:`diffcell.control.jig.JigController` (the force/moment scheme behind a free-space sensor
tare: without it the F/T bias tilts the collet in the bore; also the base of the residual mode).
Phases and set-points (TCP z force): 0 insertion (``insertion_force``),
1 drilling (the episode's ``force_setpoint``; the feed starts after ``dwell_s`` once the thrust is
at least ``thrust_fraction f_d``), 2 extraction (``-extraction_force``: the integrator pulls the
collet out). Success: the hole is drilled through and the collet is out of the bush.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from diffcell.envs.drilling import DrillingConfig, DrillingEnv, DrillingState
from diffcell.precision import full_matmul_precision
from diffcell.robots import fk

__all__ = ["JigConfig", "JigInsertionEnv"]

SQRT_HALF = math.sqrt(0.5)


@dataclasses.dataclass(frozen=True)
class JigConfig(DrillingConfig):
    """:class:`DrillingConfig` plus the jig (SI units).

    Attributes:
      jig_thickness: plate thickness (m); bush_radius, collet_radius: bore and collet radii (m),
        clearance = their difference; chamfer: entry chamfer width (m).
      offset_mm: range of the lateral start offset of the collet from the bush axis (mm).
      insertion_force, extraction_force: TCP z force set-points of those phases (N).
      dwell_s: pause between reaching the panel and starting the feed (s).
    """

    misalignment_deg: tuple = (0.0, 2.0)
    force_setpoint: tuple = (100.0, 100.0)
    jig_thickness: float = 0.008
    bush_radius: float = 0.00605
    collet_radius: float = 0.006
    chamfer: float = 0.001
    offset_mm: tuple = (0.1, 0.6)
    insertion_force: float = 50.0
    extraction_force: float = 50.0
    dwell_s: float = 0.3
    cut_start_s: float = 0.0
    max_steps: int = 5000

    def __post_init__(self):
        super().__post_init__()
        if self.physics != "reduced":
            raise ValueError("JigConfig.physics: only the reduced-order plant models the jig's bush (physics='reduced')")
        if not 0 < self.collet_radius < self.bush_radius:
            raise ValueError("JigConfig: need 0 < collet_radius < bush_radius")
        lo, hi = self.offset_mm
        if not 0 <= lo <= hi or hi * 1e-3 >= self.chamfer + self.bush_radius - self.collet_radius:
            raise ValueError("JigConfig.offset_mm: need 0 <= low <= high < chamfer + clearance (mm), "
                             "or the collet lands beside the chamfer and force control cannot find the bush")


class JigInsertionEnv(DrillingEnv):
    """JAX-native ``JigInsertion-v0`` core; same API, observation and action as :class:`DrillingEnv`."""

    def __init__(self, config: JigConfig = JigConfig(), dtype=jnp.float32):
        super().__init__(config, dtype)
        self._entry = self._hole - self._n * config.jig_thickness  # bush axis at the jig face
        if config.residual:  # the residual corrects the jig's classical controller (sensor tare first)
            from diffcell.control.jig import JigController

            self._classical = JigController.for_env(config, dtype)

    @staticmethod
    def metrics_names() -> tuple[str, ...]:
        return DrillingEnv.metrics_names() + ("phase", "insertion_depth_mm", "lateral_offset_mm")

    def _draw_offset(self, key):
        c = self.config
        k1, k2 = jax.random.split(key)
        r = jax.random.uniform(k1, (), minval=c.offset_mm[0], maxval=c.offset_mm[1]) * 1e-3
        a = jax.random.uniform(k2, (), minval=0.0, maxval=2 * jnp.pi)
        return self.offset_vector(r, a)

    def offset_vector(self, radius, angle):
        """Lateral start offset (..., 3) m of the collet from the bush axis: ``radius`` (m) in the
        direction ``angle`` (rad) of the jig plane (the ``offset`` field of ``reset``'s overrides)."""
        n = self._n
        ref = jnp.array([0.0, 0.0, 1.0], self.dtype)
        u = jnp.cross(ref, n)
        u = u / jnp.linalg.norm(u)
        v = jnp.cross(n, u)
        radius, angle = jnp.asarray(radius, self.dtype)[..., None], jnp.asarray(angle, self.dtype)[..., None]
        return (radius * (jnp.cos(angle) * u + jnp.sin(angle) * v)).astype(self.dtype)

    def _approach_point(self, params):
        return self._entry + params.offset

    @full_matmul_precision
    def reset(self, key, overrides: dict | None = None) -> DrillingState:
        s = super().reset(key, overrides)
        setp = self._insertion_obs(s)
        return dataclasses.replace(s, obs=setp, metrics={**s.metrics, "phase": jnp.zeros((), self.dtype),
                                                         "insertion_depth_mm": jnp.zeros((), self.dtype),
                                                         "lateral_offset_mm": jnp.linalg.norm(s.params.offset) * 1e3})

    def _insertion_obs(self, s):
        T = fk(self.robot, s.q)
        return self._observe(T, s.T_nom, s.wrench, jnp.asarray(self.config.insertion_force, self.dtype), s.prev_action)

    def _setpoint(self, phase, f_d):
        c = self.config
        return jnp.where(phase == 0, c.insertion_force, jnp.where(phase == 1, f_d, -c.extraction_force)).astype(self.dtype)

    def _bush_coordinates(self, T):
        """Nose p, axis z, depth s below the jig face, lateral offset e (norm, unit), rim radius rho."""
        c, n = self.config, self._n
        p, z = T[:3, 3], T[:3, 2]
        s = jnp.dot(p - self._entry, n)
        e = p - self._entry - s * n
        e_norm = jnp.sqrt(jnp.sum(e * e) + 1e-18)
        e_hat = e / e_norm
        rho = e_norm + c.collet_radius
        return p, z, s, e_norm, e_hat, rho

    def bush_contact(self, T, stiffness, cut_thrust=0.0):
        """Contact of the collet with the jig and the panel (the model of the module docstring).

        Args:
          T: (4, 4) TCP pose (the collet nose, drill axis z); stiffness: K (N/m);
          cut_thrust: () N, the cutting thrust on the panel while drilling.

        Returns:
          f_e (3,) N, world: force the tool exerts on the jig and panel; m_tip (3,) N·m, world:
          its moment about the nose; s () m nose depth below the jig face; e_norm () m lateral
          offset of the nose from the bush axis; f_panel (3,) N the panel's share of f_e;
          on_panel () bool.
        """
        c, n, K = self.config, self._n, stiffness
        p, z, s, e_norm, e_hat, rho = self._bush_coordinates(T)
        Rb, w = c.bush_radius, c.chamfer
        # Jig face, chamfer, bore (nose), bore (entry section), panel under the jig.
        # The face only near the entry (s <= w): a nose deeper than the chamfer is in the bore, and a
        # radial wall penetration beyond w must not switch to a face force K s (s up to the plate
        # thickness: a jump of ~1 kN).
        face = (rho >= Rb + w) & (s > 0) & (s <= w)
        f = jnp.where(face, K * s, 0.0) * n
        d_ch = (s + rho - Rb - w) * SQRT_HALF
        on_ch = (rho > Rb) & (rho < Rb + w) & (s > 0) & (s <= w) & (d_ch > 0)
        f = f + jnp.where(on_ch, K * d_ch, 0.0) * (n + e_hat) * SQRT_HALF
        in_bore = (s > w) & (rho > Rb)
        f = f + jnp.where(in_bore, K * (rho - Rb), 0.0) * e_hat
        L = jnp.maximum(s - w, 0.0) / jnp.maximum(jnp.dot(z, n), 0.5)
        pe = p - L * z
        se = jnp.dot(pe - self._entry, n)
        ee = pe - self._entry - se * n
        ee_norm = jnp.sqrt(jnp.sum(ee * ee) + 1e-18)
        rho_e = ee_norm + c.collet_radius
        f_entry = jnp.where((s > w) & (rho_e > Rb), K * (rho_e - Rb), 0.0) * ee / ee_norm
        pen_panel = s - c.jig_thickness
        on_panel = pen_panel > 0
        f_panel = jnp.where(on_panel, K * pen_panel + cut_thrust, 0.0) * n
        f_e = f + f_entry + f_panel
        m_tip = jnp.cross(pe - p, f_entry)
        return f_e, m_tip, s, e_norm, f_panel, on_panel

    @full_matmul_precision
    def step(self, state: DrillingState, action) -> DrillingState:
        c = self.config
        action, invalid, ctrl, q_cmd, delay, q, qd = self._actuate(state, action)
        T = fk(self.robot, q)
        params = state.params
        K = params.stiffness
        n = self._n
        cut_thrust = jnp.where(state.cutting & (state.depth < c.panel_thickness), c.cutting_thrust, 0.0)
        f_e, m_tip, s, e_norm, f_panel, on_panel = self.bush_contact(T, K, cut_thrust)
        z = T[:3, 2]
        key, k_noise = jax.random.split(state.key)
        wrench = self._measure(T, f_e, m_tip, params, k_noise)
        # Phases.
        t = (state.step + 1).astype(self.dtype) * c.dt
        f_d = params.force_setpoint
        f_n = jnp.dot(f_panel, n)
        phase = state.phase
        to_drill = (phase == 0) & on_panel
        phase_t0 = jnp.where(to_drill, t, state.phase_t0)
        phase = jnp.where(to_drill, 1, phase)
        cutting = (phase == 1) & (t - phase_t0 >= c.dwell_s) & (f_n >= c.thrust_fraction * f_d)
        depth = state.depth + jnp.where(cutting, c.feed_rate * c.dt, 0.0)
        drilled = depth >= c.panel_thickness
        to_extract = (phase == 1) & drilled
        phase_t0 = jnp.where(to_extract, t, phase_t0)
        phase = jnp.where(to_extract, 2, phase)
        setpoint = self._setpoint(phase, f_d)
        angle = jnp.arccos(jnp.clip(jnp.dot(z, n), -1.0, 1.0))
        success = (phase == 2) & (s < 0)
        failed = (jnp.linalg.norm(f_e) > c.max_force) | \
            (cutting & (angle > jnp.deg2rad(c.max_cut_angle_deg)))
        terminated = success | failed
        step = state.step + 1
        truncated = (step >= c.max_steps) & ~terminated
        e_force = jnp.abs(wrench[2] - setpoint)
        e_tan = jnp.sqrt(wrench[0] ** 2 + wrench[1] ** 2)
        e_mom = jnp.sqrt(wrench[3] ** 2 + wrench[4] ** 2)
        cost = (c.w_force * e_force / f_d + c.w_tangential * e_tan / 10.0 + c.w_moment * e_mom / 1.0
                + c.w_angle * angle / jnp.deg2rad(2.0))
        reward = -cost * c.dt + c.success_bonus * success - c.failure_penalty * (failed & ~success)
        obs = self._observe(T, state.T_nom, wrench, setpoint, action)
        metrics = {
            "force_error_N": wrench[2] - setpoint, "tangential_N": e_tan, "moment_Nm": e_mom,
            "misalignment_deg": jnp.rad2deg(angle), "skating_mm": jnp.zeros(()), "depth_mm": depth * 1e3,
            "thrust_N": jnp.dot(f_e, n), "success": success.astype(self.dtype),
            "invalid_action": state.metrics["invalid_action"] + invalid.astype(self.dtype), "time_s": t,
            "in_contact": (jnp.linalg.norm(f_e) > 0).astype(self.dtype), "phase": phase.astype(self.dtype),
            "insertion_depth_mm": s * 1e3, "lateral_offset_mm": e_norm * 1e3,
        }
        metrics = {k: jnp.asarray(v, self.dtype) for k, v in metrics.items()}
        new = dataclasses.replace(
            state, q=q, qd=qd, q_cmd=q_cmd, delay=delay, depth=depth, cutting=state.cutting | cutting,
            contact_started=state.contact_started | (jnp.linalg.norm(f_e) > 0), wrench=wrench, prev_action=action,
            obs=obs, reward=reward.astype(self.dtype), done=terminated | truncated, terminated=terminated,
            truncated=truncated, step=step, key=key, ctrl=ctrl, metrics=metrics, phase=phase.astype(jnp.int32),
            phase_t0=phase_t0.astype(self.dtype))
        return jax.tree_util.tree_map(lambda old, nw: jnp.where(state.done, old, nw), state, new)
