"""Timestamped action queue between the policy side and the controller.

A policy's chunk ``a_0 … a_{N-1}`` is stamped on the robot clock
``t_k = t_obs + (k + offset)·δt`` (:func:`stamp`). When it takes effect at ``now``
(``t_obs + Δ`` in the async modes) every action with ``t_k < now`` is stale and dropped; the
queue never hands the controller an action whose time has passed::

    old queue:  ·  ·  ·  o  o  o  o  o  o            (o: pending old actions)
    new chunk:  x  x  x  x  n  n  n  n  n  n  n      offset 0, H = 4: x dropped (t_k < now)
                         ▲ now
    result:              o  m  m  m  m  m  n  n      m = aggregate(old, new) where both exist

Aggregation where old and new actions share a timestamp follows LeRobot's async client
(``aggregate_fn``): ``latest`` keeps the new action, ``weighted`` mixes
``(1 − w)·old + w·new`` (w = 0.7 is LeRobot's ``weighted_average``; positions and widths
linearly, rotations by slerp). As in LeRobot, old actions after the new chunk's first
timestamp that the new chunk does not cover are dropped; unlike LeRobot, old actions *before*
the new chunk's first timestamp are kept (the running chunk is followed until the new one
starts, as the controller's trajectory buffer does).

The update sent down is an :class:`~wbc.messages.EEChunk` of the queue from the new chunk's
first kept timestamp on; the trajectory buffer blends it in at that seam.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wbc import se3
from wbc.messages import EEChunk

AGGREGATIONS = ("latest", "weighted")
"""Ways to merge an action of a new chunk with a queued action of the same timestamp."""

LEROBOT_WEIGHT_NEW = 0.7
"""Weight of the new action in LeRobot's ``weighted_average`` aggregation (0.3 old + 0.7 new)."""


class ActionQueueError(ValueError):
    """A malformed chunk or queue setting."""


def stamp(t_obs: float, n: int, dt: float, offset: float = 0.0) -> np.ndarray:
    """Robot-clock stamps of a chunk: ``t_k = t_obs + (k + offset)·δt``, k = 0..n-1.

    Args:
        t_obs: the observation time (or, for ``sync``, the resume time) [s].
        n: chunk length N >= 1.
        dt: action interval δt [s], > 0.
        offset: steps from t_obs to action 0 (0 for naive async, H for vlash / f2f).

    Returns:
        (n,) timestamps [s].
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ActionQueueError(f"chunk length must be an int >= 1, got {n!r}")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ActionQueueError(f"action interval must be finite and > 0 s, got {dt!r}")
    if not (math.isfinite(t_obs) and math.isfinite(offset)):
        raise ActionQueueError(f"t_obs and offset must be finite, got {t_obs!r}, {offset!r}")
    return t_obs + (np.arange(n) + offset) * dt


@dataclass(frozen=True, kw_only=True)
class InsertReport:
    """What :meth:`ActionQueue.insert` did with a chunk.

    Attributes:
        now: effect time [s].
        received: actions in the chunk.
        stale: actions dropped because their time had passed (``t_k < now``).
        aggregated: new actions merged with a queued one of the same timestamp.
        added: new actions with no queued counterpart.
        chunk: the update sent to the controller, or None if every action was stale.
    """

    now: float
    received: int
    stale: int
    aggregated: int
    added: int
    chunk: EEChunk | None


class ActionQueue:
    """Pending timestamped actions (tcp poses in odom + gripper widths).

    Args:
        aggregation: one of :data:`AGGREGATIONS`.
        weight_new: weight of the new action for ``weighted``, in [0, 1].
        match_tol: two timestamps closer than this are the same step [s].
    """

    def __init__(
        self,
        aggregation: str = "latest",
        weight_new: float = LEROBOT_WEIGHT_NEW,
        match_tol: float = 1e-6,
    ) -> None:
        if aggregation not in AGGREGATIONS:
            raise ActionQueueError(
                f"unknown aggregation {aggregation!r}; valid: {', '.join(AGGREGATIONS)}"
            )
        if not (isinstance(weight_new, int | float) and 0.0 <= weight_new <= 1.0):
            raise ActionQueueError(f"weight_new must be in [0, 1], got {weight_new!r}")
        if not (isinstance(match_tol, int | float) and match_tol > 0.0):
            raise ActionQueueError(f"match_tol must be > 0 s, got {match_tol!r}")
        self.aggregation = aggregation
        self.weight_new = float(weight_new)
        self.match_tol = float(match_tol)
        self._t = np.zeros(0)
        self._T = np.zeros((0, 4, 4))
        self._g = np.zeros(0)
        self._seq = 0
        self.sent: list[tuple[float, np.ndarray]] = []
        """Every update sent down: (effect time, its timestamps) — for audits and tests."""

    def __len__(self) -> int:
        return int(self._t.shape[0])

    @property
    def timestamps(self) -> np.ndarray:
        """(M,) queued timestamps [s] (a copy)."""
        return self._t.copy()

    def pending(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Queued actions with ``t >= now``: timestamps (M,), T_odom_tcp (M, 4, 4), widths (M,)."""
        k = self._t >= now
        return self._t[k].copy(), self._T[k].copy(), self._g[k].copy()

    def clear(self) -> None:
        self._t, self._T, self._g = np.zeros(0), np.zeros((0, 4, 4)), np.zeros(0)

    def insert(
        self, timestamps: np.ndarray, T_odom_tcp: np.ndarray, gripper_width: np.ndarray, now: float
    ) -> InsertReport:
        """Merge a stamped chunk that takes effect at ``now``.

        Args:
            timestamps: (N,) strictly increasing [s].
            T_odom_tcp: (N, 4, 4) target poses in odom.
            gripper_width: (N,) [m].
            now: the time the chunk takes effect [s]; actions before it are dropped.

        Returns:
            The report, with the EEChunk to hand to the controller (or None).

        Raises:
            ActionQueueError: on bad shapes or non-increasing timestamps.
        """
        ts = np.asarray(timestamps, dtype=float)
        tf = np.asarray(T_odom_tcp, dtype=float)
        g = np.asarray(gripper_width, dtype=float)
        n = ts.shape[0] if ts.ndim == 1 else -1
        if n < 1 or tf.shape != (n, 4, 4) or g.shape != (n,):
            raise ActionQueueError(
                f"chunk shapes must be (N,), (N, 4, 4), (N,) with N >= 1; got "
                f"{ts.shape}, {tf.shape}, {g.shape}"
            )
        if np.any(np.diff(ts) <= 0.0) or not np.all(np.isfinite(ts)):
            raise ActionQueueError("chunk timestamps must be finite and strictly increasing")
        fresh = ts >= now
        n_stale = int(n - fresh.sum())
        ts, tf, g = ts[fresh], tf[fresh].copy(), g[fresh].copy()
        # Drop what has been executed (keep one action before now for interpolation).
        keep = self._t >= now
        if np.any(~keep):
            keep[np.flatnonzero(~keep)[-1]] = True
        self._t, self._T, self._g = self._t[keep], self._T[keep], self._g[keep]
        if ts.shape[0] == 0:
            return InsertReport(
                now=float(now), received=n, stale=n_stale, aggregated=0, added=0, chunk=None
            )
        n_agg = 0
        if self.aggregation == "weighted" and self._t.shape[0] > 0:
            w = self.weight_new
            for i, t in enumerate(ts):
                j = int(np.argmin(np.abs(self._t - t)))
                if abs(self._t[j] - t) <= self.match_tol:
                    tf[i, :3, 3] = (1.0 - w) * self._T[j, :3, 3] + w * tf[i, :3, 3]
                    tf[i, :3, :3] = se3.so3_slerp(self._T[j, :3, :3], tf[i, :3, :3], w)
                    g[i] = (1.0 - w) * self._g[j] + w * g[i]
                    n_agg += 1
        elif self._t.shape[0] > 0:
            n_agg = int(sum(np.min(np.abs(self._t - t)) <= self.match_tol for t in ts))
        before = self._t < ts[0] - self.match_tol
        self._t = np.concatenate([self._t[before], ts])
        self._T = np.concatenate([self._T[before], tf])
        self._g = np.concatenate([self._g[before], g])
        chunk = EEChunk(
            seq=self._seq,
            timestamps=ts,
            T_odom_tcp=_orthonormal(tf),
            gripper_width=np.maximum(g, 0.0),
        )
        self._seq += 1
        self.sent.append((float(now), ts.copy()))
        return InsertReport(
            now=float(now),
            received=n,
            stale=n_stale,
            aggregated=n_agg,
            added=int(ts.shape[0]) - n_agg,
            chunk=chunk,
        )

    def state_at(self, t: float) -> tuple[np.ndarray, float] | None:
        """The queued target at time ``t``: ((4, 4) pose, width [m]), interpolated (position and
        width linearly, rotation by slerp), the end actions held outside; None when empty.

        This is the VLASH future state s(t+H) "taken from the running chunk"."""
        m = self._t.shape[0]
        if m == 0:
            return None
        if t <= self._t[0]:
            return self._T[0].copy(), float(self._g[0])
        if t >= self._t[-1]:
            return self._T[-1].copy(), float(self._g[-1])
        j = int(np.searchsorted(self._t, t, side="right")) - 1
        s = (t - self._t[j]) / (self._t[j + 1] - self._t[j])
        out = np.eye(4)
        out[:3, 3] = (1.0 - s) * self._T[j, :3, 3] + s * self._T[j + 1, :3, 3]
        out[:3, :3] = se3.so3_slerp(self._T[j, :3, :3], self._T[j + 1, :3, :3], s)
        return out, float((1.0 - s) * self._g[j] + s * self._g[j + 1])

    def actions_at(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Queued targets at times ``ts`` (N,): poses (N, 4, 4), widths (N,), and a mask (N,)
        of the times inside the queue's span; None when empty (used for RTC guidance)."""
        if self._t.shape[0] == 0:
            return None
        tf = np.zeros((len(ts), 4, 4))
        g = np.zeros(len(ts))
        for i, t in enumerate(ts):
            tf[i], g[i] = self.state_at(float(t))
        inside = (ts >= self._t[0] - self.match_tol) & (ts <= self._t[-1] + self.match_tol)
        return tf, g, inside


_ROT_EXACT = 1e-12  # [-] max|RᵀR - I| and |det R - 1| below which a rotation passes verbatim


def _orthonormal(tf: np.ndarray) -> np.ndarray:
    """Re-orthonormalise rotation blocks (slerp / arithmetic drift) of (N, 4, 4) transforms.

    A block that is already a rotation to within ``_ROT_EXACT`` is kept bit for bit, so a
    chunk the queue does not aggregate reaches the controller exactly as the policy gave it
    (the zero-latency episode hands down the expert's chunks unchanged)."""
    out = tf.copy()
    for i in range(out.shape[0]):
        R = out[i, :3, :3]
        if (
            np.max(np.abs(R.T @ R - np.eye(3))) <= _ROT_EXACT
            and abs(np.linalg.det(R) - 1.0) <= _ROT_EXACT
        ):
            out[i, 3] = (0.0, 0.0, 0.0, 1.0)
            continue
        u, _, vt = np.linalg.svd(out[i, :3, :3])
        r = u @ vt
        if np.linalg.det(r) < 0.0:
            u[:, -1] *= -1.0
            r = u @ vt
        out[i, :3, :3] = r
        out[i, 3] = (0.0, 0.0, 0.0, 1.0)
    return out
