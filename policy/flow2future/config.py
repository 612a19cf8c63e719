"""Configurations of the Flow2Future model: ``paper`` (the appendix's sizes) and ``cpu``.

Both run through one code path. The encoder cuts the (T, S, S) frame stack into tubelets of
``frames_per_token`` frames × ``patch_size``² pixels, embeds each linearly, adds 2D spatial and
1D temporal sinusoidal position embeddings and runs a pre-norm Transformer:

    paper   224², patch 16, 1 frame per token  -> 6 × 196 = 1176 tokens, D 384, 8 layers
    cpu      64², patch  8, 6 frames per token ->     64 tokens,           D  96, 4 layers

Token count is what a CPU step costs, so ``cpu`` fuses the six frames of a patch into one token
(ViViT's tubelet embedding) and keeps motion explicit in the decoder's correlation volume,
computed at 1/4 resolution between the current frame and each past frame.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


class ConfigError(ValueError):
    """A configuration the model cannot be built from."""


@dataclass(frozen=True, kw_only=True)
class Flow2FutureConfig:
    """Architecture and task of a Flow2Future model.

    Attributes:
        image_size: S, model input side [px]; frames are resized to S × S.
        n_frames: T_pred, frames of history (oldest first, the current frame last).
        horizon: H, steps ahead the flow points to (the labels' H).
        num_keypoints: K, keypoints per prediction.
        patch_size: p, tubelet side [px]; S must be a multiple, p a multiple of 4.
        frames_per_token: frames per tubelet; must divide ``n_frames``.
        dim: D, Transformer width.
        depth: Transformer layers.
        heads: attention heads (divides D).
        mlp_dim: hidden width of the Transformer MLP.
        stem_channels: channels of the per-frame stride-4 features (correlation, decoder).
        decoder_channels: channels of the heatmap decoder.
        corr_radius: r, the correlation volume looks at (2r+1)² displacements.
        head_hidden: hidden width of the keypoint MLP heads.
        use_heatmap: False is the ``w/o heatmap`` ablation: K start points and flows regressed
            from pooled features.
        mask_ratio: fraction of tokens masked for the masked-patch reconstruction loss.
        kmeans_iters: Lloyd iterations of the weighted K-means on the heatmap.
        heatmap_sigma: σ of the Gaussian heatmap target [heatmap cells].
    """

    image_size: int = 64
    n_frames: int = 6
    horizon: int = 4
    num_keypoints: int = 4
    patch_size: int = 8
    frames_per_token: int = 6
    dim: int = 96
    depth: int = 4
    heads: int = 4
    mlp_dim: int = 384
    stem_channels: int = 24
    decoder_channels: int = 32
    corr_radius: int = 2
    head_hidden: int = 128
    use_heatmap: bool = True
    mask_ratio: float = 0.15
    kmeans_iters: int = 10
    heatmap_sigma: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "image_size",
            "n_frames",
            "horizon",
            "num_keypoints",
            "patch_size",
            "frames_per_token",
            "dim",
            "depth",
            "heads",
            "mlp_dim",
            "stem_channels",
            "decoder_channels",
            "head_hidden",
            "kmeans_iters",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{name} must be an integer >= 1, got {v!r}")
        if self.n_frames < 2:
            raise ConfigError(
                f"n_frames must be >= 2 (a past and a current frame), got {self.n_frames}"
            )
        if self.patch_size % 4:
            raise ConfigError(f"patch_size must be a multiple of 4, got {self.patch_size}")
        if self.image_size % self.patch_size:
            raise ConfigError(
                f"image_size {self.image_size} must be a multiple of patch_size {self.patch_size}"
            )
        if (self.patch_size // 4) & (self.patch_size // 4 - 1):
            raise ConfigError(f"patch_size / 4 must be a power of 2, got {self.patch_size}")
        if self.n_frames % self.frames_per_token:
            raise ConfigError(
                f"frames_per_token {self.frames_per_token} must divide n_frames {self.n_frames}"
            )
        if self.dim % self.heads or (self.dim // self.heads) % 2:
            raise ConfigError(f"dim {self.dim} must be heads {self.heads} × an even head width")
        if self.dim % 4:
            raise ConfigError(f"dim must be a multiple of 4 (2D sinusoids), got {self.dim}")
        if isinstance(self.corr_radius, bool) or not isinstance(self.corr_radius, int):
            raise ConfigError(f"corr_radius must be an integer, got {self.corr_radius!r}")
        if self.corr_radius < 0:
            raise ConfigError(f"corr_radius must be >= 0, got {self.corr_radius}")
        if not isinstance(self.use_heatmap, bool):
            raise ConfigError(f"use_heatmap must be a bool, got {self.use_heatmap!r}")
        if not 0.0 <= self.mask_ratio < 1.0:
            raise ConfigError(f"mask_ratio must be in [0, 1), got {self.mask_ratio}")
        if not self.heatmap_sigma > 0.0:
            raise ConfigError(f"heatmap_sigma must be > 0, got {self.heatmap_sigma}")

    @property
    def grid(self) -> int:
        """Token grid side, S / p."""
        return self.image_size // self.patch_size

    @property
    def heatmap_size(self) -> int:
        """Heatmap side, S / 4 (56 for the paper's 224)."""
        return self.image_size // 4

    def to_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> Flow2FutureConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown Flow2Future config fields: {sorted(unknown)}")
        return cls(**d)


PAPER = Flow2FutureConfig(
    image_size=224,
    patch_size=16,
    frames_per_token=1,
    dim=384,
    depth=8,
    heads=8,
    mlp_dim=1536,
    stem_channels=64,
    decoder_channels=128,
    head_hidden=256,
)
"""The appendix's sizes: 224², patch 16, D 384, 8 layers, 8 heads, MLP 1536, heatmap 56²."""

CPU = Flow2FutureConfig()
"""Sized to train here (two shared CPU cores, one thread) in ≤ 30 min and predict in ≤ 20 ms."""

CONFIGS: dict[str, Flow2FutureConfig] = {"paper": PAPER, "cpu": CPU}


__all__ = ["CONFIGS", "CPU", "PAPER", "ConfigError", "Flow2FutureConfig"]
