"""The flow-contrastive loss against a hand-computed example, temporal mask included."""

from __future__ import annotations

import math

import torch

from policy.diffusion.contrastive import flow_contrastive_loss, temporal_mask


def test_temporal_mask():
    ep = torch.tensor([0, 0, 0, 1])
    st = torch.tensor([0, 2, 5, 0])
    m = temporal_mask(ep, st, tau=4)
    want = torch.tensor(
        [
            [1, 0, 1, 1],  # d(0,1) = 2 < 4 masked; d(0,2) = 5 >= 4 kept; other episode kept
            [0, 1, 0, 1],  # d(1,2) = 3 masked
            [1, 0, 1, 1],
            [1, 1, 1, 1],
        ],
        dtype=torch.bool,
    )
    assert torch.equal(m, want)


def test_loss_by_hand():
    # orthonormal-ish unit vectors so the cosine similarities are easy to write down
    z_p = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    z_g = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    ep = torch.tensor([0, 0, 0])
    st = torch.tensor([0, 1, 10])  # 0 and 1 are too close to be negatives (tau = 4)
    T = 0.5
    got = flow_contrastive_loss(z_p, z_g, ep, st, temperature=T, tau=4)
    # s_ik = cos / T; rows: anchors z_p_i, columns z_g_k; masked (0,1) and (1,0)
    s = torch.tensor([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 0.0]]) / T
    keep = [[0, 2], [1, 2], [0, 1, 2]]

    def ell(mat):
        tot = 0.0
        for i in range(3):
            ks = keep[i]
            tot += -(mat[i, i] - math.log(sum(math.exp(mat[i, k]) for k in ks)))
        return tot / 3

    want = 0.5 * (ell(s) + ell(s.T))
    assert abs(float(got) - want) < 1e-5
    # without the mask the close pair would count as a negative and the loss would differ
    unmasked = flow_contrastive_loss(z_p, z_g, ep, torch.tensor([0, 10, 20]), temperature=T, tau=4)
    assert abs(float(unmasked) - want) > 1e-3
