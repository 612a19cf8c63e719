"""The DDIM sampler recovers a known trajectory distribution, and RTC guidance holds a prefix."""

from __future__ import annotations

import torch

from policy.diffusion.scheduler import DDIM


def _exact_eps(ddim: DDIM, mu: torch.Tensor, sigma: float):
    """The optimal ε-predictor for x_0 ~ N(mu, sigma² I): E[ε | x_k] in closed form."""

    def eps(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        a = ddim.alphas_cumprod[k].view(-1, 1, 1)
        return (x - a.sqrt() * mu) * (1 - a).sqrt() / (a * sigma**2 + 1 - a)

    return eps


def test_ddim_recovers_a_gaussian_trajectory_distribution():
    ddim = DDIM(100, 16, clip=10.0)
    n = 16
    mu = torch.linspace(-0.5, 0.5, n).view(1, n, 1)  # a ramp trajectory
    sigma = 0.1
    g = torch.Generator().manual_seed(0)
    x = ddim.sample(_exact_eps(ddim, mu, sigma), (4000, n, 1), g)
    assert (x.mean(0) - mu[0]).abs().max() < 0.01
    # DDIM is a first-order solver: 16 steps shrink the spread a little (about 25 % here),
    # 100 steps much less
    assert 0.65 * sigma < float(x.std(0).mean()) < 1.05 * sigma
    fine = DDIM(100, 100, clip=10.0)
    x = fine.sample(_exact_eps(fine, mu, sigma), (4000, n, 1), torch.Generator().manual_seed(0))
    assert 0.88 * sigma < float(x.std(0).mean()) < 1.05 * sigma


def test_ddim_with_sample_prediction():
    ddim = DDIM(100, 16, clip=10.0, prediction="sample")
    n, sigma = 16, 0.1
    mu = torch.linspace(-0.5, 0.5, n).view(1, n, 1)

    def x0_model(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:  # E[x_0 | x_k]
        a = ddim.alphas_cumprod[k].view(-1, 1, 1)
        return mu + a.sqrt() * sigma**2 / (a * sigma**2 + 1 - a) * (x - a.sqrt() * mu)

    x = ddim.sample(x0_model, (4000, n, 1), torch.Generator().manual_seed(0))
    assert (x.mean(0) - mu[0]).abs().max() < 0.01
    assert 0.65 * sigma < float(x.std(0).mean()) < 1.05 * sigma


def test_training_corruption_matches_the_schedule():
    ddim = DDIM(100, 16)
    x0 = torch.ones(3, 4, 2)
    eps = torch.zeros_like(x0)
    k = torch.tensor([0, 50, 99])
    xk = ddim.add_noise(x0, eps, k)
    want = ddim.alphas_cumprod[k].sqrt().view(-1, 1, 1)
    torch.testing.assert_close(xk, want.expand_as(x0))
    assert ddim.timesteps.tolist()[0] > ddim.timesteps.tolist()[-1] == 0
    assert len(ddim.timesteps) == 16


def test_guidance_freezes_the_prefix():
    ddim = DDIM(100, 16, clip=10.0)
    n = 16
    mu = torch.zeros(1, n, 1)
    guide = torch.full((2, n, 1), 0.7)
    w = torch.zeros(2, n)
    w[:, :4] = 1.0
    w[:, 4:8] = 0.5
    x = ddim.sample(
        _exact_eps(ddim, mu, 0.05), (2, n, 1), torch.Generator().manual_seed(1), guide, w
    )
    torch.testing.assert_close(x[:, :4], guide[:, :4])
    # the guided middle lies between the free value (~0) and the guide
    assert float(x[:, 4:8].mean()) > 0.2
    assert float(x[:, 12:].abs().max()) < 0.3
