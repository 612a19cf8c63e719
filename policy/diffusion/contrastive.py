"""The flow-contrastive loss of F2F-AP, with its temporal mask.

The policy's shared image encoder embeds the painted ô(t+H) and the real o(t+H); separate
projectors give z^p and z^g (L2-normalised). With cosine-similarity logits
``s_ik = z^p_i · z^g_k / τ_c`` over a batch, the temporal mask keeps as negatives only pairs
that are far apart in time::

    M_ik = 1  if d(i, k) = 0  or  d(i, k) >= τ        (d: |t_i − t_k| within one episode,
    M_ik = 0  otherwise                                 ∞ across episodes)

    ℓ(z^p, z^g) = −1/B Σ_i log( exp(s_ii) / Σ_k M_ik exp(s_ik) )
    L = ½ [ ℓ(z^p, z^g) + ℓ(z^g, z^p) ]

Batches hold several time steps of each episode, or the mask would have nothing to do.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def temporal_mask(episode: torch.Tensor, step: torch.Tensor, tau: int) -> torch.Tensor:
    """(B, B) bool M_ik from (B,) episode ids and (B,) time steps."""
    same = episode[:, None] == episode[None, :]
    d = (step[:, None] - step[None, :]).abs()
    return ~same | (d == 0) | (d >= tau)


def flow_contrastive_loss(
    z_p: torch.Tensor,
    z_g: torch.Tensor,
    episode: torch.Tensor,
    step: torch.Tensor,
    *,
    temperature: float,
    tau: int,
) -> torch.Tensor:
    """The symmetric masked InfoNCE.

    Args:
        z_p: (B, D) projections of the painted ô(t+H) (normalised here).
        z_g: (B, D) projections of the real o(t+H).
        episode: (B,) episode id of each sample.
        step: (B,) time step of each sample.
        temperature: τ_c > 0.
        tau: the temporal mask threshold τ [steps].

    Returns:
        () the loss.
    """
    if z_p.shape != z_g.shape or z_p.ndim != 2:
        raise ValueError(f"z_p and z_g must both be (B, D), got {z_p.shape}, {z_g.shape}")
    s = F.normalize(z_p, dim=-1) @ F.normalize(z_g, dim=-1).T / temperature
    m = temporal_mask(episode, step, tau)
    s = s.masked_fill(~m, float("-inf"))
    target = torch.arange(len(s), device=s.device)
    return 0.5 * (F.cross_entropy(s, target) + F.cross_entropy(s.T, target))


__all__ = ["flow_contrastive_loss", "temporal_mask"]
