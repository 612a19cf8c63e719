"""Checkpoints, bundles and the runtime adapter of the learned policy."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from legs_f2f.runtime.learned_policy import BundleError, LearnedPolicyError, load_bundle
from legs_f2f.runtime.obs_buffer import Observation, ObservationBuffer
from legs_f2f.runtime.policy_interface import ActionChunk, PolicyInput
from policy import rot6d
from policy.diffusion.checkpoint import CheckpointError, load_policy, save_policy
from policy.diffusion.config import variant
from policy.diffusion.normalizer import Normalizer
from policy.diffusion.policy import DiffusionPolicy

sys.path.insert(0, str(Path(__file__).parent))
from test_diffusion_learning import TINY  # noqa: E402


def _save(d: Path, name: str, flow: dict | None = None) -> DiffusionPolicy:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    a = rng.normal(scale=0.05, size=(64, 10))
    a[:, 3:9] += [1, 0, 0, 0, 1, 0]
    norm = Normalizer.fit(a, np.concatenate([a, a, a], axis=1))
    m = DiffusionPolicy(TINY, variant(name), norm)
    save_policy(d / name, m, {"flow": flow or {"source": None}})
    return m


def _window(shift: np.ndarray):
    """A recorded window of 2 frames (the robot moving 1 cm in x), moved by ``shift``."""
    rng = np.random.default_rng(3)
    buf = ObservationBuffer()
    for i in range(2):
        T = rot6d.pose_to_matrix(np.array([0.3 + 0.01 * i, 0.0, 0.4]), np.array([0.0, 0.2, 0.0]))
        buf.push(
            Observation(
                t_capture=0.1 * i,
                t_arrival=0.1 * i,
                T_odom_tcp=shift @ T,
                gripper_width=0.08,
                image=rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
            )
        )
    return buf.window(1.0, 2)


def _input(mode: str, window, anchor_offset: int = 0) -> PolicyInput:
    return PolicyInput(
        mode=mode,
        obs=window,
        dt=0.1,
        horizon=4,
        chunk_len=16,
        t_anchor=window.t + 0.1 * anchor_offset,
        anchor_T_odom_tcp=window.T_odom_tcp[-1],
        anchor_gripper_width=0.08,
    )


def test_checkpoint_round_trip_and_refusals(tmp_path):
    m = _save(tmp_path, "umi")
    got, cfg = load_policy(tmp_path / "umi", variant="umi")
    for (k, a), b in zip(m.state_dict().items(), got.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, msg=k)
    assert cfg["variant"]["name"] == "umi" and cfg["normalizer"]["action_scale"]
    with pytest.raises(CheckpointError, match="variant 'umi', expected 'vlash'"):
        load_policy(tmp_path / "umi", variant="vlash")
    with pytest.raises(CheckpointError, match="Flow2Future"):
        load_policy(tmp_path / "umi", flow2future_digest="abc")
    w = tmp_path / "umi" / "model.safetensors"
    w.write_bytes(w.read_bytes()[:-8] + b"\0" * 8)
    with pytest.raises(CheckpointError, match="sha256"):
        load_policy(tmp_path / "umi")
    with pytest.raises(CheckpointError, match="holds no policy checkpoint"):
        load_policy(tmp_path / "nothing")


def test_bundle_errors(tmp_path):
    with pytest.raises(BundleError, match="not a directory"):
        load_bundle(tmp_path / "missing")
    with pytest.raises(BundleError, match="holds no checkpoint"):
        load_bundle(tmp_path)
    _save(tmp_path, "umi")
    _save(tmp_path, "f2f_ap", {"source": "labels"})
    b = load_bundle(tmp_path)
    assert set(b.variants) == {"umi", "f2f_ap"}
    with pytest.raises(BundleError, match="no 'vlash' checkpoint.*mode 'vlash'"):
        b.policy_for_mode("vlash")
    with pytest.raises(BundleError, match="unknown mode"):
        b.policy_for_mode("teleport")
    with pytest.raises(BundleError, match="ground-truth flow labels"):
        b.policy_for_mode("f2f")
    # the oracle paints the ground-truth flow: no Flow2Future checkpoint needed
    assert b.policy_for_mode("oracle").mode == "oracle"


class _PointMass(torch.nn.Module):
    """The exact denoiser for a single known chunk (stands in for a trained U-Net, so the
    adapter's output is known in closed form)."""

    def __init__(self, x0: torch.Tensor, ddim) -> None:
        super().__init__()
        self.x0, self.ac, self.pred = x0, ddim.alphas_cumprod, ddim.prediction

    def forward(self, x, k, cond):
        if self.pred == "sample":
            return self.x0.expand_as(x)
        a = self.ac[k].view(-1, 1, 1)
        return (x - a.sqrt() * self.x0) / (1 - a).sqrt()


def _known_chunk() -> np.ndarray:
    """(16, 10) a 10 cm line in x with a slow yaw, gripper closing."""
    s = np.linspace(0, 1, 16)
    T = rot6d.pose_to_matrix(np.c_[0.1 * s, 0 * s, 0 * s], np.c_[0 * s, 0 * s, 0.3 * s])
    return np.c_[rot6d.matrix_to_pose9(T), 0.08 * (1 - s)]


def test_adapter_returns_a_chunk_in_odom(tmp_path):
    torch.set_num_threads(1)
    _save(tmp_path, "umi")
    _save(tmp_path, "vlash")
    b = load_bundle(tmp_path)
    pol = b.policy_for_mode("sync")
    rel = _known_chunk()
    x0 = pol.model.normalizer.normalize_action(torch.from_numpy(rel).float())[None]
    pol.model.unet = _PointMass(x0, pol.model.ddim)
    pol.reset(7)
    w0 = _window(np.eye(4))
    c0 = pol(_input("sync", w0))
    assert isinstance(c0, ActionChunk) and len(c0) == 16
    assert np.all(c0.gripper_width >= 0)
    # the chunk is in odom: moving the whole recorded window moves the chunk with it
    X = rot6d.pose_to_matrix(np.array([1.0, -2.0, 0.1]), np.array([0.0, 0.0, 1.2]))
    pol.reset(7)
    c1 = pol(_input("sync", _window(X)))
    np.testing.assert_allclose(c1.T_odom_tcp, X @ c0.T_odom_tcp, atol=1e-4)
    np.testing.assert_allclose(c1.gripper_width, c0.gripper_width, atol=1e-5)
    # and it is the known relative chunk put on the anchor (the newest frame's pose)
    want = rot6d.absolute(w0.T_odom_tcp[-1], rot6d.pose9_to_matrix(rel[:, :9]))
    np.testing.assert_allclose(c0.T_odom_tcp, want, atol=1e-4)
    np.testing.assert_allclose(c0.gripper_width, rel[:, 9], atol=1e-5)
    # a variant trained for actions from t+H refuses a mode that asks from t
    v = b.policy_for_mode("vlash")
    v.model.unet = _PointMass(x0, v.model.ddim)
    with pytest.raises(LearnedPolicyError, match=r"t\+4 steps; mode 'vlash' asks from t\+0"):
        v(dataclasses.replace(_input("vlash", w0)))
    assert len(v(_input("vlash", w0, anchor_offset=4))) == 16


def test_anchor_width_variant_reads_the_anchors_width_and_round_trips(tmp_path):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    a = rng.normal(scale=0.05, size=(64, 10))
    a[:, 3:9] += [1, 0, 0, 0, 1, 0]
    norm = Normalizer.fit(a, np.concatenate([a, a, a], axis=1))
    v = dataclasses.replace(variant("vlash"), anchor_width=True)
    save_policy(tmp_path / "vlash", DiffusionPolicy(TINY, v, norm), {"flow": {"source": None}})
    _save(tmp_path, "umi")
    pol = load_bundle(tmp_path).policy_for_mode("vlash")
    assert pol.model.variant.anchor_width
    seen = []
    sample = pol.model.sample

    def spy(feats, proprio, *rest):  # noqa: ANN001, ANN202
        seen.append(proprio[0, -1].item())
        return sample(feats, proprio, *rest)

    pol.model.sample = spy
    w0 = _window(np.eye(4))  # measured widths 0.08
    for g in (0.0, 0.05):
        pol.reset(7)
        pol(dataclasses.replace(_input("vlash", w0, anchor_offset=4), anchor_gripper_width=g))
    assert seen == pytest.approx([0.0, 0.05])
    # without the option the newest measured width stands there whatever the anchor's is
    _save(tmp_path, "vlash")
    pol = load_bundle(tmp_path).policy_for_mode("vlash")
    seen.clear()
    sample = pol.model.sample
    pol.model.sample = spy
    pol(dataclasses.replace(_input("vlash", w0, anchor_offset=4), anchor_gripper_width=0.0))
    assert seen == pytest.approx([0.08])


def test_noise_per_call_is_fresh_and_replays_after_a_reset(tmp_path):
    torch.set_num_threads(1)
    _save(tmp_path, "umi")
    b = load_bundle(tmp_path)
    w0 = _window(np.eye(4))

    def two(pol):  # noqa: ANN001, ANN202
        pol.reset(3)
        return [pol(_input("sync", w0)).T_odom_tcp for _ in range(2)]

    a, b1 = two(b.policy_for_mode("sync")), two(b.policy_for_mode("sync"))
    assert not np.allclose(a[0], a[1])  # "call" (the default): each call samples afresh
    np.testing.assert_array_equal(a[0], b1[0])  # and a reset replays the same draws
    np.testing.assert_array_equal(a[1], b1[1])
    e = two(b.policy_for_mode("sync", noise="episode"))
    np.testing.assert_array_equal(e[0], e[1])  # "episode": the same noise at every call
    with pytest.raises(BundleError, match="noise must be one of"):
        b.policy_for_mode("sync", noise="fresh")


def test_release_confirm_holds_a_held_close_until_calls_in_a_row_ask(tmp_path):
    """A future-anchored chunk that opens fingers the running command holds shut on something
    is followed only at the ``release_confirm``-th call in a row that asks (the carrot drops:
    a single sampled "open" at a chunk seam let go of a held carrot)."""
    torch.set_num_threads(1)
    _save(tmp_path, "umi")
    _save(tmp_path, "vlash")
    b = load_bundle(tmp_path)
    s = np.linspace(0, 1, 16)
    T = rot6d.pose_to_matrix(np.c_[0.1 * s, 0 * s, 0 * s], np.c_[0 * s, 0 * s, 0 * s])
    opening = np.c_[rot6d.matrix_to_pose9(T), np.full(16, 0.08)]  # the policy says "open"

    def held(width: float, anchor: float) -> PolicyInput:
        w = _window(np.eye(4))
        w = dataclasses.replace(w, gripper_width=np.full(len(w), width))
        return dataclasses.replace(_input("vlash", w, anchor_offset=4), anchor_gripper_width=anchor)

    def policy(k: int):  # noqa: ANN202
        pol = b.policy_for_mode("vlash", release_confirm=k)
        x0 = pol.model.normalizer.normalize_action(torch.from_numpy(opening).float())[None]
        pol.model.unet = _PointMass(x0, pol.model.ddim)
        pol.reset(7)
        return pol

    # k = 1 follows every chunk as sampled: the held carrot is let go at once
    assert policy(1)(held(0.024, 0.0)).gripper_width.min() > 0.07
    pol = policy(2)
    first = pol(held(0.024, 0.0))  # fingers shut on the carrot, the anchor shut
    np.testing.assert_array_equal(first.gripper_width, 0.0)  # held at the anchor's width
    assert pol(held(0.024, 0.0)).gripper_width.min() > 0.07  # the second ask in a row opens
    pol.reset(7)  # a new episode counts afresh
    assert pol(held(0.024, 0.002)).gripper_width.max() == pytest.approx(0.002)
    # a close that shut on nothing or is not seen to have stopped on an object yet, or a
    # running command that is open, is not held
    assert policy(2)(held(0.0, 0.0)).gripper_width.min() > 0.07
    assert policy(2)(held(0.08, 0.0)).gripper_width.min() > 0.07
    assert policy(2)(held(0.024, 0.08)).gripper_width.min() > 0.07
    # a variant anchored on s(t) has no running command to keep
    pol = b.policy_for_mode("sync", release_confirm=2)
    x0 = pol.model.normalizer.normalize_action(torch.from_numpy(opening).float())[None]
    pol.model.unet = _PointMass(x0, pol.model.ddim)
    w = dataclasses.replace(_window(np.eye(4)), gripper_width=np.full(2, 0.024))
    sync_in = dataclasses.replace(_input("sync", w), anchor_gripper_width=0.0)
    assert pol(sync_in).gripper_width.min() > 0.07
    with pytest.raises(BundleError, match="release_confirm must be an int >= 1"):
        b.policy_for_mode("vlash", release_confirm=0)


class _Modes(torch.nn.Module):
    """The exact denoiser of sample b in a batch being chunk ``x0s[b % len(x0s)]``: a policy
    with several modes, each candidate drawing one of them."""

    def __init__(self, x0s: list[torch.Tensor], ddim) -> None:
        super().__init__()
        self.x0s, self.ac, self.pred = x0s, ddim.alphas_cumprod, ddim.prediction

    def forward(self, x, k, cond):
        x0 = torch.cat([self.x0s[b % len(self.x0s)] for b in range(len(x))])
        if self.pred == "sample":
            return x0
        a = self.ac[k].view(-1, 1, 1)
        return (x - a.sqrt() * x0) / (1 - a).sqrt()


def test_candidates_keep_the_chunk_closest_to_the_previous_one(tmp_path):
    """Of the chunks sampled in one call, the one whose positions stay closest to the previous
    chunk over the times both cover is returned: a policy that would go in and back out of the
    grasp on alternate calls keeps to one of them."""
    torch.set_num_threads(1)
    _save(tmp_path, "umi")
    _save(tmp_path, "vlash")
    b = load_bundle(tmp_path)
    s = np.linspace(0, 1, 16)

    def chunk(dx: float) -> np.ndarray:  # a line of dx in x, fingers open
        T = rot6d.pose_to_matrix(np.c_[dx * s, 0 * s, 0 * s], np.c_[0 * s, 0 * s, 0 * s])
        return np.c_[rot6d.matrix_to_pose9(T), np.full(16, 0.08)]

    inp = _input("vlash", _window(np.eye(4)), anchor_offset=4)

    def policy(k: int, modes: list[float]):  # noqa: ANN202
        pol = b.policy_for_mode("vlash", candidates=k, selection="consistent")
        norm = pol.model.normalizer
        x0s = [norm.normalize_action(torch.from_numpy(chunk(d)).float())[None] for d in modes]
        pol.model.unet = _Modes(x0s, pol.model.ddim)
        pol.reset(3)
        return pol

    pol = policy(3, [0.10, -0.10, 0.02])
    first = pol(inp).T_odom_tcp[:, 0, 3]  # no previous chunk: the first sample
    x0 = inp.anchor_T_odom_tcp[0, 3]
    np.testing.assert_allclose(first[-1] - x0, 0.10, atol=2e-3)
    pol.model.unet.x0s = pol.model.unet.x0s[::-1]  # the next call: modes in another order
    again = pol(inp).T_odom_tcp[:, 0, 3]
    np.testing.assert_allclose(again[-1] - x0, 0.10, atol=2e-3)  # kept to "+10 cm"
    one = policy(1, [-0.10])  # one candidate: the sample as drawn
    np.testing.assert_allclose(one(inp).T_odom_tcp[-1, 0, 3] - x0, -0.10, atol=2e-3)
    with pytest.raises(BundleError, match="candidates must be an int >= 1"):
        b.policy_for_mode("vlash", candidates=0)


def test_medoid_selection_keeps_the_majoritys_chunk(tmp_path):
    """``selection="medoid"`` returns the candidate closest on average to the others (the
    mode most samples agree on), from the first call on; ``both`` adds the distance to the
    previous chunk; an unknown selection is a clear error."""
    torch.set_num_threads(1)
    _save(tmp_path, "umi")
    _save(tmp_path, "vlash")
    b = load_bundle(tmp_path)
    s = np.linspace(0, 1, 16)

    def chunk(dx: float) -> np.ndarray:
        T = rot6d.pose_to_matrix(np.c_[dx * s, 0 * s, 0 * s], np.c_[0 * s, 0 * s, 0 * s])
        return np.c_[rot6d.matrix_to_pose9(T), np.full(16, 0.08)]

    inp = _input("vlash", _window(np.eye(4)), anchor_offset=4)
    x0 = inp.anchor_T_odom_tcp[0, 3]

    def policy(selection: str, modes: list[float]):  # noqa: ANN202
        pol = b.policy_for_mode("vlash", candidates=len(modes), selection=selection)
        norm = pol.model.normalizer
        x0s = [norm.normalize_action(torch.from_numpy(chunk(d)).float())[None] for d in modes]
        pol.model.unet = _Modes(x0s, pol.model.ddim)
        pol.reset(3)
        return pol

    modes = [0.10, -0.10, 0.02, 0.03, 0.025]
    pol = policy("medoid", modes)
    np.testing.assert_allclose(pol(inp).T_odom_tcp[-1, 0, 3] - x0, 0.025, atol=2e-3)
    # the majority's chunk again although the previous chunk was closer to another
    pol.model.unet.x0s = pol.model.unet.x0s[::-1]
    np.testing.assert_allclose(pol(inp).T_odom_tcp[-1, 0, 3] - x0, 0.025, atol=2e-3)
    # "both": from the first call on the medoid; then the distance to the previous chunk
    # (at -3 cm) outweighs a majority that went elsewhere (+10 cm), which "medoid" follows
    for selection, kept in (("both", -0.03), ("medoid", 0.10)):
        pol = policy(selection, [0.10, 0.10, -0.03, -0.03, -0.03])
        np.testing.assert_allclose(pol(inp).T_odom_tcp[-1, 0, 3] - x0, -0.03, atol=2e-3)
        norm = pol.model.normalizer
        pol.model.unet.x0s = [
            norm.normalize_action(torch.from_numpy(chunk(d)).float())[None]
            for d in (-0.03, 0.10, 0.10, 0.10, 0.11)
        ]
        np.testing.assert_allclose(pol(inp).T_odom_tcp[-1, 0, 3] - x0, kept, atol=2e-3)
    pol = policy("consistent", [0.10, -0.10, 0.02])
    np.testing.assert_allclose(pol(inp).T_odom_tcp[-1, 0, 3] - x0, 0.10, atol=2e-3)
    with pytest.raises(BundleError, match="selection must be one of"):
        b.policy_for_mode("vlash", selection="best")
