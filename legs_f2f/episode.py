"""Run one episode: a scene, an embodiment and a policy, to a verdict.

The loop, on the simulation clock (control period 2 ms, policy period 0.1 s)::

    reset(seed) ─┬─ on_reset(scene)
                 ├─ every policy period: chunk = policy.act(t) -> embodiment (first one marks
                 │   the scene's "first action")
                 ├─ every control tick: embodiment follows its trajectory, scene.step()
                 ├─ every camera period: on_frame(scene), video frame (scene view | wrist view)
                 └─ verdict -> tail_s more for the video -> EpisodeResult

Embodiments (:func:`legs_f2f.driver.make_driver`, one :class:`~legs_f2f.driver.Driver`
interface): the floating gripper follows the chunks through
:class:`~legs_f2f.floating_gripper.FloatingGripperDriver`; ``go2_saber`` and ``ur5e`` through
the whole-body controller, :class:`~legs_f2f.wbc_driver.WbcDriver` (QP -> LowCmd -> the
simulated motors, base pose estimated from the pose sensor). On the Go2 odom drifts from the
world: the policy is reset with ``T_odom_world=driver.T_odom_world_at`` (the privileged true
drift, a function of time) so a world-frame expert plans in the robot's odom.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Protocol

import numpy as np

from legs_f2f.driver import DriverError, make_driver
from legs_f2f.scenes.base import VIEW_CAMERA, Evaluation, Scene
from legs_f2f.sim.video import side_by_side
from wbc.controller import ChunkDeferred
from wbc.messages import EEChunk

__all__ = ["EpisodeConfig", "EpisodeError", "EpisodeResult", "make_driver", "run_episode"]


class EpisodeError(DriverError):
    """The episode cannot run (e.g. an embodiment without its controller)."""


class Policy(Protocol):
    """What the episode runner needs of a policy (the experts satisfy it)."""

    @property
    def period_s(self) -> float: ...

    def reset(self, scene: Scene) -> None:
        """Start an episode. On a drifting odom (Go2) it is called as
        ``reset(scene, T_odom_world=fn)`` with ``fn(t) -> (4, 4)``, as the experts accept."""

    def act(self, t: float) -> EEChunk: ...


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
    policy: Policy,
    seed: int,
    config: EpisodeConfig | None = None,
    on_frame: Callable[[Scene], None] | None = None,
    on_reset: Callable[[Scene], None] | None = None,
) -> EpisodeResult:
    """Run ``policy`` on ``scene`` from ``reset(seed)`` to the verdict (plus ``tail_s``).

    Args:
        scene: the scene (any registered one, any of its robots).
        policy: gives a chunk every ``period_s``.
        seed: episode seed (>= 0); same seed, same episode.
        config: video and tail settings.
        on_frame: called with the scene after each camera period (10 Hz by default), e.g. to
            record a dataset frame; it must not change the simulation.
        on_reset: called once with the scene after the resets, before the first action
            (t = 0), e.g. to record the first dataset frame; it must not change the simulation.

    Returns:
        The episode's result (its frames if ``config.record_video``).

    Raises:
        EpisodeError: if the embodiment cannot be driven.
    """
    config = EpisodeConfig() if config is None else config
    sc = scene.config.sim
    ticks_policy = round(policy.period_s / sc.control_dt)
    if ticks_policy < 1 or abs(ticks_policy * sc.control_dt - policy.period_s) > 1e-9:
        raise EpisodeError(
            f"policy period {policy.period_s} s is not a whole number of "
            f"control periods ({sc.control_dt} s)"
        )
    ticks_frame = sc.steps_per_frame // sc.steps_per_control
    try:
        driver = make_driver(scene)
    except DriverError as e:
        raise EpisodeError(str(e)) from None
    scene.reset(seed)
    driver.reset()
    if driver.drifts:
        policy.reset(scene, T_odom_world=driver.T_odom_world_at)
    else:
        policy.reset(scene)
    if on_reset is not None:
        on_reset(scene)
    frames: list[np.ndarray] = []
    chunks = 0
    tick = 0
    t_end: float | None = None
    max_ticks = int(np.ceil((scene.config.timeout_s + config.tail_s + 1.0) / sc.control_dt))
    while tick < max_ticks:
        t = scene.time
        if tick % ticks_policy == 0 and t_end is None:
            try:
                driver.add(policy.act(t), t)
            except ChunkDeferred:
                pass  # the stance is recovering (a safe reaction, counted): the next one goes in
            scene.mark_action(t)
            chunks += 1
        driver.tick(t)
        ev = scene.step()
        tick += 1
        if tick % ticks_frame == 0:
            if on_frame is not None:
                on_frame(scene)
            if config.record_video:
                frames.append(
                    side_by_side(
                        scene.sim.render(VIEW_CAMERA, config.view_size),
                        scene.sim.render("wrist_cam", config.view_size),
                    )
                )
        if ev.done and t_end is None:
            t_end = scene.time
        if t_end is not None and scene.time >= t_end + config.tail_s:
            break
    return EpisodeResult(
        seed=int(seed),
        evaluation=scene.evaluate(),
        duration_s=scene.time,
        chunks=chunks,
        frames=frames,
        controller_stats=None if driver.stats is None else asdict(driver.stats),
    )
