"""The action / proprio normaliser: position by range, rot6d untouched, gripper fixed."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policy.diffusion.normalizer import GRIPPER_MAX, Normalizer, NormalizerError


def _data(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    a = np.zeros((500, 10))
    a[:, 0] = rng.uniform(-0.2, 0.4, 500)  # x varies 60 cm
    a[:, 1] = rng.uniform(-1e-4, 1e-4, 500)  # y barely varies
    a[:, 2] = rng.uniform(0.0, 0.1, 500)
    a[:, 3:9] = [1, 0, 0, 0, 1, 0]
    a[:, 3] -= rng.uniform(0, 1e-4, 500)  # a rot6d dimension that barely varies
    a[:, 9] = rng.choice([0.0, 0.08], 500)
    return a, np.concatenate([a, a], axis=1)


def test_ranges_and_round_trip():
    a, p = _data(np.random.default_rng(0))
    n = Normalizer.fit(a, p)
    x = n.normalize_action(torch.from_numpy(a))
    assert x[:, 0].min() >= -1 - 1e-9 and x[:, 0].max() <= 1 + 1e-9
    assert x[:, 0].max() - x[:, 0].min() > 1.99
    assert x[:, 1].abs().max() < 0.02  # the half-range floor keeps a flat dim from blowing up
    np.testing.assert_allclose(x[:, 3:9].numpy(), a[:, 3:9])  # rot6d as is
    np.testing.assert_allclose(x[:, 9].numpy(), a[:, 9] / GRIPPER_MAX * 2 - 1)  # fixed range
    np.testing.assert_allclose(n.unnormalize_action(x).numpy(), a, atol=1e-12)
    assert n.normalize_proprio(torch.from_numpy(p)).shape == (500, 20)
    m = Normalizer.from_dict(n.to_dict())
    np.testing.assert_allclose(m.action_scale, n.action_scale)


def test_bad_input():
    with pytest.raises(NormalizerError, match="actions"):
        Normalizer.fit(np.zeros((5, 9)), np.zeros((5, 20)))
    with pytest.raises(NormalizerError, match="missing"):
        Normalizer.from_dict({"action_offset": [0] * 10})


def test_rotation_floor_scales_rot6d_by_at_most_its_inverse():
    a, p = _data(np.random.default_rng(0))
    n = Normalizer.fit(a, p, rot_half_range=0.1)
    x = n.normalize_action(torch.from_numpy(a))
    # a rot6d dim that barely varies: centred on its range, gain 1 / 0.1
    np.testing.assert_allclose(n.action_scale[3:9], 10.0)
    assert x[:, 3].abs().max() < 1e-3
    np.testing.assert_allclose(n.unnormalize_action(x).numpy(), a, atol=1e-12)
    # a rot6d dim that spans more than the floor: min-max to [-1, 1]
    b = a.copy()
    b[:, 4] = np.linspace(-1, 1, 500)
    m = Normalizer.fit(b, p, rot_half_range=0.1)
    y = m.normalize_action(torch.from_numpy(b))
    assert y[:, 4].min() == pytest.approx(-1) and y[:, 4].max() == pytest.approx(1)
    with pytest.raises(NormalizerError, match="rot_half_range"):
        Normalizer.fit(a, p, rot_half_range=0.0)
