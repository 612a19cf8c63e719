"""A video strip of one evaluation episode: frames of the third-person and the wrist view.

    third person  ┃ t0 ┃ t1 ┃ … ┃ t5 ┃    (the scene's own third_person camera)
    wrist         ┃ t0 ┃ t1 ┃ … ┃ t5 ┃    (o(t); in ``f2f`` with a painted checkpoint, the
                                           ô(t+H) its Flow2Future checkpoint paints)

One episode of ``mode`` through the runtime, as :class:`legs_f2f.eval.EvalWorker` runs it
(the same scene, policy, latency and rendered wrist size), with every camera frame kept and
``n`` of them, evenly spaced over the episode, laid out in two rows. For ``f2f`` with a
painted checkpoint the mode's future provider is the
:class:`~legs_f2f.runtime.flow2future_provider.Flow2FutureProvider` of the Flow2Future
checkpoint the policy was trained with (the learned policy paints its own input; the
provider's ô is what is shown), as ``python -m legs_f2f.sim`` does for its video.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _resize(image: np.ndarray, height: int, width: int) -> np.ndarray:
    import cv2

    return cv2.resize(np.ascontiguousarray(image), (width, height), interpolation=cv2.INTER_AREA)


def record_strip(
    cfg: object,
    scene_name: str,
    mode_name: str,
    path: Path,
    *,
    n: int = 6,
    view: tuple[int, int] = (120, 160),
) -> dict:
    """Run episode ``cfg.seed`` of ``mode_name`` on ``scene_name`` and write its strip.

    Args:
        cfg: the :class:`legs_f2f.eval.EvalConfig` of the evaluation (policy, latency,
            robot, timeout, wrist size; its first latency is used).
        scene_name: the scene.
        mode_name: the mode.
        path: the PNG to write.
        n: frames in the strip.
        view: (height, width) of each tile [px].

    Returns:
        {path, seed, success, failure, frames: the episode's frame count, times_s: the
        simulated time of each tile [s], wrist: ``o(t)`` or ``ô(t+H)``}.
    """
    import cv2

    from legs_f2f.episode_video import KeepLast, flow_provider, wrist_image
    from legs_f2f.eval import _make_scene
    from legs_f2f.policy_registry import EXPERT, resolve_policy
    from legs_f2f.runtime.modes import Mode, ModeConfig
    from legs_f2f.runtime.planners import make_provider
    from legs_f2f.runtime.runner import AsyncRunner, RunnerConfig
    from legs_f2f.scenes.base import VIEW_CAMERA

    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if cfg.policy != EXPERT:
        import torch

        torch.set_num_threads(1)  # as legs_f2f.eval runs a learned policy (threads contend)
    policy = resolve_policy(
        cfg.policy, scene=scene_name, mode=mode_name, dt=cfg.dt, chunk_len=cfg.chunk_len
    )
    provider = make_provider(mode_name)
    keep = None
    f2f = flow_provider(cfg.policy, mode_name, policy) if cfg.policy != EXPERT else None
    if f2f is not None:
        provider = keep = KeepLast(f2f)
    mode = Mode(
        ModeConfig(name=mode_name, dt=cfg.dt, chunk_len=cfg.chunk_len),
        cfg.latencies[0],
        provider,
    )
    learned = cfg.policy != EXPERT
    size = (cfg.image_size, cfg.image_size)
    scene = _make_scene(cfg, scene_name)
    tiles: list[tuple[np.ndarray, np.ndarray]] = []
    times: list[float] = []
    try:
        runner = AsyncRunner(
            scene, policy, mode, RunnerConfig(render=learned, image_size=size if learned else None)
        )

        def frame(s: object) -> None:
            wrist = wrist_image(s, keep, runner.config.camera, size)
            w = min(view[1], view[0] * wrist.shape[1] // wrist.shape[0])
            tiles.append((s.sim.render(VIEW_CAMERA, view), _resize(wrist, view[0], w)))
            times.append(float(s.time))

        r = runner.run(cfg.seed, on_frame=frame)
    finally:
        scene.close()
    if not tiles:
        raise ValueError(f"episode {cfg.seed} of {scene_name} / {mode_name} gave no frames")
    pick = np.unique(np.linspace(0, len(tiles) - 1, n).round().astype(int))
    gap = np.full((view[0], 4, 3), 255, np.uint8)
    top = np.concatenate([x for i in pick for x in (tiles[i][0], gap)][:-1], axis=1)
    wr = [tiles[i][1] for i in pick]
    pad = [np.pad(w, ((0, 0), (0, view[1] - w.shape[1]), (0, 0)), constant_values=255) for w in wr]
    bottom = np.concatenate([x for w in pad for x in (w, gap)][:-1], axis=1)
    strip = np.concatenate([top, np.full((4, top.shape[1], 3), 255, np.uint8), bottom], axis=0)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    d = r.to_dict()
    return {
        "path": str(path),
        "seed": cfg.seed,
        "success": d["success"],
        "failure": d["failure"],
        "frames": len(tiles),
        "times_s": [round(times[i], 2) for i in pick],
        "wrist": "ô(t+H)" if keep is not None else "o(t)",
    }


__all__ = ["record_strip"]
