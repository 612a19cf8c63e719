"""Camera frames for the dataset: the RGB image, the same instant with the robot hidden, and
the masks that go with them.

The gripper-free frame is rendered by setting the robot geoms' alpha to 0 (MuJoCo skips
fully transparent geoms in both colour and segmentation rendering) and restoring it at once,
with no physics step between the renders, so every image of a :class:`CameraFrame` shows the same
instant.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from legs_f2f.sim.backend import Simulation


class FrameError(ValueError):
    """A camera or object the scene does not have."""


@dataclass(frozen=True, kw_only=True)
class CameraFrame:
    """One recorded camera instant: the images and masks the dataset stores (no robot state
    and no delivery time: what a policy receives at run time is
    :class:`legs_f2f.runtime.obs_buffer.Observation`).

    Attributes:
        rgb: (H, W, 3) uint8 what the camera sees.
        rgb_nogripper: (H, W, 3) uint8 the same instant with the robot hidden.
        object_mask: (H, W) bool the target object with the robot hidden (not occluded by the
            gripper; the visible part in ``rgb`` is ``object_mask & ~gripper_mask``).
        gripper_mask: (H, W) bool robot pixels in ``rgb`` (what the overlay pastes).
    """

    rgb: np.ndarray
    rgb_nogripper: np.ndarray
    object_mask: np.ndarray
    gripper_mask: np.ndarray


class FrameCapture:
    """Renders :class:`CameraFrame` s of one object from one camera of a simulation.

    Args:
        sim: the running simulation.
        target: the object whose mask is recorded (a name in ``sim.scene.objects``).
        camera: camera name (UMI's camera0 is the wrist camera).
        size: (height, width) [px].
    """

    def __init__(
        self,
        sim: Simulation,
        *,
        target: str,
        camera: str = "wrist_cam",
        size: tuple[int, int] = (224, 224),
    ) -> None:
        if camera not in sim.scene.cameras:
            raise FrameError(f"unknown camera {camera!r}; cameras: {', '.join(sim.scene.cameras)}")
        if target not in sim.scene.objects:
            raise FrameError(
                f"unknown object {target!r}; objects: {', '.join(sim.scene.objects) or 'none'}"
            )
        self._sim, self._camera, self._size = sim, camera, tuple(size)
        self._label = 1 + sim.scene.objects.index(target)
        self._robot = np.asarray(sim.scene.robot_geoms, dtype=int)

    @contextmanager
    def _robot_hidden(self) -> Iterator[None]:
        """The robot's geoms fully transparent inside the block (restored on leaving)."""
        rgba = self._sim.model.geom_rgba
        alpha = rgba[self._robot, 3].copy()
        rgba[self._robot, 3] = 0.0
        try:
            yield
        finally:
            rgba[self._robot, 3] = alpha

    def capture(self) -> CameraFrame:
        """Render the current instant (no physics step happens in between)."""
        sim, cam, size = self._sim, self._camera, self._size
        rgb = sim.render(cam, size)
        labels = sim.segment(cam, size)
        with self._robot_hidden():
            rgb_free = sim.render(cam, size)
            labels_free = sim.segment(cam, size)
        return CameraFrame(
            rgb=rgb,
            rgb_nogripper=rgb_free,
            object_mask=labels_free == self._label,
            gripper_mask=labels == -1,
        )

    def object_mask(self) -> np.ndarray:
        """(H, W) bool the target with the robot hidden at the current instant: the
        :attr:`CameraFrame.object_mask` of :meth:`capture`, alone (one segmentation render;
        the runtime's flow oracle labels from it)."""
        with self._robot_hidden():
            return self._sim.segment(self._camera, self._size) == self._label


__all__ = ["CameraFrame", "FrameCapture", "FrameError"]
