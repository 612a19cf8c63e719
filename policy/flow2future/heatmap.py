"""The keypoint heatmap: its training target, and keypoints from it by weighted K-means.

Coordinates are pixels of the model input, (x, y) with pixel centres at integers (OpenCV's
convention, as the flow labels). Heatmap cell (u, v) of a stride-s heatmap covers input pixels
[s·u, s·u + s) and its centre is at s·u + (s − 1) / 2.
"""

from __future__ import annotations

import torch


def cell_centres(size: int, stride: int, device: torch.device | None = None) -> torch.Tensor:
    """(size², 2) input-pixel (x, y) of the cell centres of a size × size heatmap, row-major."""
    c = torch.arange(size, dtype=torch.float32, device=device) * stride + (stride - 1) / 2
    yy, xx = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([xx.reshape(-1), yy.reshape(-1)], -1)


def heatmap_target(
    keypoints: torch.Tensor, tracked: torch.Tensor, *, size: int, stride: int, sigma: float
) -> torch.Tensor:
    """A probability map with a Gaussian bump at every tracked keypoint.

    Args:
        keypoints: (B, K, 2) input pixels.
        tracked: (B, K) bool, which keypoints are seen.
        size: heatmap side [cells].
        stride: input pixels per cell.
        sigma: Gaussian σ [cells].

    Returns:
        (B, size, size) summing to 1 where any keypoint is tracked, all zero elsewhere.
    """
    cells = cell_centres(size, stride, keypoints.device)  # (P, 2)
    d2 = ((cells[None, None] - keypoints[:, :, None]) ** 2).sum(-1) / stride**2  # (B, K, P)
    g = torch.exp(-0.5 * d2 / sigma**2) * tracked[..., None].float()
    m = g.sum(1)
    total = m.sum(1, keepdim=True)
    m = torch.where(total > 0, m / total.clamp_min(1e-12), torch.zeros_like(m))
    return m.view(-1, size, size)


def weighted_kmeans(
    prob: torch.Tensor, k: int, *, stride: int, iters: int = 10, floor: float = 0.05
) -> torch.Tensor:
    """K cluster centres of a heatmap's mass, deterministic.

    Weights are the probabilities less ``floor`` × the map's maximum (so a diffuse background
    does not pull the centres); seeding is weighted farthest-point (the first centre at the
    mass's peak, each next one where weight × squared distance to the chosen ones is
    largest), then ``iters`` Lloyd iterations with weighted means; a cluster left empty keeps
    its centre.

    Args:
        prob: (B, h, w) non-negative heatmap (h == w).
        k: number of centres.
        stride: input pixels per cell.
        iters: Lloyd iterations.
        floor: fraction of each map's maximum subtracted from the weights.

    Returns:
        (B, k, 2) centres in input pixels (x, y).
    """
    b, h, w = prob.shape
    if h != w:
        raise ValueError(f"heatmap must be square, got {h}×{w}")
    pts = cell_centres(h, stride, prob.device)  # (P, 2)
    p = prob.reshape(b, -1)
    wts = (p - floor * p.amax(1, keepdim=True)).clamp_min(0.0)  # (B, P)
    wts = torch.where(wts.sum(1, keepdim=True) > 0, wts, torch.ones_like(wts))
    idx = wts.argmax(1)
    centres = [pts[idx]]  # each (B, 2)
    dmin = ((pts[None] - centres[0][:, None]) ** 2).sum(-1)  # (B, P)
    for _ in range(1, k):
        idx = (wts * dmin).argmax(1)
        centres.append(pts[idx])
        dmin = torch.minimum(dmin, ((pts[None] - centres[-1][:, None]) ** 2).sum(-1))
    c = torch.stack(centres, 1)  # (B, k, 2)
    for _ in range(iters):
        d = ((pts[None, None] - c[:, :, None]) ** 2).sum(-1)  # (B, k, P)
        assign = torch.nn.functional.one_hot(d.argmin(1), k).transpose(1, 2).float()  # (B,k,P)
        aw = assign * wts[:, None]
        mass = aw.sum(-1, keepdim=True)  # (B, k, 1)
        new = aw @ pts / mass.clamp_min(1e-12)
        c = torch.where(mass > 0, new, c)
    return c


__all__ = ["cell_centres", "heatmap_target", "weighted_kmeans"]
