"""MP4 writing that browsers play (H.264, yuv420p, even frame sizes)."""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import numpy as np


def side_by_side(*images: np.ndarray) -> np.ndarray:
    """Concatenate (H, W_i, 3) uint8 images of the same height along the width."""
    return np.concatenate(images, axis=1)


class VideoWriter:
    """Append frames (H, W, 3) uint8 to an MP4; the file is complete once :meth:`close` ran."""

    def __init__(self, path: Path, fps: int = 10) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(self.path.stem + ".part.mp4")
        self._w = imageio.get_writer(
            self._tmp,
            fps=fps,
            codec="libx264",
            quality=7,
            pixelformat="yuv420p",
            macro_block_size=2,
        )
        self.frames = 0

    def add(self, frame: np.ndarray) -> None:
        h, w = frame.shape[:2]
        self._w.append_data(np.ascontiguousarray(frame[: h - h % 2, : w - w % 2]))
        self.frames += 1

    def close(self) -> None:
        """Finish the file and move it into place (a crash leaves only the .part file)."""
        self._w.close()
        self._tmp.replace(self.path)

    def discard(self) -> None:
        """Close and delete the unfinished file (nothing is moved into place)."""
        self._w.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
