"""The observation schema: what the recorder writes, what the gym wrapper gives, what a policy
reads. Pure data (no torch, no simulator): one place, so training and inference cannot drift.

Three views of the same quantities::

    demonstration store (per step, N steps)   gym observation (one step)   policy input (window)
    camera0_rgb          (N, H, W, 3) uint8   rgb      (H, W, 3) uint8     images (T, H, W, 3)
    robot0_eef_pos       (N, 3) float32       eef_pos  (3,) float64        T_odom_tcp[:, :3, 3]
    robot0_eef_rot_axis_angle (N, 3) float32  eef_quat_wxyz (4,) float64   T_odom_tcp[:, :3, :3]
    robot0_gripper_width (N, 1) float32       gripper_width (1,) float64   gripper_width (T,)
    timestamp            (N,) float64         t        () float64          timestamps (T,)

Frames: tcp poses are in the robot's odom (world for the floating gripper and the UR5e, where
odom and world coincide); images are the wrist camera's; pixel coordinates are (x, y) with x
to the right and y down, origin at the top-left pixel's corner. Units: m, rad, s, px.

Dimensions are named: N steps, T window frames, H × W image size, K flow keypoints, L points
of a plan.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class Field:
    """One array of the schema.

    Attributes:
        key: the name it is stored or passed under.
        shape: dimensions, ints or the names N, T, H, W, K.
        dtype: numpy dtype name.
        frame: ``odom``, ``world`` (the scene's frame), ``image`` (pixels of the wrist camera)
            or ``-`` (no frame).
        unit: ``m``, ``rad``, ``s``, ``px``, ``m|wxyz`` (position and unit quaternion) or ``-``.
        doc: what it is.
    """

    key: str
    shape: tuple[int | str, ...]
    dtype: str
    frame: str
    unit: str
    doc: str


STORE: tuple[Field, ...] = (
    Field(
        key="camera0_rgb",
        shape=("N", "H", "W", 3),
        dtype="uint8",
        frame="image",
        unit="-",
        doc="wrist camera",
    ),
    Field(
        key="camera0_rgb_nogripper",
        shape=("N", "H", "W", 3),
        dtype="uint8",
        frame="image",
        unit="-",
        doc="the same instant, robot hidden",
    ),
    Field(
        key="object_mask",
        shape=("N", "H", "W"),
        dtype="bool",
        frame="image",
        unit="-",
        doc="target object, robot hidden",
    ),
    Field(
        key="gripper_mask",
        shape=("N", "H", "W"),
        dtype="bool",
        frame="image",
        unit="-",
        doc="robot pixels of camera0_rgb",
    ),
    Field(
        key="robot0_eef_pos",
        shape=("N", 3),
        dtype="float32",
        frame="odom",
        unit="m",
        doc="TCP position",
    ),
    Field(
        key="robot0_eef_rot_axis_angle",
        shape=("N", 3),
        dtype="float32",
        frame="odom",
        unit="rad",
        doc="TCP rotation as a rotation vector",
    ),
    Field(
        key="robot0_gripper_width",
        shape=("N", 1),
        dtype="float32",
        frame="-",
        unit="m",
        doc="measured finger opening",
    ),
    Field(
        key="action_gripper_width",
        shape=("N", 1),
        dtype="float32",
        frame="-",
        unit="m",
        doc="commanded finger opening (the action's width)",
    ),
    Field(
        key="robot0_demo_start_pose",
        shape=("N", 6),
        dtype="float32",
        frame="odom",
        unit="m|rad",
        doc="first pose of the episode (pos, rotvec)",
    ),
    Field(
        key="robot0_demo_end_pose",
        shape=("N", 6),
        dtype="float32",
        frame="odom",
        unit="m|rad",
        doc="last pose of the episode (pos, rotvec)",
    ),
    Field(
        key="timestamp",
        shape=("N",),
        dtype="float64",
        frame="-",
        unit="s",
        doc="robot clock",
    ),
    Field(
        key="object_pose",
        shape=("N", 7),
        dtype="float64",
        frame="world",
        unit="m|wxyz",
        doc="target object position and quaternion (privileged)",
    ),
    Field(
        key="flow_keypoints",
        shape=("N", "K", 2),
        dtype="float32",
        frame="image",
        unit="px",
        doc="keypoints (x, y) on the object at t",
    ),
    Field(
        key="flow",
        shape=("N", "K", 2),
        dtype="float32",
        frame="image",
        unit="px",
        doc="keypoint displacement from t to t + H",
    ),
    Field(
        key="flow_valid",
        shape=("N", "K"),
        dtype="bool",
        frame="-",
        unit="-",
        doc="flow label usable",
    ),
    Field(
        key="flow_tracked",
        shape=("N", "K"),
        dtype="bool",
        frame="-",
        unit="-",
        doc="keypoint measured at t",
    ),
    Field(
        key="expert_chunk",
        shape=("N", "L", 10),
        dtype="float32",
        frame="odom",
        unit="m|-|m",
        doc="optional (DAgger stores): the expert's plan from the step's measured pose, L "
        "points one period apart, as position, rot6d and gripper width",
    ),
    Field(
        key="expert_future",
        shape=("N", "L", 10),
        dtype="float32",
        frame="odom",
        unit="m|-|m",
        doc="optional (DAgger stores of a future-anchored learner; L = H + 1 + the points of "
        "expert_chunk): points 0..H-1 the running command at t..t+H-1, point H the "
        "runtime's anchor s(t+H), then the expert's plan from it from t+H, one period apart",
    ),
)
"""The per-step arrays of a demonstration store episode (``legs_f2f.data.recorder``)."""

OPTIONAL_STORE_KEYS: tuple[str, ...] = ("expert_chunk", "expert_future")
"""Store keys only some stores have (``expert_chunk``, ``expert_future``: the relabelled
stores of ``legs_f2f.data.dagger``, whose executed motion is not the demonstration)."""

GYM_OBSERVATION: tuple[Field, ...] = (
    Field(key="rgb", shape=("H", "W", 3), dtype="uint8", frame="image", unit="-", doc="wrist"),
    Field(key="eef_pos", shape=(3,), dtype="float64", frame="odom", unit="m", doc="TCP position"),
    Field(
        key="eef_quat_wxyz",
        shape=(4,),
        dtype="float64",
        frame="odom",
        unit="-",
        doc="TCP rotation, unit quaternion (w, x, y, z)",
    ),
    Field(key="gripper_width", shape=(1,), dtype="float64", frame="-", unit="m", doc="measured"),
    Field(key="t", shape=(), dtype="float64", frame="-", unit="s", doc="robot clock"),
)
"""One observation of ``legs_f2f.scenes.gym_env.SceneEnv``."""

GYM_ACTION: tuple[Field, ...] = (
    Field(key="pos", shape=("N", 3), dtype="float64", frame="odom", unit="m", doc="TCP targets"),
    Field(
        key="quat_wxyz",
        shape=("N", 4),
        dtype="float64",
        frame="odom",
        unit="-",
        doc="TCP target rotations, unit quaternions (w, x, y, z)",
    ),
    Field(key="gripper_width", shape=("N",), dtype="float64", frame="-", unit="m", doc="targets"),
)
"""One chunk action of ``SceneEnv`` (N points, one every policy period)."""

POLICY_OBSERVATION: dict[str, str] = {
    "camera0_rgb": "images",
    "robot0_eef_pos": "T_odom_tcp[..., :3, 3]",
    "robot0_eef_rot_axis_angle": "so3_log(T_odom_tcp[..., :3, :3])",
    "robot0_gripper_width": "gripper_width[..., None]",
    "timestamp": "timestamps",
}
"""Store key -> where the runtime's ``ObservationWindow`` holds it (what a learned policy reads
at inference, as it read the store key in training)."""

STORE_KEYS: tuple[str, ...] = tuple(f.key for f in STORE)
GYM_OBSERVATION_KEYS: tuple[str, ...] = tuple(f.key for f in GYM_OBSERVATION)
GYM_ACTION_KEYS: tuple[str, ...] = tuple(f.key for f in GYM_ACTION)
BY_KEY: dict[str, Field] = {f.key: f for f in STORE}

__all__ = [
    "BY_KEY",
    "GYM_ACTION",
    "GYM_ACTION_KEYS",
    "GYM_OBSERVATION",
    "GYM_OBSERVATION_KEYS",
    "OPTIONAL_STORE_KEYS",
    "POLICY_OBSERVATION",
    "STORE",
    "STORE_KEYS",
    "Field",
]
