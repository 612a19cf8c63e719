"""Relabelled (DAgger) episodes: a learned policy drives, the expert labels every step."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from legs_f2f.data.recorder import EpisodeRecorder, RecorderError
from policy import rot6d

BUNDLE = Path(__file__).resolve().parents[2] / "checkpoints" / "policy" / "carrot_handover"


class _Counting:
    """The real learned policy, with its calls counted."""

    def __init__(self, policy) -> None:  # noqa: ANN001
        self.policy, self.calls = policy, []

    def reset(self, seed: int) -> None:
        self.policy.reset(seed)

    def __call__(self, inp):  # noqa: ANN001, ANN204
        self.calls.append(inp.t_anchor)
        return self.policy(inp)


@pytest.fixture(scope="module")
def learner():  # noqa: ANN201
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    from legs_f2f.runtime.learned_policy import load_bundle

    return _Counting(load_bundle(BUNDLE).policy_for_mode("sync"))


def test_learner_drives_and_every_step_is_labelled_from_its_measured_pose(learner) -> None:  # noqa: ANN001
    from legs_f2f.data.dagger import LABEL_HORIZON, DaggerRunner

    runner = DaggerRunner("carrot_handover", learner, beta=0.0, size=48)
    try:
        learner.calls.clear()
        ep, ev = runner.run(20001)
        assert ev.done
        lab = ep["expert_chunk"]
        n = len(ep["timestamp"])
        assert lab.shape == (n, LABEL_HORIZON, 10) and lab.dtype == np.float32
        assert np.isfinite(lab).all()
        # each label starts at the measured pose of its step
        np.testing.assert_allclose(lab[:, 0, :3], ep["robot0_eef_pos"], atol=1e-5)
        # beta 0: the learner plans every 8 steps (sync), from the frame just captured
        ts = ep["timestamp"]
        assert len(learner.calls) == len(range(0, n - 1, 8)) or len(learner.calls) == len(
            range(0, n, 8)
        )
        np.testing.assert_allclose(learner.calls, ts[: len(learner.calls) * 8 : 8], atol=1e-9)
        # the same seed gives the same episode, after a fresh start or after another episode
        ep2, _ = runner.run(20001)
        np.testing.assert_array_equal(ep2["expert_chunk"], lab)
        np.testing.assert_array_equal(ep2["camera0_rgb"], ep["camera0_rgb"])
        # beta 1: the expert drives; the learner is never asked
        runner.beta = 1.0
        learner.calls.clear()
        _, ev4 = runner.run(20001)
        assert learner.calls == [] and ev4.success
    finally:
        runner.close()


def test_recorder_takes_expert_chunks_for_every_step_or_none() -> None:
    from legs_f2f.data.frames import CameraFrame

    f = CameraFrame(
        rgb=np.zeros((8, 8, 3), np.uint8),
        rgb_nogripper=np.zeros((8, 8, 3), np.uint8),
        object_mask=np.zeros((8, 8), bool),
        gripper_mask=np.zeros((8, 8), bool),
    )
    step = dict(T_tcp=np.eye(4), gripper_width=0.08, action_gripper_width=0.08, frame=f)
    rec = EpisodeRecorder()
    rec.add(t=0.0, T_object=np.eye(4), expert_chunk=np.zeros((20, 10)), **step)
    with pytest.raises(RecorderError, match="or none does"):
        rec.add(t=0.1, T_object=np.eye(4), **step)
    with pytest.raises(RecorderError, match="expert_chunk"):
        rec.add(t=0.1, T_object=np.eye(4), expert_chunk=np.zeros((19, 10)), **step)
    with pytest.raises(RecorderError, match="non-finite"):
        rec.add(t=0.1, T_object=np.eye(4), expert_chunk=np.full((20, 10), np.nan), **step)
    rec.add(t=0.1, T_object=np.eye(4), expert_chunk=np.ones((20, 10)), **step)
    out = rec.finish()
    assert out["expert_chunk"].shape == (2, 20, 10)
    rec.add(t=0.0, T_object=np.eye(4), **step)
    assert "expert_chunk" not in rec.finish()
    rec.add(t=0.0, T_object=np.eye(4), expert_chunk=np.zeros((20, 10)), **step)
    with pytest.raises(RecorderError, match="expert_future, or none"):
        rec.add(
            t=0.1,
            T_object=np.eye(4),
            expert_chunk=np.zeros((20, 10)),
            expert_future=np.zeros((24, 10)),
            **step,
        )


@pytest.fixture(scope="module")
def future_learner():  # noqa: ANN201
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    from legs_f2f.runtime.learned_policy import load_bundle

    return _Recording(load_bundle(BUNDLE).policy_for_mode("vlash"))


class _Recording(_Counting):
    """The real learned policy, with every input and output kept."""

    def __call__(self, inp):  # noqa: ANN001, ANN204
        out = super().__call__(inp)
        self.calls[-1] = (inp, out)
        return out


def test_a_future_anchored_learner_runs_as_the_runtime_and_is_labelled_from_its_anchor(
    future_learner,  # noqa: ANN001
) -> None:
    from legs_f2f.data.dagger import LABEL_HORIZON, DaggerRunner, EpisodeRunnerError

    with pytest.raises(EpisodeRunnerError, match="horizon"):
        DaggerRunner("carrot_handover", future_learner, mode="vlash", horizon=0, size=48)
    H = 4
    runner = DaggerRunner(
        "carrot_handover", future_learner, beta=0.0, mode="vlash", horizon=H, size=96
    )
    try:
        future_learner.calls.clear()
        ep, ev = runner.run(20002)
        assert ev.done
        n = len(ep["timestamp"])
        fut, lab = ep["expert_future"], ep["expert_chunk"]
        assert fut.shape == (n, H + 1 + LABEL_HORIZON, 10) and np.isfinite(fut).all()
        calls = future_learner.calls
        ts = ep["timestamp"]
        # asked every 2 steps, from the frame just captured, for its chunk from t+H
        assert len(calls) >= (n - 1) // 2
        for k, (inp, _) in enumerate(calls):
            assert inp.mode == "vlash" and inp.horizon == H
            assert inp.obs.t == pytest.approx(ts[2 * k])
            assert inp.t_anchor == pytest.approx(ts[2 * k] + H * 0.1)
            # the label's point H is the anchor the learner was given, orientation included
            got = rot6d.pose9_to_matrix(fut[2 * k, H, :9].astype(float))
            np.testing.assert_allclose(got, inp.anchor_T_odom_tcp, atol=1e-5)
        # the first call: nothing runs yet, so the anchor (and the held command) is the
        # measured pose; the expert's measured-pose label is unchanged
        np.testing.assert_allclose(
            fut[0, : H + 1, :3], np.tile(ep["robot0_eef_pos"][0], (H + 1, 1)), atol=1e-5
        )
        np.testing.assert_allclose(lab[:, 0, :3], ep["robot0_eef_pos"], atol=1e-5)
        # later calls: the anchor is the previous chunk's pose at t+H (it runs from t'+H)
        inp1, _ = calls[1]
        _, out0 = calls[0]
        np.testing.assert_allclose(inp1.anchor_T_odom_tcp, out0.T_odom_tcp[2], atol=1e-9)
        # the gripper is held until t+H, then follows that chunk: 2 steps after it starts
        # the measured pose is far nearer its point 2 than the held start (the floating
        # gripper lags a fast chunk by a centimetre or two)
        pos = ep["robot0_eef_pos"]
        assert np.linalg.norm(pos[H - 1] - pos[0]) < 0.005
        travel = np.linalg.norm(out0.T_odom_tcp[2, :3, 3] - pos[0])
        lag = np.linalg.norm(pos[H + 2] - out0.T_odom_tcp[2, :3, 3])
        assert lag < max(0.01, 0.35 * travel), (lag, travel)
    finally:
        runner.close()
