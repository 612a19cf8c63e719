"""Relabelled (DAgger) steps take their action targets and s(t+H) anchor from the expert's plan."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from policy import rot6d
from policy.diffusion.config import ArchConfig, variant
from policy.diffusion.dataset import (
    DatasetError,
    Episodes,
    SampleSet,
    action_targets,
    future_label_horizon,
)


def _episodes() -> Episodes:
    n, e = 20, 2  # two episodes of 10 frames; the second one relabelled
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = np.arange(n) * 0.01  # recorded motion along x
    start = np.repeat([0, 10], 10)
    plan = np.full((n, 20, 10), np.nan, np.float32)
    k = np.arange(20)
    for i in range(10, n):  # the expert's plan: from the measured pose, along y
        Tp = np.tile(T[i], (20, 1, 1))
        Tp[:, 1, 3] = 0.02 * k
        plan[i] = np.concatenate([rot6d.matrix_to_pose9(Tp), np.full((20, 1), 0.03)], -1)
    return Episodes(
        images=np.zeros((n, 8, 8, 3), np.uint8),
        T=T,
        width=np.full(n, 0.08),
        width_cmd=np.full(n, 0.08),
        start=start,
        end=start + 10,
        episode=np.repeat(np.arange(e), 10),
        step=np.tile(np.arange(10), e),
        split=np.zeros(n, bool),
        flow_keypoints=None,
        flow=None,
        flow_valid=None,
        object_mask=None,
        gripper_mask=None,
        scenes=["x"],
        digest="-",
        expert_chunk=plan,
    )


def test_labelled_steps_use_the_plan_and_the_others_the_recorded_motion() -> None:
    ep = _episodes()
    assert ep.labelled.tolist() == [False] * 10 + [True] * 10
    arch = ArchConfig(name="cpu")
    f = torch.zeros(len(ep), 1, 1, 1)
    for name in ("umi", "vlash"):
        v = variant(name)
        if v.anchor == "future":  # with the (optional) cold-start samples
            v = dataclasses.replace(v, cold_start_steps=4)
        ss = SampleSet(ep, v, arch, f, f)
        off = v.action_offset_steps
        # an unlabelled step: the recorded motion (x) relative to the recorded anchor
        i = 6  # after the cold-start steps
        j = np.minimum(i + off + np.arange(16), 9)
        a = min(i + (v.horizon if v.anchor == "future" else 0), 9)
        want = action_targets(ep.T[a], ep.T[j], ep.width_cmd[j])
        np.testing.assert_allclose(ss.actions[i].numpy(), want, atol=1e-6)
        # a labelled step: the plan's points off.. (y), relative to its point H (vlash) or
        # to the measured pose (umi); the commanded width is the plan's
        i = 16
        got = ss.actions[i].numpy()
        k = np.minimum(off + np.arange(16), 19)
        y0 = 0.02 * v.horizon if v.anchor == "future" else 0.0
        np.testing.assert_allclose(got[:, 1], 0.02 * k - y0, atol=1e-6)
        np.testing.assert_allclose(got[:, 0], 0.0, atol=1e-6)
        np.testing.assert_allclose(got[:, 9], 0.03, atol=1e-6)
        # a future-anchored variant's first steps are trained as a run's first inference:
        # s(t+H) is the pose at t, the actions the demonstration's (or the plan's) from t
        if v.anchor == "future":
            i = 1
            j = np.minimum(i + np.arange(16), 9)
            want = action_targets(ep.T[i], ep.T[j], ep.width_cmd[j])
            np.testing.assert_allclose(ss.actions[i].numpy(), want, atol=1e-6)
            got = ss.actions[11].numpy()  # a relabelled first step: the plan from its point 0
            np.testing.assert_allclose(got[:, 1], 0.02 * np.arange(16), atol=1e-6)


def test_future_labels_give_a_future_variant_its_own_anchor_and_the_plan_from_it() -> None:
    ep = _episodes()
    n = len(ep)
    H = 4
    m = H + 1 + 20
    fut = np.full((n, m, 10), np.nan, np.float32)
    k = np.arange(20)
    R_drift = rot6d.pose_to_matrix(np.zeros(3), np.array([0.0, 0.0, 0.2]))[:3, :3]  # 11°
    for i in range(10, n):
        Tp = np.tile(ep.T[i], (m, 1, 1))
        Tp[: H + 1, 2, 3] = 0.001 * np.arange(H + 1)  # the slow command to t+H, and its anchor
        Tp[H, :3, :3] = R_drift  # that anchor drifted in orientation
        Tp[H + 1 :, 2, 3] = 0.001 * H  # the plan from it: along y, the expert's orientation
        Tp[H + 1 :, 1, 3] = 0.05 * k
        fut[i] = np.concatenate([rot6d.matrix_to_pose9(Tp), np.full((m, 1), 0.02)], -1)
    ep = dataclasses.replace(ep, expert_future=fut, future_horizon=np.full(n, H))
    assert ep.future_labelled(H).tolist() == [False] * 10 + [True] * 10
    assert not ep.future_labelled(3).any()
    arch = ArchConfig(name="cpu")
    f = torch.zeros(n, 1, 1, 1)
    i = 16
    v = variant("vlash")
    assert v.horizon == H
    ss = SampleSet(ep, v, arch, f, f)
    got = ss.actions[i].numpy()
    # relative to the learner's own anchor (point H, drifted), the plan's points H+1 …
    T_anchor = rot6d.pose9_to_matrix(fut[i, H, :9].astype(float))
    T_plan = rot6d.pose9_to_matrix(fut[i, H + 1 : H + 17, :9].astype(float))
    want = rot6d.matrix_to_pose9(rot6d.relative(T_anchor, T_plan))
    np.testing.assert_allclose(got[:, :9], want, atol=1e-5)
    np.testing.assert_allclose(got[:, 9], 0.02, atol=1e-6)
    # so the targets turn the drift back (the plan holds the expert's orientation) ...
    assert np.abs(got[:, 3:9] - [1, 0, 0, 0, 1, 0]).max() > 0.1
    # ... and the proprio is the measured pose relative to that anchor: 4 mm below it
    np.testing.assert_allclose(ss.proprio[i, 10 + 2].item(), -0.004, atol=1e-6)
    # umi keeps the measured-pose plan; a variant of another H falls back to it as well
    for vv in (variant("umi"), dataclasses.replace(v, horizon=3, action_offset_steps=3)):
        ss = SampleSet(ep, vv, arch, f, f)
        got = ss.actions[i].numpy()
        off = vv.action_offset_steps
        kk = np.minimum(off + np.arange(16), 19)
        y0 = 0.02 * vv.horizon if vv.anchor == "future" else 0.0
        np.testing.assert_allclose(got[:, 1], 0.02 * kk - y0, atol=1e-6)


def test_a_stores_future_horizon_comes_from_the_two_label_lengths() -> None:
    # the DAgger recorder's layout: H command points, the anchor, then L plan points
    assert future_label_horizon(4 + 1 + 20, 20) == 4
    assert future_label_horizon(2 + 1 + 16, 16) == 2
    with pytest.raises(DatasetError, match="H \\+ 1 more"):
        future_label_horizon(20, 20)


def test_anchor_width_is_the_anchors_commanded_width_for_every_kind_of_label() -> None:
    ep = _episodes()
    n, H = len(ep), 4
    cmd = np.where(np.arange(n) % 10 >= 5, 0.0, 0.08)  # the demonstration closes at step 5
    ep = dataclasses.replace(ep, width_cmd=cmd)  # the measured width stays 0.08 throughout
    arch = ArchConfig(name="cpu")
    f = torch.zeros(n, 1, 1, 1)
    v = dataclasses.replace(variant("vlash"), anchor_width=True)
    last = slice(-1, None)  # the anchor entry's width is the proprio's last number
    off = SampleSet(ep, variant("vlash"), arch, f, f).proprio[:, last].numpy().ravel()
    np.testing.assert_allclose(off, 0.08)  # without the option: the measured width at t
    got = SampleSet(ep, v, arch, f, f).proprio[:, last].numpy().ravel()
    # a demonstration step: the command at t+H (clipped into the episode)
    np.testing.assert_allclose(got[:10], cmd[np.minimum(np.arange(10) + H, 9)])
    # an expert_chunk step: the plan's point H
    np.testing.assert_allclose(got[10:], 0.03, atol=1e-6)
    # an expert_future step: the learner's own command at t+H (point H)
    m = H + 1 + 20
    fut = np.full((n, m, 10), np.nan, np.float32)
    for i in range(10, n):
        fut[i] = np.concatenate(
            [rot6d.matrix_to_pose9(np.tile(ep.T[i], (m, 1, 1))), np.full((m, 1), 0.05)], -1
        )
        fut[i, H, 9] = 0.01 * (i - 10)
    ep = dataclasses.replace(ep, expert_future=fut, future_horizon=np.full(n, H))
    got = SampleSet(ep, v, arch, f, f).proprio[:, last].numpy().ravel()
    np.testing.assert_allclose(got[10:], 0.01 * np.arange(10), atol=1e-6)
    # the option is refused where there is no s(t+H) anchor
    with pytest.raises(Exception, match="anchor_width needs"):
        dataclasses.replace(variant("umi"), anchor_width=True)
