"""DDPM training noise and DDIM sampling (with RTC guidance), as Diffusion Policy uses them.

Training (100 steps, squared-cosine β schedule, ε- or x_0-prediction)::

    x_k = √ᾱ_k · x_0 + √(1 − ᾱ_k) · ε,    loss = ‖ε_θ(x_k, k, c) − ε‖²  (or ‖x̂_θ − x_0‖²)

Sampling (DDIM, η = 0, 16 of the 100 steps, x̂_0 clipped to [-clip, clip])::

    x̂_0 = (x_k − √(1 − ᾱ_k) ε_θ) / √ᾱ_k
    RTC:  x̂_0 ← W ⊙ A + (1 − W) ⊙ x̂_0         (A: the running chunk, W: soft prefix weights)
    x_{k'} = √ᾱ_{k'} x̂_0 + √(1 − ᾱ_{k'}) ε̂,   ε̂ = (x_k − √ᾱ_k x̂_0) / √(1 − ᾱ_k)

The guidance step is inpainting of the prefix (the fixed point of ΠGDM's guidance), applied
inside every denoising step so that the free tail is generated consistently with the frozen
prefix rather than blended afterwards.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch


def cosine_betas(n: int, max_beta: float = 0.999) -> torch.Tensor:
    """(n,) the squared-cosine schedule (Nichol & Dhariwal 2021)."""

    def abar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    return torch.tensor(
        [min(1 - abar((i + 1) / n) / abar(i / n), max_beta) for i in range(n)],
        dtype=torch.float64,
    )


class DDIM:
    """The noise schedule, the training corruption and the DDIM sampler.

    Args:
        train_timesteps: DDPM steps (100).
        inference_steps: DDIM steps (16).
        clip: x̂_0 is clipped to [-clip, clip] (normalised actions live in [-1, 1]).
    """

    def __init__(
        self,
        train_timesteps: int = 100,
        inference_steps: int = 16,
        clip: float = 1.0,
        prediction: str = "epsilon",
    ):
        if not 1 <= inference_steps <= train_timesteps:
            raise ValueError(f"need 1 <= inference_steps <= {train_timesteps}")
        if prediction not in ("epsilon", "sample"):
            raise ValueError(f"prediction must be 'epsilon' or 'sample', got {prediction!r}")
        self.prediction = prediction
        self.T = int(train_timesteps)
        self.n_inf = int(inference_steps)
        self.clip = float(clip)
        self.alphas_cumprod = torch.cumprod(1.0 - cosine_betas(self.T), 0).float()
        step = self.T // self.n_inf
        self.timesteps = (torch.arange(self.n_inf) * step).flip(0)  # e.g. 90, 84, …, 0

    def add_noise(self, x0: torch.Tensor, eps: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """x_k for (B, …) x0 and eps, (B,) integer steps k."""
        a = self.alphas_cumprod.to(x0.device)[k].view(-1, *([1] * (x0.ndim - 1)))
        return a.sqrt() * x0 + (1 - a).sqrt() * eps

    @torch.no_grad()
    def sample(
        self,
        eps_model: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
        shape: tuple[int, ...],
        generator: torch.Generator | None = None,
        guide: torch.Tensor | None = None,
        weights: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Denoise from Gaussian noise.

        Args:
            eps_model: (x_k (B, N, D), k (B,)) -> ε (B, N, D), or x̂_0 with
                ``prediction="sample"``.
            shape: (B, N, D).
            generator: the initial noise's generator.
            guide: (B, N, D) normalised running chunk A, or None.
            weights: (B, N) soft prefix weights W in [0, 1], with ``guide``.

        Returns:
            (B, N, D) x̂_0.
        """
        x = torch.randn(shape, generator=generator)
        ac = self.alphas_cumprod
        w = None if guide is None else weights.to(x.dtype)[..., None]
        x0 = x
        for i, k in enumerate(self.timesteps.tolist()):
            kk = torch.full((shape[0],), k, dtype=torch.long)
            out = eps_model(x, kk)
            a = ac[k]
            x0 = out if self.prediction == "sample" else (x - (1 - a).sqrt() * out) / a.sqrt()
            x0 = x0.clamp(-self.clip, self.clip)
            if w is not None:
                x0 = w * guide + (1 - w) * x0
            eps = (x - a.sqrt() * x0) / (1 - a).sqrt()
            if i + 1 < len(self.timesteps):
                a_next = ac[int(self.timesteps[i + 1])]
                x = a_next.sqrt() * x0 + (1 - a_next).sqrt() * eps
        return x0


__all__ = ["DDIM", "cosine_betas"]
