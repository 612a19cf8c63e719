"""ô(t+H) from a learned Flow2Future model: the image-space future-observation provider.

:class:`Flow2FutureProvider` takes the last ``n_frames`` (6) wrist images of the observation
window, predicts K keypoints of the moving object and their flow H steps ahead, and paints
the flow onto the newest image o(t). It reads only images, never the window's privileged
object poses, so learned policies can use it; the privileged planners keep
:class:`~legs_f2f.runtime.future_providers.ConstantVelocityProvider`.

    window.images (T, H, W, 3) ─▶ last 6 ─▶ predictor ─▶ keypoints, flow (K, 2) [px]
                                                     └▶ paint(o(t)) = ô(t+H).image
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from legs_f2f.runtime.obs_buffer import ObservationWindow
from legs_f2f.runtime.policy_interface import FutureObservation
from policy.flow2future.checkpoint import load_flow2future
from policy.flow2future.paint import STYLES, paint
from policy.flow2future.predictor import Flow2FuturePredictor


class Flow2FutureProviderError(ValueError):
    """A window the provider cannot predict from."""


class Flow2FutureProvider:
    """Paints a Flow2Future model's predicted flow onto o(t).

    Args:
        predictor: the model (see :func:`policy.flow2future.checkpoint.load_flow2future`).
        dt: interval between the frames the model was trained on [s] (0.1 s at 10 Hz); the
            predicted flow is for ``horizon · dt`` ahead.
        style: paint style, ``pink`` or ``green``.
        check_horizon: refuse a ``t_future`` that is not t_obs + H·dt (within half a frame).

    Attributes:
        n_frames: frames of history wanted (the model's T_pred).
    """

    def __init__(
        self,
        predictor: Flow2FuturePredictor,
        *,
        dt: float = 0.1,
        style: str = "pink",
        check_horizon: bool = True,
    ) -> None:
        if style not in STYLES:
            raise Flow2FutureProviderError(f"style must be one of {sorted(STYLES)}, got {style!r}")
        if not (isinstance(dt, float | int) and math.isfinite(dt) and dt > 0):
            raise Flow2FutureProviderError(f"dt must be > 0 [s], got {dt!r}")
        self.predictor = predictor
        self.n_frames = predictor.config.n_frames
        self.horizon = predictor.config.horizon
        self.dt = float(dt)
        self.style = style
        self.check_horizon = check_horizon

    @classmethod
    def from_checkpoint(cls, path: str | Path, **kwargs: object) -> Flow2FutureProvider:
        """Load a checkpoint directory (``model.safetensors`` + ``config.json``)."""
        return cls(load_flow2future(path), **kwargs)

    def __call__(self, window: ObservationWindow, t_future: float) -> FutureObservation:
        """Predict ô(t_future) from the window's images (the newest is o(t_obs))."""
        if window.images is None:
            raise Flow2FutureProviderError("the window has no images (run with rendering on)")
        if len(window) < self.n_frames:
            raise Flow2FutureProviderError(
                f"the window has {len(window)} frames; the model needs {self.n_frames}"
            )
        tau = float(t_future) - window.t
        if self.check_horizon and abs(tau - self.horizon * self.dt) > 0.5 * self.dt:
            raise Flow2FutureProviderError(
                f"the model predicts {self.horizon} × {self.dt} s ahead, asked for {tau:.3f} s"
            )
        frames = np.asarray(window.images[-self.n_frames :])
        pred = self.predictor.predict(frames)
        kp, flow, valid = pred.keypoints[0], pred.flow[0], pred.valid[0]
        image = paint(frames[-1], kp, flow, style=self.style, valid=valid)
        return FutureObservation(
            t=float(t_future),
            source="predicted",
            image=image,
            keypoints=kp,
            flow=flow,
            flow_valid=valid,
        )


__all__ = ["Flow2FutureProvider", "Flow2FutureProviderError"]
