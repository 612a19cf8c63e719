"""two_points (K = 2): training paints the first 2 of the flow source's keypoints, the
checkpoint says so, and the runtime paints the same 2; the labeller tracked frame by frame is
the episode labeller."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from policy.data.replay_buffer import ReplayBuffer
from policy.data.store_version import SCENE_VERSIONS
from policy.diffusion import flow_paint
from policy.diffusion.dataset import DataConfig, load_episodes, paint_frames
from policy.diffusion.train import main as train_main
from policy.flow_labels import KeypointTracker, label_episode

SCENE = "moving_banana"


def _store(path: Path, n_episodes: int = 3, steps: int = 14) -> Path:
    """Episodes of a bar moving across 32² frames while the tcp moves in x, labelled by the
    real labeller as the recorder labels them."""
    rng = np.random.default_rng(0)
    buf = ReplayBuffer.create(path)
    yy, xx = np.mgrid[0:32, 0:32]
    for _ in range(n_episodes):
        v = rng.uniform(0.5, 1.0)
        mask = np.zeros((steps, 32, 32), bool)
        for t in range(steps):
            c = 8 + v * t
            mask[t] = (np.abs(xx - c) <= 3) & (np.abs(yy - 16) <= 8)
        rgb = rng.integers(0, 30, (steps, 32, 32, 3)).astype(np.uint8)
        rgb[mask] = 200
        lab = label_episode(mask, 4)
        pos = np.c_[0.3 + 0.01 * np.arange(steps), np.zeros(steps), np.full(steps, 0.4)]
        w = np.full((steps, 1), 0.08, np.float32)
        buf.add_episode(
            {
                "camera0_rgb": rgb,
                "object_mask": mask,
                "gripper_mask": np.zeros_like(mask),
                "robot0_eef_pos": pos.astype(np.float32),
                "robot0_eef_rot_axis_angle": np.zeros((steps, 3), np.float32),
                "robot0_gripper_width": w,
                "action_gripper_width": w,
                "flow_keypoints": lab.keypoints,
                "flow": lab.flow,
                "flow_valid": lab.valid,
                "flow_tracked": lab.tracked,
            }
        )
    buf.set_attrs(scene=SCENE, scene_version=SCENE_VERSIONS[SCENE])
    return path


def test_tracker_frame_by_frame_is_the_episode_labeller():
    rng = np.random.default_rng(2)
    yy, xx = np.mgrid[0:40, 0:40]
    masks = np.zeros((25, 40, 40), bool)
    for t in range(25):
        if t in (9, 10):  # lost for two frames: re-seeded and matched afterwards
            continue
        c = np.array([10.0, 12.0]) + t * np.array([0.8, 0.5]) + rng.normal(0, 0.2, 2)
        masks[t] = ((xx - c[0]) / 6) ** 2 + ((yy - c[1]) / 4) ** 2 <= 1
    want = label_episode(masks, 4)
    tr = KeypointTracker(masks.shape[1:])
    for i, m in enumerate(masks):
        tr.update(m)
        got = tr.labels(4)  # a prefix: every label whose end is in it is the episode's
        np.testing.assert_array_equal(got.keypoints, want.keypoints[: i + 1])
        np.testing.assert_array_equal(got.tracked, want.tracked[: i + 1])
        done = max(0, i + 1 - 4)
        np.testing.assert_array_equal(got.flow[:done], want.flow[:done])
        np.testing.assert_array_equal(got.valid[:done], want.valid[:done])
        assert not got.valid[done:].any()
    assert want.valid.sum() > 20
    with pytest.raises(ValueError, match="mask must be"):
        tr.update(np.zeros((8, 8), bool))


def test_select_first_k():
    kp = np.arange(16, dtype=float).reshape(2, 4, 2)
    fl = -kp
    va = np.array([[True, False, True, True], [False, True, True, True]])
    k2, f2, v2 = flow_paint.select_keypoints(kp, fl, va, 2)
    np.testing.assert_array_equal(k2, kp[:, :2])
    np.testing.assert_array_equal(f2, fl[:, :2])
    np.testing.assert_array_equal(v2, va[:, :2])
    with pytest.raises(ValueError, match="cannot paint 5 of the source's 4 keypoints"):
        flow_paint.select_keypoints(kp, fl, va, 5)


def test_two_points_trains_painting_the_first_two_keypoints(tmp_path):
    store = str(_store(tmp_path / "s.zarr"))
    ep = load_episodes([store], DataConfig(val_episodes=1), flow=True)
    paint = flow_paint.painter(flow_paint.PAINTER)
    # the training frames are painted with the first 2 of the 4 labels, as the runtime does
    p2 = paint_frames(ep, ep.flow_keypoints, ep.flow, ep.flow_valid, "pink", paint, 2)
    p4 = paint_frames(ep, ep.flow_keypoints, ep.flow, ep.flow_valid, "pink", paint)
    for j in range(len(ep)):
        kp, fl, va = flow_paint.select_keypoints(
            ep.flow_keypoints[j], ep.flow[j], ep.flow_valid[j], 2
        )
        np.testing.assert_array_equal(p2[j], paint(ep.images[j], kp, fl, valid=va))
    later = ep.flow_valid[:, 2:].any(1)
    assert later.sum() >= 5 and all(not np.array_equal(p2[j], p4[j]) for j in np.flatnonzero(later))
    # the trainer builds it and records K and the selection, which the runtime checks
    out = tmp_path / "bundle" / "two_points"
    rc = train_main(
        ["--data", store, "--variant", "two_points", "--out", str(out), "--steps", "2"]
        + ["--backbone-steps", "2", "--batch-size", "4", "--per-episode", "2"]
        + ["--val-episodes", "1", "--val-every", "1", "--no-progress"]
    )
    assert rc == 0
    flow = json.loads((out / "config.json").read_text())["flow"]
    assert flow["source"] == "labels" and flow["num_keypoints"] == 2
    assert flow["keypoint_selection"] == flow_paint.KEYPOINT_SELECTION == "first"
    from legs_f2f.runtime.learned_policy import LearnedPolicy

    assert LearnedPolicy(out, "oracle").variant.num_keypoints == 2
