"""Delayed observations: what the policy side has received by a given time.

The camera (and the robot state read with it) is captured at ``t_c`` and delivered ``Δo``
later. The buffer keeps every captured frame with both times, so asking "what has arrived by
``t``" gives frames that show the world at ``t_c <= t − Δo``::

    capture:   f0      f1      f2      f3         (every camera_dt, e.g. 0.1 s)
               │       │       │       │
    arrival:   └──Δo──▶●  └──Δo──▶●   ...          (t_arrival = t_c + Δo_k, kept in order)
    window(t, n=2) = the 2 latest frames with t_arrival <= t

Arrivals are kept in capture order (a camera link is a FIFO): with jitter a frame never
overtakes an earlier one, ``t_arrival_k = max(t_c_k + Δo_k, t_arrival_{k-1})``.

Privileged fields (object poses in odom) travel with the frame for the privileged planners
and for scoring; a learned policy's adapter must not read them.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np


class ObservationError(LookupError):
    """No observation has arrived yet, or a frame is malformed or out of order."""


def _ro(a: np.ndarray | None, shape: tuple[int, ...] | None, name: str) -> np.ndarray | None:
    if a is None:
        return None
    a = np.array(a, copy=True)
    if shape is not None and a.shape != shape:
        raise ObservationError(f"{name} must have shape {shape}, got {a.shape}")
    a.flags.writeable = False
    return a


@dataclass(frozen=True, kw_only=True)
class Observation:
    """What the policy side receives of one capture: the robot state (and wrist image) at
    ``t_capture``, delivered at ``t_arrival`` (the dataset's images and masks of a camera
    instant are a different thing, :class:`legs_f2f.data.frames.CameraFrame`).

    Attributes:
        t_capture: robot clock at capture [s].
        t_arrival: robot clock at delivery to the policy side [s], >= t_capture.
        T_odom_tcp: (4, 4) tcp pose in odom at capture.
        gripper_width: gripper opening at capture [m].
        image: (H, W, 3) uint8 wrist-camera image, or None when the run renders no images.
        objects: privileged, object name -> (4, 4) pose in odom at capture.
        object_vel: privileged, object name -> (6,) [linear m/s, angular rad/s] in odom.
        privileged: other privileged world state (e.g. ``{"hand_phase": HandPhase.OFFER}``).
    """

    t_capture: float
    t_arrival: float
    T_odom_tcp: np.ndarray
    gripper_width: float
    image: np.ndarray | None = None
    objects: Mapping[str, np.ndarray] = field(default_factory=dict)
    object_vel: Mapping[str, np.ndarray] = field(default_factory=dict)
    privileged: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        tc, ta = float(self.t_capture), float(self.t_arrival)
        if not (math.isfinite(tc) and math.isfinite(ta)) or ta < tc:
            raise ObservationError(
                f"frame times must be finite with t_arrival >= t_capture, "
                f"got capture {tc!r}, arrival {ta!r}"
            )
        object.__setattr__(self, "t_capture", tc)
        object.__setattr__(self, "t_arrival", ta)
        object.__setattr__(self, "T_odom_tcp", _ro(self.T_odom_tcp, (4, 4), "T_odom_tcp"))
        object.__setattr__(self, "gripper_width", float(self.gripper_width))
        if self.image is not None:
            img = _ro(self.image, None, "image")
            if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
                raise ObservationError(
                    f"image must be (H, W, 3) uint8, got {img.shape} {img.dtype}"
                )
            object.__setattr__(self, "image", img)
        objs = {str(k): _ro(v, (4, 4), f"objects[{k!r}]") for k, v in self.objects.items()}
        object.__setattr__(self, "objects", objs)
        vel = {str(k): _ro(v, (6,), f"object_vel[{k!r}]") for k, v in self.object_vel.items()}
        object.__setattr__(self, "object_vel", vel)


@dataclass(frozen=True, kw_only=True)
class ObservationWindow:
    """The last ``T`` frames the policy side has, oldest first (UMI's ``T_obs`` window).

    When fewer than ``T`` frames have arrived the oldest is repeated (as Diffusion Policy pads
    at the start of an episode); ``n_valid`` says how many are distinct.

    Attributes:
        t: capture time of the newest frame, the observation time t_obs [s].
        t_delivered: when the window was handed to the policy [s].
        timestamps: (T,) capture times [s], non-decreasing.
        T_odom_tcp: (T, 4, 4) tcp poses in odom.
        gripper_width: (T,) [m].
        images: (T, H, W, 3) uint8, or None without images.
        objects: privileged, name -> (T, 4, 4) object poses in odom.
        object_vel: privileged, name -> (T, 6) object velocities in odom.
        privileged: the newest frame's other privileged state.
        n_valid: number of distinct frames (1..T).
    """

    t: float
    t_delivered: float
    timestamps: np.ndarray
    T_odom_tcp: np.ndarray
    gripper_width: np.ndarray
    images: np.ndarray | None
    objects: Mapping[str, np.ndarray]
    object_vel: Mapping[str, np.ndarray]
    privileged: Mapping[str, object]
    n_valid: int

    def __len__(self) -> int:
        return int(self.timestamps.shape[0])

    @classmethod
    def from_arrays(
        cls,
        t: float,
        timestamps: np.ndarray,
        T_odom_tcp: np.ndarray,
        gripper_width: np.ndarray,
        images: np.ndarray | None,
        *,
        t_delivered: float | None = None,
    ) -> ObservationWindow:
        """A window from recorded arrays, oldest frame first, without privileged state (what a
        learned policy is given when it is fed a recording rather than a running buffer).

        Padding is the caller's: a frame repeated at the start (as :meth:`ObservationBuffer.window`
        pads) repeats its capture time, and ``n_valid`` counts the distinct capture times. The
        arrays are used as given (not copied, not cast).

        Args:
            t: capture time of the newest frame, the observation time t_obs [s]; within 1e-9 s
                of ``timestamps[-1]``.
            timestamps: (T,) capture times [s], finite and non-decreasing, T >= 1.
            T_odom_tcp: (T, 4, 4) tcp poses in odom.
            gripper_width: (T,) gripper openings [m].
            images: (T, H, W, 3) uint8 wrist-camera images, or None without images.
            t_delivered: when the window is handed to the policy [s], >= ``t``; ``t`` when
                None (no observation delay).

        Returns:
            The window, with empty ``objects``, ``object_vel`` and ``privileged``.

        Raises:
            ObservationError: if a shape, a dtype or a time does not hold as above.
        """
        ts = np.asarray(timestamps)
        if ts.ndim != 1 or ts.shape[0] < 1 or not np.issubdtype(ts.dtype, np.floating):
            raise ObservationError(
                f"timestamps must be a (T,) float array with T >= 1, got {ts.shape} {ts.dtype}"
            )
        if not np.all(np.isfinite(ts)) or np.any(np.diff(ts) < 0):
            raise ObservationError(f"timestamps must be finite and non-decreasing, got {ts}")
        n = ts.shape[0]
        T = np.asarray(T_odom_tcp)
        if T.shape != (n, 4, 4):
            raise ObservationError(f"T_odom_tcp must have shape {(n, 4, 4)}, got {T.shape}")
        w = np.asarray(gripper_width)
        if w.shape != (n,):
            raise ObservationError(f"gripper_width must have shape {(n,)}, got {w.shape}")
        if images is not None:
            images = np.asarray(images)
            if images.ndim != 4 or images.shape[0] != n or images.shape[3] != 3:
                raise ObservationError(f"images must have shape ({n}, H, W, 3), got {images.shape}")
            if images.dtype != np.uint8:
                raise ObservationError(f"images must be uint8, got {images.dtype}")
        t_delivered = t if t_delivered is None else t_delivered
        if not (math.isfinite(t) and math.isfinite(t_delivered)) or t_delivered < t:
            raise ObservationError(
                f"t and t_delivered must be finite with t_delivered >= t, "
                f"got {t!r}, {t_delivered!r}"
            )
        if abs(t - float(ts[-1])) > 1e-9:
            raise ObservationError(
                f"t = {t!r} s is not the newest frame's capture time {float(ts[-1])!r} s"
            )
        return cls(
            t=t,
            t_delivered=t_delivered,
            timestamps=ts,
            T_odom_tcp=T,
            gripper_width=w,
            images=images,
            objects={},
            object_vel={},
            privileged={},
            n_valid=len({float(x) for x in ts}),
        )

    @property
    def age(self) -> float:
        """How old the newest frame is when delivered [s] (Δo, or more if none was new)."""
        return self.t_delivered - self.t


class ObservationBuffer:
    """Frames with capture and arrival times; answers what has arrived by ``t``.

    Args:
        capacity: most frames kept (the oldest are dropped), >= 1.
    """

    def __init__(self, capacity: int = 64) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ObservationError(f"capacity must be an int >= 1, got {capacity!r}")
        self._frames: deque[Observation] = deque(maxlen=capacity)

    def __len__(self) -> int:
        return len(self._frames)

    @property
    def frames(self) -> tuple[Observation, ...]:
        """All kept frames, in capture order."""
        return tuple(self._frames)

    def push(self, frame: Observation) -> Observation:
        """Add a capture; its arrival is pushed back so that frames arrive in capture order.

        Returns:
            The frame as stored (``t_arrival`` possibly later than given).

        Raises:
            ObservationError: if its capture time is not after the previous frame's.
        """
        if self._frames:
            last = self._frames[-1]
            if frame.t_capture <= last.t_capture:
                raise ObservationError(
                    f"frame captured at {frame.t_capture!r} s is not after the previous one "
                    f"({last.t_capture!r} s)"
                )
            if frame.t_arrival < last.t_arrival:
                frame = replace(frame, t_arrival=last.t_arrival)
        self._frames.append(frame)
        return frame

    def arrived(self, t: float) -> list[Observation]:
        """Frames with ``t_arrival <= t``, in capture order."""
        return [f for f in self._frames if f.t_arrival <= t]

    def latest(self, t: float) -> Observation:
        """The newest frame arrived by ``t``.

        Raises:
            ObservationError: if none has arrived.
        """
        got = self.arrived(t)
        if not got:
            raise ObservationError(f"no observation has arrived by t = {t:.4f} s")
        return got[-1]

    def window(self, t: float, n: int) -> ObservationWindow:
        """The ``n`` newest frames arrived by ``t`` (padded by repeating the oldest).

        Raises:
            ObservationError: if none has arrived, or ``n`` < 1.
        """
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ObservationError(f"window length must be an int >= 1, got {n!r}")
        got = self.arrived(t)
        if not got:
            raise ObservationError(f"no observation has arrived by t = {t:.4f} s")
        sel = got[-n:]
        n_valid = len(sel)
        sel = [sel[0]] * (n - n_valid) + sel
        images = None
        if all(f.image is not None for f in sel):
            images = np.stack([f.image for f in sel])
        names = set(sel[-1].objects)
        objects = {
            k: np.stack([f.objects[k] for f in sel])
            for k in names
            if all(k in f.objects for f in sel)
        }
        vel = {
            k: np.stack([f.object_vel[k] for f in sel])
            for k in set(sel[-1].object_vel)
            if all(k in f.object_vel for f in sel)
        }
        return ObservationWindow(
            t=sel[-1].t_capture,
            t_delivered=float(t),
            timestamps=np.array([f.t_capture for f in sel]),
            T_odom_tcp=np.stack([f.T_odom_tcp for f in sel]),
            gripper_width=np.array([f.gripper_width for f in sel]),
            images=images,
            objects=objects,
            object_vel=vel,
            privileged=dict(sel[-1].privileged),
            n_valid=n_valid,
        )
