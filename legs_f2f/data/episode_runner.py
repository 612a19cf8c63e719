"""One recorded demonstration: the scene's expert drives the floating gripper, frames are
captured at the recording rate, and the episode's arrays come out.

Timing (10 Hz recording, 2 ms control)::

    t = 0.0          0.1          0.2   …
        capture      capture      capture        frame + truth at the same instant
        act(t)       act(t)       act(t)         the expert's chunk, executed from t (no latency)
        └─ 50 control ticks: TCP target = chunk sampled at the tick ─┘

The floating gripper follows the chunk through its mocap handle (the TCP target sampled
linearly in position, slerp in rotation) and closes its fingers with the force-limited
finger PD of :mod:`wbc.gripper`. Recording stops at the first frame after the scene has
decided the episode.
"""

from __future__ import annotations

import numpy as np

from legs_f2f.data.frames import FrameCapture
from legs_f2f.data.recorder import EpisodeRecorder, RecorderConfig
from legs_f2f.models.gripper import FINGER_JOINTS, TCP_OFFSET
from legs_f2f.scenes import Evaluation, SceneConfig, make_scene
from legs_f2f.sim.config import SimConfig
from wbc.gripper import GripperConfig, GripperController
from wbc.messages import EEChunk
from wbc.protocol import LowCmd
from wbc.se3 import mat_to_quat, quat_slerp


class EpisodeRunnerError(ValueError):
    """A scene without an expert, or a rate that is not a whole number of control ticks."""


def _sample(chunk: EEChunk, t: float) -> tuple[np.ndarray, np.ndarray, float]:
    """TCP position (3,), quaternion wxyz (4,) and width [m] of ``chunk`` at ``t`` (ends held)."""
    ts = chunk.timestamps
    i = int(np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 1))
    j = min(i + 1, len(ts) - 1)
    s = 0.0 if j == i else float(np.clip((t - ts[i]) / (ts[j] - ts[i]), 0.0, 1.0))
    Ti, Tj = chunk.T_odom_tcp[i], chunk.T_odom_tcp[j]
    pos = (1 - s) * Ti[:3, 3] + s * Tj[:3, 3]
    quat = quat_slerp(mat_to_quat(Ti[:3, :3]), mat_to_quat(Tj[:3, :3]), s)
    width = (1 - s) * chunk.gripper_width[i] + s * chunk.gripper_width[j]
    return pos, quat, float(width)


class EpisodeRunner:
    """Runs and records expert episodes of one scene with the floating gripper.

    Args:
        scene: registered scene name.
        fps: recording rate [Hz].
        size: image side [px].
        camera: recorded camera.
        flow_horizon: H of the flow labels [frames].
    """

    def __init__(
        self,
        scene: str,
        *,
        fps: float = 10.0,
        size: int = 224,
        camera: str = "wrist_cam",
        flow_horizon: int = 4,
    ) -> None:
        from legs_f2f import experts

        self.scene = make_scene(
            scene, robot="gripper", config=_scene_config(scene, SimConfig(image_size=(size, size)))
        )
        control_dt = self.scene.config.sim.control_dt
        ticks = round(1.0 / (fps * control_dt))
        if ticks < 1 or abs(ticks * control_dt * fps - 1.0) > 1e-6:
            raise EpisodeRunnerError(f"1/{fps} Hz is not a whole number of {control_dt} s ticks")
        self._ticks, self._dt = ticks, ticks * control_dt
        registry = getattr(experts, "EXPERTS", {})
        if scene not in registry:
            raise EpisodeRunnerError(
                f"scene {scene!r} has no registered expert; experts: "
                f"{', '.join(registry) or 'none'}"
            )
        self.expert = registry[scene]()
        self.capture = FrameCapture(
            self.scene.sim, target=self.scene.target, camera=camera, size=(size, size)
        )
        self.recorder = EpisodeRecorder(RecorderConfig(flow_horizon=flow_horizon))
        m = self.scene.model
        limits = np.array([m.jnt_range[m.joint(j).id] for j in FINGER_JOINTS])
        effort = np.array([m.actuator(j).ctrlrange[1] for j in FINGER_JOINTS])
        self._fingers = GripperController(GripperConfig(), limits, effort)

    def _drive(self, chunk: EEChunk) -> None:
        """Execute ``chunk`` for one recording period, tick by tick."""
        sc, d = self.scene, self.scene.data
        for _ in range(self._ticks):
            pos, quat, width = _sample(chunk, sc.time)
            z = _quat_z(quat)
            d.mocap_pos[0] = pos - TCP_OFFSET * z  # the handle holds the flange
            d.mocap_quat[0] = quat
            st = sc.sim.robot.read()
            q_des, dq_des, kp, kd, tau = self._fingers.command(width, st.q, st.dq)
            sc.sim.robot.write(
                LowCmd(
                    joint_names=FINGER_JOINTS, q_des=q_des, dq_des=dq_des, kp=kp, kd=kd, tau_ff=tau
                )
            )
            sc.step()  # the verdict may come mid-period; frames stay on the 10 Hz grid

    def run(self, seed: int) -> tuple[dict[str, np.ndarray], Evaluation]:
        """One episode from ``seed``: its arrays (see :mod:`legs_f2f.data.recorder`) and the
        scene's verdict."""
        sc = self.scene
        sc.reset(seed)
        self.expert.reset(sc)
        while True:
            T_obj = sc.target_pose()
            st = sc.sim.robot.read()
            self.recorder.add(
                t=sc.time,
                T_tcp=sc.tcp_pose(),
                gripper_width=float(st.q.sum()),
                frame=self.capture.capture(),
                T_object=T_obj,
            )
            ev = sc.evaluate()
            if ev.done:
                return self.recorder.finish(), ev
            sc.mark_action(sc.time)
            self._drive(self.expert.act(sc.time))

    def close(self) -> None:
        self.scene.close()


def _quat_z(q: np.ndarray) -> np.ndarray:
    """(3,) third column of the rotation of unit quaternion wxyz ``q``."""
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def _scene_config(name: str, sim: SimConfig) -> SceneConfig:
    from dataclasses import replace

    from legs_f2f.scenes import SCENES

    return replace(SCENES[name].config_cls(), sim=sim)


__all__ = ["EpisodeRunner", "EpisodeRunnerError"]
