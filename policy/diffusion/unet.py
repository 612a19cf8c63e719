"""The 1D temporal U-Net with FiLM conditioning (Diffusion Policy's ``ConditionalUnet1D``).

    x_k (B, N, Da), k (B,), cond (B, Dc)  ->  ε̂ (B, N, Da)

    N=16 ─[Res, Res]─▶ c0 ─down─▶ N=8 ─[Res, Res]─▶ c1 ─down─▶ N=4 ─[Res, Res]─▶ c2
                                                                        │ mid ×2
    N=16 ◀─[Res, Res]─ c0 ◀──up── N=8 ◀─[Res, Res]─ c1 ◀──up──── (skip concat)

Every residual block is conv–GroupNorm–Mish twice; the condition (diffusion-step embedding
concatenated with the observation embedding) gives a per-channel scale and bias (FiLM) after
the first conv.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class SinusoidalEmbedding(nn.Module):
    """(B,) integer steps -> (B, dim) sin/cos features."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        f = torch.exp(-math.log(10000.0) * torch.arange(half, device=k.device) / max(half - 1, 1))
        a = k.float()[:, None] * f[None]
        return torch.cat([a.sin(), a.cos()], dim=-1)


def _conv(ci: int, co: int, k: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv1d(ci, co, k, padding=k // 2), nn.GroupNorm(8, co), nn.Mish())


class FiLMResBlock(nn.Module):
    """(B, ci, N), (B, Dc) -> (B, co, N)."""

    def __init__(self, ci: int, co: int, cond_dim: int, k: int) -> None:
        super().__init__()
        self.c1, self.c2 = _conv(ci, co, k), _conv(co, co, k)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * co))
        self.skip = nn.Conv1d(ci, co, 1) if ci != co else nn.Identity()

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        h = self.c1(x)
        scale, bias = self.film(c)[..., None].chunk(2, dim=1)
        return self.c2(h * scale + bias) + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """ε-prediction network over an action chunk.

    Args:
        action_dim: Da.
        cond_dim: Dc of the observation embedding.
        channels: per level (e.g. (64, 128, 256)).
        kernel_size: temporal conv size.
        step_dim: diffusion-step embedding size.
    """

    def __init__(
        self,
        action_dim: int,
        cond_dim: int,
        channels: tuple[int, ...],
        kernel_size: int = 5,
        step_dim: int = 64,
    ) -> None:
        super().__init__()
        self.step_emb = nn.Sequential(
            SinusoidalEmbedding(step_dim),
            nn.Linear(step_dim, 4 * step_dim),
            nn.Mish(),
            nn.Linear(4 * step_dim, step_dim),
        )
        dc = cond_dim + step_dim
        k = kernel_size
        ins = (action_dim,) + tuple(channels[:-1])
        self.down = nn.ModuleList()
        for i, (ci, co) in enumerate(zip(ins, channels, strict=True)):
            last = i == len(channels) - 1
            self.down.append(
                nn.ModuleList(
                    [
                        FiLMResBlock(ci, co, dc, k),
                        FiLMResBlock(co, co, dc, k),
                        nn.Identity() if last else nn.Conv1d(co, co, 3, stride=2, padding=1),
                    ]
                )
            )
        cm = channels[-1]
        self.mid = nn.ModuleList([FiLMResBlock(cm, cm, dc, k), FiLMResBlock(cm, cm, dc, k)])
        self.up = nn.ModuleList()
        rev = list(reversed(channels))
        for co, ci in zip(rev[1:], rev[:-1], strict=True):
            self.up.append(
                nn.ModuleList(
                    [
                        FiLMResBlock(2 * ci, co, dc, k),
                        FiLMResBlock(co, co, dc, k),
                        nn.ConvTranspose1d(co, co, 4, stride=2, padding=1),
                    ]
                )
            )
        self.final = nn.Sequential(
            _conv(channels[0], channels[0], k), nn.Conv1d(channels[0], action_dim, 1)
        )

    def forward(self, x: torch.Tensor, k: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """(B, N, Da), (B,), (B, Dc) -> (B, N, Da)."""
        c = torch.cat([self.step_emb(k), cond], dim=-1)
        h = x.transpose(1, 2)
        skips = []
        for r1, r2, down in self.down:
            h = r2(r1(h, c), c)
            skips.append(h)
            h = down(h)
        for r in self.mid:
            h = r(h, c)
        for r1, r2, up in self.up:  # the finest level's skip is unused, as in Diffusion Policy
            h = up(r2(r1(torch.cat([h, skips.pop()], dim=1), c), c))
        return self.final(h).transpose(1, 2)


__all__ = ["ConditionalUnet1D", "FiLMResBlock", "SinusoidalEmbedding"]
