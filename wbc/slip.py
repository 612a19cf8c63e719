"""Foot slip and contact loss: where the stance feet are, whether they hold, and when the
support is re-latched.

Each tick :meth:`SlipMonitor.update` gets the feet in odom (leg kinematics on the base
estimate: the PlaCo model after the controller wrote the state) and, when the robot reports
it, the feet's contact normal forces (the Go2's ``LowState.foot_force``; in MuJoCo the same
quantity from the contact solver), and returns a :class:`SlipReport`::

    p_i (odom)  ─▶ displacement from the latched stance  d_i = (p_i - latch_i)_xy - mean_j(...)
                ─▶ horizontal speed s_i (displacement over the last speed_tau, common mode out)
    foot_force  ─▶ contact_i = f_i >= contact_force_min   (no foot_force: kinematic contact)

The mean over the feet is taken out of the displacement: a pose-sensor correction moves the
base estimate, hence all four feet in odom, and is no slip; a foot that slides against the
others is (the base estimate assumes the stance feet static, so it already spreads a slide
over the feet: one foot sliding by s shows about 3 s / 4).

- **warning**: some foot displaced by more than ``slip_warn`` or moving faster than
  ``speed_warn`` while in contact; counted once per episode and logged (``wbc.slip``).
- **safe reaction**: displaced by more than ``slip_react``, or a foot without contact for
  longer than ``contact_loss_react_s``; the controller then holds the current tcp pose and
  defers new chunks for ``react_hold_s`` (counted).
- **re-latch**: when a foot has moved more than ``relatch_dist`` against the others and every
  foot is in contact and has been still (speed below ``settle_speed``) for ``settle_s``, the
  feet are re-latched where they are: the support polygon and the stance targets follow the feet
  instead of balancing on a polygon that no longer exists.
- **yield**: ``yield_excess`` (>= 0) grows with the fastest foot's speed above
  ``yield_speed`` (over ``yield_ramp``) and is 1 while a foot has lost contact; the QP lowers
  the EE task's weights by it (balance before tracking), counted in the controller's stats.

Pure numpy; no simulator.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["SlipConfig", "SlipMonitor", "SlipReport"]

_log = logging.getLogger("wbc.slip")


@dataclass(frozen=True, kw_only=True)
class SlipConfig:
    """Slip, contact and re-latch thresholds (the QP's friction margin is
    :attr:`wbc.qp_tasks.QPConfig.friction_margin`).

    Attributes:
        contact_force_min: least normal force of a foot in contact [N], > 0.
        slip_warn: displacement that raises a warning [m], > 0.
        speed_warn: foot speed in contact that raises a warning [m/s], > 0.
        slip_react: displacement that triggers the safe reaction [m], > slip_warn.
        contact_loss_react_s: contact lost this long triggers the safe reaction [s], > 0.
        react_hold_s: how long the safe reaction holds and defers chunks [s], >= 0.
        speed_tau: window over which the foot speed is measured [s], > 0.
        relatch_dist: a settled foot this far from its latch is re-latched [m], > 0.
        settle_speed: a foot slower than this is still [m/s], > 0.
        settle_s: still this long is settled [s], >= 0.
        yield_speed: foot speed above which the EE task yields [m/s], > 0 (inf: never).
        yield_ramp: speed over which it yields fully [m/s], > 0.
    """

    contact_force_min: float = 5.0  # [N]
    slip_warn: float = 0.006  # [m]
    speed_warn: float = 0.05  # [m/s]
    slip_react: float = 0.02  # [m]
    contact_loss_react_s: float = 0.1  # [s]
    react_hold_s: float = 0.3  # [s]
    speed_tau: float = 0.05  # [s]
    relatch_dist: float = 0.0015  # [m]
    settle_speed: float = 0.005  # [m/s]
    settle_s: float = 0.1  # [s]
    yield_speed: float = 0.02  # [m/s]
    yield_ramp: float = 0.02  # [m/s]

    def __post_init__(self) -> None:
        def num(name: str, lo: float, strict: bool, allow_inf: bool = False) -> None:
            v = getattr(self, name)
            ok = isinstance(v, int | float) and not isinstance(v, bool) and not math.isnan(v)
            ok = ok and (allow_inf or math.isfinite(v)) and (v > lo if strict else v >= lo)
            if not ok:
                raise ValueError(
                    f"SlipConfig.{name} must be finite and {'>' if strict else '>='} {lo}: {v!r}"
                )

        for name in (
            "contact_force_min",
            "slip_warn",
            "speed_warn",
            "slip_react",
            "contact_loss_react_s",
            "speed_tau",
            "relatch_dist",
            "settle_speed",
            "yield_ramp",
        ):
            num(name, 0.0, strict=True)
        num("react_hold_s", 0.0, strict=False)
        num("settle_s", 0.0, strict=False)
        num("yield_speed", 0.0, strict=True, allow_inf=True)
        if self.slip_react <= self.slip_warn:
            raise ValueError("SlipConfig.slip_react must be > slip_warn")


@dataclass(frozen=True, kw_only=True)
class SlipReport:
    """One tick of :class:`SlipMonitor`.

    Attributes:
        slip: (n,) horizontal displacement of each foot from its latch, common mode out [m].
        speed: (n,) low-passed horizontal foot speed [m/s].
        contact: (n,) bool, foot in contact.
        warn: a new warning episode began this tick.
        react: the safe reaction is triggered this tick.
        relatch: (n,) bool, feet to re-latch at their current positions this tick.
        yield_excess: how far the stance asks the EE task to yield (0: not at all).
    """

    slip: np.ndarray
    speed: np.ndarray
    contact: np.ndarray
    warn: bool
    react: bool
    relatch: np.ndarray
    yield_excess: float


class SlipMonitor:
    """Slip, contact-loss and settle detection of the stance feet (module docstring).

    The per-tick work is on Python floats (four feet; numpy calls on (4,) arrays cost ~1 µs
    each, and there would be some forty of them).

    Args:
        config: thresholds.
        feet: names of the feet (for the log).
    """

    def __init__(self, config: SlipConfig, feet: tuple[str, ...]) -> None:
        self.config = config
        self.feet = tuple(feet)
        n = len(self.feet)
        self._n = n
        self._latch = [(0.0, 0.0)] * n
        self._hist: deque[tuple[float, list[tuple[float, float]]]] = deque()
        self._speed = [0.0] * n
        self._still_since: list[float | None] = [None] * n
        self._lost_since: list[float | None] = [None] * n
        self._warned = False
        self._reacted = False
        self._established = False
        #: largest displacement seen since construction [m]
        self.max_slip = 0.0

    def latch(self, feet_odom: np.ndarray, which: np.ndarray | None = None) -> None:
        """Take the feet (n, 3) in odom as the latched stance (all, or the ``which`` mask)."""
        p = np.asarray(feet_odom, dtype=float)[:, :2].tolist()
        for i in range(self._n):
            if which is None or which[i]:
                self._latch[i] = (p[i][0], p[i][1])
        if which is None:
            self._warned = self._reacted = self._established = False
            self._hist.clear()
        self._still_since = [None] * self._n

    @property
    def latched(self) -> np.ndarray:
        """(n, 2) latched foot positions in odom [m]."""
        return np.array(self._latch, dtype=float).reshape(self._n, 2)

    def update(
        self,
        t: float,
        feet_odom: np.ndarray,
        foot_force: np.ndarray | None,
        kin_contact: np.ndarray | None = None,
    ) -> SlipReport:
        """One tick.

        Args:
            t: robot time [s].
            feet_odom: (n, 3) foot contact points in odom [m].
            foot_force: (n,) contact normal forces [N], or None / empty when not reported.
            kin_contact: (n,) bool kinematic contact (used without foot_force; all True when
                None).

        Returns:
            The report.
        """
        cfg = self.config
        n = self._n
        p = [(r[0], r[1]) for r in np.asarray(feet_odom, dtype=float).tolist()]
        if foot_force is not None and len(foot_force) == n:
            fmin = cfg.contact_force_min
            contact = [f >= fmin for f in np.asarray(foot_force, dtype=float).tolist()]  # NaN: no
        elif kin_contact is not None:
            contact = [bool(c) for c in kin_contact]
        else:
            contact = [True] * n
        # The stance is established once every foot has borne load since the latch (the first
        # reading after a reset has none yet); until then no foot counts as lost.
        if not self._established:
            self._established = all(contact)
            contact = [True] * n
        # Displacement from the latch, common mode out.
        raw = [(p[i][0] - self._latch[i][0], p[i][1] - self._latch[i][1]) for i in range(n)]
        mx = sum(r[0] for r in raw) / n if n else 0.0
        my = sum(r[1] for r in raw) / n if n else 0.0
        slip = [math.hypot(r[0] - mx, r[1] - my) for r in raw]
        # Speed: displacement over the last speed_tau (a window, not a tick: the base
        # estimate jitters by some 0.05 mm a tick, which is 25 mm/s tick to tick).
        h = self._hist
        h.append((t, p))
        while len(h) > 2 and h[1][0] <= t - cfg.speed_tau:
            h.popleft()
        t_old, p_old = h[0]
        if t - t_old >= 0.5 * cfg.speed_tau and n:
            dt = t - t_old
            dx = [p[i][0] - p_old[i][0] for i in range(n)]
            dy = [p[i][1] - p_old[i][1] for i in range(n)]
            cx, cy = sum(dx) / n, sum(dy) / n  # common mode out, as for the displacement
            self._speed = [math.hypot(dx[i] - cx, dy[i] - cy) / dt for i in range(n)]
        speed = self._speed
        m = max(slip) if n else 0.0
        self.max_slip = max(self.max_slip, m)

        lost_long = False
        any_lost = False
        moving = False
        for i in range(n):
            if contact[i]:
                self._lost_since[i] = None
                moving = moving or speed[i] > cfg.speed_warn
            else:
                any_lost = True
                if self._lost_since[i] is None:
                    self._lost_since[i] = t
                lost_long = lost_long or t - self._lost_since[i] > cfg.contact_loss_react_s
        # Hysteresis: an episode lasts until the displacement is back under 0.7 of the
        # threshold and no foot slides.
        if self._warned:
            warn_now = m > 0.7 * cfg.slip_warn or moving
        else:
            warn_now = m > cfg.slip_warn or moving
        warn = warn_now and not self._warned
        if warn:
            i = max(range(n), key=slip.__getitem__)
            _log.warning(
                "foot slip: %s displaced %.1f mm from its stance, %.0f mm/s",
                self.feet[i] if self.feet else i,
                1e3 * slip[i],
                1e3 * speed[i],
            )
        react_now = m > (0.7 if self._reacted else 1.0) * cfg.slip_react or lost_long
        react = react_now and not self._reacted
        if react:
            _log.warning("stance lost (slip %.1f mm or contact): safe hold", 1e3 * m)

        # Once every foot has settled, if one moved against the others, re-latch them all (the
        # common mode, odom corrections, is taken up at the same time).
        settled = True
        for i in range(n):
            if contact[i] and speed[i] < cfg.settle_speed:
                if self._still_since[i] is None:
                    self._still_since[i] = t
                settled = settled and t - self._still_since[i] >= cfg.settle_s
            else:
                self._still_since[i] = None
                settled = False
        relatch = np.full(n, settled and m > cfg.relatch_dist, dtype=bool)
        self._warned = warn_now
        self._reacted = react_now

        ex = 0.0
        if math.isfinite(cfg.yield_speed):
            s_c = max((speed[i] for i in range(n) if contact[i]), default=0.0)
            ex = max(0.0, (s_c - cfg.yield_speed) / cfg.yield_ramp)
        if any_lost:
            ex = max(ex, 1.0)
        return SlipReport(
            slip=np.array(slip),
            speed=np.array(speed),
            contact=np.array(contact, dtype=bool),
            warn=warn,
            react=react,
            relatch=relatch,
            yield_excess=ex,
        )
