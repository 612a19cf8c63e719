"""The recorder, the gym wrapper and the runtime use policy.obs_schema's keys and dtypes."""

from __future__ import annotations

import numpy as np

from legs_f2f.data.frames import CameraFrame
from legs_f2f.data.recorder import EpisodeRecorder, RecorderConfig
from legs_f2f.runtime.obs_buffer import Observation, ObservationBuffer
from legs_f2f.runtime.policy_interface import store_observation
from legs_f2f.scenes.gym_env import ACTION_SPACE, _observation_space
from policy import obs_schema as S
from wbc.se3 import make_T, rot_z


def _shape(f: S.Field, dims: dict[str, int]) -> tuple[int, ...]:
    return tuple(dims.get(d, d) for d in f.shape)


def test_recorder_writes_the_schema() -> None:
    rec = EpisodeRecorder(RecorderConfig(flow_horizon=2))
    n, h, w = 5, 24, 32
    for i in range(n):
        mask = np.zeros((h, w), bool)
        mask[8:14, 4 + i : 12 + i] = True
        rgb = np.full((h, w, 3), 40, np.uint8)
        frame = CameraFrame(rgb=rgb, rgb_nogripper=rgb, object_mask=mask, gripper_mask=~mask)
        rec.add(
            t=0.1 * i,
            T_tcp=make_T(rot_z(0.1 * i), np.array([0.1 * i, 0.0, 1.0])),
            gripper_width=0.05,
            action_gripper_width=0.05,
            frame=frame,
            T_object=np.eye(4),
        )
    ep = rec.finish()
    assert set(ep) <= set(S.STORE_KEYS)
    k = ep["flow"].shape[1]
    for key, a in ep.items():
        f = S.BY_KEY[key]
        assert a.dtype == np.dtype(f.dtype), key
        assert a.shape == _shape(f, {"N": n, "H": h, "W": w, "K": k}), key


def test_gym_spaces_follow_the_schema() -> None:
    obs = _observation_space((48, 64))
    assert tuple(obs) == S.GYM_OBSERVATION_KEYS and tuple(ACTION_SPACE) == S.GYM_ACTION_KEYS
    for f in S.GYM_OBSERVATION:
        assert obs[f.key].shape == _shape(f, {"H": 48, "W": 64})
        assert np.dtype(obs[f.key].dtype) == np.dtype(f.dtype)


def test_runtime_window_under_the_store_keys() -> None:
    buf = ObservationBuffer()
    for i in range(3):
        buf.push(
            Observation(
                t_capture=0.1 * i,
                t_arrival=0.1 * i,
                T_odom_tcp=make_T(rot_z(0.2), np.array([0.1 * i, 0.0, 1.0])),
                gripper_width=0.04,
                image=np.zeros((8, 8, 3), np.uint8),
            )
        )
    out = store_observation(buf.window(0.2, 2))
    assert set(out) == set(S.POLICY_OBSERVATION)
    for key, a in out.items():
        assert a.dtype == np.dtype(S.BY_KEY[key].dtype) and a.shape[0] == 2, key
    np.testing.assert_allclose(out["robot0_eef_rot_axis_angle"][-1], [0, 0, 0.2], atol=1e-6)
    np.testing.assert_allclose(out["robot0_eef_pos"][:, 0], [0.1, 0.2], atol=1e-6)
    assert out["robot0_gripper_width"].shape == (2, 1)
