"""Open-loop check of a trained policy: sampled chunks against the demonstrated ones.

On held-out samples (the model sees the demonstration's observation, nothing is executed)::

    first_action_err_cm   |p̂_0 − p_0|, the chunk's first position against the demonstration's
                          (p_0 is ~0: the anchor itself, up to the demonstrator's own motion)
    chunk_err_cm          mean over the chunk of |p̂_k − p_k|
    step_cm, demo_step_cm mean |p̂_{k+1} − p̂_k| of the samples and of the demonstrations
    jerk_cm, demo_jerk_cm mean |p̂_{k+1} − 2 p̂_k + p̂_{k−1}| (jitter; smooth chunks are ~0)
    gripper_err_mm        mean |ŵ_k − w_k| of the commanded width
"""

from __future__ import annotations

import numpy as np
import torch

from policy.diffusion.dataset import SampleSet
from policy.diffusion.policy import DiffusionPolicy


@torch.no_grad()
def open_loop_metrics(
    model: DiffusionPolicy, ss: SampleSet, ids: np.ndarray, *, seed: int = 0, batch: int = 128
) -> dict[str, float]:
    """The metrics above over samples ``ids`` (one sampled chunk each)."""
    g = torch.Generator().manual_seed(seed)
    pred, demo = [], []
    for a in range(0, len(ids), batch):
        b = ss.batch(ids[a : a + batch])
        pred.append(model.sample(b["feats"], b["proprio"], g))
        demo.append(b["actions"])
    p, d = torch.cat(pred).numpy(), torch.cat(demo).numpy()

    def step(x: np.ndarray) -> float:
        return float(np.linalg.norm(np.diff(x[..., :3], axis=1), axis=-1).mean() * 100)

    def jerk(x: np.ndarray) -> float:
        return float(np.linalg.norm(np.diff(x[..., :3], 2, axis=1), axis=-1).mean() * 100)

    return {
        "samples": len(ids),
        "first_action_err_cm": float(
            np.linalg.norm(p[:, 0, :3] - d[:, 0, :3], axis=-1).mean() * 100
        ),
        "chunk_err_cm": float(np.linalg.norm(p[..., :3] - d[..., :3], axis=-1).mean() * 100),
        "step_cm": step(p),
        "demo_step_cm": step(d),
        "jerk_cm": jerk(p),
        "demo_jerk_cm": jerk(d),
        "gripper_err_mm": float(np.abs(p[..., 9] - d[..., 9]).mean() * 1000),
    }


__all__ = ["open_loop_metrics"]
