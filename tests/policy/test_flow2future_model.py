"""Flow2Future modules: configs, correlation volume, heatmap target, weighted K-means, shapes
and determinism of the network (both variants)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from policy.flow2future.config import CONFIGS, CPU, PAPER, ConfigError, Flow2FutureConfig
from policy.flow2future.correlation import local_correlation
from policy.flow2future.heatmap import cell_centres, heatmap_target, weighted_kmeans
from policy.flow2future.model import Flow2Future

TINY = Flow2FutureConfig(
    image_size=32,
    patch_size=8,
    dim=32,
    depth=1,
    heads=2,
    mlp_dim=64,
    stem_channels=8,
    decoder_channels=16,
    head_hidden=32,
)


def test_configs_are_validated():
    assert set(CONFIGS) == {"paper", "cpu"}
    assert (PAPER.image_size, PAPER.patch_size, PAPER.dim, PAPER.depth, PAPER.heads) == (
        224,
        16,
        384,
        8,
        8,
    )
    assert PAPER.mlp_dim == 1536 and PAPER.heatmap_size == 56 and PAPER.frames_per_token == 1
    assert CPU.n_frames == 6 and CPU.num_keypoints == 4 and CPU.horizon == 4
    for bad in (
        {"image_size": 60},
        {"patch_size": 6},
        {"frames_per_token": 4},
        {"dim": 30, "heads": 4},
        {"corr_radius": -1},
        {"mask_ratio": 1.0},
        {"n_frames": 1, "frames_per_token": 1},
        {"use_heatmap": 1},
    ):
        with pytest.raises(ConfigError):
            dataclasses.replace(CPU, **bad)
    assert Flow2FutureConfig.from_dict(CPU.to_dict()) == CPU
    with pytest.raises(ConfigError, match="unknown"):
        Flow2FutureConfig.from_dict({**CPU.to_dict(), "nope": 1})


def test_correlation_volume_matches_a_naive_loop():
    g = torch.Generator().manual_seed(0)
    f0, f1 = torch.randn(2, 5, 6, 7, generator=g), torch.randn(2, 5, 6, 7, generator=g)
    r = 2
    out = local_correlation(f0, f1, r)
    assert out.shape == (2, 25, 6, 7)
    ref = np.zeros(out.shape, np.float32)
    a0, a1 = f0.numpy(), f1.numpy()
    for b in range(2):
        for y in range(6):
            for x in range(7):
                i = 0
                for dy in range(-r, r + 1):
                    for dx in range(-r, r + 1):
                        yy, xx = y + dy, x + dx
                        if 0 <= yy < 6 and 0 <= xx < 7:
                            ref[b, i, y, x] = a0[b, :, y, x] @ a1[b, :, yy, xx] / 5**0.5
                        i += 1
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-5, atol=1e-5)
    # a map shifted by (dy, dx) = (1, -2) peaks at that displacement
    f = torch.randn(2, 64, 6, 7, generator=g)
    shifted = torch.roll(f, shifts=(-1, 2), dims=(2, 3))  # shifted[y, x] = f[y + 1, x - 2]
    c = local_correlation(f, shifted, r)[:, :, 1:-2, 2:-2]
    assert (c.argmax(1) == (-1 + 2) * 5 + (2 + 2)).float().mean() > 0.95
    with pytest.raises(ValueError):
        local_correlation(f0, f1[:, :4], r)


def test_heatmap_target_peaks_at_tracked_keypoints():
    kp = torch.tensor([[[10.0, 20.0], [50.0, 30.0]], [[5.0, 5.0], [0.0, 0.0]]])
    tracked = torch.tensor([[True, True], [False, False]])
    t = heatmap_target(kp, tracked, size=16, stride=4, sigma=1.0)
    assert t.shape == (2, 16, 16)
    torch.testing.assert_close(t[0].sum(), torch.tensor(1.0))
    assert float(t[1].abs().sum()) == 0.0  # nothing tracked: no target
    # the two peaks are at the cells containing the keypoints, equal in mass
    cells = cell_centres(16, 4)
    top2 = cells[t[0].flatten().topk(2).indices]
    assert {tuple(c) for c in (top2 // 4).int().tolist()} == {(2, 5), (12, 7)}


def test_weighted_kmeans_finds_blob_centres_deterministically():
    rng = np.random.default_rng(0)
    cells = cell_centres(32, 2).numpy()
    centres = np.array([[10.0, 12.0], [50.0, 14.0], [20.0, 50.0], [48.0, 46.0]])
    mass = np.zeros(32 * 32)
    for c, w in zip(centres, (1.0, 0.5, 2.0, 0.8), strict=True):
        mass += w * np.exp(-((cells - c) ** 2).sum(1) / (2 * 3.0**2))
    mass += 0.001 * rng.random(mass.shape)  # a faint background
    prob = torch.tensor(mass / mass.sum(), dtype=torch.float32).view(1, 32, 32)
    got = weighted_kmeans(prob, 4, stride=2, iters=10).numpy()[0]
    d = np.linalg.norm(got[:, None] - centres[None], axis=-1)
    assert np.sort(d.min(0)).max() < 0.5  # every blob found within half a pixel
    again = weighted_kmeans(prob.clone(), 4, stride=2, iters=10).numpy()[0]
    np.testing.assert_array_equal(got, again)
    # a one-hot map: all K centres on its cell, no NaN
    one = torch.zeros(1, 8, 8)
    one[0, 3, 5] = 1.0
    c = weighted_kmeans(one, 4, stride=4)
    assert torch.isfinite(c).all()


def _batch(cfg: Flow2FutureConfig, b: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    s, k = cfg.image_size, cfg.num_keypoints
    return {
        "frames": torch.randint(0, 256, (b, cfg.n_frames, 3, s, s), generator=g).to(torch.uint8),
        "keypoints": torch.rand(b, k, 2, generator=g) * (s - 1),
        "flow": torch.randn(b, k, 2, generator=g),
        "valid": torch.rand(b, k, generator=g) > 0.3,
        "tracked": torch.rand(b, k, generator=g) > 0.2,
    }


@pytest.mark.parametrize("use_heatmap", [True, False], ids=["heatmap", "wo_heatmap"])
@pytest.mark.parametrize("cfg", [TINY, CPU], ids=["tiny", "cpu"])
def test_network_shapes_and_determinism(cfg: Flow2FutureConfig, use_heatmap: bool):
    torch.set_num_threads(1)
    cfg = dataclasses.replace(cfg, use_heatmap=use_heatmap)
    torch.manual_seed(0)
    a = Flow2Future(cfg, flow_scale=2.0)
    torch.manual_seed(0)
    b = Flow2Future(cfg, flow_scale=2.0)
    batch = _batch(cfg, 3, 1)
    pa, pb = a.predict(batch["frames"]), b.predict(batch["frames"])
    k, h = cfg.num_keypoints, cfg.heatmap_size
    assert pa.keypoints.shape == (3, k, 2) and pa.flow.shape == (3, k, 2)
    assert pa.valid_prob.shape == (3, k)
    assert (pa.heatmap is None) == (not use_heatmap)
    if use_heatmap:
        assert pa.heatmap.shape == (3, h, h)
        torch.testing.assert_close(pa.heatmap.sum((1, 2)), torch.ones(3))
    torch.testing.assert_close(pa.keypoints, pb.keypoints, rtol=0, atol=0)
    torch.testing.assert_close(pa.flow, pb.flow, rtol=0, atol=0)
    assert (pa.keypoints >= -0.5).all() and (pa.keypoints <= cfg.image_size - 0.5).all()
    la, ta = a.loss(batch, torch.Generator().manual_seed(5))
    lb, _ = b.loss(batch, torch.Generator().manual_seed(5))
    assert torch.isfinite(la) and float(la.detach()) == float(lb.detach())
    want = {"offset", "flow", "valid", "recon"} | ({"heatmap"} if use_heatmap else set())
    assert set(ta) == want
    la.backward()
    assert all(p.grad is not None for p in a.parameters() if p.requires_grad)
    with pytest.raises(ValueError, match="frames must be"):
        a.predict(batch["frames"][:, 1:])


def test_paper_config_builds_and_tokenises():
    torch.manual_seed(0)
    m = Flow2Future(PAPER)
    x = torch.zeros(1, 6, 3, 224, 224)
    assert m.tubelets(x).shape == (1, 6 * 196, 768)
    assert m.pos.shape == (6 * 196, 384)
    n = sum(p.numel() for p in m.parameters())
    assert 10e6 < n < 30e6  # a ViT-S sized encoder
