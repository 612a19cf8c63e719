"""The MuJoCo backend of the controller <-> robot protocol, and the simulation around it.

:class:`MujocoRobot` is what a controller sees: ``read() -> LowState``, ``write(LowCmd)``.
The command is applied at every physics step with Unitree SDK2 semantics
``tau = tau_ff + kp (q* − q) + kd (dq* − dq)`` and clipped to the joint's torque limit, as
a motor driver would. The feet's contact normal forces are read from the contact solver
(``mj_contactForce`` summed over each foot geom's contacts), the simulated equivalent of the
Go2's ``foot_force`` sensor, into ``LowState.foot_force``. :class:`Simulation` owns the
model, steps physics at 1 kHz, renders the cameras, and keeps the ground truth
(:class:`GroundTruth`) apart from what the robot senses.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from legs_f2f.sim.composer import ComposedScene
from legs_f2f.sim.config import SimConfig
from wbc.protocol import LowCmd, LowState, full_command
from wbc.robots import FEET


class MujocoRobot:
    """The protocol's robot side on a MuJoCo model (in-process)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        joint_names: tuple[str, ...],
        foot_geoms: tuple[str, ...] = (),
    ) -> None:
        """Args: the model and data, the actuated joints, and the foot geoms whose contact
        normal forces make ``LowState.foot_force`` (in this order; none: empty)."""
        self._m, self._d = model, data
        self._feet = np.array([model.geom(g).id for g in foot_geoms], dtype=int)
        self._force6 = np.zeros(6)
        self._foot_of = np.full(model.ngeom, -1, dtype=int)  # geom id -> foot index or -1
        self._foot_of[self._feet] = np.arange(self._feet.size)
        self._names = tuple(joint_names)
        self._qadr = np.array([model.joint(j).qposadr[0] for j in joint_names])
        self._vadr = np.array([model.joint(j).dofadr[0] for j in joint_names])
        self._act = np.array([model.actuator(j).id for j in joint_names])
        self._limit = np.array([model.actuator(j).ctrlrange[1] for j in joint_names])
        self._tau = np.zeros(len(joint_names))
        self.write(LowCmd.zeros(self._names))
        self._has_imu = model.sensor_adr.size > 0 and _sensor(model, "imu_quat") is not None
        if self._has_imu:
            self._s_quat = _sensor(model, "imu_quat")
            self._s_gyro = _sensor(model, "imu_gyro")
            self._s_acc = _sensor(model, "imu_accel")

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def torque_limits(self) -> np.ndarray:
        """(nj,) [N·m] or [N]."""
        return self._limit.copy()

    def read(self) -> LowState:
        d = self._d
        kw = {}
        if self._has_imu:
            kw = dict(
                imu_quat=d.sensordata[self._s_quat].copy(),
                gyro=d.sensordata[self._s_gyro].copy(),
                accel=d.sensordata[self._s_acc].copy(),
            )
        return LowState(
            t=float(d.time),
            joint_names=self._names,
            q=d.qpos[self._qadr].copy(),
            dq=d.qvel[self._vadr].copy(),
            tau=self._tau.copy(),
            foot_force=self.foot_forces(),
            **kw,
        )

    def foot_forces(self) -> np.ndarray:
        """(n_feet,) contact normal force on each foot geom [N] at the current state."""
        m, d = self._m, self._d
        out = np.zeros(self._feet.size)
        n = d.ncon
        if not self._feet.size or n == 0:
            return out
        of = self._foot_of
        k1, k2 = of[d.contact.geom1[:n]], of[d.contact.geom2[:n]]
        sel = np.flatnonzero((k1 >= 0) | (k2 >= 0)).tolist()
        f6 = self._force6
        for i in sel:
            mujoco.mj_contactForce(m, d, i, f6)
            out[max(k1[i], k2[i])] += f6[0]  # normal component, contact frame
        return out

    def write(self, cmd: LowCmd) -> None:
        full = full_command(cmd, self._names)
        self._cmd = cmd
        self._full = full

    def apply(self) -> None:
        """Compute and set the motor torques for the coming physics step (called by the sim)."""
        d, c = self._d, self._full
        tau = (
            c["tau_ff"]
            + c["kp"] * (c["q_des"] - d.qpos[self._qadr])
            + c["kd"] * (c["dq_des"] - d.qvel[self._vadr])
        )
        np.clip(tau, -self._limit, self._limit, out=tau)
        self._tau = tau
        d.ctrl[self._act] = tau


def _sensor(model: mujoco.MjModel, name: str) -> np.ndarray | None:
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
    if sid < 0:
        return None
    adr, dim = model.sensor_adr[sid], model.sensor_dim[sid]
    return np.arange(adr, adr + dim)


@dataclass(frozen=True, kw_only=True)
class GroundTruth:
    """World-frame truth for scoring: never given to the robot's controller or policy.

    Attributes:
        t: simulation time [s].
        T_world_base: (4, 4) robot root pose.
        T_world_tcp: (4, 4) gripper TCP pose.
        objects: name -> (4, 4) object pose.
        object_vel: name -> (6,) [linear (world) m/s, angular (world) rad/s].
    """

    t: float
    T_world_base: np.ndarray
    T_world_tcp: np.ndarray
    objects: dict[str, np.ndarray]
    object_vel: dict[str, np.ndarray]


def _site_T(d: mujoco.MjData, sid: int) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = d.site_xmat[sid].reshape(3, 3)
    t[:3, 3] = d.site_xpos[sid]
    return t


def _body_T(d: mujoco.MjData, bid: int) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = d.xmat[bid].reshape(3, 3)
    t[:3, 3] = d.xpos[bid]
    return t


def _update_scene(r: mujoco.Renderer, data: mujoco.MjData, camera: str) -> None:
    """``r.update_scene`` twice: MuJoCo places an infinite plane (the floor) from the
    scene's previous camera (its geoms are added before the camera is updated), so one
    update after a jump of the camera (a reset, another camera at this size) renders the
    floor where the last image had it; the second makes the image a function of the state."""
    r.update_scene(data, camera=camera)
    r.update_scene(data, camera=camera)


class Simulation:
    """A composed scene running in MuJoCo.

    Args:
        scene: the compiled scene (:func:`legs_f2f.sim.composer.compose`).
        config: rates; must match the physics step the scene was composed with.
    """

    def __init__(self, scene: ComposedScene, config: SimConfig | None = None) -> None:
        self.scene = scene
        self.config = config or SimConfig()
        self.model = scene.model
        if abs(self.model.opt.timestep - self.config.physics_dt) > 1e-12:
            raise ValueError(
                f"scene timestep {self.model.opt.timestep} s != config "
                f"physics_dt {self.config.physics_dt} s"
            )
        self.data = mujoco.MjData(self.model)
        feet = tuple(FEET) if scene.embodiment == "go2_saber" else ()  # foot geoms = foot names
        self.robot = MujocoRobot(self.model, self.data, scene.joint_names, feet)
        self._tcp = self.model.site("tcp").id
        self._root = self.model.body(scene.root_body).id
        self._obj = {o: self.model.body(o).id for o in scene.objects}
        self._hooks: list = []
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}

    @property
    def time(self) -> float:
        return float(self.data.time)

    def add_pre_step_hook(self, fn) -> None:
        """``fn(sim)`` runs before each physics step (scene motion, disturbances)."""
        self._hooks.append(fn)

    def reset(self, q: np.ndarray | None = None, base_pos: np.ndarray | None = None) -> None:
        """Reset to ``q`` (robot joints, (nj,)) with the base on the floor (floating) or fixed."""
        mujoco.mj_resetData(self.model, self.data)
        if q is not None:
            self.data.qpos[self.robot._qadr] = q
        jnt = self.model.body_jntadr[self._root]
        if jnt >= 0 and self.model.jnt_type[jnt] == mujoco.mjtJoint.mjJNT_FREE:
            adr = self.model.jnt_qposadr[jnt]
            if base_pos is not None:
                self.data.qpos[adr : adr + 3] = base_pos
            elif self.scene.embodiment == "go2_saber":
                self.data.qpos[adr : adr + 3] = 0.0
                mujoco.mj_kinematics(self.model, self.data)
                feet = [self.model.geom(f"{leg}_foot") for leg in ("FL", "FR", "RL", "RR")]
                lowest = min(self.data.geom_xpos[g.id][2] - g.size[0] for g in feet)
                self.data.qpos[adr + 2] = -lowest
        mujoco.mj_forward(self.model, self.data)
        if self.scene.embodiment == "gripper":
            self.data.mocap_pos[0] = self.data.xpos[self._root]
            self.data.mocap_quat[0] = self.data.xquat[self._root]

    def step(self, n: int | None = None) -> None:
        """Advance ``n`` physics steps (one control period by default)."""
        for _ in range(self.config.steps_per_control if n is None else n):
            for h in self._hooks:
                h(self)
            self.robot.apply()
            mujoco.mj_step(self.model, self.data)

    def truth(self) -> GroundTruth:
        """World-frame ground truth (for scoring only)."""
        d = self.data
        vel = {}
        for o, b in self._obj.items():
            v = np.zeros(6)
            mujoco.mj_objectVelocity(self.model, d, mujoco.mjtObj.mjOBJ_BODY, b, v, 0)
            vel[o] = np.concatenate([v[3:], v[:3]])
        return GroundTruth(
            t=self.time,
            T_world_base=_body_T(d, self._root),
            T_world_tcp=_site_T(d, self._tcp),
            objects={o: _body_T(d, b) for o, b in self._obj.items()},
            object_vel=vel,
        )

    # --- cameras -------------------------------------------------------------------------

    def _renderer(self, h: int, w: int) -> mujoco.Renderer:
        key = (h, w)
        if key not in self._renderers:
            r = mujoco.Renderer(self.model, height=h, width=w)
            if self.config.fast_visuals:
                for flag in (
                    mujoco.mjtRndFlag.mjRND_SHADOW,
                    mujoco.mjtRndFlag.mjRND_REFLECTION,
                    mujoco.mjtRndFlag.mjRND_SKYBOX,
                ):
                    r.scene.flags[flag] = False
            self._renderers[key] = r
        return self._renderers[key]

    def render(self, camera: str, size: tuple[int, int] | None = None) -> np.ndarray:
        """RGB image (H, W, 3) uint8 from ``camera``."""
        if camera not in self.scene.cameras:
            raise ValueError(f"unknown camera {camera!r}; cameras: {', '.join(self.scene.cameras)}")
        h, w = size or self.config.image_size
        r = self._renderer(h, w)
        _update_scene(r, self.data, camera)
        return r.render().copy()

    def segment(self, camera: str, size: tuple[int, int] | None = None) -> np.ndarray:
        """Label image (H, W) int16: 0 background, k = 1 + index of the object in
        ``scene.objects``, −1 the robot (gripper included)."""
        if camera not in self.scene.cameras:
            raise ValueError(f"unknown camera {camera!r}; cameras: {', '.join(self.scene.cameras)}")
        h, w = size or self.config.image_size
        r = self._renderer(h, w)
        _update_scene(r, self.data, camera)
        r.enable_segmentation_rendering()
        try:
            seg = r.render()
        finally:
            r.disable_segmentation_rendering()
        ids, types = seg[..., 0], seg[..., 1]
        is_geom = types == int(mujoco.mjtObj.mjOBJ_GEOM)
        labels = np.zeros((h, w), dtype=np.int16)
        lut = np.zeros(self.model.ngeom + 1, dtype=np.int16)
        lut[self.scene.robot_geoms] = -1
        for k, o in enumerate(self.scene.objects):
            lut[self.scene.object_geoms[o]] = k + 1
        labels[is_geom] = lut[ids[is_geom]]
        return labels

    def masks(self, camera: str, size: tuple[int, int] | None = None) -> dict[str, np.ndarray]:
        """Object name -> boolean mask (H, W) in ``camera``."""
        labels = self.segment(camera, size)
        return {o: labels == k + 1 for k, o in enumerate(self.scene.objects)}

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
