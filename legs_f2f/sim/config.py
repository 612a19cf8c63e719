"""Simulation rates and rendering settings."""

from __future__ import annotations

from dataclasses import dataclass


class SimConfigError(ValueError):
    """Inconsistent simulation settings."""


def _multiple(dt: float, base: float) -> int:
    n = round(dt / base)
    if n < 1 or abs(n * base - dt) > 1e-9 * max(1.0, dt):
        raise SimConfigError(f"{dt} s is not a whole multiple of the physics step {base} s")
    return n


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    """Rates of the simulation (checked to be whole multiples of the physics step).

    Attributes:
        physics_dt: MuJoCo step [s] (1 kHz by default).
        control_dt: controller tick [s] (500 Hz by default).
        camera_dt: camera frame period [s] (10 Hz, the policy's rate).
        image_size: (height, width) of the wrist and scene cameras [px].
        fast_visuals: no shadows, no multisampling, no reflections (1.5–4 ms a frame on the
            software renderer instead of 77–103 ms).
    """

    physics_dt: float = 0.001
    control_dt: float = 0.002
    camera_dt: float = 0.1
    image_size: tuple[int, int] = (224, 224)
    fast_visuals: bool = True

    def __post_init__(self) -> None:
        if not self.physics_dt > 0.0:
            raise SimConfigError(f"physics_dt must be > 0, got {self.physics_dt}")
        _multiple(self.control_dt, self.physics_dt)
        _multiple(self.camera_dt, self.physics_dt)
        h, w = self.image_size
        if not (16 <= h <= 2048 and 16 <= w <= 2048):
            raise SimConfigError(f"image_size must be within 16..2048 px, got {self.image_size}")

    @property
    def steps_per_control(self) -> int:
        return _multiple(self.control_dt, self.physics_dt)

    @property
    def steps_per_frame(self) -> int:
        return _multiple(self.camera_dt, self.physics_dt)
