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
