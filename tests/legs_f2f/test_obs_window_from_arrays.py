"""ObservationWindow.from_arrays: the window a recording gives equals the buffer's; bad arrays
are refused with the field named."""

from __future__ import annotations

import numpy as np
import pytest

from legs_f2f.runtime.obs_buffer import (
    Observation,
    ObservationBuffer,
    ObservationError,
    ObservationWindow,
)


def _frames(n: int, rng: np.random.Generator) -> list[Observation]:
    out = []
    for i in range(n):
        T = np.eye(4)
        T[:3, 3] = rng.normal(size=3)
        out.append(
            Observation(
                t_capture=0.1 * i,
                t_arrival=0.1 * i,
                T_odom_tcp=T,
                gripper_width=0.01 * i,
                image=rng.integers(0, 255, (8, 10, 3), dtype=np.uint8),
            )
        )
    return out


def _assert_same(a: ObservationWindow, b: ObservationWindow) -> None:
    assert (a.t, a.t_delivered, a.n_valid, len(a)) == (b.t, b.t_delivered, b.n_valid, len(b))
    for f in ("timestamps", "T_odom_tcp", "gripper_width", "images"):
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and x.shape == y.shape, f
        assert np.array_equal(x, y), f
    assert a.objects == b.objects == {}
    assert a.object_vel == b.object_vel == {}
    assert a.privileged == b.privileged == {}


@pytest.mark.parametrize("n_frames", [6, 3, 1])
def test_equals_the_buffers_window_padded_or_not(n_frames: int) -> None:
    frames = _frames(n_frames, np.random.default_rng(0))
    buf = ObservationBuffer()
    for f in frames:
        buf.push(f)
    t_query = frames[-1].t_capture + 0.05
    want = buf.window(t_query, 6)
    # the caller pads as the buffer does: the oldest frame repeated at the start
    sel = [frames[0]] * (6 - n_frames) + frames[-6:]
    got = ObservationWindow.from_arrays(
        sel[-1].t_capture,
        np.array([f.t_capture for f in sel]),
        np.stack([f.T_odom_tcp for f in sel]),
        np.array([f.gripper_width for f in sel]),
        np.stack([f.image for f in sel]),
        t_delivered=t_query,
    )
    _assert_same(got, want)
    assert got.n_valid == n_frames
    assert got.age == pytest.approx(0.05)


def test_defaults_delivery_to_capture_and_takes_no_images() -> None:
    w = ObservationWindow.from_arrays(
        0.2, np.array([0.0, 0.1, 0.2]), np.stack([np.eye(4)] * 3), np.zeros(3), None
    )
    assert w.t == w.t_delivered == 0.2
    assert w.age == 0.0
    assert w.images is None
    assert w.n_valid == 3


def _args(n: int = 3) -> dict:
    return {
        "t": 0.1 * (n - 1),
        "timestamps": 0.1 * np.arange(n),
        "T_odom_tcp": np.stack([np.eye(4)] * n),
        "gripper_width": np.zeros(n),
        "images": np.zeros((n, 4, 5, 3), np.uint8),
    }


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"timestamps": np.zeros((3, 1))}, "timestamps must be a"),
        ({"timestamps": np.zeros(0)}, "timestamps must be a"),
        ({"timestamps": np.arange(3)}, "timestamps must be a"),
        ({"timestamps": np.array([0.0, 0.2, 0.1]), "t": 0.1}, "non-decreasing"),
        ({"timestamps": np.array([0.0, np.nan, 0.2])}, "finite"),
        ({"T_odom_tcp": np.stack([np.eye(4)] * 2)}, "T_odom_tcp must have shape"),
        ({"T_odom_tcp": np.zeros((3, 3, 4))}, "T_odom_tcp must have shape"),
        ({"gripper_width": np.zeros((3, 1))}, "gripper_width must have shape"),
        ({"images": np.zeros((2, 4, 5, 3), np.uint8)}, "images must have shape"),
        ({"images": np.zeros((3, 4, 5), np.uint8)}, "images must have shape"),
        ({"images": np.zeros((3, 4, 5, 3), np.float32)}, "images must be uint8"),
        ({"t": 0.3}, "not the newest frame's capture time"),
        ({"t": float("nan")}, "finite"),
    ],
)
def test_bad_arrays_are_refused_by_name(change: dict, match: str) -> None:
    with pytest.raises(ObservationError, match=match):
        ObservationWindow.from_arrays(**{**_args(), **change})


def test_delivery_before_capture_is_refused() -> None:
    with pytest.raises(ObservationError, match="t_delivered >= t"):
        ObservationWindow.from_arrays(**_args(), t_delivered=0.1)
