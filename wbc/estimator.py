"""Base state estimation in the odometry frame: IMU + leg kinematics + a delayed pose sensor.

Each control tick :meth:`StateEstimator.update` takes a :class:`~wbc.protocol.LowState` and
the pose measurements that arrived since the last tick and returns a :class:`BaseEstimate`.

How the parts are fused (floating base):

- **Orientation**: roll and pitch come straight from the IMU quaternion (gravity-referenced).
  Odom yaw drifts against the IMU's (and the IMU's own yaw drifts on hardware), so
  ``R_odom_base = Rz(δ) @ R_imu_world_base`` with a yaw offset ``δ`` set at the first update
  from :meth:`~StateEstimator.reset` and pulled towards each pose measurement.
- **Angular velocity**: the gyro, rotated into the base frame.
- **Linear velocity**: legs first. Stance feet are assumed static, so each gives
  ``v_base = −(J_foot dq + w × p_foot)`` (base frame), averaged over the feet in contact. A
  foot is in contact when it lies within ``contact_height_m`` of the lowest foot along
  gravity (standing: all four; one lifted foot drops out). This is blended with the
  integrated IMU acceleration by a first-order complementary filter at the IMU point,
  ``v ← v + a dt; v ← v + dt/(τ + dt) · (v_legs − v)``: the legs give the low frequencies
  (no drift), the accelerometer the high ones (impacts, slips, joint-velocity noise).
- **Position**: the velocity integrated in odom, corrected by the delayed pose sensor.
  Latency is handled by *innovation against the stored estimate*: a ring buffer keeps
  ``(t, p_odom, R_imu_world_base)`` for ``history_s``; a measurement captured at ``t_c``
  is compared with the entry nearest ``t_c`` and a fraction of that innovation is added to
  the current estimate **and** to every stored entry. For the additive position state this
  is exactly what re-propagating from ``t_c`` would give; for yaw it neglects the rotation
  of the velocity integrated since ``t_c`` (second order: latency × speed × yaw step).

Clock. A ``LowState.t`` earlier than the last accepted one, or more than ``max_time_jump_s``
after it, is refused (``EstimatorError``) without touching the estimate, so one reading
stamped far in the future or in the past costs one tick. The one recovery path: after
``resync_ticks`` consecutive refusals the clock itself is taken to have jumped (a restarted
robot clock), and the estimator re-anchors on the new time, keeping its pose, yaw and
velocity and forgetting the pose history (whose times are on the old clock); counted in
:attr:`StateEstimator.n_resyncs`.

Fixed base (UR5e): :meth:`~StateEstimator.update` returns the ``T_odom_base`` given at reset
with zero velocity; pose measurements are ignored.

Cost: about 15–25 µs per update on the Go2 + Saber (see tests/test_estimator.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from wbc.frames import RobotFrames
from wbc.protocol import LowState
from wbc.robots import RobotSpec
from wbc.se3 import quat_to_rows

__all__ = [
    "BaseEstimate",
    "EstimatorConfig",
    "EstimatorError",
    "PoseMeasurement",
    "StateEstimator",
]


class EstimatorError(ValueError):
    """Bad estimator settings, inputs that do not match the robot, or time running backwards."""


def _check_T(t: np.ndarray, what: str) -> np.ndarray:
    t = np.array(t, dtype=float)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise EstimatorError(f"{what} must be a finite (4, 4) transform, got shape {t.shape}")
    r = t[:3, :3]
    if np.abs(r.T @ r - np.eye(3)).max() > 1e-6 or np.linalg.det(r) < 0.0:
        raise EstimatorError(f"{what} has a rotation part that is not a proper rotation")
    if np.abs(t[3] - np.array([0.0, 0.0, 0.0, 1.0])).max() > 1e-12:
        raise EstimatorError(f"{what} last row must be [0, 0, 0, 1]")
    return t


@dataclass(frozen=True, kw_only=True)
class PoseMeasurement:
    """One pose-sensor reading of the base in odom.

    Attributes:
        t_capture: robot clock at which the pose was true [s].
        t_arrival: robot clock at which it reached the controller [s], >= ``t_capture``.
        T_odom_base: (4, 4) measured base pose in odom.
    """

    t_capture: float
    t_arrival: float
    T_odom_base: np.ndarray

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t_capture) and math.isfinite(self.t_arrival)):
            raise EstimatorError("PoseMeasurement times must be finite")
        if self.t_arrival < self.t_capture:
            raise EstimatorError(
                f"PoseMeasurement arrives ({self.t_arrival} s) before its capture "
                f"({self.t_capture} s)"
            )
        object.__setattr__(self, "T_odom_base", _check_T(self.T_odom_base, "T_odom_base"))


@dataclass(frozen=True, kw_only=True)
class BaseEstimate:
    """The estimated base state.

    Attributes:
        t: robot clock [s].
        T_odom_base: (4, 4) base pose in odom.
        v_base: (3,) base-origin linear velocity in the base frame [m/s].
        w_base: (3,) angular velocity in the base frame [rad/s].
    """

    t: float
    T_odom_base: np.ndarray
    v_base: np.ndarray
    w_base: np.ndarray


@dataclass(frozen=True, kw_only=True)
class EstimatorConfig:
    """Settings of :class:`StateEstimator`.

    Attributes:
        gravity: [m/s²], along −z of odom (gravity-aligned by construction).
        vel_time_constant_s: complementary-filter time constant τ [s] of the leg velocity
            against integrated acceleration; smaller trusts the legs more.
        contact_height_m: a foot within this height [m] of the lowest foot (along gravity)
            is taken as a static stance foot.
        pose_pos_gain: fraction of a position innovation applied per measurement [-] (0.2 at
            60 Hz is a time constant of ≈ 0.08 s: the odom drift of a VIO is followed; measured
            on the bench's figure-8, 0.1 -> 0.2 takes its error from 3.1 to 2.8 mm).
        pose_yaw_gain: fraction of a yaw innovation applied per measurement [-].
        pose_z_gain: the same for the height [-] (None: ``pose_pos_gain``). A VIO keeps
            gravity, so its z does not drift: a low gain (0.02: ≈ 0.8 s) averages its noise
            instead of following a drift that is not there.
        pose_spread_s: each position correction is applied over this time [s] (a first-order
            blend: the estimate glides instead of stepping at every measurement, which the
            EE task would otherwise chase); 0: at once.
        history_s: how far back measurements can be matched [s]; must exceed the latency.
        max_dt_s: a gap between updates longer than this is integrated as this [s].
        max_time_jump_s: a LowState more than this after the last one is refused [s].
        resync_ticks: consecutive refused times after which the clock is re-anchored.
    """

    gravity: float = 9.81
    vel_time_constant_s: float = 0.02
    contact_height_m: float = 0.03
    pose_pos_gain: float = 0.2
    pose_yaw_gain: float = 0.05
    pose_z_gain: float | None = 0.02
    pose_spread_s: float = 0.0
    history_s: float = 0.5
    max_dt_s: float = 0.05
    max_time_jump_s: float = 1.0
    resync_ticks: int = 25

    def __post_init__(self) -> None:
        names = (
            "gravity",
            "vel_time_constant_s",
            "contact_height_m",
            "history_s",
            "max_dt_s",
            "max_time_jump_s",
        )
        n = self.resync_ticks
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise EstimatorError(f"EstimatorConfig.resync_ticks must be an int >= 1, got {n!r}")
        for name in names:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise EstimatorError(f"EstimatorConfig.{name} must be finite and > 0, got {v}")
        for name in ("pose_pos_gain", "pose_yaw_gain", "pose_z_gain"):
            v = getattr(self, name)
            if name == "pose_z_gain" and v is None:
                continue
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise EstimatorError(f"EstimatorConfig.{name} must be in [0, 1], got {v}")
        v = self.pose_spread_s
        if not (math.isfinite(v) and v >= 0.0):
            raise EstimatorError(f"EstimatorConfig.pose_spread_s must be finite and >= 0, got {v}")


def _yawed(c: float, s: float, r: list[list[float]]) -> list[list[float]]:
    """Rows of ``Rz(yaw) @ R`` for the rows ``r`` of R, with c, s = cos, sin(yaw)."""
    r0, r1, r2 = r
    return [
        [c * r0[0] - s * r1[0], c * r0[1] - s * r1[1], c * r0[2] - s * r1[2]],
        [s * r0[0] + c * r1[0], s * r0[1] + c * r1[1], s * r0[2] + c * r1[2]],
        list(r2),
    ]


def _mv(r: list[list[float]], v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    """``R @ v`` for the rows ``r`` of R."""
    a, b, c = r
    return (
        a[0] * v0 + a[1] * v1 + a[2] * v2,
        b[0] * v0 + b[1] * v1 + b[2] * v2,
        c[0] * v0 + c[1] * v1 + c[2] * v2,
    )


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class _History:
    """Ring buffer of past estimates, for matching delayed measurements."""

    n: int
    t: np.ndarray = field(init=False)
    p: np.ndarray = field(init=False)  # (n, 3) position in odom
    R: np.ndarray = field(init=False)  # (n, 3, 3) IMU-world base orientation (before yaw fix)
    count: int = 0
    head: int = 0

    def __post_init__(self) -> None:
        self.t = np.full(self.n, -np.inf)
        self.p = np.zeros((self.n, 3))
        self.R = np.zeros((self.n, 3, 3))

    def clear(self) -> None:
        self.t[:] = -np.inf
        self.count = 0
        self.head = 0

    def push(self, t: float, p: np.ndarray, R: np.ndarray) -> None:
        i = self.head
        self.t[i] = t
        self.p[i] = p
        self.R[i] = R
        self.head = (i + 1) % self.n
        self.count = min(self.count + 1, self.n)

    def nearest(self, t: float) -> int:
        return int(np.argmin(np.abs(self.t - t)))


class StateEstimator:
    """Base pose and twist in odom, from ``LowState`` and delayed pose measurements.

    Args:
        spec: the robot.
        config: settings (defaults when None).

    Usage::

        est = StateEstimator(spec, EstimatorConfig())
        est.reset(T_odom_base0)
        each tick: estimate = est.update(low_state, pose_sensor_measurements)
    """

    def __init__(self, spec: RobotSpec, config: EstimatorConfig | None = None) -> None:
        self.spec = spec
        self.config = config if config is not None else EstimatorConfig()
        self.frames = RobotFrames(spec)
        self._names = tuple(spec.joint_names)
        T_bi = self.frames.T_base_imu
        self._R_bi = np.array(T_bi[:3, :3])
        self._R_ib = self._R_bi.T.copy()
        self._imu_is_base = bool(np.allclose(self._R_bi, np.eye(3), atol=1e-12))
        self._r_imu = np.array(T_bi[:3, 3])  # (3,) IMU position in the base frame [m]
        self._r_imu_f = tuple(self._r_imu.tolist())
        self._g = np.array([0.0, 0.0, -self.config.gravity])
        self._g_z = -self.config.gravity
        # Sized for a 1 kHz tick; a slower tick only looks further back.
        self._hist = _History(n=int(math.ceil(self.config.history_s * 1000.0)) + 1)
        self._T0: np.ndarray | None = None
        cfg = self.config
        gz = cfg.pose_pos_gain if cfg.pose_z_gain is None else cfg.pose_z_gain
        self._gains = np.array([cfg.pose_pos_gain, cfg.pose_pos_gain, gz])  # x, y, z [-]
        self._pending = np.zeros(3)
        self._spreading = False
        self.n_measurements_used = 0
        self.n_measurements_dropped = 0
        #: times the clock was re-anchored after resync_ticks refused readings
        self.n_resyncs = 0
        self._bad_time = 0
        self._contacts = np.zeros(len(spec.feet), dtype=bool)

    @property
    def contacts(self) -> np.ndarray:
        """(n_feet,) bool: the feet taken as static stance feet at the last update."""
        return self._contacts.copy()

    @property
    def yaw_offset(self) -> float:
        """δ [rad]: odom yaw minus the IMU's world yaw."""
        return self._yaw

    def reset(self, T_odom_base: np.ndarray) -> None:
        """Start from ``T_odom_base`` (4, 4) at rest; the next update defines the yaw offset.

        Roll and pitch of ``T_odom_base`` are replaced by the IMU's at the first update (odom
        is gravity-aligned); its yaw and position are kept.
        """
        self._T0 = _check_T(T_odom_base, "T_odom_base")
        self._p = self._T0[:3, 3].copy()
        self._pending = np.zeros(3)  # position correction not applied yet [m] (pose_spread_s)
        self._spreading = False
        self._v_imu = np.zeros(3)  # IMU-point velocity in odom [m/s]
        self._yaw = 0.0
        self._cy, self._sy = 1.0, 0.0
        self._t: float | None = None
        self._bad_time = 0
        self._hist.clear()
        self._contacts[:] = False

    def _checked_time(self, low_state: LowState) -> float:
        """The reading's time after the checks every update makes (reset done, the robot's
        joints, a finite number, not backwards nor too far ahead, or the resync after
        ``resync_ticks`` refusals in a row).

        Raises:
            EstimatorError: naming the problem.
        """
        if self._T0 is None:
            raise EstimatorError("StateEstimator.update called before reset(T_odom_base)")
        if low_state.joint_names != self._names:
            raise EstimatorError(
                f"LowState joints {low_state.joint_names} do not match {self.spec.name}'s "
                f"{self._names}"
            )
        t = low_state.t
        if isinstance(t, bool) or not isinstance(t, int | float | np.integer | np.floating):
            raise EstimatorError(f"LowState.t must be a number [s], got {type(t).__name__}")
        t = float(t)
        if not math.isfinite(t):
            raise EstimatorError(f"LowState.t must be finite, got {t}")
        t_last = self._t
        if t_last is not None and (t < t_last or t - t_last > self.config.max_time_jump_s):
            self._bad_time += 1
            if self._bad_time < self.config.resync_ticks:
                raise EstimatorError(
                    f"LowState.t must be non-decreasing and at most max_time_jump_s = "
                    f"{self.config.max_time_jump_s} s ahead of the estimator's clock "
                    f"({t_last} s), got {t} s (refused {self._bad_time} times in a row)"
                )
            # The one recovery path: the clock jumped for good; re-anchor on it.
            self._t = t
            self._resync()
            self.n_resyncs += 1
        self._bad_time = 0
        return t

    def _resync(self) -> None:
        """Forget the history after a clock jump (a subclass with more state clears it too)."""
        self._hist.clear()

    def update(
        self, low_state: LowState, pose_measurements: Sequence[PoseMeasurement] = ()
    ) -> BaseEstimate:
        """One tick of estimation.

        Args:
            low_state: this tick's state; its joints must be ``spec.joint_names`` in order.
            pose_measurements: measurements that arrived since the last update (any order).

        Returns:
            The estimate at ``low_state.t``.

        Raises:
            EstimatorError: before :meth:`reset`, for joints that do not match the robot,
                non-finite readings, time running backwards, or a measurement captured after
                ``low_state.t``.
        """
        t = self._checked_time(low_state)
        if not self.spec.floating:
            self._t = t
            return BaseEstimate(
                t=t, T_odom_base=self._T0.copy(), v_base=np.zeros(3), w_base=np.zeros(3)
            )
        gyro = np.asarray(low_state.gyro, dtype=float)
        accel = np.asarray(low_state.accel, dtype=float)
        q, dq = low_state.q, low_state.dq
        # A dot product is NaN / inf as soon as one entry is (cheaper than isfinite().all()).
        if not math.isfinite(float(gyro @ gyro + accel @ accel + q @ q + dq @ dq)):
            raise EstimatorError("LowState q, dq, gyro or accel has non-finite values")

        # The per-tick math below is on Python floats (3-vectors, 3x3 rows): each numpy call
        # on a (3,) array costs ~1 us, about twenty of them were half of this update.
        # Orientation: IMU-world base orientation, then the odom yaw offset.
        try:
            rows_wi = quat_to_rows(low_state.imu_quat)
        except ValueError:
            raise EstimatorError("LowState.imu_quat is zero or not finite") from None
        if self._imu_is_base:
            rows_wb = rows_wi
            R_wb = np.array(rows_wi)
        else:
            R_wb = np.array(rows_wi) @ self._R_ib
            rows_wb = R_wb.tolist()
        first = self._t is None
        if first:
            m = self._T0[:3, :3] @ R_wb.T
            self._set_yaw(math.atan2(m[1, 0] - m[0, 1], m[0, 0] + m[1, 1]))
        ob = _yawed(self._cy, self._sy, rows_wb)  # rows of R_odom_base
        w_b = gyro if self._imu_is_base else self._R_bi @ gyro
        wx, wy, wz = w_b.tolist()

        # Legs: stance feet static -> base velocity in the base frame.
        p_f, v_rel = self.frames.feet_kinematics_base(q, dq, w_b)
        gx, gy, gz = ob[2]
        h = [p[0] * gx + p[1] * gy + p[2] * gz for p in p_f.tolist()]  # height along gravity
        thr = min(h) + self.config.contact_height_m
        c = [hi < thr for hi in h]
        self._contacts = np.array(c)
        sx = sy = sz = 0.0
        n_c = 0
        for ci, v in zip(c, v_rel.tolist(), strict=True):
            if ci:
                sx, sy, sz = sx + v[0], sy + v[1], sz + v[2]
                n_c += 1
        k = -1.0 / n_c
        rx, ry, rz = self._r_imu_f
        # IMU-point velocity minus base-origin velocity (w x r_imu), base frame
        lx, ly, lz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
        ux, uy, uz = _mv(ob, sx * k + lx, sy * k + ly, sz * k + lz)  # v_imu from the legs, odom

        # Complementary filter at the IMU point, in odom.
        if first:
            dt = 0.0
            vx, vy, vz = ux, uy, uz
        else:
            dt = min(t - self._t, self.config.max_dt_s)
            if self._imu_is_base:
                ax, ay, az = _mv(ob, *accel.tolist())
            else:
                ax, ay, az = _mv(_yawed(self._cy, self._sy, rows_wi), *accel.tolist())
            g = self._g_z
            v0x, v0y, v0z = self._v_imu.tolist()
            qx, qy, qz = v0x + ax * dt, v0y + ay * dt, v0z + (az + g) * dt
            alpha = dt / (self.config.vel_time_constant_s + dt)
            vx = qx + alpha * (ux - qx)
            vy = qy + alpha * (uy - qy)
            vz = qz + alpha * (uz - qz)
        self._v_imu = np.array([vx, vy, vz])
        mx, my, mz = _mv(ob, lx, ly, lz)
        bx, by, bz = vx - mx, vy - my, vz - mz  # base-origin velocity, odom
        p0x, p0y, p0z = self._p.tolist()
        if self._spreading:  # a share of the pending correction glides in
            f = min(1.0, dt / self.config.pose_spread_s) if dt > 0.0 else 0.0
            cx, cy, cz = (self._pending * f).tolist()
            self._pending -= (cx, cy, cz)
            self._hist.p += (cx, cy, cz)
            p0x, p0y, p0z = p0x + cx, p0y + cy, p0z + cz
            self._spreading = bool(np.abs(self._pending).max() > 1e-9)
        self._p = np.array([p0x + bx * dt, p0y + by * dt, p0z + bz * dt])
        self._t = t
        self._hist.push(t, self._p, R_wb)

        if pose_measurements:
            for m in pose_measurements:
                self._correct(m, t)
            ob = _yawed(self._cy, self._sy, rows_wb)
        o0, o1, o2 = ob
        px, py, pz = self._p.tolist()
        T = np.array([[*o0, px], [*o1, py], [*o2, pz], [0.0, 0.0, 0.0, 1.0]])
        v_base = np.array(  # R_odom_baseᵀ v
            [
                o0[0] * bx + o1[0] * by + o2[0] * bz,
                o0[1] * bx + o1[1] * by + o2[1] * bz,
                o0[2] * bx + o1[2] * by + o2[2] * bz,
            ]
        )
        return BaseEstimate(t=t, T_odom_base=T, v_base=v_base, w_base=w_b)

    # --- internals ----------------------------------------------------------------------

    def _set_yaw(self, yaw: float) -> None:
        self._yaw = _wrap(yaw)
        self._cy, self._sy = math.cos(self._yaw), math.sin(self._yaw)
        self._Rz = np.array([[self._cy, -self._sy, 0.0], [self._sy, self._cy, 0.0], [0, 0, 1.0]])

    def _correct(self, m: PoseMeasurement, t_now: float) -> None:
        if not isinstance(m, PoseMeasurement):
            raise EstimatorError(f"pose measurements must be PoseMeasurement, got {type(m)}")
        if m.t_capture > t_now + 1e-9:
            raise EstimatorError(
                f"pose measurement captured at {m.t_capture} s, after the current time {t_now} s"
            )
        h = self._hist
        i = h.nearest(m.t_capture)
        if m.t_capture < t_now - self.config.history_s or not math.isfinite(h.t[i]):
            self.n_measurements_dropped += 1
            return
        cfg = self.config
        # Position: innovation against the stored estimate, applied now and to the history.
        dp = self._gains * (m.T_odom_base[:3, 3] - (h.p[i] + self._pending))
        if cfg.pose_spread_s > 0.0:
            self._pending += dp  # applied over the next ticks (update)
            self._spreading = True
        else:
            self._p = self._p + dp
            h.p += dp
        # Yaw: offset implied by the measurement against the stored IMU orientation.
        M = m.T_odom_base[:3, :3] @ h.R[i].T
        yaw_meas = math.atan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1])
        dyaw = cfg.pose_yaw_gain * _wrap(yaw_meas - self._yaw)
        if dyaw != 0.0:
            c, s = math.cos(dyaw), math.sin(dyaw)
            rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            self._v_imu = rz @ self._v_imu  # keep the world velocity consistent with odom
            self._set_yaw(self._yaw + dyaw)
        self.n_measurements_used += 1
