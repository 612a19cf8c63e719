"""One recorded demonstration: the scene's expert drives the floating gripper, frames are
captured at the recording rate, and the episode's arrays come out.

Timing (10 Hz recording, 2 ms control)::

    t = 0.0          0.1          0.2   …
        capture      capture      capture        frame + truth at the same instant
        act(t)       act(t)       act(t)         the expert's chunk, executed from t (no latency)
        └─ 50 control ticks: the driver follows its trajectory ─┘

The episode is run by :func:`legs_f2f.episode.run_episode` with the driver every other
caller uses, :class:`~legs_f2f.floating_gripper.FloatingGripperDriver` (chunks merged into
the whole-body controller's trajectory buffer, fingers through the force-limited
:mod:`wbc.gripper` law), so the demonstrations are recorded with the same execution the
expert success figures are measured with. Frames are captured after the reset (t = 0) and
every recording period; recording stops at the first frame after the scene has decided the
episode.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from legs_f2f.data.frames import FrameCapture
from legs_f2f.data.recorder import EpisodeRecorder, RecorderConfig
from legs_f2f.episode import EpisodeConfig, run_episode
from legs_f2f.scenes import SCENES, Evaluation, Scene, make_scene
from legs_f2f.sim.config import SimConfig


class EpisodeRunnerError(ValueError):
    """A scene without an expert, or a rate that is not a whole number of control ticks."""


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

        control_dt = SimConfig().control_dt
        ticks = round(1.0 / (fps * control_dt))
        if ticks < 1 or abs(ticks * control_dt * fps - 1.0) > 1e-6:
            raise EpisodeRunnerError(f"1/{fps} Hz is not a whole number of {control_dt} s ticks")
        self._dt = ticks * control_dt
        registry = getattr(experts, "EXPERTS", {})
        if scene not in registry:
            raise EpisodeRunnerError(
                f"scene {scene!r} has no registered expert; experts: "
                f"{', '.join(registry) or 'none'}"
            )
        sim = SimConfig(image_size=(size, size), camera_dt=self._dt)
        self.scene = make_scene(
            scene, robot="gripper", config=replace(SCENES[scene].config_cls(), sim=sim)
        )
        self.expert = registry[scene]()
        self.capture = FrameCapture(
            self.scene.sim, target=self.scene.target, camera=camera, size=(size, size)
        )
        self.recorder = EpisodeRecorder(RecorderConfig(flow_horizon=flow_horizon))
        # run past the verdict by one recording period: the first frame after it is recorded
        self._episode = EpisodeConfig(record_video=False, tail_s=self._dt)

    def run(self, seed: int) -> tuple[dict[str, np.ndarray], Evaluation]:
        """One episode from ``seed``: its arrays (see :mod:`legs_f2f.data.recorder`) and the
        scene's verdict."""
        ended = False

        def record(sc: Scene) -> None:
            nonlocal ended
            if ended:  # the tail after the first frame past the verdict
                return
            self.recorder.add(
                t=sc.time,
                T_tcp=sc.tcp_pose(),
                gripper_width=float(sc.sim.robot.read().q.sum()),
                frame=self.capture.capture(),
                T_object=sc.target_pose(),
            )
            ended = sc.evaluate().done

        self.recorder = EpisodeRecorder(self.recorder.config)  # no steps of an aborted run
        r = run_episode(
            self.scene, self.expert, seed, self._episode, on_frame=record, on_reset=record
        )
        return self.recorder.finish(), r.evaluation

    def close(self) -> None:
        self.scene.close()


__all__ = ["EpisodeRunner", "EpisodeRunnerError"]
