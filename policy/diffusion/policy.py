"""UMI's diffusion policy, read top to bottom: observation encoding, the loss, the sampler.

Tensor contracts (To frames, Tp proprio steps, N = 16 actions of Da = 10)::

    feats   (B, To, C, s, s)  frozen-stem features of o(·) or the painted ô(·+H)
    proprio (B, 10·(Tp+1))    EE poses of the Tp newest frames relative to the anchor
                              [p, rot6d] + gripper width, and the anchor relative to the
                              episode's first pose (UMI's wrt_start), physical units
        ─▶ top (per frame, shared) ─▶ (B, To·F) ⊕ normalised proprio ─▶ cond (B, Dc)
    cond, x_k (B, N, Da), k ─▶ FiLM U-Net ─▶ ε̂ (B, N, Da)

    actions (B, N, Da)        [p, rot6d, commanded width] of steps t+offset … relative to the
                              anchor; a_0 is (0, I, w) up to the demonstrator's own motion

Loss: ‖x̂_0 − x_0‖² (``prediction="sample"``, the cpu default) or ‖ε̂ − ε‖² (DDPM, 100
steps) + λ · flow-contrastive (f2f variants: the top embeds the
newest painted ô(t+H) and the real o(t+H) through separate projectors). Sampling: DDIM with
16 steps, optionally guided by the running chunk (RTC).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from policy.diffusion.config import ArchConfig, VariantConfig
from policy.diffusion.contrastive import flow_contrastive_loss
from policy.diffusion.encoder import make_stem, make_top
from policy.diffusion.normalizer import Normalizer
from policy.diffusion.scheduler import DDIM
from policy.diffusion.unet import ConditionalUnet1D


def _projector(d: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, out))


class DiffusionPolicy(nn.Module):
    """The policy network with its frozen stem, trainable top, projectors and head.

    Args:
        arch: sizes.
        variant: what it observes.
        normalizer: fitted on the training data (travels in the checkpoint).
    """

    def __init__(self, arch: ArchConfig, variant: VariantConfig, normalizer: Normalizer) -> None:
        super().__init__()
        self.arch, self.variant, self.normalizer = arch, variant, normalizer
        self.stem = make_stem(arch)
        self.stem.requires_grad_(False)
        self.top = make_top(arch)
        n_prop = 10 * (variant.n_obs_poses + 1)
        cond_dim = variant.n_obs_frames * arch.frame_dim + n_prop
        if normalizer.proprio_offset.size != n_prop:
            raise ValueError(
                f"normaliser is for {normalizer.proprio_offset.size // 10} proprio steps, the "
                f"variant has {variant.n_obs_poses} + 1 (the start-relative anchor)"
            )
        self.unet = ConditionalUnet1D(
            arch.action_dim, cond_dim, arch.unet_channels, arch.kernel_size, arch.diffusion_step_dim
        )
        self.proj_p = self.proj_g = None
        if variant.contrastive_weight > 0:
            self.proj_p = _projector(arch.frame_dim, arch.projection_dim)
            self.proj_g = _projector(arch.frame_dim, arch.projection_dim)
        self.ddim = DDIM(arch.train_timesteps, arch.inference_steps, prediction=arch.prediction)

    def trainable(self) -> list[nn.Parameter]:
        return [p for n, p in self.named_parameters() if not n.startswith("stem.")]

    # --- observation ------------------------------------------------------------------------

    def encode(self, feats: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        """(B, To, C, s, s), (B, 10·Tp) physical -> (B, Dc) condition."""
        b, to = feats.shape[:2]
        if to != self.variant.n_obs_frames:
            raise ValueError(f"expected {self.variant.n_obs_frames} frames, got {to}")
        f = self.top(feats.reshape(b * to, *feats.shape[2:]).float()).reshape(b, -1)
        return torch.cat([f, self.normalizer.normalize_proprio(proprio.float())], dim=-1)

    # --- training ---------------------------------------------------------------------------

    def loss(self, batch: dict[str, torch.Tensor], generator: torch.Generator) -> dict:
        """The training loss of one batch.

        Args:
            batch: ``feats``, ``proprio``, ``actions`` (B, N, 10) physical; with the
                contrastive loss also ``future_feats`` (B, C, s, s) of the real o(t+H),
                ``episode`` and ``step`` (B,).
            generator: draws the noise and the diffusion steps.

        Returns:
            ``{"loss", "denoise", "contrastive"}`` () tensors.
        """
        cond = self.encode(batch["feats"], batch["proprio"])
        x0 = self.normalizer.normalize_action(batch["actions"].float())
        b = len(x0)
        eps = torch.randn(x0.shape, generator=generator)
        k = torch.randint(0, self.ddim.T, (b,), generator=generator)
        pred = self.unet(self.ddim.add_noise(x0, eps, k), k, cond)
        denoise = F.mse_loss(pred, x0 if self.arch.prediction == "sample" else eps)
        con = torch.zeros(())
        v = self.variant
        if self.proj_p is not None:
            fd = self.arch.frame_dim
            to = v.n_obs_frames
            z_p = self.proj_p(cond[:, (to - 1) * fd : to * fd])
            z_g = self.proj_g(self.top(batch["future_feats"].float()))
            con = flow_contrastive_loss(
                z_p,
                z_g,
                batch["episode"],
                batch["step"],
                temperature=v.contrastive_temperature,
                tau=v.contrastive_tau,
            )
        return {
            "loss": denoise + v.contrastive_weight * con,
            "denoise": denoise,
            "contrastive": con,
        }

    # --- inference --------------------------------------------------------------------------

    @torch.no_grad()
    def sample(
        self,
        feats: torch.Tensor,
        proprio: torch.Tensor,
        generator: torch.Generator | None = None,
        guide: torch.Tensor | None = None,
        weights: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """(B, To, C, s, s), (B, 10·Tp) -> (B, N, 10) actions, physical, relative to the anchor.

        ``guide`` (B, N, 10) physical and ``weights`` (B, N) hold the running chunk (RTC).
        """
        cond = self.encode(feats, proprio)
        shape = (len(cond), self.arch.chunk_len, self.arch.action_dim)
        g = None if guide is None else self.normalizer.normalize_action(guide.float())
        x0 = self.ddim.sample(lambda x, k: self.unet(x, k, cond), shape, generator, g, weights)
        return self.normalizer.unnormalize_action(x0)


__all__ = ["DiffusionPolicy"]
