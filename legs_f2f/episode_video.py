"""The video of one runtime episode: the third-person view beside the wrist view.

Shared by ``python -m legs_f2f.sim`` (its MP4s), ``python -m legs_f2f.eval --video DIR``,
:mod:`legs_f2f.strips` and :func:`legs_f2f.episode.run_episode` (its frames)::

    frame at every camera period:  third person (VIEW_CAMERA, view_size)  ┃  wrist view
    wrist view:  ô(t+H), the newest frame the policy saw with the Flow2Future flow painted
                 on it (``f2f`` with a painted checkpoint, ``flow=True``), else o(t) rendered
                 from the wrist camera at the runtime's wrist size; resized to the view's
                 height, aspect kept

ô(t+H) comes from a :class:`KeepLast` wrapped around the mode's future-observation provider:
it hands the policy what the provider gives (so the video changes no result) and keeps the
last ô that the ``shown`` provider (the policy's
:class:`~legs_f2f.runtime.flow2future_provider.Flow2FutureProvider`, :func:`flow_provider`)
painted for the same window.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


class KeepLast:
    """A future-observation provider that keeps the last ô(t+H) shown (for a video).

    Args:
        provider: the mode's provider; what it returns is what the policy gets.
        shown: a second provider whose ô is kept instead (e.g. the Flow2Future painter
            beside the runtime's constant-velocity stand-in), or None to keep
            ``provider``'s own. It is asked only for windows of its ``n_frames`` or more.

    Attributes:
        last: the last ô kept (a :class:`~legs_f2f.runtime.policy_interface.
            FutureObservation`), None before the first call; set it to None between episodes.
    """

    def __init__(self, provider: object, shown: object | None = None) -> None:
        self.provider = provider
        self.shown = shown
        self.n_frames = provider.n_frames
        self.last = None

    def __call__(self, window: object, t_future: float) -> object:
        out = self.provider(window, t_future)
        if self.shown is None:
            self.last = out
        elif len(window) >= self.shown.n_frames:
            self.last = self.shown(window, t_future)
        return out


def flow_provider(
    spec: str | Path, mode: str, policy: object, *, check_horizon: bool = True
) -> object | None:
    """The :class:`~legs_f2f.runtime.flow2future_provider.Flow2FutureProvider` of the
    Flow2Future checkpoint a painted learned policy was trained with, in its paint style,
    for mode ``f2f``; None for any other mode or policy (the expert, a real-image variant).

    Args:
        spec: the policy's directory: a bundle (its ``f2f`` variant is used) or a checkpoint.
        mode: the inference mode.
        policy: the resolved policy (:func:`legs_f2f.policy_registry.resolve_policy`).
        check_horizon: the provider refuses a ``t_future`` that is not its model's t + H·δt
            (off for a video beside a policy that refuses such a cell itself).

    Raises:
        BundleError: the checkpoint's Flow2Future checkpoint is missing or not its own.
    """
    from legs_f2f.runtime.learned_policy import (
        MODE_VARIANTS,
        LearnedPolicy,
        flow2future_dir,
        load_bundle,
    )

    if mode != "f2f" or not isinstance(policy, LearnedPolicy) or not policy.variant.uses_flow:
        return None
    from legs_f2f.runtime.flow2future_provider import Flow2FutureProvider

    ckpt = Path(spec)
    if not (ckpt / "config.json").exists():
        ckpt = load_bundle(ckpt).variants[MODE_VARIANTS[mode]]
    return Flow2FutureProvider.from_checkpoint(
        flow2future_dir(ckpt), style=policy.variant.paint_style, check_horizon=check_horizon
    )


def wrist_view(image: np.ndarray, height: int) -> np.ndarray:
    """(h, w, 3) uint8 resized to ``height`` rows, aspect kept."""
    import cv2

    h, w = image.shape[:2]
    size = (max(2, round(w * height / h)), height)
    return cv2.resize(np.ascontiguousarray(image), size, interpolation=cv2.INTER_LINEAR)


def wrist_image(
    scene: object, keep: KeepLast | None, camera: str, size: tuple[int, int] | None
) -> np.ndarray:
    """The wrist view now: ``keep``'s last painted ô(t+H) where it has one, else the wrist
    camera rendered at ``size`` ((height, width) [px], None for the scene's)."""
    f = keep.last if keep is not None else None
    if f is not None and f.image is not None:
        return f.image
    return scene.sim.render(camera, size)


def episode_frame(
    scene: object,
    view: tuple[int, int],
    keep: KeepLast | None,
    camera: str,
    size: tuple[int, int] | None,
) -> np.ndarray:
    """One video frame (view[0], view[1] + wrist width, 3) uint8: the third-person view
    rendered at ``view`` ((height, width) [px]) beside :func:`wrist_image`."""
    from legs_f2f.scenes.base import VIEW_CAMERA
    from legs_f2f.sim.video import side_by_side

    wrist = wrist_image(scene, keep, camera, size)
    return side_by_side(scene.sim.render(VIEW_CAMERA, view), wrist_view(wrist, view[0]))


class EpisodeVideo:
    """An MP4 of one episode, a frame per call (the runtime's ``on_frame``).

    Args:
        path: the MP4 to write (complete once :meth:`close` ran; ``.part.mp4`` until then).
        fps: frames per second (1 / the camera period).
        view: (height, width) of the third-person view [px].
        camera: the wrist camera.
        size: (height, width) the wrist camera is rendered at [px], None for the scene's.
        keep: the mode's :class:`KeepLast` (its ``last`` is reset here), or None for o(t).
    """

    def __init__(
        self,
        path: Path,
        *,
        fps: int,
        view: tuple[int, int],
        camera: str = "wrist_cam",
        size: tuple[int, int] | None = None,
        keep: KeepLast | None = None,
    ) -> None:
        from legs_f2f.sim.video import VideoWriter

        self.view, self.camera, self.size, self.keep = view, camera, size, keep
        if keep is not None:
            keep.last = None
        self.writer = VideoWriter(path, fps=fps)
        self.path = self.writer.path

    def __call__(self, scene: object) -> None:
        self.writer.add(episode_frame(scene, self.view, self.keep, self.camera, self.size))

    def close(self) -> None:
        """Finish the MP4 and move it into place."""
        self.writer.close()

    def discard(self) -> None:
        """Drop the unfinished MP4 (an episode that did not run)."""
        self.writer.discard()


__all__ = ["EpisodeVideo", "KeepLast", "episode_frame", "flow_provider", "wrist_view"]
