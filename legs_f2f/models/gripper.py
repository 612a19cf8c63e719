"""The UMI-style parallel gripper with its wrist camera, shared by both robots and by the
floating handheld gripper of the demonstrations.

Frames (UMI convention, all in this one place):

- ``gripper_base``: the mounting flange. z = approach direction (out of the gripper), x = the
  direction the fingers open along (to the right in the camera image), y = down in the image.
- ``tcp``: between the finger pads, :data:`TCP_OFFSET` along z from the flange, same axes.
- ``cam``: the wrist camera's optical frame (OpenCV: z forward, x right, y down), at
  :data:`T_TCP_CAM` from the TCP; it sits above and behind the fingers, as UMI's GoPro.

Width = left + right finger travel, 0 (closed, pads touching) to :data:`STROKE`.
"""

from __future__ import annotations

import numpy as np

from legs_f2f.models.description import Body, Camera, Frame, Geom, Inertial, Joint, Robot, weld

STROKE = 0.08  # [m] full opening, UMI gripper ≈ 0.08 m (estimate of the printed gripper)
FINGER_FORCE = 40.0  # [N] per finger, the force limit of the finger drive (estimate)
FINGER_SPEED = 0.25  # [m/s] per finger (estimate)
TCP_OFFSET = 0.15  # [m] flange -> TCP along the approach axis (estimate)
T_TCP_CAM = np.array(  # (4, 4) wrist camera in the TCP frame: 7.5 cm above, 12 cm behind
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, -0.075], [0.0, 0.0, 1.0, -0.12], [0.0, 0.0, 0.0, 1.0]]
)
WRIST_FOVY_DEG = 90.0  # [deg] vertical field of view (wide, as UMI's GoPro; pinhole model)

PALM_MASS = 0.35  # [kg] palm, drive and camera housing (estimate)
CAMERA_MASS = 0.10  # [kg]
FINGER_MASS = 0.05  # [kg] each
FINGER_HALF = (0.006, 0.012, 0.055)  # [m] half extents of a finger (x thickness, y, z length)
FINGER_ROOT_Z = 0.045  # [m] where the fingers start along the approach axis

FINGER_JOINTS = ("finger_left_joint", "finger_right_joint")


def _finger(side: str, sign: float) -> Body:
    """A finger sliding along ``sign * x``; its inner face is at ``sign * q`` from the centre."""
    hx, hy, hz = FINGER_HALF
    return Body(
        name=f"finger_{side}",
        pos=(0.0, 0.0, FINGER_ROOT_Z),
        joint=Joint(
            name=f"finger_{side}_joint",
            kind="prismatic",
            axis=(sign, 0.0, 0.0),
            lower=0.0,
            upper=STROKE / 2.0,
            effort=FINGER_FORCE,
            velocity=FINGER_SPEED,
            damping=2.0,
            armature=0.01,
        ),
        inertial=Inertial.box(FINGER_MASS, (2 * hx, 2 * hy, 2 * hz), com=(sign * hx, 0.0, hz)),
        geoms=[
            Geom(
                name=f"finger_{side}_pad",
                kind="box",
                size=FINGER_HALF,
                pos=(sign * hx, 0.0, hz),
                rgba=(0.15, 0.15, 0.15, 1.0),
                collide=True,
                friction=1.5,
                condim=4,
            )
        ],
    )


def build_gripper(name: str = "gripper_base") -> Body:
    """The gripper as a body rooted at its flange (frames ``tcp`` and ``cam``, camera
    ``wrist_cam``, two prismatic fingers)."""
    cam_pos = T_TCP_CAM[:3, 3] + np.array([0.0, 0.0, TCP_OFFSET])
    palm = (0.045, 0.03, 0.022)  # [m] half extents
    housing = (0.02, 0.015, 0.02)
    body = Body(
        name=name,
        inertial=Inertial.box(PALM_MASS, tuple(2 * np.array(palm)), com=(0.0, 0.0, palm[2])),
        geoms=[
            Geom(
                name=f"{name}_palm",
                kind="box",
                size=palm,
                pos=(0.0, 0.0, palm[2]),
                rgba=(0.2, 0.45, 0.8, 1.0),
                collide=True,
            ),
            Geom(
                name=f"{name}_cam_housing",
                kind="box",
                size=housing,
                pos=(0.0, cam_pos[1], cam_pos[2] - housing[2]),
                rgba=(0.1, 0.1, 0.1, 1.0),
            ),
        ],
        frames=[
            Frame(name="tcp", pos=(0.0, 0.0, TCP_OFFSET)),
            Frame(name="cam", pos=tuple(cam_pos)),
        ],
        cameras=[Camera(name="wrist_cam", frame="cam", fovy=WRIST_FOVY_DEG)],
    )
    cam_part = Body(
        name="camera_part",
        inertial=Inertial.box(CAMERA_MASS, (0.04, 0.03, 0.04)),
        pos=(0.0, cam_pos[1], cam_pos[2] - housing[2]),
    )
    weld(body, cam_part)
    body.add(_finger("left", -1.0))
    body.add(_finger("right", 1.0))
    return body


def robot_with_gripper(name: str, root: Body, *, floating: bool) -> Robot:
    """A :class:`Robot` carrying this gripper: its finger joints, their mechanical coupling and
    the finger pair that never collides are declared here, once, for every embodiment."""
    return Robot(
        name=name,
        root=root,
        floating=floating,
        gripper_joints=FINGER_JOINTS,
        coupled_joints=(FINGER_JOINTS,),
        exclude_contacts=(("finger_left", "finger_right"),),
    )
