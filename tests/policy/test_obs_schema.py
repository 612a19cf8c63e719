"""policy.obs_schema: well-formed pure data."""

from __future__ import annotations

import numpy as np

from policy import obs_schema as S

FRAMES = {"odom", "world", "image", "-"}
NAMED = {"N", "T", "H", "W", "K", "L"}


def test_every_field_is_well_formed() -> None:
    for group in (S.STORE, S.GYM_OBSERVATION, S.GYM_ACTION):
        keys = [f.key for f in group]
        assert len(keys) == len(set(keys))
        for f in group:
            np.dtype(f.dtype)  # a numpy dtype name
            assert f.frame in FRAMES, f
            assert all(isinstance(d, int) and d > 0 or d in NAMED for d in f.shape), f
            assert f.doc


def test_store_keys_the_learning_side_reads_are_declared() -> None:
    for k in (
        "camera0_rgb",
        "robot0_eef_pos",
        "robot0_eef_rot_axis_angle",
        "robot0_gripper_width",
        "action_gripper_width",
        "timestamp",
        "flow",
        "flow_valid",
    ):
        assert k in S.STORE_KEYS
    assert S.BY_KEY["action_gripper_width"].shape == ("N", 1)
    assert S.BY_KEY["action_gripper_width"].dtype == "float32"
    assert set(S.POLICY_OBSERVATION) <= set(S.STORE_KEYS)
