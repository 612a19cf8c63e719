"""A few hundred steps on a tiny synthetic task drive the denoising loss down."""

from __future__ import annotations

import numpy as np
import torch

from policy.diffusion.config import ArchConfig, VariantConfig
from policy.diffusion.normalizer import Normalizer
from policy.diffusion.policy import DiffusionPolicy

TINY = ArchConfig(
    name="cpu",
    image_size=16,
    backbone_channels=8,
    top_channels=8,
    frame_dim=16,
    unet_channels=(16, 32),
    diffusion_step_dim=16,
    projection_dim=8,
)


def _task(rng: np.random.Generator, n: int) -> dict[str, torch.Tensor]:
    """Features with one bright cell; the chunk is a straight line towards that cell."""
    feats = np.zeros((n, 2, 8, 4, 4), np.float32)
    cell = rng.integers(0, 4, size=(n, 2))
    feats[np.arange(n), :, 0, cell[:, 0], cell[:, 1]] = 3.0
    goal = np.c_[(cell - 1.5) / 15, np.zeros(n)]  # ±0.1 m
    s = np.linspace(0, 1, 16)[None, :, None]
    act = np.zeros((n, 16, 10), np.float32)
    act[..., :3] = goal[:, None] * s
    act[..., 3:9] = [1, 0, 0, 0, 1, 0]
    act[..., 9] = 0.08
    return {
        "feats": torch.from_numpy(feats),
        "proprio": torch.zeros(n, 30),
        "actions": torch.from_numpy(act),
    }


def test_a_few_hundred_steps_learn():
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    data = _task(rng, 128)
    norm = Normalizer.fit(data["actions"].reshape(-1, 10).numpy(), data["proprio"].numpy())
    model = DiffusionPolicy(TINY, VariantConfig(name="umi"), norm)
    opt = torch.optim.AdamW(model.trainable(), lr=3e-3)
    g = torch.Generator().manual_seed(0)

    def held_out() -> float:
        with torch.no_grad():
            return float(model.loss(data, torch.Generator().manual_seed(99))["denoise"])

    before = held_out()
    for _ in range(200):
        ids = torch.from_numpy(rng.integers(0, 128, 32))
        loss = model.loss({k: v[ids] for k, v in data.items()}, g)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = held_out()
    assert before > 0.1
    assert after < 0.5 * before, (before, after)
    # the sampled chunks head towards the right cell
    pred = model.sample(data["feats"][:32], data["proprio"][:32], torch.Generator().manual_seed(1))
    err = (pred[:, -1, :2] - data["actions"][:32, -1, :2]).norm(dim=-1).mean()
    spread = data["actions"][:32, -1, :2].norm(dim=-1).mean()
    assert float(err) < 0.8 * float(spread), (float(err), float(spread))
