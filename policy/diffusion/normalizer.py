"""The normaliser of actions and proprioception, saved inside every checkpoint.

An action or proprio step is 10-D ``[p (3) [m], rot6d (6), width (1) [m]]``. Each dimension is
mapped affinely, ``x_n = (x − offset) · scale``:

    position   min-max over the training data to [-1, 1], the half-range at least
               ``min_half_range`` (a dimension that barely varies must not blow its noise up)
    rot6d      left as is (already in [-1, 1]), or (``rot_half_range``) min-max with the
               half-range at least that floor
    gripper    a fixed range [0, ``GRIPPER_MAX``] m to [-1, 1]

Min-max on rot6d dimensions that barely vary multiplied their noise by several hundred, so
rotation is not rescaled by its own range alone. Left as is, though, a rot6d error of 0.05
(3°) costs the loss what 1 mm of position does, and a closed loop that anchors each chunk on
the previous one's pose (``vlash``, ``f2f``) adds those errors up: demonstrations that hold
the orientation within 0.5° ended as learned runs rolled 15–20°. ``rot_half_range`` 0.1
(about 6°) scales rotation by at most 10, as the position floor bounds position's gain.

Actions are normalised per dimension (one (10,) map for every step of a chunk) or per step
(an (N, 10) map, fitted on (M, N, 10) chunks, position half-range at least
``MIN_HALF_RANGE_STEP``): a chunk's first steps move a few centimetres and its last ones tens,
so one map for all steps leaves the near actions, the ones a closed loop executes before it
replans, with a small share of the loss; per step, a centimetre at step 0 weighs as much as
the whole spread at step N-1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

GRIPPER_MAX = 0.09  # [m] fixed gripper range (the Saber gripper opens 0.08 m)
MIN_HALF_RANGE = 0.01  # [m]
MIN_HALF_RANGE_STEP = 0.02  # [m] per-step maps: a centimetre at step 0 is half the range


class NormalizerError(ValueError):
    """Data or arrays the normaliser cannot be built from."""


def _layout(n_steps: int) -> np.ndarray:
    """(10·n,) kind per dim: 0 position, 1 rot6d, 2 gripper."""
    return np.tile(np.array([0] * 3 + [1] * 6 + [2]), n_steps)


@dataclass(frozen=True, kw_only=True)
class Normalizer:
    """Affine per-dimension normaliser of the 10-D action and proprio vectors.

    Attributes:
        action_offset, action_scale: (10,) for every action of a chunk, or (10·N,) (N
            steps, row-major) for a per-step map.
        proprio_offset, proprio_scale: (10·T_obs,) for the proprio vector.
    """

    action_offset: np.ndarray
    action_scale: np.ndarray
    proprio_offset: np.ndarray
    proprio_scale: np.ndarray

    def __post_init__(self) -> None:
        for n in ("action_offset", "action_scale", "proprio_offset", "proprio_scale"):
            a = np.asarray(getattr(self, n), dtype=np.float64).reshape(-1)
            if not np.all(np.isfinite(a)):
                raise NormalizerError(f"{n} has non-finite values")
            object.__setattr__(self, n, a)
        if (
            self.action_offset.shape != self.action_scale.shape
            or self.action_offset.size % 10
            or self.action_offset.size == 0
        ):
            raise NormalizerError("action offset and scale must be (10,) or (10·N,) of equal size")
        if self.proprio_offset.shape != self.proprio_scale.shape or self.proprio_offset.size % 10:
            raise NormalizerError("proprio offset and scale must be (10·T,) of equal size")
        if np.any(self.action_scale <= 0) or np.any(self.proprio_scale <= 0):
            raise NormalizerError("scales must be > 0")

    @property
    def per_step(self) -> int:
        """N of a per-step action map, 0 for a per-dimension one."""
        return 0 if self.action_offset.size == 10 else self.action_offset.size // 10

    @classmethod
    def fit(
        cls, actions: np.ndarray, proprio: np.ndarray, *, rot_half_range: float | None = None
    ) -> Normalizer:
        """From training data: actions (M, 10) (per dimension) or (M, N, 10) (per step),
        proprio (M, 10·T); ``rot_half_range`` the floor of the rot6d half-range (None: rot6d
        as is)."""
        if rot_half_range is not None and not 0.0 < rot_half_range <= 1.0:
            raise NormalizerError(f"rot_half_range must be in (0, 1], got {rot_half_range}")
        actions, proprio = np.asarray(actions, float), np.asarray(proprio, float)
        if actions.ndim not in (2, 3) or actions.shape[-1] != 10 or proprio.ndim != 2:
            raise NormalizerError(
                f"fit wants actions (M, 10) or (M, N, 10) and proprio (M, 10·T), got "
                f"{actions.shape}, {proprio.shape}"
            )
        if proprio.shape[1] % 10 or len(actions) == 0 or len(proprio) == 0:
            raise NormalizerError(f"proprio must be (M, 10·T) with M > 0, got {proprio.shape}")

        def one(x: np.ndarray, min_half: float = MIN_HALF_RANGE) -> tuple[np.ndarray, np.ndarray]:
            kind = _layout(x.shape[1] // 10)
            lo, hi = x.min(axis=0), x.max(axis=0)
            mid, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, min_half)
            off = np.where(kind == 0, mid, np.where(kind == 2, GRIPPER_MAX / 2, 0.0))
            sc = np.where(kind == 0, 1.0 / half, np.where(kind == 2, 2.0 / GRIPPER_MAX, 1.0))
            if rot_half_range is not None:
                rot = kind == 1
                off[rot] = mid[rot]
                sc[rot] = 1.0 / np.maximum((hi - lo)[rot] / 2, rot_half_range)
            return off, sc

        if actions.ndim == 3:
            ao, asc = one(actions.reshape(len(actions), -1), MIN_HALF_RANGE_STEP)
        else:
            ao, asc = one(actions)
        po, psc = one(proprio)
        return cls(action_offset=ao, action_scale=asc, proprio_offset=po, proprio_scale=psc)

    def _t(self, a: np.ndarray, like: torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(a, dtype=like.dtype, device=like.device)

    def _maps(self, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = self.per_step
        if not n:
            return self._t(self.action_offset, a), self._t(self.action_scale, a)
        if a.ndim < 2 or a.shape[-2] != n:
            raise NormalizerError(
                f"a per-step map wants (..., {n}, 10) chunks, got {tuple(a.shape)}"
            )
        return (
            self._t(self.action_offset.reshape(n, 10), a),
            self._t(self.action_scale.reshape(n, 10), a),
        )

    def normalize_action(self, a: torch.Tensor) -> torch.Tensor:
        """(..., 10) (per-step map: (..., N, 10)) -> normalised."""
        off, sc = self._maps(a)
        return (a - off) * sc

    def unnormalize_action(self, a: torch.Tensor) -> torch.Tensor:
        """Normalised (..., 10) (per-step map: (..., N, 10)) -> physical units."""
        off, sc = self._maps(a)
        return a / sc + off

    def normalize_proprio(self, p: torch.Tensor) -> torch.Tensor:
        """(..., 10·T) -> normalised."""
        return (p - self._t(self.proprio_offset, p)) * self._t(self.proprio_scale, p)

    def to_dict(self) -> dict[str, list[float]]:
        return {k: getattr(self, k).tolist() for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, d: dict) -> Normalizer:
        try:
            return cls(**{k: np.asarray(d[k], float) for k in cls.__dataclass_fields__})
        except KeyError as e:
            raise NormalizerError(f"normaliser is missing {e.args[0]!r}") from None


__all__ = ["GRIPPER_MAX", "Normalizer", "NormalizerError"]
