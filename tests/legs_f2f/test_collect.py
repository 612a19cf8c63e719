"""Frames, the episode recorder and the collection command."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from legs_f2f.data import ReplayBuffer
from legs_f2f.data.frames import CameraFrame, FrameCapture, FrameError
from legs_f2f.data.recorder import EpisodeRecorder, RecorderConfig, RecorderError
from legs_f2f.sim.backend import Simulation
from legs_f2f.sim.composer import ObjectSpec, compose
from wbc.se3 import make_T, quat_to_mat, rot_z, so3_log


@pytest.fixture(scope="module")
def sim() -> Simulation:
    # a box above the floating gripper, in front of its upward-looking wrist camera; the
    # finger pads sit between the camera and the box, so they hide part of it
    box = ObjectSpec(
        name="box", shape="box", size=(0.03, 0.03, 0.03), pos=(0.0, 0.0, 1.25), free=False
    )
    s = Simulation(compose("gripper", (box,)))
    s.reset()
    yield s
    s.close()


def test_frame_capture_hides_only_the_robot_at_the_same_instant(sim: Simulation) -> None:
    cap = FrameCapture(sim, target="box", size=(96, 96))
    t0 = sim.time
    f = cap.capture()
    assert sim.time == t0  # no physics step between the renders
    assert f.rgb.shape == f.rgb_nogripper.shape == (96, 96, 3) and f.rgb.dtype == np.uint8
    assert f.gripper_mask.any() and f.object_mask.sum() > 100
    changed = (f.rgb != f.rgb_nogripper).any(-1)
    assert not changed[~f.gripper_mask].any()  # hiding the robot changes only robot pixels
    assert changed.sum() > 0.9 * f.gripper_mask.sum()
    visible = sim.segment("wrist_cam", (96, 96)) == 1
    assert (visible <= f.object_mask).all()  # the gripper-free mask contains the visible one
    assert (f.object_mask & f.gripper_mask).any()  # ...and what the fingers hide
    assert np.array_equal(visible, f.object_mask & ~f.gripper_mask)
    # the model is restored: a plain render shows the gripper again
    assert np.array_equal(sim.render("wrist_cam", (96, 96)), f.rgb)
    with pytest.raises(FrameError, match="unknown object 'carrot'; objects: box"):
        FrameCapture(sim, target="carrot")
    with pytest.raises(FrameError, match="unknown camera"):
        FrameCapture(sim, target="box", camera="nope")


def _square(x: int, y: int, size: int = 24) -> np.ndarray:
    m = np.zeros((64, 80), dtype=bool)
    m[y : y + size, x : x + size] = True
    return m


def _frame(mask: np.ndarray) -> CameraFrame:
    rgb = np.zeros(mask.shape + (3,), dtype=np.uint8)
    rgb[mask] = 200
    return CameraFrame(
        rgb=rgb, rgb_nogripper=rgb.copy(), object_mask=mask, gripper_mask=np.zeros_like(mask)
    )


def test_recorder_builds_a_umi_episode_with_flow(tmp_path) -> None:  # noqa: ANN001
    rec = EpisodeRecorder(RecorderConfig(flow_horizon=2))
    n = 8
    for i in range(n):
        T_tcp = make_T(rot_z(0.1 * i), np.array([0.1 * i, 0.0, 1.0]))
        T_obj = make_T(np.eye(3), np.array([0.5, 0.01 * i, 0.8]))
        rec.add(
            t=0.1 * i,
            T_tcp=T_tcp,
            gripper_width=0.08 - 0.01 * i,
            action_gripper_width=0.0 if i >= 3 else 0.08,
            frame=_frame(_square(10 + 3 * i, 12 + i)),
            T_object=T_obj,
        )
    ep = rec.finish()
    assert len(rec) == 0
    assert ep["camera0_rgb"].shape == (n, 64, 80, 3) and ep["object_mask"].dtype == bool
    assert ep["robot0_eef_pos"].shape == (n, 3) and ep["robot0_eef_pos"].dtype == np.float32
    np.testing.assert_allclose(ep["robot0_eef_rot_axis_angle"][5], [0, 0, 0.5], atol=1e-6)
    np.testing.assert_allclose(
        ep["robot0_gripper_width"][:, 0], 0.08 - 0.01 * np.arange(n), atol=1e-6
    )
    assert ep["action_gripper_width"].shape == (n, 1)
    assert ep["action_gripper_width"].dtype == np.float32
    np.testing.assert_allclose(ep["action_gripper_width"][:, 0], [0.08] * 3 + [0.0] * (n - 3))
    np.testing.assert_allclose(
        ep["robot0_demo_start_pose"], np.tile([0, 0, 1, 0, 0, 0], (n, 1)), atol=1e-6
    )
    np.testing.assert_allclose(ep["robot0_demo_end_pose"][0], [0.7, 0, 1, 0, 0, 0.7], atol=1e-6)
    np.testing.assert_allclose(ep["timestamp"], 0.1 * np.arange(n))
    np.testing.assert_allclose(ep["object_pose"][3], [0.5, 0.03, 0.8, 1, 0, 0, 0], atol=1e-12)
    assert ep["flow_valid"][: n - 2].all() and not ep["flow_valid"][n - 2 :].any()
    np.testing.assert_allclose(
        ep["flow"][: n - 2], np.broadcast_to([6.0, 2.0], (n - 2, 4, 2)), atol=1e-4
    )
    assert ep["flow_keypoints"].shape == (n, 4, 2)
    # it is a valid replay-buffer episode
    buf = ReplayBuffer.create(tmp_path / "r.zarr")
    buf.add_episode(ep)
    back = ReplayBuffer.open(tmp_path / "r.zarr").get_episode(0)
    for k, v in ep.items():
        np.testing.assert_array_equal(back[k], v, err_msg=k)
    rot = quat_to_mat(back["object_pose"][0, 3:])
    assert np.allclose(so3_log(rot), 0.0)


def test_recorder_refuses_bad_steps() -> None:
    rec = EpisodeRecorder()
    f = _frame(_square(5, 5))
    step = dict(T_tcp=np.eye(4), gripper_width=0.05, action_gripper_width=0.05, frame=f)
    rec.add(t=0.0, T_object=np.eye(4), **step)
    with pytest.raises(RecorderError, match="timestamps must increase"):
        rec.add(t=0.0, T_object=np.eye(4), **step)
    with pytest.raises(RecorderError, match="non-finite"):
        rec.add(t=1.0, T_object=np.full((4, 4), np.nan), **step)
    with pytest.raises(RecorderError, match="action_gripper_width must be >= 0"):
        rec.add(t=1.0, T_object=np.eye(4), **(step | {"action_gripper_width": -0.01}))
    with pytest.raises(RecorderError, match="no steps"):
        EpisodeRecorder().finish()
    with pytest.raises(RecorderError, match="flow_horizon"):
        RecorderConfig(flow_horizon=0)


def test_collect_resumes_with_the_right_seeds(tmp_path, monkeypatch, capsys) -> None:  # noqa: ANN001
    from legs_f2f import collect
    from legs_f2f.data.episode_runner import EpisodeRunner

    out = tmp_path / "c.zarr"
    args = ["carrot_handover", "--out", str(out), "--size", "48", "--seed", "5"]
    # a run interrupted while recording its second episode keeps the first one
    original, calls = EpisodeRunner.run, {"n": 0}

    def run(self, seed):  # noqa: ANN001, ANN202
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return original(self, seed)

    with monkeypatch.context() as m:
        m.setattr(EpisodeRunner, "run", run)
        with pytest.raises(KeyboardInterrupt):
            collect.main([*args, "--episodes", "3"])
    assert ReplayBuffer.open(out).n_episodes == 1
    assert collect.main([*args, "--episodes", "2"]) == 2  # exists: needs --resume
    assert "pass --resume" in capsys.readouterr().err
    assert collect.main([*args, "--episodes", "2", "--resume"]) == 0
    buf = ReplayBuffer.open(out)
    assert buf.n_episodes == 2 and buf.get_meta("episode_seed").tolist() == [5, 6]
    assert buf.attrs["collect"]["size"] == 48
    # the scene and its version, from the one table training checks against
    from policy.data.store_version import SCENE_VERSIONS, check_store_version

    assert buf.attrs["scene"] == "carrot_handover"
    assert buf.attrs["scene_version"] == SCENE_VERSIONS["carrot_handover"]
    assert check_store_version(buf.attrs, path=str(out)) == "carrot_handover"
    # episode 1 of the resumed run is exactly what a fresh run with seed 6 records
    fresh = tmp_path / "f.zarr"
    assert (
        collect.main(
            [
                "carrot_handover",
                "--out",
                str(fresh),
                "--size",
                "48",
                "--seed",
                "6",
                "--episodes",
                "1",
            ]
        )
        == 0
    )
    a, b = buf.get_episode(1), ReplayBuffer.open(fresh).get_episode(0)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    ep = buf.get_episode(0)
    assert ep["camera0_rgb"].shape[1:] == (48, 48, 3)
    np.testing.assert_allclose(np.diff(ep["timestamp"]), 0.1, atol=1e-9)  # 10 Hz
    assert ep["object_mask"].any(axis=(1, 2)).mean() > 0.9  # the carrot is in view
    assert (out / "collect_summary.json").exists()
    # bad input: clear errors, exit status 2
    assert collect.main([*args, "--episodes", "3", "--resume", "--fps", "5"]) == 2
    assert "fps: stored 10.0 vs asked 5.0" in capsys.readouterr().err
    # a store of another scene version is not continued
    ReplayBuffer.open(out, mode="a").set_attrs(scene_version=0)
    assert collect.main([*args, "--episodes", "3", "--resume"]) == 2
    assert "holds carrot_handover version 0, the current version is" in capsys.readouterr().err
    assert collect.main(["nope", "--out", str(tmp_path / "n.zarr"), "--episodes", "1"]) == 2
    assert "valid scenes: carrot_handover" in capsys.readouterr().err
    # a labeller's option without a learner to label
    assert collect.main([*args, "--episodes", "1", "--label-planned-close"]) == 2
    assert "--label-planned-close labels a learner's states" in capsys.readouterr().err


def test_runner_records_the_episode_run_episode_runs() -> None:
    """The recorder drives the gripper as every other caller does (run_episode with the
    FloatingGripperDriver, force-limited fingers): same verdict; frames from t = 0 to the
    first frame after the verdict."""
    from legs_f2f.data.episode_runner import EpisodeRunner
    from legs_f2f.episode import EpisodeConfig, make_driver, run_episode

    runner = EpisodeRunner("carrot_handover", size=32)
    try:
        ep, ev = runner.run(3)
        cfg = EpisodeConfig(record_video=False, tail_s=0.0)
        ref = run_episode(runner.scene, runner.expert, 3, cfg)  # ends when decided
        ts = ep["timestamp"]
        assert ts[0] == 0.0 and ev.done and ts[-2] < ref.duration_s <= ts[-1] + 1e-9
        np.testing.assert_allclose(np.diff(ts), 0.1, atol=1e-9)
        a, b = ref.evaluation, ev
        assert (a.success, a.failure, a.t, a.execution_time_s) == (
            b.success,
            b.failure,
            b.t,
            b.execution_time_s,
        )
        # the commanded width is the expert's target at each frame's instant: its own chunk
        # (open, then closed on the carrot), not the measured opening of the fingers
        act, meas = ep["action_gripper_width"][:, 0], ep["robot0_gripper_width"][:, 0]
        assert act.shape == ts.shape and act.dtype == np.float32
        from legs_f2f.models.gripper import STROKE

        assert act[0] == np.float32(STROKE) and ev.success
        assert act.max() > 0.05 and act.min() < 0.01 and np.abs(act - meas).max() > 0.005
        closed = int(np.argmax(act < 0.01))
        assert (act[closed:] < 0.01).all() and (act[:closed] > 0.05).all()
        driver = make_driver(runner.scene)
        assert driver.fingers.force_limit == 15.0  # wbc.gripper's default, < the 40 N drive
        q_des, _, kp, _, _ = driver.fingers.command(0.0, np.full(2, 0.03), np.zeros(2))
        np.testing.assert_allclose(kp * (q_des - 0.03), -15.0)  # squeezes, does not crush
    finally:
        runner.close()


def test_every_scene_reads_its_version_from_the_one_table() -> None:
    from legs_f2f.scenes import SCENES
    from policy.data.store_version import SCENE_VERSIONS

    assert set(SCENES) == set(SCENE_VERSIONS)
    for name, cls in SCENES.items():
        assert cls.version == SCENE_VERSIONS[name]
