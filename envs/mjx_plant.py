"""MJX physics for the drilling environments (``DrillingConfig(physics="mjx")``).

Each environment step advances the MuJoCo/MJX scene of :mod:`diffcell.mjcf.cell` by one 2 ms
``implicitfast`` step: the COMAU on its track with one position actuator per joint (the servo
dynamics ``SERVO_WN``, ``SERVO_ZETA`` on joint armatures large enough that the load does not
change them, as the design model assumes), driven by the environment's delayed joint references
(the delay line stays in the environment); the capsule drill and its pressure foot (``FOOT_POINTS``
spheres on a ring of ``foot_radius``) pressing the compliant panel; the F/T reading from the MuJoCo
``force``/``torque`` sensors at the flange site. Units: SI; MuJoCo angles in radians
(``<compiler angle="radian"/>``, checked at construction against the DH limits -- MuJoCo reads
degrees otherwise).

* **The reduced plant's panel, built from joints.** The panel rides on a mount of three slides
  and two hinges whose stiffness is the reduced model's, in SI units: normal ``K`` (the episode's
  stiffness, N/m), tangential ``tangential_ratio K`` and rotational ``K r_f^2 / 4`` about the
  tangential axes (the pressure foot's spring bed), damping ``damping_ratio x stiffness``. The
  tool-panel contact itself is hard (MuJoCo's soft contact would otherwise make the stiffness
  depend on the robot's effective mass, and MuJoCo friction has no elastic stick phase): stick
  carries the panel along against its tangential springs (the reduced model's anchor), slip
  beyond ``mu f_n`` is skating; a tilted foot touches at its rim, so the moment saturates at
  ``r_f f_n`` as in the reduced model. Stiffness and friction are per-episode model parameters
  (``jnt_stiffness``, ``dof_damping``, ``geom_friction``; domain randomisation under ``vmap``).
* **Sensing.** ``mjx.step`` evaluates the sensors (and the site poses) at the state at the start
  of the step, before integration: the reading returned with step ``k`` describes the robot 2 ms
  earlier than ``qpos`` -- one sample of sensor latency on top of the command delay. The
  observation's pose uses the same snapshot as the wrench. The reading is the wrench the tool
  exerts on the sensor (the :mod:`diffcell.calibration` convention), i.e. minus MuJoCo's sensor
  (the flange's wrench on the tool). **Inertia compensation**: the reduced model's sensor reads
  contact and weight only; the MuJoCo sensor also reads the tool's inertial wrench, and the tool's
  rotational inertia about the TCP (~0.1 kg m^2) closes the moment loops through the 10 ms of
  delay at ~50 Hz (a limit cycle of ~1-2 N·m bounded by the rotation-rate limit, which blocks the
  thrust ramp). The plant therefore returns the reading after an exact inertia compensation
  (weight + external wrench on the tool, :meth:`MjxPlant.quasi_static_reading`), as a force
  controller with a known payload and measured accelerations would; ``inertia_compensation=False``
  returns the raw sensor.
* **Payload.** The identified payload is the tool body's mass and centre of mass from the model
  (what the identification of SPEC §1.5 recovers from static poses).
* **Cutting thrust.** While the drill cuts, its thrust acts on the tool at the TCP against the
  drill axis (``xfrc_applied`` on the tool body, moment about its centre of mass).
* **Contact metrics.** In contact: any tool geom touches the panel (same snapshot as the
  reading). Skating: distance the tip has moved relative to the panel (the mount's tangential
  displacement removed) since first contact.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import mujoco
import numpy as np

from diffcell.calibration import PayloadEstimate

__all__ = ["MjxPlant"]

_CONTACT_ROW_TYPES = tuple(int(getattr(mujoco.mjtConstraint, f"mjCNSTR_CONTACT_{k}"))
                           for k in ("FRICTIONLESS", "PYRAMIDAL", "ELLIPTIC"))



@dataclasses.dataclass
class MjxPlant:
    """The MJX scene of one :class:`diffcell.envs.drilling.DrillingConfig` (built once per env).

    Attributes:
      mj_model: the compiled ``mujoco.MjModel``; model: its ``mjx.Model``.
      panel_body, panel_geom, tool_body, ft_site, tcp_site: ids; panel_dofs: (5,) dof addresses
      of the mount joints (:data:`diffcell.mjcf.cell.PANEL_JOINTS` order); payload: the tool
      body's mass and centre of mass in flange (sensor) axes; n_force: ``sensordata`` address of
      the force sensor (the torque sensor's three values follow); tangential_ratio,
      mount_radius, damping_ratio: the mount's stiffness law (:func:`diffcell.mjcf.cell.mount_stiffness`);
      foot: the pressure foot is in the scene; inertia_compensation: the reading leaves out the
      tool's inertial wrench (see the module docstring).
    """

    mj_model: object
    model: object
    panel_body: int
    panel_dofs: np.ndarray
    panel_geom: int
    tool_body: int
    ft_site: int
    tcp_site: int
    payload: PayloadEstimate
    n_force: int
    tangential_ratio: float
    mount_radius: float
    damping_ratio: float
    foot: bool = True
    inertia_compensation: bool = True
    impl: str = "jax"
    naconmax: int = 0
    njmax: int = 0

    @classmethod
    def build(cls, config, robot, dtype=jnp.float32, foot: bool = True) -> "MjxPlant":
        """The scene of ``config`` (tool, hole, normal, friction, dt; the pressure foot of
        ``config.foot_radius`` unless ``foot`` is False; MJX implementation ``config.mjx_impl``)."""
        from diffcell.mjcf import import_mjx
        mjx = import_mjx()

        from diffcell.mjcf.cell import PANEL_JOINTS, CellScene, cell_model, put_mjx_model, warp_buffer_sizes

        scene = CellScene(tool=config.tool, panel_point=tuple(config.hole), panel_normal=tuple(config.normal),
                          friction=float(config.friction[0]), timestep=float(config.dt),
                          stiffness=float(config.stiffness[0]), tangential_ratio=float(config.tangential_ratio),
                          damping_ratio=float(config.damping_ratio), mount_radius=float(config.foot_radius),
                          foot_radius=float(config.foot_radius) if foot else 0.0)
        m = cell_model(scene)
        lo, hi = np.asarray(robot.q_lower, float), np.asarray(robot.q_upper, float)
        if not np.allclose(m.jnt_range[:7], np.stack([lo, hi], 1), rtol=1e-6, atol=1e-9):
            raise ValueError("MJX drilling scene: joint ranges differ from the DH limits (degrees read as radians?)")
        ids = dict(panel_body=m.body("panel_mount").id, panel_geom=m.geom("panel").id, tool_body=m.body("tool").id,
                   ft_site=m.site("ft_site").id, tcp_site=m.site("tcp").id)
        if m.sensor("ft_torque").adr[0] != m.sensor("ft_force").adr[0] + 3:
            raise ValueError("MJX drilling scene: expected the torque sensor right after the force sensor")
        dofs = np.array([m.joint(n).dofadr[0] for n in PANEL_JOINTS])
        payload = PayloadEstimate(mass=jnp.asarray(m.body_mass[ids["tool_body"]], dtype),
                                  center_of_gravity=jnp.asarray(m.body_ipos[ids["tool_body"]], dtype),
                                  residual_rms=jnp.asarray(0.0, dtype), condition=jnp.asarray(1.0, dtype))
        impl = getattr(config, "mjx_impl", "jax")
        sizes = {}
        if impl == "warp":
            from mujoco.mjx.warp import WARP_INSTALLED

            if not WARP_INSTALLED:
                raise ValueError("DrillingConfig(mjx_impl='warp') needs warp-lang: pip install 'diffcell[warp]'")
            sizes = warp_buffer_sizes(m, config.mjx_worlds)
        return cls(mj_model=m, model=put_mjx_model(m, impl), payload=payload, foot=foot, panel_dofs=dofs,
                   n_force=m.sensor("ft_force").adr[0], tangential_ratio=float(config.tangential_ratio),
                   mount_radius=float(config.foot_radius), damping_ratio=float(config.damping_ratio), impl=impl,
                   **sizes, **ids)

    # ------------------------------------------------------------------ JAX side
    def reset(self, q):
        """``mjx.Data`` at rest at joints ``q`` (7,), the servo holding them."""
        from diffcell.mjcf import import_mjx
        mjx = import_mjx()

        if self.impl == "warp":
            d = mjx.make_data(self.mj_model, impl="warp", naconmax=self.naconmax, njmax=self.njmax)
        else:
            d = mjx.make_data(self.model)
        return d.replace(qpos=d.qpos.at[:7].set(q.astype(d.qpos.dtype)), ctrl=d.ctrl.at[:7].set(q.astype(d.ctrl.dtype)))

    def episode_model(self, stiffness, friction):
        """The model with the episode's panel: normal stiffness K (N/m; the mount's other joints
        follow, damping ``damping_ratio x stiffness``) and friction coefficient."""
        from diffcell.mjcf.cell import mount_stiffness

        m = self.model
        k = jnp.stack(mount_stiffness(stiffness, self.tangential_ratio, self.mount_radius)).astype(m.jnt_stiffness.dtype)
        jnt = np.array([int(np.flatnonzero(self.mj_model.jnt_dofadr == d)[0]) for d in self.panel_dofs])  # same order
        fr = m.geom_friction.at[self.panel_geom, 0].set(jnp.asarray(friction, m.geom_friction.dtype))
        return m.replace(jnt_stiffness=m.jnt_stiffness.at[jnt].set(k),
                         dof_damping=m.dof_damping.at[self.panel_dofs].set(self.damping_ratio * k), geom_friction=fr)

    def quasi_static_reading(self, data):
        """The F/T reading (6,) (sensor axes, about the sensor; the tool's wrench on the sensor)
        without the tool's inertial wrench: tool weight plus the external (contact and cutting)
        wrench on the tool, from MuJoCo's ``cfrc_ext`` of the same snapshot as the sensors. It is
        the sensor reading after an exact inertia compensation with the known payload (in static
        contact both are equal: tests/envs/test_drilling_mjx.py)."""
        b, s = self.tool_body, self.ft_site
        impl = data._impl if hasattr(data, "_impl") else data
        c = data.subtree_com[self.mj_model.body_rootid[b]]
        p_s, R_s = data.site_xpos[s], data.site_xmat[s]
        tau, f = impl.cfrc_ext[b, :3], impl.cfrc_ext[b, 3:]  # about the subtree centre of mass c, world axes
        f_g = self.mj_model.body_mass[b] * jnp.asarray(self.mj_model.opt.gravity, f.dtype)
        tau_s = tau + jnp.cross(c - p_s, f) + jnp.cross(data.xipos[b] - p_s, f_g)
        return jnp.concatenate([R_s.T @ (f + f_g), R_s.T @ tau_s])

    def step(self, data, q_ref, cut_thrust, stiffness, friction):
        """One 2 ms step. Returns (data, q (7,), qd (7,), T_tcp (4, 4), R_sensor (3, 3), reading (6,),
        panel_shift (3,) m, in_contact ()) -- pose, sensor orientation, reading, the panel
        origin's displacement and whether a tool geom touches the panel, all of the state at the
        start of the step."""
        from diffcell.mjcf import import_mjx
        mjx = import_mjx()

        m = self.episode_model(stiffness, friction)
        b, s_tcp = self.tool_body, self.tcp_site
        z = data.site_xmat[s_tcp][:, 2]
        force = -z * cut_thrust
        torque = jnp.cross(data.site_xpos[s_tcp] - data.xipos[b], force)
        xfrc = data.xfrc_applied.at[b].set(jnp.concatenate([force, torque]).astype(data.xfrc_applied.dtype))
        data = mjx.step(m, data.replace(ctrl=data.ctrl.at[:7].set(q_ref.astype(data.ctrl.dtype)), xfrc_applied=xfrc))
        # Poses after mjx.step are those of the state at the start of the step, like the sensors.
        shift = data.xpos[self.panel_body] - jnp.asarray(self.mj_model.body_pos[self.panel_body], data.xpos.dtype)
        T = jnp.eye(4, dtype=data.qpos.dtype).at[:3, :3].set(data.site_xmat[s_tcp]).at[:3, 3].set(data.site_xpos[s_tcp])
        R_s = data.site_xmat[self.ft_site]
        a = self.n_force
        if self.inertia_compensation:
            reading = self.quasi_static_reading(data)
        else:
            reading = -data.sensordata[a:a + 6]  # the tool's wrench on the sensor = -(flange's wrench on the tool)
        if self.impl == "warp":
            # MJX-Warp stores the contacts of all worlds in one buffer; a world's constraint rows are
            # its own. A contact has rows iff it is active (dist < margin = 0): the same test.
            rows = jnp.arange(data._impl.efc__type.shape[-1]) < data._impl.nefc
            in_contact = jnp.any(rows & jnp.isin(data._impl.efc__type, jnp.asarray(_CONTACT_ROW_TYPES)))
        else:
            in_contact = jnp.any(data._impl.contact.dist < 0) if hasattr(data, "_impl") else jnp.any(data.contact.dist < 0)
        return data, data.qpos[:7], data.qvel[:7], T, R_s, reading, shift, in_contact
