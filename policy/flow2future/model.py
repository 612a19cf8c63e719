"""The Flow2Future network: tubelet Transformer encoder, heatmap flow decoder and losses.

Tensor contract (S = image_size, T = n_frames, K = num_keypoints, h = S / 4)::

    frames (B, T, 3, S, S) uint8, oldest first ─▶ encoder ─▶ tokens (B, T/tt · (S/p)², D)
        current-frame tokens ─▶ 1×1 conv + transposed convs ─▶ (B, Cd, h, h)  ┐
        per-frame stride-4 stem features: correlation(current, past_t), r = 2 ├▶ conv block
        current frame's stem features                                      ┘   ─▶ heatmap (B, h, h)
    heatmap ─▶ weighted K-means ─▶ K query points; features sampled there (+ pooled tokens)
        ─▶ MLP ─▶ sub-pixel offset (K, 2), flow (K, 2), validity logit (K,)

Everything is in pixels of the model input; flows are learned in units of the training set's
flow scale (the normaliser, a buffer saved with the weights). Training teacher-forces the
heads at the labelled keypoints (jittered), and untracked keypoints become queries at random
places whose validity target is 0. The ``w/o heatmap`` ablation replaces decoder and K-means
by a regression of K start points, flows and logits from the current-frame tokens, trained
with the best of the K! matchings to the labels.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from policy.flow2future.config import Flow2FutureConfig
from policy.flow2future.correlation import local_correlation
from policy.flow2future.heatmap import heatmap_target, weighted_kmeans

PIXEL_MEAN, PIXEL_STD = 0.45, 0.25  # of frames scaled to [0, 1]
STRIDE = 4  # [input px] per heatmap cell


def sincos_1d(n: int, d: int) -> torch.Tensor:
    """(n, d) sinusoidal embedding of positions 0..n-1 (d even)."""
    pos = torch.arange(n, dtype=torch.float32)[:, None]
    freq = torch.exp(-math.log(10000.0) * torch.arange(0, d, 2, dtype=torch.float32) / d)
    return torch.cat([torch.sin(pos * freq), torch.cos(pos * freq)], 1)


def sincos_2d(g: int, d: int) -> torch.Tensor:
    """(g², d) 2D sinusoidal embedding of a g × g grid, row-major; half the channels for y."""
    e = sincos_1d(g, d // 2)
    return torch.cat([e[:, None].expand(g, g, -1), e[None].expand(g, g, -1)], -1).reshape(g * g, d)


class Block(nn.Module):
    """Pre-norm Transformer block: x + attn(LN(x)), then x + MLP(LN(x)) with GELU."""

    def __init__(self, dim: int, heads: int, mlp_dim: int) -> None:
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp_dim), nn.GELU(), nn.Linear(mlp_dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(self.norm1(x)).view(b, n, 3, self.heads, d // self.heads).unbind(2)
        a = F.scaled_dot_product_attention(q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2))
        x = x + self.proj(a.transpose(1, 2).reshape(b, n, d))
        return x + self.mlp(self.norm2(x))


@dataclass(frozen=True)
class RawPrediction:
    """Model-input-pixel outputs of :meth:`Flow2Future.predict`.

    Attributes:
        keypoints: (B, K, 2) start points [px].
        flow: (B, K, 2) displacement to t + H [px].
        valid_prob: (B, K) in [0, 1].
        heatmap: (B, h, h) probabilities, or None for the ``w/o heatmap`` variant.
    """

    keypoints: torch.Tensor
    flow: torch.Tensor
    valid_prob: torch.Tensor
    heatmap: torch.Tensor | None


class Flow2Future(nn.Module):
    """The network (see the module docstring).

    Args:
        config: architecture.
        flow_scale: the normaliser, flow [model px] per unit of the flow head's output.
    """

    def __init__(self, config: Flow2FutureConfig, flow_scale: float = 1.0) -> None:
        super().__init__()
        if not flow_scale > 0:
            raise ValueError(f"flow_scale must be > 0, got {flow_scale}")
        c = self.config = config
        p, g, tt = c.patch_size, c.grid, c.frames_per_token
        self.n_time = c.n_frames // tt
        self.token_in = tt * 3 * p * p
        self.register_buffer("flow_scale", torch.tensor(float(flow_scale)))
        self.embed = nn.Linear(self.token_in, c.dim)
        self.mask_token = nn.Parameter(torch.zeros(c.dim))
        pos = sincos_1d(self.n_time, c.dim)[:, None] + sincos_2d(g, c.dim)[None]
        self.register_buffer("pos", pos.reshape(self.n_time * g * g, c.dim), persistent=False)
        self.blocks = nn.ModuleList(Block(c.dim, c.heads, c.mlp_dim) for _ in range(c.depth))
        self.norm = nn.LayerNorm(c.dim)
        self.recon = nn.Linear(c.dim, self.token_in)
        k = c.num_keypoints
        if c.use_heatmap:
            cs, cd = c.stem_channels, c.decoder_channels
            self.stem = nn.Sequential(
                nn.Conv2d(3, cs, STRIDE, stride=STRIDE), nn.GELU(), nn.Conv2d(cs, cs, 1)
            )
            up: list[nn.Module] = [nn.Conv2d(c.dim, cd, 1)]
            for _ in range(int(math.log2(p // STRIDE))):
                up += [nn.GELU(), nn.ConvTranspose2d(cd, cd, 2, stride=2)]
            self.up = nn.Sequential(*up)
            n_corr = (c.n_frames - 1) * (2 * c.corr_radius + 1) ** 2
            self.corr_proj = nn.Conv2d(n_corr, cd, 1)
            self.fuse = nn.Sequential(
                nn.Conv2d(2 * cd + cs, cd, 1),
                nn.GELU(),
                nn.Conv2d(cd, cd, 3, padding=1),
                nn.GELU(),
            )
            self.heat = nn.Conv2d(cd, 1, 1)
            self.kp_head = nn.Sequential(
                nn.Linear(cd + c.dim + 2, c.head_hidden),
                nn.GELU(),
                nn.Linear(c.head_hidden, c.head_hidden),
                nn.GELU(),
                nn.Linear(c.head_hidden, 5),
            )
        else:
            self.reduce = nn.Linear(c.dim, 16)
            self.direct = nn.Sequential(
                nn.Linear(16 * g * g + c.dim, 2 * c.head_hidden),
                nn.GELU(),
                nn.Linear(2 * c.head_hidden, c.head_hidden),
                nn.GELU(),
                nn.Linear(c.head_hidden, 5 * k),
            )
            perms = list(itertools.permutations(range(k))) if k <= 6 else [tuple(range(k))]
            self.register_buffer("perms", torch.tensor(perms), persistent=False)

    # --- encoder -----------------------------------------------------------------------

    def normalise(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, T, 3, S, S) uint8 -> float, standardised."""
        c = self.config
        if frames.ndim != 5 or frames.shape[1:] != (c.n_frames, 3, c.image_size, c.image_size):
            raise ValueError(
                f"frames must be (B, {c.n_frames}, 3, {c.image_size}, {c.image_size}), "
                f"got {tuple(frames.shape)}"
            )
        return (frames.float() / 255.0 - PIXEL_MEAN) / PIXEL_STD

    def tubelets(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, 3, S, S) -> (B, T/tt · g², tt·3·p²), time slowest, then rows, columns."""
        c = self.config
        b, p, g, tt = x.shape[0], c.patch_size, c.grid, c.frames_per_token
        x = x.reshape(b, self.n_time, tt, 3, g, p, g, p).permute(0, 1, 4, 6, 2, 3, 5, 7)
        return x.reshape(b, self.n_time * g * g, self.token_in)

    def encode(self, x: torch.Tensor, token_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Standardised frames (B, T, 3, S, S) -> tokens (B, N, D); masked tokens replaced."""
        tok = self.embed(self.tubelets(x))
        if token_mask is not None:
            tok = torch.where(token_mask[..., None], self.mask_token.to(tok.dtype), tok)
        tok = tok + self.pos
        for blk in self.blocks:
            tok = blk(tok)
        return self.norm(tok)

    def current_tokens(self, tok: torch.Tensor) -> torch.Tensor:
        """(B, g², D) tokens of the last time step (holding the current frame)."""
        g2 = self.config.grid**2
        return tok[:, -g2:]

    # --- decoder -----------------------------------------------------------------------

    def decode(self, x: torch.Tensor, tok: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Heatmap logits (B, h, h) and decoder features (B, Cd, h, h)."""
        c = self.config
        b, t = x.shape[:2]
        h = c.heatmap_size
        stem = self.stem(x.flatten(0, 1)).view(b, t, -1, h, h)
        cur = stem[:, -1]
        corr = torch.cat(
            [local_correlation(cur, stem[:, i], c.corr_radius) for i in range(t - 1)], 1
        )
        grid = self.current_tokens(tok).transpose(1, 2).reshape(b, c.dim, c.grid, c.grid)
        feat = self.fuse(torch.cat([self.up(grid), self.corr_proj(corr), cur], 1))
        return self.heat(feat).squeeze(1), feat

    def heads(
        self, feat: torch.Tensor, pooled: torch.Tensor, q: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Offset [px] (B, K, 2), flow [normalised] (B, K, 2), logit (B, K) at queries q [px]."""
        s = self.config.image_size
        grid = (q + 0.5) / s * 2.0 - 1.0  # align_corners=False: the map spans the image
        f = F.grid_sample(feat, grid[:, :, None], align_corners=False).squeeze(-1).transpose(1, 2)
        out = self.kp_head(torch.cat([f, pooled[:, None].expand(-1, q.shape[1], -1), grid], -1))
        return out[..., :2] * STRIDE, out[..., 2:4], out[..., 4]

    def direct_outputs(self, tok: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``w/o heatmap``: start [px] (B, K, 2), flow [normalised] (B, K, 2), logit (B, K)."""
        cur = self.current_tokens(tok)
        z = torch.cat([self.reduce(cur).flatten(1), cur.mean(1)], 1)
        out = self.direct(z).view(tok.shape[0], self.config.num_keypoints, 5)
        start = torch.sigmoid(out[..., :2]) * (self.config.image_size - 1)
        return start, out[..., 2:4], out[..., 4]

    # --- inference ---------------------------------------------------------------------

    @torch.no_grad()
    def predict(self, frames: torch.Tensor) -> RawPrediction:
        """(B, T, 3, S, S) uint8 frames -> keypoints, flow, validity, heatmap (model pixels)."""
        c = self.config
        x = self.normalise(frames)
        tok = self.encode(x)
        if not c.use_heatmap:
            start, flow, logit = self.direct_outputs(tok)
            return RawPrediction(start, flow * self.flow_scale, torch.sigmoid(logit), None)
        logits, feat = self.decode(x, tok)
        prob = torch.softmax(logits.flatten(1), 1).view_as(logits)
        q = weighted_kmeans(prob, c.num_keypoints, stride=STRIDE, iters=c.kmeans_iters)
        offset, flow, logit = self.heads(feat, self.current_tokens(tok).mean(1), q)
        kp = (q + offset).clamp(-0.5, c.image_size - 0.5)
        return RawPrediction(kp, flow * self.flow_scale, torch.sigmoid(logit), prob)

    # --- training ----------------------------------------------------------------------

    def loss(
        self, batch: dict[str, torch.Tensor], generator: torch.Generator
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss of one batch.

        Args:
            batch: ``frames`` (B, T, 3, S, S) uint8; ``keypoints`` (B, K, 2), ``flow`` (B, K, 2)
                [model px]; ``valid``, ``tracked`` (B, K) bool.
            generator: draws the token mask and the query jitter.

        Returns:
            The total loss and its terms (floats) by name.
        """
        c = self.config
        x = self.normalise(batch["frames"])
        kp, flow = batch["keypoints"], batch["flow"] / self.flow_scale
        valid, tracked = batch["valid"], batch["tracked"]
        b, k = kp.shape[:2]
        terms: dict[str, torch.Tensor] = {}
        mask = None
        if c.mask_ratio > 0:
            mask = torch.rand(b, self.pos.shape[0], generator=generator) < c.mask_ratio
        tok = self.encode(x, mask)
        if mask is not None and mask.any():
            target = self.tubelets(x)[mask]
            terms["recon"] = F.mse_loss(self.recon(tok[mask]), target)
        vf = valid.float()
        if c.use_heatmap:
            logits, feat = self.decode(x, tok)
            h = c.heatmap_size
            tgt = heatmap_target(kp, tracked, size=h, stride=STRIDE, sigma=c.heatmap_sigma)
            has = tracked.any(1)
            logp = torch.log_softmax(logits.flatten(1), 1)
            t = tgt.flatten(1)
            kl = (t * (torch.log(t.clamp_min(1e-12)) - logp)).sum(1)
            terms["heatmap"] = (kl * has).sum() / has.sum().clamp_min(1)
            jitter = torch.randn(b, k, 2, generator=generator) * (0.5 * STRIDE)
            anywhere = torch.rand(b, k, 2, generator=generator) * (c.image_size - 1)
            q = torch.where(tracked[..., None], kp + jitter, anywhere).clamp(0, c.image_size - 1)
            offset, flow_hat, logit = self.heads(feat, self.current_tokens(tok).mean(1), q)
            tf = tracked.float()
            off_err = F.smooth_l1_loss(
                (q + offset - kp) / STRIDE, torch.zeros_like(kp), reduction="none"
            )
            terms["offset"] = (off_err.sum(-1) * tf).sum() / tf.sum().clamp_min(1)
            fl_err = F.smooth_l1_loss(flow_hat, flow, reduction="none").sum(-1)
            terms["flow"] = (fl_err * vf).sum() / vf.sum().clamp_min(1)
            terms["valid"] = F.binary_cross_entropy_with_logits(logit, vf)
        else:
            start, flow_hat, logit = self.direct_outputs(tok)
            perms = self.perms  # (P, K)
            sp, fp, lp = start[:, perms], flow_hat[:, perms], logit[:, perms]  # (B, P, K, ...)
            tf = tracked.float()
            s_err = F.smooth_l1_loss(
                sp / STRIDE, (kp / STRIDE)[:, None].expand_as(sp), reduction="none"
            ).sum(-1)
            f_err = F.smooth_l1_loss(fp, flow[:, None].expand_as(fp), reduction="none").sum(-1)
            cost = (s_err * tf[:, None]).sum(-1) + (f_err * vf[:, None]).sum(-1)  # (B, P)
            best = cost.detach().argmin(1)
            pick = torch.arange(b)
            terms["offset"] = (s_err[pick, best] * tf).sum() / tf.sum().clamp_min(1)
            terms["flow"] = (f_err[pick, best] * vf).sum() / vf.sum().clamp_min(1)
            terms["valid"] = F.binary_cross_entropy_with_logits(lp[pick, best], vf)
        weights = {"heatmap": 1.0, "offset": 1.0, "flow": 2.0, "valid": 0.5, "recon": 0.5}
        total = sum(weights[n] * v for n, v in terms.items())
        return total, {n: float(v.detach()) for n, v in terms.items()}


__all__ = ["PIXEL_MEAN", "PIXEL_STD", "STRIDE", "Block", "Flow2Future", "RawPrediction"]
