"""Relabelled (DAgger) steps take their action targets and s(t+H) anchor from the expert's plan."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from policy import rot6d
from policy.diffusion.config import ArchConfig, variant
from policy.diffusion.dataset import Episodes, SampleSet, action_targets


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
