"""A test of learning: on a synthetic video of a translating blob, a few hundred steps bring
the flow's endpoint error well below zero flow's."""

from __future__ import annotations

import numpy as np
import torch

from policy.flow2future.config import Flow2FutureConfig
from policy.flow2future.metrics import FlowErrors
from policy.flow2future.model import Flow2Future

CFG = Flow2FutureConfig(
    image_size=32,
    num_keypoints=1,
    patch_size=8,
    dim=32,
    depth=1,
    heads=2,
    mlp_dim=64,
    stem_channels=8,
    decoder_channels=16,
    head_hidden=32,
    mask_ratio=0.1,
)


def blob_batch(rng: np.random.Generator, b: int, cfg: Flow2FutureConfig = CFG) -> dict:
    """Windows of a bright 6 × 6 square moving at a constant velocity (up to 1.5 px/frame
    per axis) over a noisy background; label = its centre at the last frame and its
    displacement H frames later."""
    s, t, h = cfg.image_size, cfg.n_frames, cfg.horizon
    v = rng.uniform(-1.5, 1.5, (b, 2))
    p_end = rng.uniform(8, s - 9, (b, 2))  # centre at the current frame
    frames = rng.integers(0, 40, (b, t, 3, s, s)).astype(np.uint8)
    yy, xx = np.mgrid[0:s, 0:s]
    for i in range(b):
        for j in range(t):
            cx, cy = p_end[i] - v[i] * (t - 1 - j)
            m = (np.abs(xx - cx) <= 3) & (np.abs(yy - cy) <= 3)
            frames[i, j, :, m] = 220
    return {
        "frames": torch.from_numpy(frames),
        "keypoints": torch.tensor(p_end[:, None], dtype=torch.float32),
        "flow": torch.tensor(h * v[:, None], dtype=torch.float32),
        "valid": torch.ones(b, 1, dtype=torch.bool),
        "tracked": torch.ones(b, 1, dtype=torch.bool),
    }


def test_a_few_hundred_steps_learn_the_flow():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = Flow2Future(CFG, flow_scale=3.0)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    rng = np.random.default_rng(0)
    gen = torch.Generator().manual_seed(0)
    for _ in range(150):
        loss, _ = model.loss(blob_batch(rng, 16), gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    test = blob_batch(np.random.default_rng(99), 128)
    raw = model.predict(test["frames"])
    errs = FlowErrors()
    errs.add(
        pred_kp=raw.keypoints.numpy(),
        pred_flow=raw.flow.numpy(),
        pred_valid=raw.valid_prob.numpy() > 0.5,
        gt_kp=test["keypoints"].numpy(),
        gt_flow=test["flow"].numpy(),
        gt_valid=test["valid"].numpy(),
        gt_tracked=test["tracked"].numpy(),
        cv_flow=np.zeros_like(test["flow"].numpy()),
    )
    res = errs.summary()
    zero, learned = res["epe_px"]["zero_flow"], res["epe_px"]["learned"]
    assert zero > 3.0  # the blob really moves: mean |H·v| ≈ 4.6 px
    print(res)
    assert learned < 0.5 * zero, res
    assert res["start_err_px"] < 2.0, res  # the heatmap finds the blob
