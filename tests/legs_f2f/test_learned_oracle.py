"""The learned flow oracle: f2f_ap fed the ground-truth flow, labelled in the runtime from the
target's masks exactly as the dataset labels it, and painted the same way."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from legs_f2f.runtime.latency import parse_latency
from legs_f2f.runtime.learned_policy import (
    BundleError,
    LearnedPolicy,
    LearnedPolicyError,
    load_bundle,
)
from legs_f2f.runtime.modes import Mode, ModeConfig
from legs_f2f.runtime.policy_interface import ActionChunk, PolicyInput
from legs_f2f.runtime.runner import AsyncRunner, RunnerConfig
from legs_f2f.scenes import make_scene
from policy.diffusion import flow_paint
from policy.diffusion.checkpoint import CheckpointError, save_policy
from policy.diffusion.config import variant
from policy.diffusion.normalizer import Normalizer
from policy.diffusion.policy import DiffusionPolicy
from policy.flow_labels import label_episode

sys.path.insert(0, str(Path(__file__).parents[1] / "policy"))
from test_diffusion_adapter import _PointMass  # noqa: E402
from test_diffusion_learning import TINY  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CARROT_BUNDLE = ROOT / "checkpoints" / "policy" / "carrot_handover"
PAPER = parse_latency("0.125,0.2,0.05")
SIZE = (96, 96)  # the stores' frames
BIG = (160, 160)  # the untrained policy stays where the carrot is small: more pixels to label


def _tiny_checkpoint(d: Path, name: str = "f2f_ap", flow: dict | None = None) -> Path:
    """A painted checkpoint of the tiny test architecture (untrained weights)."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    a = rng.normal(scale=0.05, size=(64, 10))
    a[:, 3:9] += [1, 0, 0, 0, 1, 0]
    norm = Normalizer.fit(a, np.concatenate([a, a, a], axis=1))
    rec = {
        "source": "labels",
        "painter": flow_paint.PAINTER,
        "style": "pink",
        "num_keypoints": variant(name).num_keypoints,
        "keypoint_selection": flow_paint.KEYPOINT_SELECTION,
    }
    save_policy(d / name, DiffusionPolicy(TINY, variant(name), norm), {"flow": flow or rec})
    return d / name


class _Spy:
    """Wraps the learned oracle; keeps every input and the flow it labelled for it."""

    def __init__(self, inner: LearnedPolicy) -> None:
        self.inner = inner
        self.inputs: list[PolicyInput] = []
        self.flows: list[list[tuple[np.ndarray, ...]]] = []

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)

    def __call__(self, inp: PolicyInput) -> ActionChunk:
        chunk = self.inner(inp)
        self.inputs.append(inp)
        self.flows.append(self.inner.oracle_flows(inp))
        return chunk


@pytest.fixture(scope="module")
def carrot():
    s = make_scene("carrot_handover", robot="gripper")
    cfg = dataclasses.replace(s.config, timeout_s=2.0)
    s.close()
    s = make_scene("carrot_handover", robot="gripper", config=cfg)
    yield s
    s.close()


def _holding(pol: LearnedPolicy) -> LearnedPolicy:
    """The policy with the exact denoiser of one chunk that holds the anchor pose (open), in
    place of its untrained U-Net: the camera stays on the scene, whatever the frames show."""
    rel = np.zeros((16, 10))
    rel[:, 3:9] = [1, 0, 0, 0, 1, 0]
    rel[:, 9] = 0.08
    x0 = pol.model.normalizer.normalize_action(torch.from_numpy(rel).float())[None]
    pol.model.unet = _PointMass(x0, pol.model.ddim)
    return pol


def _run_oracle(
    scene, policy: LearnedPolicy, render: bool = True, size: tuple[int, int] = SIZE
) -> tuple[_Spy, object]:
    spy = _Spy(policy)
    mode = Mode(ModeConfig(name="oracle"), PAPER)
    res = AsyncRunner(scene, spy, mode, RunnerConfig(render=render, image_size=size)).run(0)
    return spy, res


def _check_labels_are_the_datasets(spy: _Spy, size: tuple[int, int] = SIZE) -> int:
    """Every call's labelled flow is ``label_episode`` (the recorder's labeller, H = 4) on
    the episode's masks; returns how many labels were valid."""
    last = spy.inputs[-1].future
    assert last.object_masks.shape[1:] == size and last.object_masks.dtype == bool
    lab = label_episode(last.object_masks, 4)
    n_valid = 0
    for inp, flows in zip(spy.inputs, spy.flows, strict=True):
        f = inp.future
        n = len(f.mask_timestamps)  # the history of this call is a prefix of the last one
        np.testing.assert_array_equal(f.mask_timestamps, last.mask_timestamps[:n])
        np.testing.assert_array_equal(f.object_masks, last.object_masks[:n])
        assert f.mask_timestamps[-1] == pytest.approx(f.t, abs=1e-6) == inp.t_anchor
        for t, (kp, fl, va) in zip(inp.obs.timestamps, flows, strict=True):
            i = int(np.flatnonzero(np.isclose(last.mask_timestamps, t, atol=1e-6, rtol=0))[0])
            np.testing.assert_array_equal(kp, lab.keypoints[i])
            np.testing.assert_array_equal(fl, lab.flow[i])
            np.testing.assert_array_equal(va, lab.valid[i])
            n_valid += int(va.sum())
    return n_valid


def test_oracle_labels_the_flow_as_the_dataset_does_tiny_checkpoint(carrot, tmp_path):
    torch.set_num_threads(1)
    pol = _holding(LearnedPolicy(_tiny_checkpoint(tmp_path), "oracle"))
    spy, res = _run_oracle(carrot, pol, size=BIG)
    assert res.stats.chunks >= 3 and res.stats.refused == 0
    assert np.median(res.stats.delay_s) == pytest.approx(0.4, abs=1e-9)  # waits for t+H
    n_valid = _check_labels_are_the_datasets(spy, BIG)
    assert n_valid >= 1  # the episode's labels are not all empty
    tracked = sum(int(np.any(kp != 0)) for fl in spy.flows for kp, _, _ in fl)
    assert tracked >= 4
    # a later episode starts the labeller afresh (reset): the same seed, the same labels
    spy2, _ = _run_oracle(carrot, pol, size=BIG)
    for a, b in zip(spy.flows, spy2.flows, strict=True):
        for x, y in zip(a, b, strict=True):
            for u, v in zip(x, y, strict=True):
                np.testing.assert_array_equal(u, v)


def test_oracle_refuses_without_masks_and_other_modes_render_none(carrot, tmp_path):
    torch.set_num_threads(1)
    pol = LearnedPolicy(_tiny_checkpoint(tmp_path), "oracle")
    with pytest.raises(LearnedPolicyError, match="render=True"):
        _run_oracle(carrot, pol, render=False)
    # with images but another mode the runner renders no masks (the cost stays as it was)
    seen = []

    class _Futures:
        def reset(self, seed: int) -> None:
            pass

        def __call__(self, inp: PolicyInput) -> ActionChunk:
            seen.append(inp.future)
            n = inp.chunk_len
            return ActionChunk(
                T_odom_tcp=np.repeat(inp.anchor_T_odom_tcp[None], n, 0),
                gripper_width=np.full(n, inp.anchor_gripper_width),
            )

    from legs_f2f.runtime.planners import make_provider

    for m in ("vlash", "f2f"):
        mode = Mode(ModeConfig(name=m), PAPER, make_provider(m))
        AsyncRunner(carrot, _Futures(), mode, RunnerConfig(render=True, image_size=SIZE)).run(0)
    assert seen and all(f is None or f.object_masks is None for f in seen)
    # a painted checkpoint needs no Flow2Future in oracle, but one in f2f; oracle takes none
    with pytest.raises(BundleError, match="needs a Flow2Future predictor"):
        LearnedPolicy(tmp_path / "f2f_ap", "f2f")
    with pytest.raises(BundleError, match="give no flow_source"):
        LearnedPolicy(tmp_path / "f2f_ap", "oracle", flow_source=lambda f: None)


def test_two_points_paints_the_first_two_keypoints_and_refuses_an_old_record(carrot, tmp_path):
    """two_points in oracle paints the first 2 of the labeller's 4 keypoints, as its training
    frames were painted (policy.diffusion.dataset.paint_frames with K = 2)."""
    torch.set_num_threads(1)
    pol = LearnedPolicy(_tiny_checkpoint(tmp_path, "two_points"), "oracle")
    spy, res = _run_oracle(carrot, pol)
    assert res.stats.chunks >= 3
    painted = []
    orig = pol._paint

    def spy_paint(image, kp, fl, *, style, valid):
        painted.append(len(kp))
        return orig(image, kp, fl, style=style, valid=valid)

    pol._paint = spy_paint
    pol.reset(0)
    pol(spy.inputs[0])
    assert painted and set(painted) == {2}
    # a two_points checkpoint trained before K took effect (it painted 4) is refused
    old = {"source": "flow2future", "painter": flow_paint.PAINTER, "num_keypoints": 4}
    _tiny_checkpoint(tmp_path / "old", "two_points", flow=old)
    with pytest.raises(BundleError, match="paints K = 2 keypoints.*trained painting 4"):
        LearnedPolicy(tmp_path / "old" / "two_points", "oracle")


def test_oracle_with_the_shipped_carrot_bundle(carrot):
    """The shipped bundle's f2f_ap as the flow oracle returns valid chunks on a short episode
    (the oracle needs no Flow2Future checkpoint, so a Flow2Future digest mismatch does not
    concern it)."""
    torch.set_num_threads(1)
    try:
        pol = load_bundle(CARROT_BUNDLE).policy_for_mode("oracle")
    except (BundleError, CheckpointError) as e:
        pytest.skip(f"the shipped carrot bundle refuses the oracle: {e}")
    spy, res = _run_oracle(carrot, pol)
    assert res.stats.chunks >= 3 and res.stats.refused == 0 and res.stats.actions_stale == 0
    _check_labels_are_the_datasets(spy)


def test_runtime_reads_its_inputs_without_attribute_probes():
    """The Policy interface is typed: no getattr / hasattr probing in legs_f2f.runtime."""
    import re

    probe = re.compile(r"(?<![\w.])(getattr|hasattr)\(")
    hits = [
        f"{p.name}:{i}"
        for p in sorted((ROOT / "legs_f2f" / "runtime").glob("*.py"))
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if probe.search(line)
    ]
    assert not hits, hits
