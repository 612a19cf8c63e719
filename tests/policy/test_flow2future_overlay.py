"""Gripper-overlay augmentation: an overlaid frame is the recorded frame where the gripper
mask says, and the gripper-free frame elsewhere; with the frame's own gripper instance it is
the recorded frame."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from policy.flow2future.dataset import StepArrays, TrainingSampler, overlay_gripper


def test_overlay_takes_the_gripper_where_its_mask_says():
    rng = np.random.default_rng(0)
    nog = rng.integers(0, 256, (3, 16, 20, 3), dtype=np.uint8)
    rgb = rng.integers(0, 256, (3, 16, 20, 3), dtype=np.uint8)
    mask = rng.random((3, 16, 20)) > 0.7
    out = overlay_gripper(nog, rgb, mask)
    assert out.shape == nog.shape and out.dtype == np.uint8
    np.testing.assert_array_equal(out[mask], rgb[mask])
    np.testing.assert_array_equal(out[~mask], nog[~mask])
    # one gripper instance broadcast onto a window of frames
    win = overlay_gripper(nog, rgb[0], mask[0])
    np.testing.assert_array_equal(
        win[:, mask[0]], np.broadcast_to(rgb[0][mask[0]], win[:, mask[0]].shape)
    )


def test_sampler_overlay_pastes_a_donor_gripper_on_every_frame():
    rng = np.random.default_rng(1)
    n, s = 8, 16
    rgb = rng.integers(0, 256, (n, s, s, 3), dtype=np.uint8)
    nog = rng.integers(0, 256, (n, s, s, 3), dtype=np.uint8)
    mask = np.zeros((n, s, s), bool)
    mask[:, 10:, :] = True
    steps = StepArrays(
        rgb=rgb,
        nogripper=nog,
        gripper_mask=mask,
        keypoints=np.full((n, 4, 2), 5.0, np.float32),
        flow=np.ones((n, 4, 2), np.float32),
        valid=np.ones((n, 4), bool),
        tracked=np.ones((n, 4), bool),
        episode_start=np.zeros(n, np.int64),
        cv_flow=np.zeros((n, 4, 2), np.float32),
        scale=np.ones(2, np.float32),
        scene=np.zeros(n, np.int64),
        scenes=("unit",),
    )
    smp = TrainingSampler(steps, n_frames=3, overlay_prob=1.0, flip_prob=0.0)
    b = smp.sample(4, torch.Generator().manual_seed(0))["frames"].permute(0, 1, 3, 4, 2).numpy()
    for w in b:  # (T, S, S, 3): above the gripper every frame is some gripper-free frame
        for f in w:
            assert any(np.array_equal(f[:10], g[:10]) for g in nog)
            assert any(np.array_equal(f[10:], g[10:]) for g in rgb)  # a donor's gripper
        assert all(np.array_equal(w[0, 10:], f[10:]) for f in w)  # one instance per window


def test_overlay_of_a_rendered_frame_is_the_recorded_frame():
    pytest.importorskip("mujoco")
    os.environ.setdefault("MUJOCO_GL", "egl")
    from legs_f2f.data.frames import FrameCapture
    from legs_f2f.sim.backend import Simulation
    from legs_f2f.sim.composer import ObjectSpec, compose

    box = ObjectSpec(
        name="box", shape="box", size=(0.03, 0.03, 0.03), pos=(0.0, 0.0, 1.25), free=False
    )
    sim = Simulation(compose("gripper", (box,)))
    try:
        sim.reset()
        f = FrameCapture(sim, target="box", size=(96, 96)).capture()
    finally:
        sim.close()
    assert f.gripper_mask.any()
    out = overlay_gripper(f.rgb_nogripper, f.rgb, f.gripper_mask)
    np.testing.assert_array_equal(out[f.gripper_mask], f.rgb[f.gripper_mask])
    # elsewhere the gripper-free render equals the recorded one within the renderer's noise
    diff = np.abs(out.astype(int) - f.rgb.astype(int))
    assert diff.mean() < 1.0 and np.mean(diff.max(-1) > 8) < 0.01
