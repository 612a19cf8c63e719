"""The image encoder: a frozen stem whose features are cached, and a trainable top per variant.

``cpu`` (trained here from scratch, once per dataset)::

    image (B, 3, 64, 64) ─stem (frozen)─▶ (B, C, 16, 16) ─top─▶ conv 3×3 ─▶ spatial softmax
         [0, 1]          4×4/4 conv, two 3×3 convs          (B, K, 16, 16)   K keypoints (2K)
                                                            + mean pool (K) ─▶ linear ─▶ (B, F)

The stem is pretrained with dense targets the demonstrations provide (the object mask of the
world the image depicts, the gripper mask and the colour at 16², see
:mod:`policy.diffusion.backbone`) and then frozen, as the paper's policy starts from a
pretrained ViT; only the top, the projectors and the diffusion head train per variant, on
cached stem features.

``paper`` (the appendix's ViT-B/16 at 224², for a GPU): the stem is the pixel normalisation
and the top a ViT whose class token is the frame embedding.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import nn

from policy.diffusion.config import ArchConfig

PRETRAIN_TARGETS = 5  # object mask, gripper mask, RGB at the feature resolution


def preprocess_images(images: np.ndarray, size: int) -> torch.Tensor:
    """(..., H, W, 3) uint8 -> (..., 3, size, size) float32 in [0, 1] (area resampling)."""
    images = np.asarray(images)
    if images.dtype != np.uint8 or images.ndim < 3 or images.shape[-1] != 3:
        raise ValueError(f"images must be (..., H, W, 3) uint8, got {images.shape} {images.dtype}")
    lead, (h, w) = images.shape[:-3], images.shape[-3:-1]
    flat = images.reshape(-1, h, w, 3)
    if (h, w) != (size, size):
        flat = np.stack([cv2.resize(f, (size, size), interpolation=cv2.INTER_AREA) for f in flat])
    t = torch.from_numpy(np.ascontiguousarray(flat)).permute(0, 3, 1, 2).float() / 255.0
    return t.reshape(*lead, 3, size, size)


class ConvStem(nn.Module):
    """(B, 3, S, S) in [0, 1] -> (B, C, S/4, S/4): a 4×4 stride-4 patch conv and two 3×3 convs."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, 32, 4, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 48, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(48, channels, 3, padding=1),
            nn.ReLU(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x - 0.5)


class PixelStem(nn.Module):
    """The ``paper`` stem: (B, 3, S, S) in [0, 1] -> ImageNet-normalised pixels."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


class SpatialSoftmax(nn.Module):
    """(B, K, S, S) -> (B, 2K) expected (x, y) in [-1, 1] of each channel's softmax."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, k, h, w = x.shape
        p = torch.softmax(x.reshape(b, k, h * w), dim=-1).reshape(b, k, h, w)
        ys = torch.linspace(-1, 1, h, device=x.device)
        xs = torch.linspace(-1, 1, w, device=x.device)
        return torch.cat([(p.sum(2) * xs).sum(-1), (p.sum(3) * ys).sum(-1)], dim=-1)


class ConvTop(nn.Module):
    """The trainable ``cpu`` top: (B, C, s, s) stem features -> (B, F)."""

    def __init__(self, in_channels: int, channels: int, out_dim: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, channels, 1)
        self.softmax = SpatialSoftmax()
        self.out = nn.Sequential(nn.Linear(3 * channels, out_dim), nn.LayerNorm(out_dim))

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        h = self.conv(f)
        pooled = torch.relu(h).mean(dim=(2, 3))
        return self.out(torch.cat([self.softmax(h), pooled], dim=-1))


class ViTTop(nn.Module):
    """The ``paper`` top: ViT-B/16 (pre-norm, GELU) over (B, 3, 224, 224) -> class token (B, F)."""

    def __init__(self, cfg: ArchConfig) -> None:
        super().__init__()
        d, p = cfg.vit_dim, cfg.vit_patch
        n = (cfg.image_size // p) ** 2
        self.patch = nn.Conv2d(3, d, p, stride=p)
        self.cls = nn.Parameter(torch.zeros(1, 1, d))
        self.pos = nn.Parameter(torch.randn(1, n + 1, d) * 0.02)
        layer = nn.TransformerEncoderLayer(
            d, cfg.vit_heads, 4 * d, activation="gelu", batch_first=True, norm_first=True
        )
        self.blocks = nn.TransformerEncoder(layer, cfg.vit_depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, cfg.frame_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        t = self.patch(x).flatten(2).transpose(1, 2)
        t = torch.cat([self.cls.expand(len(t), -1, -1), t], dim=1) + self.pos
        return self.out(self.norm(self.blocks(t))[:, 0])


def make_stem(cfg: ArchConfig) -> nn.Module:
    """The frozen part for ``cfg``."""
    return ConvStem(cfg.backbone_channels) if cfg.name == "cpu" else PixelStem()


def make_top(cfg: ArchConfig) -> nn.Module:
    """The trainable part for ``cfg``."""
    if cfg.name == "cpu":
        return ConvTop(cfg.backbone_channels, cfg.top_channels, cfg.frame_dim)
    return ViTTop(cfg)


def feature_shape(cfg: ArchConfig) -> tuple[int, int, int]:
    """(C, s, s) of the stem's output."""
    if cfg.name == "cpu":
        s = cfg.image_size // 4
        return (cfg.backbone_channels, s, s)
    return (3, cfg.image_size, cfg.image_size)


__all__ = [
    "PRETRAIN_TARGETS",
    "ConvStem",
    "ConvTop",
    "PixelStem",
    "SpatialSoftmax",
    "ViTTop",
    "feature_shape",
    "make_stem",
    "make_top",
    "preprocess_images",
]
