"""One recorded demonstration: the scene's expert drives the floating gripper, frames are
captured at the recording rate, and the episode's arrays come out.

Timing (10 Hz recording, 2 ms control)::

    t = 0.0          0.1          0.2   …
        capture      capture      capture        frame + truth at the same instant
        act(t)       act(t)       act(t)         the expert's chunk, executed from t (no latency)
        └─ 50 control ticks: the driver follows its trajectory ─┘

The episode is run by :func:`legs_f2f.episode.run_episode`, the runtime's one loop at zero
latency (:class:`~legs_f2f.runtime.runner.AsyncRunner`), with the driver every other
caller uses, :class:`~legs_f2f.floating_gripper.FloatingGripperDriver` (chunks merged into
the whole-body controller's trajectory buffer, fingers through the force-limited
:mod:`wbc.gripper` law), so the demonstrations are recorded with the same execution the
expert success figures are measured with. Frames are captured after the reset (t = 0) and
every recording period; recording stops at the first frame after the scene has decided the
episode.

The commanded gripper width of a step (``action_gripper_width``) is the target at the step's
instant ``t`` of the chunk executed from ``t``: the chunk of ``act(t)``, which the loop asks
for right after the frame at ``t`` is captured, so a captured step waits for that chunk
before it is recorded. The last frame (after the verdict no chunk follows) takes the target
of the chunk still being executed, read at its instant.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from legs_f2f.data.frames import FrameCapture
from legs_f2f.data.recorder import EpisodeRecorder, RecorderConfig
from legs_f2f.episode import EpisodeConfig, run_episode
from legs_f2f.scenes import SCENES, Evaluation, Scene, make_scene
from legs_f2f.sim.config import SimConfig
from wbc.messages import EEChunk


class EpisodeRunnerError(ValueError):
    """A scene without an expert, or a rate that is not a whole number of control ticks."""


def _chunk_width(chunk: EEChunk, t: float) -> float:
    """The chunk's target gripper width at ``t`` (linear between its points, held at its
    ends) [m]."""
    return float(np.interp(t, chunk.timestamps, chunk.gripper_width))


class _CommandedWidth:
    """Wraps the expert: each chunk it returns is seen first, so the step captured at the
    chunk's instant can be completed with the width the chunk commands there."""

    def __init__(self, expert, on_chunk) -> None:  # noqa: ANN001
        self.expert, self._on_chunk = expert, on_chunk

    @property
    def period_s(self) -> float:
        return self.expert.period_s

    def reset(self, scene: Scene, **kwargs: object) -> None:
        self.expert.reset(scene, **kwargs)

    def act(self, t: float) -> EEChunk:
        chunk = self.expert.act(t)
        self._on_chunk(t, chunk)
        return chunk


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
        registry = experts.EXPERTS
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
        pending: dict | None = None  # the captured step that waits for its chunk
        last: EEChunk | None = None

        def flush(chunk: EEChunk) -> None:
            nonlocal pending
            if pending is not None:
                self.recorder.add(**pending, action_gripper_width=_chunk_width(chunk, pending["t"]))
                pending = None

        def on_chunk(t: float, chunk: EEChunk) -> None:
            nonlocal last
            if pending is not None and abs(pending["t"] - t) > 1e-9:
                raise EpisodeRunnerError(
                    f"the chunk of t = {t} s follows a frame captured at {pending['t']} s"
                )
            last = chunk
            flush(chunk)

        def record(sc: Scene) -> None:
            nonlocal ended, pending
            if ended:  # the tail after the first frame past the verdict
                return
            if pending is not None:  # no chunk came at that frame's instant
                flush(last)
            pending = dict(
                t=sc.time,
                T_tcp=sc.tcp_pose(),
                gripper_width=float(sc.sim.robot.read().q.sum()),
                frame=self.capture.capture(),
                T_object=sc.target_pose(),
            )
            self._captured(sc, pending)
            ended = sc.evaluate().done

        self.recorder = EpisodeRecorder(self.recorder.config)  # no steps of an aborted run
        r = run_episode(
            self.scene,
            self._actor(on_chunk),
            seed,
            self._episode,
            on_frame=record,
            on_reset=record,
        )
        if pending is not None:
            flush(last)
        return self.recorder.finish(), r.evaluation

    def _actor(self, on_chunk) -> _CommandedWidth:  # noqa: ANN001
        """What drives the gripper: the expert (a subclass may put a learner in its place);
        ``on_chunk(t, chunk)`` must see every chunk it returns."""
        return _CommandedWidth(self.expert, on_chunk)

    def _captured(self, scene: Scene, step: dict) -> None:
        """Called with each captured step (the keyword arguments of
        :meth:`~legs_f2f.data.recorder.EpisodeRecorder.add` but the commanded width) before
        it waits for its chunk; a subclass may add to it (e.g. ``expert_chunk``)."""

    def close(self) -> None:
        self.scene.close()


__all__ = ["EpisodeRunner", "EpisodeRunnerError"]
