"""A simulated pose sensor (visual-inertial odometry) with rate, latency, noise and drift.

UMI-on-Legs estimated the trunk pose with an iPhone's VIO, about 60 Hz and more than 100 ms
late. This sensor samples the true base pose at ``rate_hz``, and delivers each sample
``latency_s`` later, expressed in its own *odom* frame, which drifts from the world frame by
a random walk in x, y and yaw (VIO keeps gravity, so roll, pitch and z do not drift)::

    T_odom_base(t_c) = T_odom_world(t_c) @ T_world_base(t_c) @ noise
    T_world_odom(t)  = T_world_odom0 @ [Rz(yaw(t)), (x(t), y(t), 0)]

Timing diagram (60 Hz, 120 ms)::

    capture  t_c ──────── 0.12 s ────────▶ t_c + latency: returned by the first poll(t) with
             |                                            t >= t_c + latency

The drift is drawn from its own generator spawned from ``rng``, so ``T_world_odom(t)``
depends only on the seed, not on when or how often it is queried; the measurement noise comes
from a second spawned generator and depends on the seed and the capture sequence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wbc.estimator import PoseMeasurement
from wbc.se3 import inv_T, make_T, rot_z, so3_exp

__all__ = ["PoseSensor", "PoseSensorConfig", "PoseSensorError"]

_DRIFT_DT = 0.01  # [s] grid of the drift random walk (linear in between)
_DRIFT_BLOCK = 1024  # grid points drawn at a time: same numbers whatever the query order
_TIME_EPS = 1e-9  # [s] tolerance on schedule comparisons (float sums of periods)


class PoseSensorError(ValueError):
    """Bad sensor settings or inputs."""


@dataclass(frozen=True, kw_only=True)
class PoseSensorConfig:
    """Settings of the simulated VIO.

    Attributes:
        rate_hz: sample rate [Hz].
        latency_s: capture -> delivery delay [s], >= 0.
        pos_noise_m: white position noise, per axis, standard deviation [m].
        rot_noise_rad: white rotation noise, per axis of the rotation vector, std [rad].
        drift_pos_m_per_sqrt_s: random-walk intensity of the odom origin in x and y, per
            axis [m/√s] (std after t seconds: this times √t).
        drift_yaw_rad_per_sqrt_s: random-walk intensity of the odom yaw [rad/√s].
        enabled: when False, ``poll`` returns nothing and odom does not drift.
    """

    rate_hz: float = 60.0
    latency_s: float = 0.12
    pos_noise_m: float = 0.003
    rot_noise_rad: float = 0.005
    drift_pos_m_per_sqrt_s: float = 0.004
    drift_yaw_rad_per_sqrt_s: float = 0.002
    enabled: bool = True

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rate_hz) and 0.0 < self.rate_hz <= 10_000.0):
            raise PoseSensorError(f"rate_hz must be in (0, 10000], got {self.rate_hz}")
        if not (np.isfinite(self.latency_s) and 0.0 <= self.latency_s <= 10.0):
            raise PoseSensorError(f"latency_s must be in [0, 10] s, got {self.latency_s}")
        for name in (
            "pos_noise_m",
            "rot_noise_rad",
            "drift_pos_m_per_sqrt_s",
            "drift_yaw_rad_per_sqrt_s",
        ):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                raise PoseSensorError(f"{name} must be finite and >= 0, got {v}")


class PoseSensor:
    """Samples the true base pose and returns delayed, noisy measurements in a drifting odom.

    Args:
        config: sensor settings.
        rng: the generator all randomness comes from (two children are spawned from it).
        T_world_odom0: (4, 4) odom frame at t = 0 in world (identity by default).
    """

    def __init__(
        self,
        config: PoseSensorConfig,
        rng: np.random.Generator,
        T_world_odom0: np.ndarray | None = None,
    ) -> None:
        if not isinstance(rng, np.random.Generator):
            raise PoseSensorError(f"rng must be a numpy.random.Generator, got {type(rng)}")
        self.config = config
        t0 = np.eye(4) if T_world_odom0 is None else np.asarray(T_world_odom0, dtype=float)
        if t0.shape != (4, 4) or not np.all(np.isfinite(t0)):
            raise PoseSensorError("T_world_odom0 must be a finite (4, 4) transform")
        self._T_world_odom0 = t0.copy()
        self._rng_drift, self._rng_noise = rng.spawn(2)
        self._drift = np.zeros((1, 3))  # (K, 3) x, y, yaw at t = k * _DRIFT_DT
        self._period = 1.0 / config.rate_hz
        self._next_k = 0  # index of the next scheduled capture, at k * period
        self._pending: list[PoseMeasurement] = []
        self._t_last = -np.inf

    # --- drift --------------------------------------------------------------------------

    def _drift_at(self, t: float) -> np.ndarray:
        """(3,) x [m], y [m], yaw [rad] of the odom drift at time ``t`` >= 0."""
        if not (np.isfinite(t) and t >= 0.0):
            raise PoseSensorError(f"drift is defined for finite t >= 0, got {t}")
        k = int(t // _DRIFT_DT)
        while k + 2 > len(self._drift):
            c = self.config
            sd = np.sqrt(_DRIFT_DT) * np.array(
                [c.drift_pos_m_per_sqrt_s, c.drift_pos_m_per_sqrt_s, c.drift_yaw_rad_per_sqrt_s]
            )
            steps = self._rng_drift.standard_normal((_DRIFT_BLOCK, 3)) * sd
            self._drift = np.vstack([self._drift, self._drift[-1] + np.cumsum(steps, axis=0)])
        s = t / _DRIFT_DT - k
        return (1.0 - s) * self._drift[k] + s * self._drift[k + 1]

    def T_world_odom(self, t: float) -> np.ndarray:
        """(4, 4) the true (drifted) odom frame in world at time ``t`` [s], for scoring.

        Constant ``T_world_odom0`` when the sensor is disabled (nothing defines odom then but
        the estimator's reset).
        """
        if not self.config.enabled:
            return self._T_world_odom0.copy()
        x, y, yaw = self._drift_at(float(t))
        return self._T_world_odom0 @ make_T(rot_z(yaw), np.array([x, y, 0.0]))

    # --- sampling -----------------------------------------------------------------------

    def poll(self, t: float, T_world_base: np.ndarray) -> list[PoseMeasurement]:
        """Call every control tick with the true base pose; returns the measurements due.

        A capture is taken at this tick when a scheduled capture time ``k / rate_hz`` has come
        (``t_capture`` is this tick's time: the sensor sees the pose of the tick it runs in).
        Every stored capture with ``t_capture + latency_s <= t`` is returned, oldest first,
        with ``t_arrival = t_capture + latency_s``.

        Args:
            t: robot clock [s], non-decreasing.
            T_world_base: (4, 4) true base pose at ``t``.

        Returns:
            The measurements that arrive at or before ``t`` and were not returned before.
        """
        t = float(t)
        if not np.isfinite(t) or t < self._t_last:
            raise PoseSensorError(f"poll time must be finite and non-decreasing, got {t}")
        self._t_last = t
        if not self.config.enabled:
            return []
        T_world_base = np.asarray(T_world_base, dtype=float)
        if T_world_base.shape != (4, 4) or not np.all(np.isfinite(T_world_base)):
            raise PoseSensorError("T_world_base must be a finite (4, 4) transform")
        if self._next_k * self._period <= t + _TIME_EPS:
            self._capture(t, T_world_base)
            # One capture per tick; skip schedule slots missed by a slow caller.
            self._next_k = max(self._next_k + 1, int(np.floor(t / self._period + _TIME_EPS)) + 1)
        out = []
        while self._pending and self._pending[0].t_arrival <= t + _TIME_EPS:
            out.append(self._pending.pop(0))
        return out

    def _capture(self, t: float, T_world_base: np.ndarray) -> None:
        c = self.config
        T = inv_T(self.T_world_odom(t)) @ T_world_base
        noise = self._rng_noise.standard_normal(6)
        T[:3, 3] += c.pos_noise_m * noise[:3]
        T[:3, :3] = T[:3, :3] @ so3_exp(c.rot_noise_rad * noise[3:])
        self._pending.append(PoseMeasurement(t_capture=t, t_arrival=t + c.latency_s, T_odom_base=T))
