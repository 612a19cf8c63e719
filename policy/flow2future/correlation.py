"""Local correlation volume between two feature maps (the decoder's motion cue)."""

from __future__ import annotations

import functools

import torch


@functools.lru_cache(maxsize=8)
def _window_index(h: int, w: int, radius: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(hw, n²) flat index of each pixel's displaced neighbours and whether it is inside."""
    n = 2 * radius + 1
    ys, xs = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    d = torch.arange(-radius, radius + 1)
    ty = ys.reshape(-1, 1, 1) + d.view(1, -1, 1)  # dy slowest
    tx = xs.reshape(-1, 1, 1) + d.view(1, 1, -1)
    inside = ((ty >= 0) & (ty < h) & (tx >= 0) & (tx < w)).reshape(h * w, n * n)
    idx = (ty.clamp(0, h - 1) * w + tx.clamp(0, w - 1)).reshape(h * w, n * n)
    return idx, inside


def local_correlation(f0: torch.Tensor, f1: torch.Tensor, radius: int) -> torch.Tensor:
    """Dot products of each feature of ``f0`` with the features of ``f1`` around it.

    ``out[b, i, y, x] = <f0[b, :, y, x], f1[b, :, y + dy, x + dx]> / sqrt(C)`` for the i-th
    displacement (dy, dx) in row-major order over ``[-r, r]²`` (dy slowest), 0 where
    (y + dy, x + dx) is outside the map. Computed as one batched matrix product of all pixel
    pairs and a gather of the local window: on a CPU that is several times faster, forward
    and backward, than shifting and multiplying (2r+1)² times.

    Args:
        f0: (B, C, h, w) features of the current frame.
        f1: (B, C, h, w) features of a past frame.
        radius: r >= 0.

    Returns:
        (B, (2r+1)², h, w) correlation.
    """
    if f0.shape != f1.shape or f0.ndim != 4:
        raise ValueError(f"need two (B, C, h, w) maps of one shape, got {f0.shape}, {f1.shape}")
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    b, c, h, w = f0.shape
    idx, inside = _window_index(h, w, radius)
    idx, inside = idx.to(f0.device), inside.to(f0.device)
    full = torch.bmm(f0.flatten(2).transpose(1, 2), f1.flatten(2))  # (B, hw, hw)
    win = torch.gather(full, 2, idx[None].expand(b, -1, -1)) * inside  # (B, hw, n²)
    return win.transpose(1, 2).reshape(b, -1, h, w) / c**0.5


__all__ = ["local_correlation"]
