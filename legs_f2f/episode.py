"""The zero-latency episode: the runtime's one loop with a live expert and no latency.

:func:`run_episode` is :class:`~legs_f2f.runtime.runner.AsyncRunner` in mode ``naive_async``
with a zero :class:`~legs_f2f.runtime.latency.LatencyModel` and the policy
:class:`LiveExpert` (an expert whose view is the live scene). On the simulation clock
(control period 2 ms, camera and policy period 0.1 s), the runtime's event order gives::

    reset(seed) ─┬─ on_reset(scene); frame of t = 0
                 ├─ every policy period t: request on the frame of t -> the expert plans
                 │   act(t) in the same tick -> queued at t -> the controller takes it at t
                 │   (the first marks the scene's "first action")
                 ├─ every control tick: the embodiment follows its trajectory, scene.step()
                 ├─ every camera period: on_frame(scene), video frame (scene view | wrist view)
                 └─ verdict -> tail_s more for the video -> EpisodeResult

The chunk reaches the controller exactly as the expert gave it (its stamps t + k·period_s,
its poses and widths): the demonstrations and the expert figures are those of the loop this
replaced.

Embodiments (:func:`legs_f2f.driver.make_driver`, one :class:`~legs_f2f.driver.Driver`
interface): the floating gripper follows the chunks through
:class:`~legs_f2f.floating_gripper.FloatingGripperDriver`; ``go2_saber`` and ``ur5e`` through
the whole-body controller, :class:`~legs_f2f.wbc_driver.WbcDriver` (QP -> LowCmd -> the
simulated motors, base pose estimated from the pose sensor), or a controller in another
process (``driver=`` a :class:`~legs_f2f.remote_driver.RemoteDriver`). On a drifting odom
(Go2) the expert maps its world-frame plan by ``PolicyInput.T_odom_world`` (the privileged
true odom of the frame's time) so it plans in the robot's odom.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from legs_f2f.driver import Driver, DriverError, make_driver
from legs_f2f.episode_video import episode_frame
from legs_f2f.experts import ExpertPolicy
from legs_f2f.runtime.latency import LatencyModel
from legs_f2f.runtime.modes import Mode, ModeConfig
from legs_f2f.runtime.policy_interface import ActionChunk, PolicyInput
from legs_f2f.runtime.runner import AsyncRunner, RunnerConfig
from legs_f2f.scenes.base import Evaluation, Scene

__all__ = [
    "EpisodeConfig",
    "EpisodeError",
    "EpisodeResult",
    "LiveExpert",
    "make_driver",
    "run_episode",
]

ZERO_LATENCY = LatencyModel(obs=0.0, inference=0.0, controller=0.0)
LIVE_MODE = "naive_async"  # at zero latency: plan on the newest frame, execute from its time


class EpisodeError(DriverError):
    """The episode cannot run (e.g. an embodiment without its controller)."""


class LiveExpert:
    """A scene's expert as a :class:`~legs_f2f.runtime.policy_interface.Policy` whose view is
    the live scene: it reads the simulation as it is at the plan time and continues from its
    own last chunk, so it runs only where the plan time is now (zero latency).

    Args:
        scene: the live scene the expert plays.
        expert: an :class:`~legs_f2f.experts.base.ExpertPolicy` (or an object with its
            ``period_s``, ``reset(scene[, T_odom_world=fn])`` and ``act(t) -> EEChunk``).
        drifting_odom: the robot's odom drifts from the world (Go2): the expert is reset
            with ``T_odom_world = fn`` and maps each plan by the input's ``T_odom_world``;
            otherwise it is reset with the scene alone (odom is the world).
    """

    def __init__(self, scene: Scene, expert: ExpertPolicy, *, drifting_odom: bool = False) -> None:
        self.scene, self.expert, self.drifting_odom = scene, expert, bool(drifting_odom)
        self._T_odom_world = np.eye(4)
        self._t: float | None = None

    @property
    def period_s(self) -> float:
        """The expert's chunk period [s]."""
        return float(self.expert.period_s)

    def reset(self, seed: int) -> None:  # noqa: ARG002 - the scene is already reset(seed)
        """Start the expert on the live scene (after the scene's and the driver's resets)."""
        self._T_odom_world, self._t = np.eye(4), None
        if self.drifting_odom:
            self.expert.reset(self.scene, T_odom_world=self._odom)
        else:
            self.expert.reset(self.scene)

    def _odom(self, t: float) -> np.ndarray:
        if self._t is not None and abs(t - self._t) > 1e-9:
            raise EpisodeError(f"the live expert was asked for odom at {t} s, planning {self._t} s")
        return self._T_odom_world

    def __call__(self, inp: PolicyInput) -> ActionChunk:
        """The expert's chunk from ``inp.t_anchor``, which must be the live scene's time."""
        if abs(inp.t_anchor - self.scene.time) > 1e-9:
            raise EpisodeError(
                f"a live expert plans from the live scene (t = {self.scene.time} s), not from "
                f"t_anchor = {inp.t_anchor} s: run it with zero latency"
            )
        self._T_odom_world, self._t = np.asarray(inp.T_odom_world, dtype=float), inp.t_anchor
        chunk = self.expert.act(inp.t_anchor)
        return ActionChunk(T_odom_tcp=chunk.T_odom_tcp, gripper_width=chunk.gripper_width)


@dataclass(frozen=True, kw_only=True)
class EpisodeConfig:
    """Settings of :func:`run_episode`.

    Attributes:
        record_video: keep a video frame (third-person | wrist) every camera period.
        view_size: (height, width) of each of the two views [px].
        tail_s: simulated time kept after the verdict, for the video [s].
    """

    record_video: bool = True
    view_size: tuple[int, int] = (240, 320)
    tail_s: float = 0.5

    def __post_init__(self) -> None:
        h, w = self.view_size
        if not (16 <= h <= 2048 and 16 <= w <= 2048):
            raise ValueError(f"view_size must be within 16..2048 px, got {self.view_size}")
        if not 0.0 <= self.tail_s <= 10.0:
            raise ValueError(f"tail_s must be in [0, 10] s, got {self.tail_s}")


@dataclass(kw_only=True)
class EpisodeResult:
    """One episode's outcome.

    Attributes:
        seed: the scene's seed.
        evaluation: the scene's verdict.
        duration_s: simulated time run [s].
        chunks: number of chunks the policy produced.
        frames: video frames (H, 2W, 3) uint8 (empty unless recorded).
        controller_stats: the whole-body controller's counters (``ticks``, ``qp_failures``,
            ``holds``, ``refused_chunks``, ``clamped``, ...) on a robot; None on the gripper.
    """

    seed: int
    evaluation: Evaluation
    duration_s: float
    chunks: int
    frames: list[np.ndarray] = field(default_factory=list)
    controller_stats: dict | None = None

    def to_dict(self) -> dict:
        """``{"seed", "success", "execution_time_s", "failure"}`` as in ``summary.json``."""
        return outcome_dict(self.seed, self.evaluation)


def outcome_dict(seed: int, evaluation: Evaluation) -> dict:
    """``{"seed", "success", "execution_time_s", "failure"}`` of one episode (JSON), shared by
    :meth:`EpisodeResult.to_dict` and the runtime's ``RunResult.to_dict``."""
    ev = evaluation
    exe = None if ev.execution_time_s is None else round(float(ev.execution_time_s), 3)
    return {
        "seed": seed,
        "success": bool(ev.success),
        "execution_time_s": exe,
        "failure": ev.failure,
    }


def run_episode(
    scene: Scene,
    policy: ExpertPolicy,
    seed: int,
    config: EpisodeConfig | None = None,
    on_frame: Callable[[Scene], None] | None = None,
    on_reset: Callable[[Scene], None] | None = None,
    *,
    driver: Driver | None = None,
) -> EpisodeResult:
    """Run the expert ``policy`` live on ``scene`` from ``reset(seed)`` to the verdict (plus
    ``tail_s``): the runtime with a zero latency (see the module docstring).

    Args:
        scene: the scene (any registered one, any of its robots).
        policy: the live expert (an :class:`~legs_f2f.experts.base.ExpertPolicy`): a chunk
            every ``period_s``, a whole number of control periods and of camera periods.
        seed: episode seed (>= 0); same seed, same episode.
        config: video and tail settings.
        on_frame: called with the scene after each camera period (10 Hz by default), e.g. to
            record a dataset frame; it must not change the simulation.
        on_reset: called once with the scene after the resets, before the first action
            (t = 0), e.g. to record the first dataset frame; it must not change the simulation.
        driver: the embodiment's driver (e.g. a
            :class:`~legs_f2f.remote_driver.RemoteDriver`); None: :func:`make_driver`.

    Returns:
        The episode's result (its frames if ``config.record_video``).

    Raises:
        EpisodeError: if the embodiment cannot be driven or the periods do not fit.
    """
    config = EpisodeConfig() if config is None else config
    sc = scene.config.sim
    period = float(policy.period_s)
    ticks_policy = round(period / sc.control_dt)
    if ticks_policy < 1 or abs(ticks_policy * sc.control_dt - period) > 1e-9:
        raise EpisodeError(
            f"policy period {period} s is not a whole number of control periods ({sc.control_dt} s)"
        )
    frames_policy = round(period / sc.camera_dt)
    if frames_policy < 1 or abs(frames_policy * sc.camera_dt - period) > 1e-9:
        raise EpisodeError(
            f"policy period {period} s is not a whole number of camera periods "
            f"({sc.camera_dt} s): the runtime plans on frames"
        )
    if driver is None:
        try:
            driver = make_driver(scene)
        except DriverError as e:
            raise EpisodeError(str(e)) from None
    live = LiveExpert(scene, policy, drifting_odom=driver.drifts)
    mode = Mode(ModeConfig(name=LIVE_MODE, dt=period), ZERO_LATENCY)
    runner = AsyncRunner(scene, live, mode, RunnerConfig(tail_s=config.tail_s), driver=driver)
    frames: list[np.ndarray] = []

    def frame(s: Scene) -> None:
        if on_frame is not None:
            on_frame(s)
        if config.record_video:
            frames.append(episode_frame(s, config.view_size, None, "wrist_cam", config.view_size))

    r = runner.run(seed, on_reset=on_reset, on_frame=frame)
    return EpisodeResult(
        seed=int(seed),
        evaluation=r.evaluation,
        duration_s=r.duration_s,
        chunks=r.stats.chunks,
        frames=frames,
        controller_stats=r.controller_stats,
    )
