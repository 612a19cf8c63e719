"""The stance: where the feet are, whether they hold, and when the support is re-latched.

Each tick :meth:`StanceMonitor.update` gets the feet in odom (leg kinematics on the base
estimate: the PlaCo model after the controller wrote the state) and, when the robot reports
it, the feet's contact normal forces (the Go2's ``LowState.foot_force``; in MuJoCo the same
quantity from the contact solver), and returns a :class:`StanceReport`::

    p_i (odom)  ─▶ displacement from the latched stance  d_i = (p_i - latch_i)_xy - mean_j(...)
                ─▶ horizontal speed s_i (finite difference, low-pass speed_tau)
    foot_force  ─▶ contact_i = f_i >= contact_force_min   (no foot_force: kinematic contact)

The mean over the feet is taken out of the displacement: a pose-sensor correction moves the
base estimate, hence all four feet in odom, and is no slip; a foot that slides against the
others is (the base estimate assumes the stance feet static, so it already spreads a slide
over the feet: one foot sliding by s shows about 3 s / 4).

- **warning**: some foot displaced by more than ``slip_warn`` or moving faster than
  ``speed_warn`` while in contact; counted once per episode and logged (``wbc.stance``).
- **safe reaction**: displaced by more than ``slip_react``, or a foot without contact for
  longer than ``contact_loss_react_s``; the controller then holds the current tcp pose and
  defers new chunks for ``react_hold_s`` (counted).
- **re-latch**: when a foot in contact has moved more than ``relatch_dist`` against the
  others and has been still (speed below ``settle_speed``) for ``settle_s``, every settled
  foot is re-latched where it is: the support polygon and the stance targets follow the feet
  instead of balancing on a polygon that no longer exists.
- **yield**: ``yield_excess`` (>= 0) grows with the fastest foot's speed above
  ``yield_speed`` (over ``yield_ramp``) and is 1 while a foot has lost contact; the QP lowers
  the EE task's weights by it (balance before tracking), counted in the controller's stats.

Pure numpy; no simulator.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["StanceConfig", "StanceMonitor", "StanceReport"]

_log = logging.getLogger("wbc.stance")


@dataclass(frozen=True, kw_only=True)
class StanceConfig:
    """Slip, contact and re-latch thresholds, and the friction margin of the QP.

    Attributes:
        friction_margin: the QP's friction coefficient is the floor's (``ControllerConfig.mu``)
            times ``1 - friction_margin`` [-], in [0, 1) (also covers the friction pyramid's
            corners, which reach sqrt(2) of its side).
        contact_force_min: least normal force of a foot in contact [N], > 0.
        slip_warn: displacement that raises a warning [m], > 0.
        speed_warn: foot speed in contact that raises a warning [m/s], > 0.
        slip_react: displacement that triggers the safe reaction [m], > slip_warn.
        contact_loss_react_s: contact lost this long triggers the safe reaction [s], > 0.
        react_hold_s: how long the safe reaction holds and defers chunks [s], >= 0.
        speed_tau: low-pass time constant of the foot speed [s], > 0.
        relatch_dist: a settled foot this far from its latch is re-latched [m], > 0.
        settle_speed: a foot slower than this is still [m/s], > 0.
        settle_s: still this long is settled [s], >= 0.
        yield_speed: foot speed above which the EE task yields [m/s], > 0 (inf: never).
        yield_ramp: speed over which it yields fully [m/s], > 0.
    """

    friction_margin: float = 1.0 / 3.0
    contact_force_min: float = 5.0  # [N]
    slip_warn: float = 0.004  # [m]
    speed_warn: float = 0.05  # [m/s]
    slip_react: float = 0.012  # [m]
    contact_loss_react_s: float = 0.1  # [s]
    react_hold_s: float = 0.3  # [s]
    speed_tau: float = 0.02  # [s]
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
                    f"StanceConfig.{name} must be finite and {'>' if strict else '>='} {lo}: {v!r}"
                )

        num("friction_margin", 0.0, strict=False)
        if self.friction_margin >= 1.0:
            raise ValueError("StanceConfig.friction_margin must be < 1")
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
            raise ValueError("StanceConfig.slip_react must be > slip_warn")


@dataclass(frozen=True, kw_only=True)
class StanceReport:
    """One tick of :class:`StanceMonitor`.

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


class StanceMonitor:
    """Slip, contact-loss and settle detection of the stance feet (module docstring).

    Args:
        config: thresholds.
        feet: names of the feet (for the log).
    """

    def __init__(self, config: StanceConfig, feet: tuple[str, ...]) -> None:
        self.config = config
        self.feet = tuple(feet)
        n = len(self.feet)
        self._latch = np.zeros((n, 2))
        self._prev: np.ndarray | None = None
        self._t: float | None = None
        self._speed = np.zeros(n)
        self._still_since = np.full(n, math.nan)
        self._lost_since = np.full(n, math.nan)
        self._warned = False
        self._reacted = False
        #: largest displacement seen since construction [m]
        self.max_slip = 0.0

    def latch(self, feet_odom: np.ndarray, which: np.ndarray | None = None) -> None:
        """Take the feet (n, 3) in odom as the latched stance (all, or the ``which`` mask)."""
        p = np.asarray(feet_odom, dtype=float)[:, :2]
        if which is None:
            self._latch = p.copy()
            self._warned = self._reacted = False
        else:
            self._latch[which] = p[which]
        self._still_since[:] = math.nan

    @property
    def latched(self) -> np.ndarray:
        """(n, 2) latched foot positions in odom [m]."""
        return self._latch.copy()

    def update(
        self,
        t: float,
        feet_odom: np.ndarray,
        foot_force: np.ndarray | None,
        kin_contact: np.ndarray | None = None,
    ) -> StanceReport:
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
        p = np.asarray(feet_odom, dtype=float)[:, :2]
        n = p.shape[0]
        if foot_force is not None and np.size(foot_force) == n:
            f = np.asarray(foot_force, dtype=float)
            contact = np.where(np.isfinite(f), f, 0.0) >= cfg.contact_force_min
        elif kin_contact is not None:
            contact = np.asarray(kin_contact, dtype=bool).copy()
        else:
            contact = np.ones(n, dtype=bool)
        d = p - self._latch
        d = d - d.mean(axis=0)
        slip = np.sqrt((d * d).sum(axis=1))
        if self._prev is not None and self._t is not None and t > self._t:
            dt = t - self._t
            v = np.sqrt(((p - self._prev) ** 2).sum(axis=1)) / dt
            k = dt / (cfg.speed_tau + dt)
            self._speed += k * (v - self._speed)
        self._prev = p.copy()
        self._t = t
        speed = self._speed.copy()
        m = float(np.max(slip)) if n else 0.0
        self.max_slip = max(self.max_slip, m)

        # Contact loss timers.
        lost = ~contact
        self._lost_since[contact] = math.nan
        start = lost & np.isnan(self._lost_since)
        self._lost_since[start] = t
        lost_for = np.where(lost, t - np.nan_to_num(self._lost_since, nan=t), 0.0)

        moving = contact & (speed > cfg.speed_warn)
        warn_now = bool(m > cfg.slip_warn or moving.any())
        warn = warn_now and not self._warned
        if warn:
            i = int(np.argmax(slip))
            _log.warning(
                "foot slip: %s displaced %.1f mm from its stance, %.0f mm/s",
                self.feet[i] if self.feet else i,
                1e3 * slip[i],
                1e3 * speed[i],
            )
        react_now = bool(m > cfg.slip_react or (lost_for > cfg.contact_loss_react_s).any())
        react = react_now and not self._reacted
        if react:
            _log.warning("stance lost (slip %.1f mm or contact): safe hold", 1e3 * m)

        # Settled feet that moved: re-latch.
        still = contact & (speed < cfg.settle_speed)
        self._still_since[~still] = math.nan
        begin = still & np.isnan(self._still_since)
        self._still_since[begin] = t
        settled = still & (t - np.nan_to_num(self._still_since, nan=t) >= cfg.settle_s)
        # A foot moved against the others (slip, common mode out) and settled: re-latch every
        # settled foot, so the common mode (odom corrections) is taken up at the same time.
        relatch = settled if bool((settled & (slip > cfg.relatch_dist)).any()) else ~settled & False
        # Episodes end when everything is back under the thresholds.
        self._warned = warn_now
        self._reacted = react_now

        ex = 0.0
        if math.isfinite(cfg.yield_speed):
            s_c = float(np.max(np.where(contact, speed, 0.0))) if n else 0.0
            ex = max(0.0, (s_c - cfg.yield_speed) / cfg.yield_ramp)
        if lost.any():
            ex = max(ex, 1.0)
        return StanceReport(
            slip=slip,
            speed=speed,
            contact=contact,
            warn=warn,
            react=react,
            relatch=relatch,
            yield_excess=ex,
        )
