"""End-effector trajectory buffer: merges timestamped :class:`~wbc.messages.EEChunk` s and is
sampled by the controller every tick (500 Hz-1 kHz).

Each accepted chunk becomes a *piece*:

- position: a natural cubic spline through the chunk's points (C2 inside the chunk, so the
  velocity and acceleration feed-forward are analytic and continuous);
- rotation: slerp between neighbouring points (constant angular velocity
  ``R_i · log(R_iᵀ R_{i+1}) / dt_i`` in odom on each interval);
- gripper width: linear between points (never overshoots below 0);
- outside ``[t_0, t_{N-1}]`` the end point is held, with zero velocity and acceleration.

Merging (UMI-on-Legs style). When a chunk arrives at robot time ``now``::

    t_cut = max(now, t_0)
    old  ──────────────────────┐
                               │ blend over [t_cut, t_cut + blend_s]
    new              ··········└──────────────────────────  (hold last point)
                     t_0    t_cut      t_cut + blend_s    t_{N-1}

- Points stamped before ``now`` are never executed, but the spline is fitted through all
  points, so what is executed is exactly the chunk's own interpolant from ``t_cut`` on. A
  chunk that lies wholly in the past is therefore accepted and means "go to (and hold) its
  last point", blended in from ``now``: the late answer of a slow policy is still the best
  guess there is, and the speed limit below makes the catch-up safe.
- The old trajectory (itself possibly still blending) is followed up to ``t_cut``; over the
  blend window the output goes from old to new with weight ``α = smootherstep`` (the quintic
  ``10x³ - 15x⁴ + 6x⁵``, whose first and second derivatives vanish at both ends, so position,
  velocity and acceleration are all continuous across both seams); positions and gripper
  widths are mixed ``(1 - α) old + α new``, rotations are slerped ``R_old exp(α log(R_oldᵀ
  R_new))``, and the velocities and acceleration returned are the exact time derivatives of
  that mix. After the window the new piece alone is followed.
- An old blend still in progress at ``t_cut`` is nested; pieces that can no longer matter
  are dropped. At most MAX_LAYERS pieces are kept; beyond that (chunks arriving more often
  than every ``blend_s``, for a long time) the oldest blend is cut short, which may step the
  raw target, and the speed limit then smooths the step.

Speed limit. :meth:`TrajectoryBuffer.evaluate` returns the raw merged trajectory, a pure
function of ``t``. :meth:`TrajectoryBuffer.sample`, which the controller calls, passes it
through a rate limiter: the pose it returns moves at most ``max_lin_speed · Δt`` in position
and ``max_ang_speed · Δt`` in angle from the pose it returned at the previous call (Δt the
difference of the two sample times, 0 if time went backwards). While the raw target is
within reach it is returned as is (velocities scaled down to the limits if they exceed them);
otherwise the output moves toward it at the limit speed along the straight line / geodesic,
with velocity of the limit magnitude toward the target, zero acceleration and
``EESample.rate_limited = True``. So the controller never sees a pose jump, whatever the
chunks say, and it catches up with the raw trajectory as soon as that is reachable.
``hold`` and ``clear`` reset the limiter (the held pose is taken to be where the robot is).

Command shaping. With ``max_lin_acc`` / ``max_lin_jerk`` set (the controller fills them per
robot from :data:`SHAPING`), the position is no longer snapped to the raw trajectory but
followed by a limited tracker: the acceleration asked for is the raw one plus a correction
toward the raw position and velocity (a braking-curve velocity ``e·min(ω, sqrt(a_max/|e|))``,
so a far target is approached without overshoot), then bounded in jerk
(``|a - a_prev| <= max_lin_jerk · Δt``), acceleration and speed, and integrated. A
trajectory within the limits is followed exactly (the correction is then zero); a chunk that
asks for the impossible (a seam that jumps, a reversal faster than the stance can carry) is
followed as closely as the limits allow, with ``rate_limited = True``. Rotation keeps the
speed limit alone.

Sample times. ``sample`` refuses a non-finite or non-number time with
:class:`TrajectoryTimeError`; a time earlier than the last sample moves nothing, and the
limiter keeps measuring Δt from the latest time it has seen (so a step back cannot buy a
larger step forward later).

Refusal. :meth:`TrajectoryBuffer.add` raises :class:`~wbc.messages.ChunkError` and leaves
the buffer untouched for: anything but an EEChunk, more than ``max_chunk_len`` points, a span
``t_{N-1} - t_0 > max_horizon_s``, neighbouring points closer than ``min_dt_s``, a chunk
whose first point is more than ``max_horizon_s`` after ``now`` or whose last point is more
than ``max_horizon_s`` before ``now`` (a clock mix-up), and, with ``require_increasing_seq``,
a seq older than the last accepted one (an equal seq is a resend and is refused too), a
``now`` that is not a finite number, a position farther than ``max_abs_pos`` from the odom
origin or a gripper width above ``max_gripper_width`` (physical bounds: they also keep the
spline's slopes and second derivatives finite, so the buffer never emits a non-finite pose),
and a timestamp or ``now`` beyond ``max_abs_time``.

The hot path (:meth:`sample`) works on Python floats and only builds numpy arrays for its
result, so it costs some tens of microseconds.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, replace

import numpy as np

from wbc.messages import MAX_CHUNK_LEN, ChunkError, EEChunk
from wbc.se3 import mat_to_quat_batch

MAX_LAYERS = 8
"""Most pieces (nested blends) the buffer keeps."""

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class TrajectoryEmptyError(LookupError):
    """``sample`` / ``evaluate`` was called on a buffer that holds no trajectory."""


class TrajectoryTimeError(ValueError):
    """``sample`` / ``evaluate`` was called with a time that is not a finite number."""


SHAPING: dict[str, dict[str, float]] = {
    # Quadruped: what the stance carries (notebooks/wbc_stance.ipynb). Horizontal
    # accelerations of the arm are carried by friction, vertical ones by the normal forces
    # (5 times more). The suite's 0.5 Hz figure-8 needs 1.5 m/s² across, 3 m/s² up; the 1 Hz
    # figure-8 of the hostile suite 3.2 and 6.3 m/s², 79 m/s³; the approach's speed ramps
    # 9.4 m/s², 290 m/s³.
    "go2_saber": {"max_lin_acc": 10.0, "max_lin_jerk": 350.0, "vertical_acc_scale": 5.0},
    # Fixed base: what the arm's torques carry (the hostile segments saturate no joint; the
    # suite's step 3.2 mm, 4.3 without shaping, which saturates the torques 231 ticks).
    "ur5e": {"max_lin_acc": 60.0, "max_lin_jerk": 3000.0},
}
"""Per-robot command shaping limits [m/s²], [m/s³] (see :meth:`TrajectoryConfig.for_robot`)."""


@dataclass(frozen=True, kw_only=True)
class TrajectoryConfig:
    """Limits and merging parameters of a :class:`TrajectoryBuffer`.

    Attributes:
        blend_s: length of the blend window from the old to the new trajectory [s], >= 0
            (0 switches at once).
        max_lin_speed: speed limit of the tcp position seen by the controller [m/s], > 0.
        max_ang_speed: speed limit of the tcp rotation seen by the controller [rad/s], > 0.
        max_chunk_len: most points accepted in a chunk, 1..MAX_CHUNK_LEN.
        max_horizon_s: most time a chunk may span, and most distance of the chunk from
            ``now`` (first point after, last point before) [s], > 0.
        min_dt_s: least spacing of neighbouring points [s], > 0.
        require_increasing_seq: refuse a chunk whose seq is not newer than the last accepted.
        max_abs_pos: most distance of a chunk's positions from the odom origin [m], > 0.
        max_gripper_width: widest gripper opening accepted [m], > 0.
        max_abs_time: largest timestamp / ``now`` magnitude accepted [s], > 0.
        max_lin_acc: acceleration limit of the tcp position seen by the controller [m/s²],
            > 0; None: off here, the robot's value from :data:`SHAPING` in the controller;
            ``math.inf``: off.
        max_lin_jerk: jerk limit of the tcp position [m/s³], as ``max_lin_acc``.
        shaping_omega: bandwidth of the shaping tracker's correction toward the raw
            trajectory [rad/s], > 0 (only used with acceleration / jerk limits).
        vertical_acc_scale: the vertical acceleration and jerk limits are this times the
            horizontal ones [-], > 0 (a standing quadruped carries vertical accelerations on
            its normal forces, horizontal ones on friction); None: the robot's value from
            :data:`SHAPING` in the controller, else 1.
    """

    blend_s: float = 0.1  # [s]
    max_lin_speed: float = 1.5  # [m/s]
    max_ang_speed: float = 6.0  # [rad/s]
    max_chunk_len: int = MAX_CHUNK_LEN
    max_horizon_s: float = 10.0  # [s]
    min_dt_s: float = 1e-4  # [s]
    require_increasing_seq: bool = True
    max_abs_pos: float = 1.0e4  # [m]
    max_gripper_width: float = 1.0  # [m]
    max_abs_time: float = 1.0e9  # [s], ~30 years of a monotonic clock
    max_lin_acc: float | None = None  # [m/s²]
    max_lin_jerk: float | None = None  # [m/s³]
    shaping_omega: float = 25.0  # [rad/s]
    vertical_acc_scale: float | None = None  # [-]

    def __post_init__(self) -> None:
        def finite(name: str, lo: float, strict: bool) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"TrajectoryConfig.{name} must be a number, got {v!r}")
            if not math.isfinite(v) or v < lo or (strict and v == lo):
                rel = ">" if strict else ">="
                raise ValueError(f"TrajectoryConfig.{name} must be finite and {rel} {lo}: {v!r}")

        finite("blend_s", 0.0, strict=False)
        finite("max_lin_speed", 0.0, strict=True)
        finite("max_ang_speed", 0.0, strict=True)
        finite("max_horizon_s", 0.0, strict=True)
        finite("min_dt_s", 0.0, strict=True)
        finite("max_abs_pos", 0.0, strict=True)
        finite("max_gripper_width", 0.0, strict=True)
        finite("max_abs_time", 0.0, strict=True)
        finite("shaping_omega", 0.0, strict=True)
        if self.vertical_acc_scale is not None:
            finite("vertical_acc_scale", 0.0, strict=True)
        for name in ("max_lin_acc", "max_lin_jerk"):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or math.isnan(v) or v <= 0:
                raise ValueError(f"TrajectoryConfig.{name} must be None or > 0 (inf: off): {v!r}")
        n = self.max_chunk_len
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_CHUNK_LEN:
            raise ValueError(
                f"TrajectoryConfig.max_chunk_len must be an int in [1, {MAX_CHUNK_LEN}]"
            )
        if not isinstance(self.require_increasing_seq, bool):
            raise ValueError("TrajectoryConfig.require_increasing_seq must be a bool")

    def for_robot(self, robot: str) -> TrajectoryConfig:
        """This config with the shaping limits left at None filled from ``SHAPING[robot]``.

        Args:
            robot: robot registry name; one without an entry gets no shaping.
        """
        lim = SHAPING.get(robot, {})
        keys = ("max_lin_acc", "max_lin_jerk", "vertical_acc_scale")
        kw = {k: lim[k] for k in keys if k in lim and getattr(self, k) is None}
        kw = {k: v for k, v in kw.items() if v is not None}
        return replace(self, **kw) if kw else self

    @property
    def shaping(self) -> bool:
        """True when an acceleration or jerk limit is in force."""
        return any(
            v is not None and math.isfinite(v) for v in (self.max_lin_acc, self.max_lin_jerk)
        )


@dataclass(frozen=True, kw_only=True, slots=True)
class EESample:
    """The EE target at one instant, in odom.

    Attributes:
        t: sample time, robot clock [s].
        T: (4, 4) target pose T_odom_tcp.
        v: (3,) linear velocity of the tcp origin [m/s].
        w: (3,) angular velocity [rad/s], in odom.
        a: (3,) linear acceleration [m/s²].
        gripper_width: target gripper opening [m].
        rate_limited: True when the speed limit held the output back from the raw trajectory.
    """

    t: float
    T: np.ndarray
    v: np.ndarray
    w: np.ndarray
    a: np.ndarray
    gripper_width: float
    rate_limited: bool = False


# --------------------------------------------------------------------------------------------
# Small float-tuple math for the hot path (numpy calls cost ~1 µs each on (3,) arrays).
# --------------------------------------------------------------------------------------------


def _qmul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _qconj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def _qexp(x: float, y: float, z: float) -> Quat:
    """Rotation vector [rad] -> unit quaternion wxyz."""
    th = math.sqrt(x * x + y * y + z * z)
    if th < 1e-9:
        w = 1.0 - th * th / 8.0
        return (w, 0.5 * x, 0.5 * y, 0.5 * z)
    s = math.sin(0.5 * th) / th
    return (math.cos(0.5 * th), s * x, s * y, s * z)


def _qlog(q: Quat) -> Vec3:
    """Unit quaternion wxyz -> rotation vector [rad], norm <= pi (shortest way)."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


def _qrot(q: Quat, v: Vec3) -> Vec3:
    """Rotate vector ``v`` by unit quaternion ``q``."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 q_v × v ; v' = v + w t + q_v × t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + y * tz - z * ty,
        vy + w * ty + z * tx - x * tz,
        vz + w * tz + x * ty - y * tx,
    )


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _norm(v: Vec3) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _jr(x: Vec3, v: Vec3) -> Vec3:
    """Right Jacobian of SO(3) at ``x`` applied to ``v``."""
    th = _norm(x)
    xv = _cross(x, v)
    xxv = _cross(x, xv)
    if th < 1e-6:
        c1, c2 = 0.5, 1.0 / 6.0
    else:
        c1 = (1.0 - math.cos(th)) / (th * th)
        c2 = (th - math.sin(th)) / (th * th * th)
    return (
        v[0] - c1 * xv[0] + c2 * xxv[0],
        v[1] - c1 * xv[1] + c2 * xxv[1],
        v[2] - c1 * xv[2] + c2 * xxv[2],
    )


def _jr_inv(x: Vec3, v: Vec3) -> Vec3:
    """Inverse right Jacobian of SO(3) at ``x`` (|x| < pi) applied to ``v``."""
    th = _norm(x)
    xv = _cross(x, v)
    xxv = _cross(x, xv)
    if th < 1e-6:
        c = 1.0 / 12.0
    else:
        c = 1.0 / (th * th) - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
    return (
        v[0] + 0.5 * xv[0] + c * xxv[0],
        v[1] + 0.5 * xv[1] + c * xxv[1],
        v[2] + 0.5 * xv[2] + c * xxv[2],
    )


def _smootherstep(x: float) -> tuple[float, float, float]:
    """Quintic blend weight on x in [0, 1] and its first two derivatives with respect to x."""
    x2 = x * x
    return (
        x2 * x * (10.0 - 15.0 * x + 6.0 * x2),
        30.0 * x2 * (1.0 - x) * (1.0 - x),
        60.0 * x * (1.0 - x) * (1.0 - 2.0 * x),
    )


_ZERO: Vec3 = (0.0, 0.0, 0.0)

# A raw state: position, velocity, acceleration, quaternion wxyz, angular velocity (odom), width.
_State = tuple[Vec3, Vec3, Vec3, Quat, Vec3, float]


class _Piece:
    """One chunk, interpolated (see the module docstring). Immutable after construction."""

    __slots__ = ("t", "n", "coef", "p_end", "q", "phi", "w", "g", "_pack")

    def __init__(self, t: np.ndarray, p: np.ndarray, q: np.ndarray, g: np.ndarray) -> None:
        """Fit the piece.

        Args:
            t: (N,) strictly increasing times [s].
            p: (N, 3) positions [m].
            q: (N, 4) unit quaternions wxyz.
            g: (N,) gripper widths [m].
        """
        n = t.shape[0]
        self.n = n
        self._pack: np.ndarray | None = None
        self.t: list[float] = t.tolist()
        self.g: list[float] = g.tolist()
        self.p_end: Vec3 = tuple(p[-1].tolist())
        # Make neighbouring quaternions share a hemisphere (only for clean logs below).
        q = q.copy()
        for i in range(1, n):
            if float(q[i] @ q[i - 1]) < 0.0:
                q[i] = -q[i]
        self.q: list[Quat] = [tuple(r) for r in q.tolist()]
        if n == 1:
            self.coef: list[tuple[Vec3, Vec3, Vec3, Vec3]] = [
                (tuple(p[0].tolist()), _ZERO, _ZERO, _ZERO)
            ]
            self.phi: list[Vec3] = []
            self.w: list[Vec3] = []
            return
        h = np.diff(t)  # (N-1,)
        m = _natural_spline_second_derivatives(h, p)  # (N, 3)
        b = (p[1:] - p[:-1]) / h[:, None] - h[:, None] * (2.0 * m[:-1] + m[1:]) / 6.0
        c = 0.5 * m[:-1]
        d = (m[1:] - m[:-1]) / (6.0 * h[:, None])
        self.coef = [
            (tuple(p[i].tolist()), tuple(b[i].tolist()), tuple(c[i].tolist()), tuple(d[i].tolist()))
            for i in range(n - 1)
        ]
        self.phi = []
        self.w = []
        for i in range(n - 1):
            phi = _qlog(_qmul(_qconj(self.q[i]), self.q[i + 1]))  # body frame of point i [rad]
            self.phi.append(phi)
            wi = _qrot(self.q[i], phi)
            self.w.append((wi[0] / h[i], wi[1] / h[i], wi[2] / h[i]))

    @classmethod
    def constant(cls, p: np.ndarray, q: np.ndarray, g: float) -> _Piece:
        return cls(np.zeros(1), p[None], q[None], np.array([g]))

    @property
    def t_end(self) -> float:
        return self.t[-1]

    def packed(self) -> np.ndarray:
        """The piece as the compiled sampler reads it (wbc/core/wbc_tick.cpp): t, the
        spline's (p, b, c, d) per interval, p_end, q, phi, w, g (made once)."""
        if self._pack is None:
            flat = [*self.t]
            for c in self.coef:
                for v in c:
                    flat += v
            flat += self.p_end
            for seq in (self.q, self.phi, self.w):
                for v in seq:
                    flat += v
            flat += self.g
            self._pack = np.array(flat, dtype=float)
        return self._pack

    def eval(self, t: float) -> _State:
        ts = self.t
        if t < ts[0] or self.n == 1:
            return (self.coef[0][0], _ZERO, _ZERO, self.q[0], _ZERO, self.g[0])
        if t >= ts[-1]:
            return (self.p_end, _ZERO, _ZERO, self.q[-1], _ZERO, self.g[-1])
        i = bisect.bisect_right(ts, t) - 1
        u = t - ts[i]
        dt = ts[i + 1] - ts[i]
        (p0, p1, p2), (b0, b1, b2), (c0, c1, c2), (d0, d1, d2) = self.coef[i]
        pos = (
            p0 + u * (b0 + u * (c0 + u * d0)),
            p1 + u * (b1 + u * (c1 + u * d1)),
            p2 + u * (b2 + u * (c2 + u * d2)),
        )
        vel = (
            b0 + u * (2.0 * c0 + 3.0 * u * d0),
            b1 + u * (2.0 * c1 + 3.0 * u * d1),
            b2 + u * (2.0 * c2 + 3.0 * u * d2),
        )
        acc = (2.0 * c0 + 6.0 * u * d0, 2.0 * c1 + 6.0 * u * d1, 2.0 * c2 + 6.0 * u * d2)
        s = u / dt
        ph = self.phi[i]
        quat = _qmul(self.q[i], _qexp(s * ph[0], s * ph[1], s * ph[2]))
        g = self.g[i] + s * (self.g[i + 1] - self.g[i])
        return (pos, vel, acc, quat, self.w[i], g)


def _natural_spline_second_derivatives(h: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Second derivatives (N, 3) of the natural cubic spline through ``p`` (N, 3).

    Args:
        h: (N-1,) interval lengths [s], > 0.
        p: (N, 3) knot values.
    """
    n = p.shape[0]
    m = np.zeros_like(p)
    if n < 3:
        return m
    # Tridiagonal system for M_1..M_{n-2} (M_0 = M_{n-1} = 0), Thomas algorithm.
    slope = (p[1:] - p[:-1]) / h[:, None]  # (N-1, 3)
    rhs = 6.0 * (slope[1:] - slope[:-1])  # (N-2, 3)
    sub = h[:-1].copy()  # coefficient of M_{i-1}
    diag = 2.0 * (h[:-1] + h[1:])
    sup = h[1:].copy()  # coefficient of M_{i+1}
    k = n - 2
    cp = np.zeros(k)
    dp = np.zeros((k, 3))
    cp[0] = sup[0] / diag[0]
    dp[0] = rhs[0] / diag[0]
    for i in range(1, k):
        den = diag[i] - sub[i] * cp[i - 1]
        cp[i] = sup[i] / den
        dp[i] = (rhs[i] - sub[i] * dp[i - 1]) / den
    x = np.zeros((k, 3))
    x[-1] = dp[-1]
    for i in range(k - 2, -1, -1):
        x[i] = dp[i] - cp[i] * x[i + 1]
    m[1:-1] = x
    return m


def _blend(old: _State, new: _State, x: float, blend_s: float) -> _State:
    """Mix two raw states with weight smootherstep(x), x in (0, 1); exact derivatives."""
    al, dal, ddal = _smootherstep(x)
    dal /= blend_s
    ddal /= blend_s * blend_s
    po, vo, ao, qo, wo, go = old
    pn, vn, an, qn, wn, gn = new
    be = 1.0 - al
    # Unrolled over x, y, z: a generator per component costs ~1 us a tick here.
    pos = (be * po[0] + al * pn[0], be * po[1] + al * pn[1], be * po[2] + al * pn[2])
    dp0, dp1, dp2 = pn[0] - po[0], pn[1] - po[1], pn[2] - po[2]
    vel = (
        be * vo[0] + al * vn[0] + dal * dp0,
        be * vo[1] + al * vn[1] + dal * dp1,
        be * vo[2] + al * vn[2] + dal * dp2,
    )
    dal2 = 2.0 * dal
    acc = (
        be * ao[0] + al * an[0] + dal2 * (vn[0] - vo[0]) + ddal * dp0,
        be * ao[1] + al * an[1] + dal2 * (vn[1] - vo[1]) + ddal * dp1,
        be * ao[2] + al * an[2] + dal2 * (vn[2] - vo[2]) + ddal * dp2,
    )
    # Rotation: R = R_o exp(α φ), φ = log(R_oᵀ R_n). Differentiating,
    #   ω = ω_o + α' R_o φ + α R J_r(α φ) J_r(φ)⁻¹ R_nᵀ (ω_n - ω_o).
    phi = _qlog(_qmul(_qconj(qo), qn))
    aphi = (al * phi[0], al * phi[1], al * phi[2])
    quat = _qmul(qo, _qexp(aphi[0], aphi[1], aphi[2]))
    dw = (wn[0] - wo[0], wn[1] - wo[1], wn[2] - wo[2])
    rphi = _qrot(qo, phi)
    if dw[0] == 0.0 and dw[1] == 0.0 and dw[2] == 0.0:
        # Both pieces turn alike (e.g. two chunks of constant orientation): the correction
        # term is linear in dw, so it is exactly zero; skips two Jacobians and two rotations.
        w = (wo[0] + dal * rphi[0], wo[1] + dal * rphi[1], wo[2] + dal * rphi[2])
    else:
        if _norm(phi) < math.pi - 1e-3:
            body = _jr(aphi, _jr_inv(phi, _qrot(_qconj(qn), dw)))
            corr = _qrot(quat, body)
        else:  # log is singular at pi: first-order term only
            corr = dw
        w = (
            wo[0] + dal * rphi[0] + al * corr[0],
            wo[1] + dal * rphi[1] + al * corr[1],
            wo[2] + dal * rphi[2] + al * corr[2],
        )
    return (pos, vel, acc, quat, w, be * go + al * gn)


def _quat_to_T(q: Quat, p: Vec3) -> np.ndarray:
    w, x, y, z = q
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    return np.array(
        [
            [1.0 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y), p[0]],
            [s * (x * y + w * z), 1.0 - s * (x * x + z * z), s * (y * z - w * x), p[1]],
            [s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y), p[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _clamp(v: Vec3, vmax: float) -> Vec3:
    n = _norm(v)
    if n <= vmax:
        return v
    k = vmax / n
    return (v[0] * k, v[1] * k, v[2] * k)


def _limit(v: float | None) -> float:
    return math.inf if v is None else float(v)


def _check_time(t) -> float:
    """A sample time as a float, or TrajectoryTimeError."""
    if isinstance(t, bool) or not isinstance(t, int | float | np.integer | np.floating):
        raise TrajectoryTimeError(f"sample time must be a number [s], got {type(t).__name__}")
    t = float(t)
    if not math.isfinite(t):
        raise TrajectoryTimeError(f"sample time must be finite, got {t!r}")
    return t


class TrajectoryBuffer:
    """Merges EE chunks into one trajectory and samples it (see the module docstring).

    Args:
        config: limits and blend window.

    Example::

        buf = TrajectoryBuffer(TrajectoryConfig())
        buf.add(chunk, now=t)        # may raise ChunkError; the old trajectory then stays
        s = buf.sample(t)            # every tick; s.T (4, 4), s.v, s.w, s.a (3,)
    """

    def __init__(self, config: TrajectoryConfig) -> None:
        if not isinstance(config, TrajectoryConfig):
            raise TypeError("config must be a TrajectoryConfig")
        self.config = config
        self._layers: list[tuple[_Piece, float]] = []  # (piece, t_cut), t_cut increasing
        self._last_seq: int | None = None
        self._last_chunk_time: float | None = None
        # (t, p, q, v, a) of the last sample
        self._lim: tuple[float, Vec3, Quat, Vec3, Vec3] | None = None
        self._amax = _limit(config.max_lin_acc)
        self._jmax = _limit(config.max_lin_jerk)
        self._shaping = config.shaping
        self._wz = 1.0 / (config.vertical_acc_scale or 1.0)
        self._sampler = None  # a wbc.tick_core.CompiledSampler, once attached

    def attach_sampler(self, sampler) -> None:
        """Sample with a compiled sampler from now on (:class:`wbc.tick_core.CompiledSampler`
        made with this buffer's config): :meth:`sample` then runs in the library, with the
        same results; the buffer hands it its layers whenever they change. The limiter
        starts afresh."""
        self._sampler = sampler
        self._lim = None
        sampler.set_layers(self._layers, keep_limiter=False)

    @property
    def sampler(self):
        """The attached compiled sampler, or None."""
        return self._sampler

    def _sync(self, keep_limiter: bool) -> None:
        if self._sampler is not None:
            self._sampler.set_layers(self._layers, keep_limiter)

    # -- state ---------------------------------------------------------------------------------

    @property
    def empty(self) -> bool:
        """True when there is no trajectory to sample (new, or after :meth:`clear`)."""
        return not self._layers

    @property
    def last_chunk_time(self) -> float | None:
        """``now`` of the last accepted :meth:`add` [s], or None since construction / clear.

        For a watchdog: the time since the policy last delivered a usable chunk.
        """
        return self._last_chunk_time

    @property
    def last_seq(self) -> int | None:
        """seq of the last accepted chunk, or None."""
        return self._last_seq

    @property
    def end_time(self) -> float | None:
        """Last timestamp of the newest piece [s] (the target is held from then on), or None."""
        return self._layers[-1][0].t_end if self._layers else None

    @property
    def depth(self) -> int:
        """Number of pieces kept (1 + nested blends in progress); 0 when empty."""
        return len(self._layers)

    def clear(self) -> None:
        """Forget the trajectory, the last seq, the last chunk time and the rate limiter."""
        self._layers = []
        self._last_seq = None
        self._last_chunk_time = None
        self._lim = None
        self._sync(False)

    def hold(self, T: np.ndarray, gripper_width: float) -> None:
        """Replace the trajectory with a constant hold of ``T`` and reset the rate limiter.

        The last seq and last chunk time are kept, so a stale chunk is still refused and the
        watchdog still sees how long the policy has been silent.

        Args:
            T: (4, 4) pose T_odom_tcp to hold.
            gripper_width: width to hold [m], >= 0.

        Raises:
            ChunkError: if ``T`` is not a finite rigid transform or the width is invalid.
        """
        c = EEChunk(
            seq=0,
            timestamps=np.zeros(1),
            T_odom_tcp=np.asarray(T, dtype=float)[None],
            gripper_width=np.array([gripper_width], dtype=float),
        )
        q = mat_to_quat_batch(c.T_odom_tcp[:, :3, :3])
        piece = _Piece.constant(c.T_odom_tcp[0, :3, 3], q[0], float(c.gripper_width[0]))
        self._layers = [(piece, -math.inf)]
        self._lim = None
        self._sync(False)

    def add(self, chunk: EEChunk, now: float) -> None:
        """Merge a chunk into the trajectory (see the module docstring).

        Args:
            chunk: the new chunk.
            now: current robot time [s].

        Raises:
            ChunkError: if the chunk is refused; the buffer is then unchanged.
        """
        cfg = self.config
        if not isinstance(chunk, EEChunk):
            raise ChunkError(f"expected an EEChunk, got {type(chunk).__name__}")
        if isinstance(now, bool) or not isinstance(now, int | float | np.integer | np.floating):
            raise ChunkError(f"now must be a number [s], got {type(now).__name__}")
        now = float(now)
        if not math.isfinite(now):
            raise ChunkError(f"now is not finite: {now!r}")
        if abs(now) > cfg.max_abs_time:
            raise ChunkError(f"now = {now!r} s is beyond ±max_abs_time = {cfg.max_abs_time:g} s")
        n = len(chunk)
        if n > cfg.max_chunk_len:
            raise ChunkError(f"chunk has {n} points, more than max_chunk_len = {cfg.max_chunk_len}")
        span = chunk.t_end - chunk.t_start
        if span > cfg.max_horizon_s:
            raise ChunkError(
                f"chunk spans {span:.6g} s, more than max_horizon_s = {cfg.max_horizon_s}"
            )
        if n > 1:
            dt_min = float(np.min(np.diff(chunk.timestamps)))
            if dt_min < cfg.min_dt_s:
                raise ChunkError(
                    f"points {dt_min:.3g} s apart, closer than min_dt_s = {cfg.min_dt_s}"
                )
        if chunk.t_start - now > cfg.max_horizon_s:
            raise ChunkError(
                f"chunk starts {chunk.t_start - now:.6g} s after now = {now}, more than "
                f"max_horizon_s = {cfg.max_horizon_s} (wrong clock?)"
            )
        if now - chunk.t_end > cfg.max_horizon_s:
            raise ChunkError(
                f"chunk ends {now - chunk.t_end:.6g} s before now = {now}, more than "
                f"max_horizon_s = {cfg.max_horizon_s} (wrong clock?)"
            )
        if (
            cfg.require_increasing_seq
            and self._last_seq is not None
            and chunk.seq <= self._last_seq
        ):
            raise ChunkError(
                f"seq {chunk.seq} is not newer than the last accepted {self._last_seq}"
            )

        if max(abs(chunk.t_start), abs(chunk.t_end)) > cfg.max_abs_time:
            raise ChunkError(f"timestamps beyond ±max_abs_time = {cfg.max_abs_time:g} s")
        pos = chunk.T_odom_tcp[:, :3, 3]
        far = float(np.max(np.abs(pos)))
        if far > cfg.max_abs_pos:
            raise ChunkError(
                f"a position coordinate is {far:.6g} m from the odom origin, beyond "
                f"max_abs_pos = {cfg.max_abs_pos:g} m"
            )
        wide = float(np.max(chunk.gripper_width))
        if wide > cfg.max_gripper_width:
            raise ChunkError(
                f"gripper width {wide:.6g} m is above max_gripper_width = {cfg.max_gripper_width:g}"
            )
        tf = chunk.T_odom_tcp
        piece = _Piece(
            chunk.timestamps, tf[:, :3, 3], mat_to_quat_batch(tf[:, :3, :3]), chunk.gripper_width
        )
        t_cut = max(now, chunk.t_start)
        if not self._layers:
            layers = [(piece, -math.inf)]
        else:
            # Layers cut at or after t_cut never start: the new chunk replaces them.
            layers = [lay for lay in self._layers if lay[1] < t_cut]
            # Everything before the last layer whose blend is over by now no longer matters
            # (sample times are not expected to go back before now).
            for j in range(len(layers) - 1, 0, -1):
                if layers[j][1] + cfg.blend_s <= now:
                    layers = layers[j:]
                    break
            layers.append((piece, t_cut))
            if len(layers) > MAX_LAYERS:
                layers = layers[-MAX_LAYERS:]
        self._layers = layers
        self._last_seq = chunk.seq
        self._last_chunk_time = now
        self._sync(True)

    # -- sampling ------------------------------------------------------------------------------

    def _eval(self, t: float) -> _State:
        layers = self._layers
        if not layers:
            raise TrajectoryEmptyError("the trajectory buffer is empty (no chunk, no hold)")
        blend_s = self.config.blend_s
        # Start from the newest piece that has fully taken over at t.
        j = 0
        for k in range(len(layers) - 1, 0, -1):
            if layers[k][1] + blend_s <= t:
                j = k
                break
        state = layers[j][0].eval(t)
        for k in range(j + 1, len(layers)):
            piece, t_cut = layers[k]
            if t <= t_cut:
                break
            state = _blend(state, piece.eval(t), (t - t_cut) / blend_s, blend_s)
        return state

    def _shape(
        self, dt: float, p: Vec3, v: Vec3, a: Vec3, p0: Vec3, v0: Vec3, a0: Vec3
    ) -> tuple[Vec3, Vec3, Vec3, bool]:
        """One step of the acceleration / jerk limited tracker (module docstring).

        Args:
            dt: time since the last sample [s], >= 0.
            p, v, a: raw position [m], velocity [m/s], acceleration [m/s²].
            p0, v0, a0: the tracker's output at the last sample.

        Returns:
            ``(p, v, a, limited)``: the output and whether a limit was binding.
        """
        if dt <= 0.0:
            return p0, v0, a0, False
        om = self.config.shaping_omega
        amax, jmax, vmax = self._amax, self._jmax, self.config.max_lin_speed
        # Jerk lag: the time the jerk limit needs to swing the acceleration across its range.
        # The correction acts on the error predicted that far ahead, with a velocity gain no
        # higher than 1 / (2 lag): without both, a jerk-limited loop rings (a limit cycle).
        lag = amax / jmax if jmax < math.inf and amax < math.inf else 0.0
        kv = 2.0 * om if lag == 0.0 else min(2.0 * om, 0.5 / lag)
        # Error against where the output would be now, moving from its last velocity to the
        # raw one (trapezoid: zero to third order on a trajectory followed exactly), and the
        # velocity error against the last velocity advanced by the raw acceleration.
        h = 0.5 * dt
        evx = v[0] - v0[0] - a[0] * dt
        evy = v[1] - v0[1] - a[1] * dt
        evz = v[2] - v0[2] - a[2] * dt
        ex = p[0] - p0[0] - (v0[0] + v[0]) * h + evx * lag
        ey = p[1] - p0[1] - (v0[1] + v[1]) * h + evy * lag
        ez = p[2] - p0[2] - (v0[2] + v[2]) * h + evz * lag
        # Vertical limits vertical_acc_scale times the horizontal ones: work in coordinates
        # whose z is divided by it, where the limits are the same in every direction.
        wz = self._wz
        ez, evz = ez * wz, evz * wz
        a = (a[0], a[1], a[2] * wz)
        a0 = (a0[0], a0[1], a0[2] * wz)
        en = math.sqrt(ex * ex + ey * ey + ez * ez)
        # Braking-curve correction: linear (gain om) near, sqrt(amax |e| / 2) far (half the
        # acceleration kept for braking); no overshoot.
        kc = om if en * om * om <= 0.5 * amax else math.sqrt(0.5 * amax / en)
        ad = (
            a[0] + kv * (evx + kc * ex),
            a[1] + kv * (evy + kc * ey),
            a[2] + kv * (evz + kc * ez),
        )
        limited = False
        da = (ad[0] - a0[0], ad[1] - a0[1], ad[2] - a0[2])
        dn = _norm(da)
        jstep = jmax * dt
        if dn > jstep:
            k = jstep / dn
            ad = (a0[0] + k * da[0], a0[1] + k * da[1], a0[2] + k * da[2])
            limited = True
        an = _norm(ad)
        if an > amax:
            ad = _clamp(ad, amax)
            limited = True
        ad = (ad[0], ad[1], ad[2] / wz)
        vn = (v0[0] + ad[0] * dt, v0[1] + ad[1] * dt, v0[2] + ad[2] * dt)
        if _norm(vn) > vmax:
            vn = _clamp(vn, vmax)
            limited = True
        pn = (
            p0[0] + 0.5 * (v0[0] + vn[0]) * dt,
            p0[1] + 0.5 * (v0[1] + vn[1]) * dt,
            p0[2] + 0.5 * (v0[2] + vn[2]) * dt,
        )
        # Counted as limited only when the output is held back from the raw trajectory by
        # more than discretisation (a feasible trajectory is followed to ~jerk · dt³).
        if limited and en < 1e-4 and _norm((v[0] - vn[0], v[1] - vn[1], v[2] - vn[2])) < 1e-2:
            limited = False
        return pn, vn, ad, limited

    def evaluate(self, t: float) -> EESample:
        """The raw merged trajectory at ``t`` (no speed limit; a pure function of ``t``).

        Args:
            t: robot time [s].

        Raises:
            TrajectoryEmptyError: if the buffer is empty.
        """
        t = _check_time(t)
        p, v, a, q, w, g = self._eval(t)
        return EESample(
            t=t,
            T=_quat_to_T(q, p),
            v=np.array(v),
            w=np.array(w),
            a=np.array(a),
            gripper_width=g,
        )

    def sample(self, t: float) -> EESample:
        """The target the controller should track at ``t``: the raw trajectory, rate-limited.

        Args:
            t: robot time [s], normally increasing from call to call.

        Returns:
            The sample (fresh arrays the caller may keep).

        Raises:
            TrajectoryEmptyError: if the buffer is empty.
        """
        t = _check_time(t)
        if self._sampler is not None:
            return self._sample_compiled(t)
        p, v, a, q, w, g = self._eval(t)
        cfg = self.config
        vmax, wmax = cfg.max_lin_speed, cfg.max_ang_speed
        limited = False
        if self._lim is None:
            v, w = _clamp(v, vmax), _clamp(w, wmax)
            if self._amax < math.inf:
                a = _clamp(a, self._amax)
            t_lim = t
        else:
            t0, p0, q0, v0, a0 = self._lim
            dt = max(t - t0, 0.0)
            t_lim = max(t, t0)
            d = (p[0] - p0[0], p[1] - p0[1], p[2] - p0[2])
            dist = _norm(d)
            reach = vmax * dt
            if self._shaping:
                p, v, a, limited = self._shape(dt, p, v, a, p0, v0, a0)
            elif dist > reach * (1.0 + 1e-9) + 1e-12:
                k = reach / dist
                p = (p0[0] + k * d[0], p0[1] + k * d[1], p0[2] + k * d[2])
                v = (vmax * d[0] / dist, vmax * d[1] / dist, vmax * d[2] / dist)
                a = _ZERO
                limited = True
            else:
                v = _clamp(v, vmax)
            if q0[0] * q[0] + q0[1] * q[1] + q0[2] * q[2] + q0[3] * q[3] < 0.0:
                q = (-q[0], -q[1], -q[2], -q[3])
            e = _qlog(_qmul(_qconj(q0), q))  # body frame of the last output [rad]
            ang = _norm(e)
            reach = wmax * dt
            if ang > reach * (1.0 + 1e-9) + 1e-12:
                k = reach / ang
                q = _qmul(q0, _qexp(k * e[0], k * e[1], k * e[2]))
                ew = _qrot(q0, e)
                w = (wmax * ew[0] / ang, wmax * ew[1] / ang, wmax * ew[2] / ang)
                limited = True
            else:
                w = _clamp(w, wmax)
        if not math.isfinite(sum(p) + sum(v) + sum(a) + sum(q) + sum(w) + g):
            # Unreachable with validated chunks (bounded positions); the promise is kept anyway.
            if self._lim is None:
                raise TrajectoryTimeError(f"the trajectory is not finite at t = {t}")
            t_lim, p, q, _, _ = self._lim
            v = w = a = _ZERO
            g = min(max(g, 0.0), self.config.max_gripper_width) if math.isfinite(g) else 0.0
            limited = True
        self._lim = (t_lim, p, q, v, a)
        return EESample(
            t=t,
            T=_quat_to_T(q, p),
            v=np.array(v),
            w=np.array(w),
            a=np.array(a),
            gripper_width=g,
            rate_limited=limited,
        )

    def _sample_compiled(self, t: float) -> EESample:
        sp = self._sampler
        st = sp.sample(t)
        if st == 1:
            raise TrajectoryEmptyError("the trajectory buffer is empty (no chunk, no hold)")
        if st == 2:
            raise TrajectoryTimeError(f"the trajectory is not finite at t = {t}")
        T = sp.T.copy()
        T[:3, 3] = sp.p_raw
        return EESample(
            t=t,
            T=T,
            v=sp.v.copy(),
            w=sp.w.copy(),
            a=sp.a.copy(),
            gripper_width=sp.gripper_width,
            rate_limited=sp.rate_limited,
        )
