"""Whether a scene's expert demonstrations can be learned from the wrist camera alone.

Three figures per scene, each over a set of seeds:

- **visible before move**: the fraction of episodes in which the target shows in the wrist
  view (its mask, as the camera sees it with the gripper in front, covers at least
  ``min_pixels`` at ``size``²) before the expert's first motion that depends on it. Until
  the target is seen, the TCP must stay within ``tolerance`` of a motion that is the same
  in every episode: the reference is, at every frame, the median of the TCP's displacement
  from its own start over the episodes that have not seen the target by then (an expert
  that waits has a zero reference; one that makes the same search in every episode has
  that search; an episode that has seen the target may move on it and leaves the
  reference). An episode passes if its TCP stays within ``tolerance`` of the reference
  until the frame it first sees the target (an episode that never sees it must never
  leave the reference). A policy that sees only images can do no better than guess on a
  move that precedes the target's first appearance.
- **in view**: the fraction of an episode's frames in which the target is seen, averaged.
- **unstable rate**: the fraction of expert episodes through the asynchronous runtime
  (:mod:`legs_f2f.runtime`) at a given latency that end ``unstable`` (the simulation
  diverged), over modes and seeds.

Frames are taken as the demonstrations are recorded: every camera period (0.1 s) from the
reset (t = 0) to the scene's verdict, the expert acting without latency
(:func:`legs_f2f.episode.run_episode`).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

MIN_PIXELS_96 = 5  # [px] at 96²


class SceneCheckError(ValueError):
    """Bad check settings or episodes that cannot be compared."""


@dataclass(frozen=True, kw_only=True)
class ViewCheckConfig:
    """Settings of the wrist-view checks.

    Attributes:
        size: square image side of the masks [px] (the recorded resolution).
        min_pixels: mask pixels at ``size``² from which the target counts as seen.
        tolerance: TCP distance from the common motion that counts as a move [m].
        camera: the wrist camera.
    """

    size: int = 96
    min_pixels: int = MIN_PIXELS_96
    tolerance: float = 0.02
    camera: str = "wrist_cam"

    def __post_init__(self) -> None:
        if not (isinstance(self.size, int) and 16 <= self.size <= 1024):
            raise SceneCheckError(f"size must be an int in [16, 1024] px, got {self.size!r}")
        if not (isinstance(self.min_pixels, int) and 1 <= self.min_pixels <= self.size**2):
            raise SceneCheckError(
                f"min_pixels must be an int in [1, size²], got {self.min_pixels!r}"
            )
        if not 0.001 <= self.tolerance <= 0.5:
            raise SceneCheckError(f"tolerance must be in [0.001, 0.5] m, got {self.tolerance}")


@dataclass(frozen=True, kw_only=True)
class ViewEpisode:
    """One expert episode as the wrist camera saw it.

    Attributes:
        seed: the scene's seed.
        success: the scene's verdict.
        failure: its failure reason, or None.
        t: (N,) frame times [s], from 0 every camera period.
        tcp: (N, 3) TCP position in world at each frame [m].
        pixels: (N,) pixels of the target visible in the wrist view at each frame.
    """

    seed: int
    success: bool
    failure: str | None
    t: np.ndarray
    tcp: np.ndarray
    pixels: np.ndarray


@dataclass(frozen=True, kw_only=True)
class ViewVerdict:
    """The visible-before-move rule for one episode.

    Attributes:
        seed: the scene's seed.
        seen_frame: first frame with the target seen, or None.
        move_frame: first frame off the common motion up to ``seen_frame``, or None.
        ok: did not leave the common motion before the target was seen.
        in_view: fraction of the frames with the target seen.
    """

    seed: int
    seen_frame: int | None
    move_frame: int | None
    ok: bool
    in_view: float


def record_view(scene, expert, seed: int, config: ViewCheckConfig | None = None) -> ViewEpisode:  # noqa: ANN001
    """Run the expert on ``scene`` from ``seed`` (no latency) and keep, at every camera
    frame, the TCP position and the target's visible pixels in the wrist view.

    Args:
        scene: a :class:`~legs_f2f.scenes.base.Scene` (any robot).
        expert: the scene's expert (:class:`~legs_f2f.experts.base.ExpertPolicy`).
        seed: episode seed.
        config: image size and camera.

    Returns:
        The episode's frames.
    """
    from legs_f2f.episode import EpisodeConfig, run_episode

    cfg = ViewCheckConfig() if config is None else config
    label = 1 + scene.composed.objects.index(scene.target)
    ts: list[float] = []
    tcps: list[np.ndarray] = []
    pix: list[int] = []
    done = False

    def frame(sc) -> None:  # noqa: ANN001
        nonlocal done
        if done:
            return
        seg = sc.sim.segment(cfg.camera, (cfg.size, cfg.size))
        ts.append(sc.time)
        tcps.append(sc.tcp_pose()[:3, 3].copy())
        pix.append(int(np.count_nonzero(seg == label)))
        done = sc.evaluate().done

    r = run_episode(
        scene,
        expert,
        seed,
        EpisodeConfig(record_video=False, tail_s=0.0),
        on_frame=frame,
        on_reset=frame,
    )
    return ViewEpisode(
        seed=int(seed),
        success=bool(r.evaluation.success),
        failure=r.evaluation.failure,
        t=np.array(ts),
        tcp=np.array(tcps),
        pixels=np.array(pix, dtype=np.int64),
    )


def judge_views(
    episodes: Sequence[ViewEpisode], config: ViewCheckConfig | None = None
) -> list[ViewVerdict]:
    """The visible-before-move rule (module docstring) for each of ``episodes``.

    Raises:
        SceneCheckError: for no episodes or frames at different times.
    """
    cfg = ViewCheckConfig() if config is None else config
    if not episodes:
        raise SceneCheckError("no episodes to judge")
    n = max(len(e.t) for e in episodes)
    longest = max(episodes, key=lambda e: len(e.t)).t
    for e in episodes:
        if not np.allclose(e.t, longest[: len(e.t)], atol=1e-6):
            raise SceneCheckError(f"episode {e.seed}: frames at other times than the others")
    # (E, n, 3) displacement from the start, NaN after an episode's end or once it has seen
    # the target (from then on it may move on what it saw)
    seen = [e.pixels >= cfg.min_pixels for e in episodes]
    k_seen = [int(np.argmax(v)) if v.any() else None for v in seen]
    blind = np.full((len(episodes), n, 3), np.nan)
    for i, e in enumerate(episodes):
        end = len(e.t) if k_seen[i] is None else k_seen[i] + 1
        blind[i, :end] = (e.tcp - e.tcp[0])[:end]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # frames at which all have seen it
        ref = np.nanmedian(blind, axis=0)  # (n, 3) the common motion of the unseeing
    out = []
    for i, e in enumerate(episodes):
        m = len(e.t) if k_seen[i] is None else k_seen[i] + 1
        off = np.linalg.norm(blind[i, :m] - ref[:m], axis=1) > cfg.tolerance
        k_move = int(np.argmax(off)) if off.any() else None
        ok = k_move is None
        out.append(
            ViewVerdict(
                seed=e.seed,
                seen_frame=k_seen[i],
                move_frame=k_move,
                ok=ok,
                in_view=float(seen[i].mean()),
            )
        )
    return out


def unstable_rate(
    scene,  # noqa: ANN001
    seeds: Sequence[int],
    modes: Sequence[str] = ("sync", "naive_async", "vlash"),
    latency: str = "0.125,0.2,0.05",
) -> dict:
    """The scene's expert through the asynchronous runtime at ``latency`` (Δo, Δi, Δc [s];
    default the paper's) in each of ``modes``, as ``python -m legs_f2f.eval`` runs it.

    Returns:
        ``{"episodes", "unstable", "rate", "unstable_seeds": {mode: [seeds]},
        "success_rate": {mode: rate}}``.
    """
    from legs_f2f.runtime.latency import parse_latency
    from legs_f2f.runtime.modes import Mode, ModeConfig
    from legs_f2f.runtime.planners import make_planner, make_provider
    from legs_f2f.runtime.runner import AsyncRunner, RunnerConfig

    if not seeds or not modes:
        raise SceneCheckError("need at least one seed and one mode")
    lat = parse_latency(latency)
    bad: dict[str, list[int]] = {}
    success: dict[str, float] = {}
    for m in modes:
        mode = Mode(ModeConfig(name=m, dt=0.1, chunk_len=16), lat, make_provider(m))
        runner = AsyncRunner(scene, make_planner(scene, m), mode, RunnerConfig(clock="sim"))
        ok = 0
        for s in seeds:
            ev = runner.run(int(s)).evaluation
            ok += bool(ev.success)
            if ev.failure == "unstable":
                bad.setdefault(m, []).append(int(s))
        success[m] = ok / len(seeds)
    n = len(seeds) * len(modes)
    k = sum(len(v) for v in bad.values())
    return {
        "episodes": n,
        "unstable": k,
        "rate": k / n,
        "unstable_seeds": bad,
        "success_rate": success,
    }


__all__ = [
    "MIN_PIXELS_96",
    "SceneCheckError",
    "ViewCheckConfig",
    "ViewEpisode",
    "ViewVerdict",
    "judge_views",
    "record_view",
    "unstable_rate",
]
