"""Every variant (baselines and ablations) builds, computes its loss, samples, saves and loads."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from policy.diffusion import flow_paint
from policy.diffusion.checkpoint import load_policy, save_policy
from policy.diffusion.config import VARIANTS, ConfigError, VariantConfig, variant
from policy.diffusion.normalizer import Normalizer
from policy.diffusion.policy import DiffusionPolicy

sys.path.insert(0, str(Path(__file__).parent))
from test_diffusion_learning import TINY  # noqa: E402


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_variant_trains_and_loads(name, tmp_path):
    torch.set_num_threads(1)
    v = variant(name)
    a = np.zeros((8, 10))
    a[:, 3:9] = [1, 0, 0, 0, 1, 0]
    norm = Normalizer.fit(a, np.tile(a, (1, v.n_obs_poses + 1)))
    m = DiffusionPolicy(TINY, v, norm)
    b = 8
    batch = {
        "feats": torch.randn(b, v.n_obs_frames, 8, 4, 4),
        "proprio": torch.zeros(b, 10 * (v.n_obs_poses + 1)),
        "actions": torch.from_numpy(np.tile(a[:1], (b, 16, 1))).float(),
        "future_feats": torch.randn(b, 8, 4, 4),
        "episode": torch.tensor([0, 0, 0, 0, 1, 1, 1, 1]),
        "step": torch.tensor([0, 1, 5, 9, 0, 1, 5, 9]),
    }
    ls = m.loss(batch, torch.Generator().manual_seed(0))
    ls["loss"].backward()
    assert torch.isfinite(ls["loss"])
    assert (float(ls["contrastive"].detach()) > 0) == (v.contrastive_weight > 0)
    save_policy(tmp_path / name, m, {"flow": {"source": "labels"}}, fp16=True)
    got, cfg = load_policy(tmp_path / name, variant=name)
    assert got.variant == v and cfg["fp16"]
    out = got.sample(batch["feats"][:2], batch["proprio"][:2], torch.Generator().manual_seed(0))
    assert out.shape == (2, 16, 10)


def test_variant_table():
    assert variant("f2f_ap").anchor == "future" and variant("f2f_ap").image == "painted"
    assert variant("no_future_state").anchor == "now"
    assert variant("low_contrastive").contrastive_weight < variant("f2f_ap").contrastive_weight
    assert variant("no_contrastive").contrastive_weight == 0
    assert variant("two_points").num_keypoints == 2
    assert variant("green_lines").paint_style == "green"
    assert variant("mf_umi").n_obs_frames == 6
    with pytest.raises(ConfigError, match="unknown variant 'foo'; valid: umi"):
        variant("foo")
    with pytest.raises(ConfigError, match="needs painted images"):
        VariantConfig(name="x", contrastive_weight=1.0)
    with pytest.raises(ConfigError, match="action_offset"):
        VariantConfig(name="x", anchor="future")
    with pytest.raises(ValueError, match="unknown painter"):
        flow_paint.painter("crayon")


def test_paint_draws_only_valid_vectors():
    img = np.zeros((96, 96, 3), np.uint8)
    kp = np.array([[20.0, 20.0], [70.0, 70.0]])
    fl = np.array([[10.0, 0.0], [0.0, 10.0]])
    out = flow_paint.paint(img, kp, fl, valid=np.array([True, False]))
    assert out[20, 25].tolist() == [255, 0, 255]
    assert out[75, 70].sum() == 0 and img.sum() == 0
    g = flow_paint.paint(img, kp, fl, style="green")
    assert g[75, 70].tolist() == [0, 255, 0]
