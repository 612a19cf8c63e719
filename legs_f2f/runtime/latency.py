"""Latency model of asynchronous execution: Δ = Δo (camera) + Δi (inference) + Δc (controller).

A chunk predicted from an observation captured at ``t`` reaches the robot ``Δ`` later, so with
an action interval ``δt`` its first action that can still be executed is action ``H``::

    capture      delivered      chunk ready     takes effect
       t ──Δo──▶ t+Δo ──Δi──▶ t+Δo+Δi ──Δc──▶ t+Δ  ≤  t + H·δt,   H = ceil(Δ / δt)
       │ a_0   a_1   a_2   a_3 │ a_4 ...       (paper: 0.125 + 0.2 + 0.05 s, δt = 0.1 s, H = 4)
         └─ stale: time passed ┘

Each of the three delays is fixed or drawn per use from a distribution with jitter
(:class:`Delay`); the mode logic uses the nominal (mean) ``H`` while the simulation uses the
drawn delays, so jitter can make an action the runtime planned on stale, and the action queue
then drops it.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

DISTRIBUTIONS = ("uniform", "normal")
"""Jitter distributions: ``uniform`` on [mean − jitter, mean + jitter]; ``normal`` with
standard deviation ``jitter``. Draws are clipped at 0 s."""

_EPS = 1e-9  # slack on ceil(Δ/δt) so that 0.4 / 0.1 = 4.000000000000001 gives 4, not 5


class LatencyError(ValueError):
    """A latency value, string or horizon that does not make sense."""


def _seconds(v: object, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        raise LatencyError(f"{name} must be a number of seconds, got {v!r}")
    f = float(v)
    if not math.isfinite(f) or f < 0.0:
        raise LatencyError(f"{name} must be finite and >= 0 s, got {v!r}")
    return f


@dataclass(frozen=True, kw_only=True)
class Delay:
    """One delay [s]: fixed (``jitter = 0``) or drawn per use.

    Attributes:
        mean: nominal delay [s], >= 0.
        jitter: half-width (uniform) or standard deviation (normal) [s], >= 0.
        distribution: one of :data:`DISTRIBUTIONS`.
    """

    mean: float
    jitter: float = 0.0
    distribution: str = "uniform"

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean", _seconds(self.mean, "Delay.mean"))
        object.__setattr__(self, "jitter", _seconds(self.jitter, "Delay.jitter"))
        if self.distribution not in DISTRIBUTIONS:
            raise LatencyError(
                f"unknown jitter distribution {self.distribution!r}; "
                f"valid: {', '.join(DISTRIBUTIONS)}"
            )

    @property
    def fixed(self) -> bool:
        """True when every draw is ``mean``."""
        return self.jitter == 0.0

    def sample(self, rng: np.random.Generator) -> float:
        """Draw one delay [s] (>= 0). A fixed delay consumes no random numbers."""
        if self.fixed:
            return self.mean
        if self.distribution == "uniform":
            x = self.mean + rng.uniform(-self.jitter, self.jitter)
        else:
            x = self.mean + self.jitter * rng.standard_normal()
        return max(0.0, float(x))

    def scaled(self, k: float) -> Delay:
        """This delay with mean and jitter multiplied by ``k`` >= 0."""
        return Delay(mean=self.mean * k, jitter=self.jitter * k, distribution=self.distribution)

    def __str__(self) -> str:
        if self.fixed:
            return f"{self.mean:g}"
        sep = "+-" if self.distribution == "uniform" else "~"
        return f"{self.mean:g}{sep}{self.jitter:g}"


@dataclass(frozen=True, kw_only=True)
class LatencySample:
    """One draw of the three delays [s]."""

    obs: float
    inference: float
    controller: float

    @property
    def total(self) -> float:
        """Δ = Δo + Δi + Δc [s]."""
        return self.obs + self.inference + self.controller


def horizon_steps(total_s: float, dt: float) -> int:
    """H = ceil(Δ / δt): how many actions of a chunk are stale when it takes effect.

    Args:
        total_s: total latency Δ [s], >= 0.
        dt: action interval δt [s], > 0.

    Returns:
        H >= 0 (0 only for Δ = 0). A slack of 1e-9 absorbs float error, so
        ``horizon_steps(0.4, 0.1) == 4``.
    """
    total_s = _seconds(total_s, "total latency")
    dt = _seconds(dt, "action interval dt")
    if dt == 0.0:
        raise LatencyError("action interval dt must be > 0 s")
    return max(0, math.ceil(total_s / dt - _EPS))


def _delay(v: Delay | float, name: str) -> Delay:
    if isinstance(v, Delay):
        return v
    return Delay(mean=_seconds(v, f"LatencyModel.{name}"))


@dataclass(frozen=True, kw_only=True)
class LatencyModel:
    """Observation, inference and controller delays.

    Attributes:
        obs: Δo, capture to delivery of a camera frame (and the robot state taken with it).
        inference: Δi, delivery of the observation to the chunk being ready.
        controller: Δc, controller receiving a chunk to it taking effect.
        Each is a :class:`Delay` or a number of seconds (a fixed delay).
    """

    obs: Delay | float
    inference: Delay | float
    controller: Delay | float

    def __post_init__(self) -> None:
        object.__setattr__(self, "obs", _delay(self.obs, "obs"))
        object.__setattr__(self, "inference", _delay(self.inference, "inference"))
        object.__setattr__(self, "controller", _delay(self.controller, "controller"))

    @property
    def total(self) -> float:
        """Nominal Δ = Δo + Δi + Δc [s] (the means)."""
        return self.obs.mean + self.inference.mean + self.controller.mean

    @property
    def fixed(self) -> bool:
        """True when no delay has jitter."""
        return self.obs.fixed and self.inference.fixed and self.controller.fixed

    def horizon(self, dt: float) -> int:
        """Nominal H = ceil(Δ / δt) for action interval ``dt`` [s]."""
        return horizon_steps(self.total, dt)

    def sample(self, rng: np.random.Generator) -> LatencySample:
        """Draw the three delays (in the order obs, inference, controller)."""
        return LatencySample(
            obs=self.obs.sample(rng),
            inference=self.inference.sample(rng),
            controller=self.controller.sample(rng),
        )

    def scaled_to_total(self, total_s: float) -> LatencyModel:
        """The same split of Δ between camera, inference and controller, scaled to ``total_s``.

        Used by latency sweeps: ``paper.scaled_to_total(0.8)`` keeps the 1/3 : 8/15 : 2/15 split
        of 0.125 + 0.2 + 0.05 s. Jitter scales with the means.

        Raises:
            LatencyError: if ``total_s`` < 0, or this model is all zero and ``total_s`` > 0.
        """
        total_s = _seconds(total_s, "total latency")
        if self.total == 0.0:
            if total_s == 0.0:
                return self
            raise LatencyError("cannot scale an all-zero latency model to a positive total")
        k = total_s / self.total
        return LatencyModel(
            obs=self.obs.scaled(k),
            inference=self.inference.scaled(k),
            controller=self.controller.scaled(k),
        )

    def as_dict(self) -> dict[str, float]:
        """``{"obs": Δo, "inference": Δi, "controller": Δc}`` (means) [s], as results.json has."""
        return {
            "obs": self.obs.mean,
            "inference": self.inference.mean,
            "controller": self.controller.mean,
        }

    def __str__(self) -> str:
        return f"{self.obs},{self.inference},{self.controller}"


PAPER_LATENCY = LatencyModel(obs=0.125, inference=0.2, controller=0.05)
"""The paper's figures: Δo ≈ 125 ms, Δi ≈ 200 ms, Δc < 50 ms (H = 4 at δt = 0.1 s)."""

_NUM = r"(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_ITEM = re.compile(rf"^\s*({_NUM})\s*(?:(\+-|±|~)\s*({_NUM}))?\s*$")


def parse_delay(text: str, name: str = "delay") -> Delay:
    """Parse ``"0.2"`` (fixed), ``"0.2+-0.03"`` / ``"0.2±0.03"`` (uniform) or ``"0.2~0.03"``
    (normal, standard deviation) seconds.

    Raises:
        LatencyError: naming the bad text.
    """
    m = _ITEM.match(text)
    if m is None:
        raise LatencyError(
            f"bad {name} {text!r}: expected seconds such as 0.2, 0.2+-0.03 (uniform jitter) "
            "or 0.2~0.03 (normal jitter)"
        )
    mean, sep, jit = m.groups()
    if sep is None:
        return Delay(mean=float(mean))
    dist = "normal" if sep == "~" else "uniform"
    return Delay(mean=float(mean), jitter=float(jit), distribution=dist)


def parse_latency(text: str) -> LatencyModel:
    """Parse ``"OBS,INFERENCE,CONTROLLER"`` seconds, e.g. ``"0.125,0.2+-0.05,0.05"``.

    Raises:
        LatencyError: if the text is not three delays (see :func:`parse_delay`).
    """
    if not isinstance(text, str):
        raise LatencyError(f"latency must be a string, got {type(text).__name__}")
    parts = text.split(",")
    if len(parts) != 3:
        raise LatencyError(
            f"bad latency {text!r}: expected three comma-separated delays in seconds, "
            "OBS,INFERENCE,CONTROLLER (e.g. 0.125,0.2,0.05)"
        )
    names = ("obs", "inference", "controller")
    d = [parse_delay(p, f"{n} latency") for p, n in zip(parts, names, strict=True)]
    return LatencyModel(obs=d[0], inference=d[1], controller=d[2])
