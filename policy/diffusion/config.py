"""Configurations of the diffusion policy: the architecture (``cpu`` / ``paper``) and the variant.

One code path serves every variant; a variant only says which observation the policy sees,
which pose the chunk is anchored to, from which step the actions start and how strongly the
flow-contrastive loss pulls::

    variant          frames        image        anchor   actions from  λ (contrastive)
    umi              o(t-1), o(t)  real         s(t)     t             0
    mf_umi           o(t-5..t)     real         s(t)     t             0
    vlash            o(t-1), o(t)  real         s(t+H)   t+H           0
    f2f_ap           ô(t-1+H), ô(t+H) painted   s(t+H)   t+H           λ
    no_contrastive   as f2f_ap                                         0
    low_contrastive  as f2f_ap                                         λ / 10
    no_future_state  as f2f_ap     painted      s(t)     t+H           λ
    green_lines      as f2f_ap, flow painted green
    two_points       as f2f_ap, K = 2 keypoints
    no_heatmap       as f2f_ap, with a Flow2Future trained without its heatmap decoder

ô(t+H) is o(t) with the (predicted, or for the oracle the ground-truth) flow of the next H
steps painted on it, one painted frame per observation step.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

ANCHORS = ("now", "future")
IMAGES = ("real", "painted")
PAINT_STYLES = ("pink", "green")
ARCHS = ("cpu", "paper")


class ConfigError(ValueError):
    """A configuration value out of range, or an unknown name."""


def _int(v: object, name: str, lo: int, hi: int) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ConfigError(f"{name} must be an int in [{lo}, {hi}], got {v!r}")


def _float(v: object, name: str, lo: float, hi: float) -> None:
    if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= float(v) <= hi:
        raise ConfigError(f"{name} must be a number in [{lo}, {hi}], got {v!r}")


@dataclass(frozen=True, kw_only=True)
class VariantConfig:
    """What a variant observes and predicts.

    Attributes:
        name: the variant's name (:data:`VARIANTS`).
        n_obs_frames: image frames per sample (T_obs = 2, mf_umi 6).
        n_obs_poses: proprioceptive steps (T_obs = 2 for every variant); the proprio vector
            also holds the anchor relative to the episode's start pose (UMI's ``wrt_start``),
            10·(n_obs_poses + 1) numbers in all.
        image: ``real`` o(·) or ``painted`` ô(·+H).
        anchor: ``now`` (s(t)) or ``future`` (s(t+H)).
        action_offset_steps: actions start at t + this many steps (0 or H).
        horizon: H, the latency in action steps (the paper's 4 at 10 Hz).
        contrastive_weight: λ of the flow-contrastive loss (0 disables it).
        contrastive_temperature: τ_c of the cosine-similarity logits.
        contrastive_tau: temporal mask threshold τ [steps]: pairs of one episode closer than
            this (and not the same step) are not used as negatives.
        paint_style: ``pink`` or ``green``.
        num_keypoints: K of the painted flow.
        proprio_observed: the observed poses relative to the anchor are part of the proprio;
            False holds them at the identity, so only the anchor relative to the start and
            the gripper widths remain (as VLASH conditions on s(t+H) instead of the current
            state). Default True for every variant: False was tried on vlash (carrot, 20
            seeds: 0/20 either way), a remedy for the stalling future-anchored closed loop
            that did not remedy it.
        cold_start_steps: future-anchored variants: the first this many steps of every
            episode are trained as a run's first inference sees them (no chunk runs yet, so
            s(t+H) is the pose at t, and the actions are the demonstration's from t). Default
            0: tried with 4 (and ``proprio_observed=False``) on vlash and f2f_ap, 0/20 either
            way.
        anchor_width: future-anchored variants: the gripper width of the proprio's anchor
            entry is the anchor's own (the running command's width at t+H, as the runtime's
            ``anchor_gripper_width`` gives it; the commanded width at t+H in a demonstration)
            instead of the width measured at t. Without it a chunk that closes the fingers is
            replaced, before the fingers move, by one sampled from the same open-gripper
            state, so a close is a 0.2 s pulse; with it the policy sees the close it already
            committed to.
    """

    name: str
    n_obs_frames: int = 2
    n_obs_poses: int = 2
    image: str = "real"
    anchor: str = "now"
    action_offset_steps: int = 0
    horizon: int = 4
    contrastive_weight: float = 0.0
    contrastive_temperature: float = 0.1
    contrastive_tau: int = 4
    paint_style: str = "pink"
    num_keypoints: int = 4
    proprio_observed: bool = True
    cold_start_steps: int = 0
    anchor_width: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"variant name must be a non-empty str, got {self.name!r}")
        _int(self.n_obs_frames, "n_obs_frames", 1, 16)
        _int(self.n_obs_poses, "n_obs_poses", 1, 16)
        if self.image not in IMAGES:
            raise ConfigError(f"image must be one of {IMAGES}, got {self.image!r}")
        if self.anchor not in ANCHORS:
            raise ConfigError(f"anchor must be one of {ANCHORS}, got {self.anchor!r}")
        _int(self.horizon, "horizon", 0, 32)
        _int(self.action_offset_steps, "action_offset_steps", 0, 32)
        _float(self.contrastive_weight, "contrastive_weight", 0.0, 100.0)
        _float(self.contrastive_temperature, "contrastive_temperature", 1e-3, 10.0)
        _int(self.contrastive_tau, "contrastive_tau", 1, 1000)
        if self.paint_style not in PAINT_STYLES:
            raise ConfigError(
                f"paint_style must be one of {PAINT_STYLES}, got {self.paint_style!r}"
            )
        _int(self.num_keypoints, "num_keypoints", 1, 64)
        _int(self.cold_start_steps, "cold_start_steps", 0, 64)
        if not isinstance(self.proprio_observed, bool):
            raise ConfigError(f"proprio_observed must be a bool, got {self.proprio_observed!r}")
        if not isinstance(self.anchor_width, bool):
            raise ConfigError(f"anchor_width must be a bool, got {self.anchor_width!r}")
        if self.anchor_width and self.anchor != "future":
            raise ConfigError("anchor_width needs an s(t+H) anchor (anchor='future')")
        if self.contrastive_weight > 0 and self.image != "painted":
            raise ConfigError("the flow-contrastive loss needs painted images (image='painted')")
        if self.anchor == "future" and self.action_offset_steps != self.horizon:
            raise ConfigError("an s(t+H) anchor needs actions from t+H (action_offset = H)")

    @property
    def uses_flow(self) -> bool:
        return self.image == "painted"


_F2F = dict(image="painted", anchor="future", action_offset_steps=4, contrastive_weight=0.5)
VARIANTS: dict[str, VariantConfig] = {
    v.name: v
    for v in (
        VariantConfig(name="umi"),
        VariantConfig(name="mf_umi", n_obs_frames=6),
        VariantConfig(name="vlash", anchor="future", action_offset_steps=4),
        VariantConfig(name="f2f_ap", **_F2F),
        VariantConfig(name="no_contrastive", **{**_F2F, "contrastive_weight": 0.0}),
        VariantConfig(name="low_contrastive", **{**_F2F, "contrastive_weight": 0.05}),
        VariantConfig(name="no_future_state", **{**_F2F, "anchor": "now"}),
        VariantConfig(name="green_lines", paint_style="green", **_F2F),
        VariantConfig(name="two_points", num_keypoints=2, **_F2F),
        VariantConfig(name="no_heatmap", **_F2F),
    )
}
"""Every variant by name."""


def variant(name: str) -> VariantConfig:
    """The named variant; :class:`ConfigError` lists the valid names."""
    if name not in VARIANTS:
        raise ConfigError(f"unknown variant {name!r}; valid: {', '.join(VARIANTS)}")
    return VARIANTS[name]


@dataclass(frozen=True, kw_only=True)
class ArchConfig:
    """The network's sizes.

    Attributes:
        name: ``cpu`` (frozen conv backbone at 64², cached features) or ``paper`` (ViT-B/16 at
            224², as the paper's appendix; for a GPU).
        image_size: side of the square input image [px].
        backbone_channels: channels of the frozen backbone's (C, S, S) feature map (cpu).
        top_channels: channels of the trainable top conv; its spatial softmax gives
            ``top_channels`` keypoints (2 numbers each) per frame.
        frame_dim: embedding of one frame [dims].
        unet_channels: the 1D U-Net's channels per level.
        kernel_size: of the U-Net's temporal convolutions.
        diffusion_step_dim: sinusoidal embedding of the diffusion step.
        vit_dim, vit_depth, vit_heads, vit_patch: the paper backbone.
        chunk_len: N, actions per chunk.
        action_dim: 10 (pos 3, rot6d 6, gripper 1).
        train_timesteps: DDPM steps in training (100).
        inference_steps: DDIM steps when sampling (16).
        prediction: what the U-Net outputs: ``sample`` (the clean chunk x_0; learns the
            conditional mean at high noise fast, which few training steps need) or
            ``epsilon`` (the noise, Diffusion Policy's default).
        projection_dim: output of each contrastive projector.
    """

    name: str = "cpu"
    image_size: int = 64
    backbone_channels: int = 32
    top_channels: int = 32
    frame_dim: int = 64
    unet_channels: tuple[int, ...] = (32, 64)
    kernel_size: int = 5
    diffusion_step_dim: int = 64
    vit_dim: int = 768
    vit_depth: int = 12
    vit_heads: int = 12
    vit_patch: int = 16
    chunk_len: int = 16
    action_dim: int = 10
    train_timesteps: int = 100
    inference_steps: int = 16
    prediction: str = "sample"
    projection_dim: int = 64

    def __post_init__(self) -> None:
        if self.name not in ARCHS:
            raise ConfigError(f"arch must be one of {ARCHS}, got {self.name!r}")
        _int(self.image_size, "image_size", 16, 512)
        if self.image_size % 4:
            raise ConfigError(f"image_size must be a multiple of 4, got {self.image_size}")
        _int(self.backbone_channels, "backbone_channels", 1, 1024)
        _int(self.top_channels, "top_channels", 1, 1024)
        _int(self.frame_dim, "frame_dim", 1, 4096)
        ch = tuple(self.unet_channels)
        if not ch or any(isinstance(c, bool) or not isinstance(c, int) or c < 8 for c in ch):
            raise ConfigError(f"unet_channels must be ints >= 8, got {self.unet_channels!r}")
        if any(c % 8 for c in ch):
            raise ConfigError(f"unet_channels must be multiples of 8 (GroupNorm), got {ch}")
        object.__setattr__(self, "unet_channels", ch)
        _int(self.kernel_size, "kernel_size", 1, 15)
        _int(self.chunk_len, "chunk_len", 2 ** (len(ch) - 1), 256)
        if self.chunk_len % (2 ** (len(ch) - 1)):
            raise ConfigError(
                f"chunk_len {self.chunk_len} must be divisible by 2^(levels-1) = "
                f"{2 ** (len(ch) - 1)}"
            )
        _int(self.action_dim, "action_dim", 10, 10)
        _int(self.train_timesteps, "train_timesteps", 2, 10000)
        _int(self.inference_steps, "inference_steps", 1, self.train_timesteps)
        _int(self.projection_dim, "projection_dim", 1, 4096)
        if self.prediction not in ("sample", "epsilon"):
            raise ConfigError(f"prediction must be 'sample' or 'epsilon', got {self.prediction!r}")
        for n in ("vit_dim", "vit_depth", "vit_heads", "vit_patch", "diffusion_step_dim"):
            _int(getattr(self, n), n, 1, 4096)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["unet_channels"] = list(self.unet_channels)
        return d


ARCH_CONFIGS: dict[str, ArchConfig] = {
    "cpu": ArchConfig(name="cpu"),
    "paper": ArchConfig(
        name="paper", image_size=224, unet_channels=(256, 512, 1024), frame_dim=768
    ),
}


def arch(name: str) -> ArchConfig:
    """The named architecture; :class:`ConfigError` lists the valid names."""
    if name not in ARCH_CONFIGS:
        raise ConfigError(f"unknown config {name!r}; valid: {', '.join(ARCH_CONFIGS)}")
    return ARCH_CONFIGS[name]


__all__ = [
    "ARCHS",
    "ARCH_CONFIGS",
    "ArchConfig",
    "ConfigError",
    "VARIANTS",
    "VariantConfig",
    "arch",
    "variant",
]
