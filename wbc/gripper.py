"""Gripper width tracking with a force limit: a grasped object is squeezed, not crushed.

The two finger joints (prismatic, width = their sum) are kept out of the whole-body QP and
commanded here by the motor's own PD (Unitree SDK2 semantics, see :mod:`wbc.protocol`)::

    f_i = kp (q_des_i - q_i) + kd (0 - dq_i)          [N], per finger

The damping term is bounded first (``dq_des`` is moved toward ``dq`` so that
``|kd (dq_des - dq)| <= effort limit``), then the position target handed to the motor is moved
toward the measured finger position so that the stiffness term never asks for more than
``force_limit`` nor, added to the damping term, more than the effort limit::

    damp_i  = clip(-kd dq_i, -lim_i, lim_i),           dq_des_i = dq_i + damp_i / kd
    f_s,i   = clip(kp (q_target_i - q_i), max(-force_limit, -lim_i - damp_i),
                   min(force_limit, lim_i - damp_i))
    q_des_i = q_i + f_s,i / kp

so a finger blocked by an object presses on it with at most ``force_limit`` (the damping term
vanishes once it is still), whatever the commanded width, and ``|f_i| <= lim_i`` at the state
read whatever the finger velocity. Free fingers track the width with the PD's natural
dynamics. Non-finite readings command no force (zero gains).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, kw_only=True)
class GripperConfig:
    """Finger PD and force limit.

    Attributes:
        kp: finger stiffness [N/m], > 0.
        kd: finger damping [N·s/m], >= 0.
        force_limit: most squeezing force per finger from the stiffness term [N], > 0.
    """

    kp: float = 800.0  # [N/m]
    kd: float = 8.0  # [N·s/m]
    force_limit: float = 15.0  # [N]

    def __post_init__(self) -> None:
        for name, lo, strict in (("kp", 0.0, True), ("kd", 0.0, False), ("force_limit", 0.0, True)):
            v = getattr(self, name)
            if (
                not isinstance(v, int | float)
                or not math.isfinite(v)
                or v < lo
                or (strict and v == lo)
            ):
                raise ValueError(
                    f"GripperConfig.{name} must be finite and {'>' if strict else '>='} {lo}"
                )


class GripperController:
    """Per-finger PD command for a width target with a force limit.

    Args:
        config: gains and force limit.
        limits: (2, 2) finger joint position limits [[lo, hi], [lo, hi]] [m].
        effort_limits: (2,) finger actuator limits [N]; the force limit is capped by them, and
            the whole finger force (stiffness + damping) stays within them.
    """

    def __init__(
        self, config: GripperConfig, limits: np.ndarray, effort_limits: np.ndarray
    ) -> None:
        self.config = config
        self._lo = np.asarray(limits, dtype=float)[:, 0].copy()
        self._hi = np.asarray(limits, dtype=float)[:, 1].copy()
        self._lim = [float(v) for v in np.asarray(effort_limits, dtype=float)]
        self._fmax = float(min(config.force_limit, min(self._lim)))
        self._zero = np.zeros(2)

    @property
    def force_limit(self) -> float:
        """Effective squeezing force limit per finger [N]."""
        return self._fmax

    def finger_targets(self, width: float) -> np.ndarray:
        """(2,) finger positions [m] for a gripper ``width`` [m] (split evenly, within limits)."""
        w = float(width) if math.isfinite(width) else 0.0
        return np.clip(np.full(2, 0.5 * w), self._lo, self._hi)

    def command(
        self, width: float, q: np.ndarray, dq: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Motor command for the two fingers.

        Args:
            width: target width [m].
            q: (2,) measured finger positions [m].
            dq: (2,) measured finger velocities [m/s].

        Returns:
            ``(q_des, dq_des, kp, kd, tau_ff)``, each (2,).
        """
        half = 0.5 * float(width) if math.isfinite(width) else 0.0
        kp, kd = self.config.kp, self.config.kd
        fmax = self._fmax
        lo, hi, lim = self._lo, self._hi, self._lim
        q_des, dq_des = [0.0, 0.0], [0.0, 0.0]
        kps, kds = [kp, kp], [kd, kd]
        for i in range(2):  # two fingers, scalar math (a few us cheaper than numpy here)
            qi, dqi = float(q[i]), float(dq[i])
            if not (math.isfinite(qi) and math.isfinite(dqi)):
                kps[i] = kds[i] = 0.0
                continue
            li = lim[i]
            damp = min(max(-kd * dqi, -li), li)
            dq_des[i] = dqi + damp / kd if kd > 0.0 else 0.0
            target = min(max(half, lo[i]), hi[i])
            f = kp * (target - qi)
            f = min(max(f, max(-fmax, -li - damp)), min(fmax, li - damp))
            q_des[i] = qi + f / kp
        return np.array(q_des), np.array(dq_des), np.array(kps), np.array(kds), self._zero.copy()
