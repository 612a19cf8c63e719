"""The UR5e from its official DH parameters, with the shared gripper on its flange.

Vendor facts (Universal Robots, "DH parameters for calculations of kinematics and
dynamics"): d1 0.1625, a2 −0.425, a3 −0.3922, d4 0.1333, d5 0.0997, d6 0.0996 m;
α = (π/2, 0, 0, π/2, −π/2, 0); link masses 4.0 (base), 3.7, 8.393, 2.275, 1.219, 1.219,
0.189 kg; centres of mass in the DH frames; torque limits 150 / 150 / 150 / 28 / 28 / 28 N·m;
speed limits π rad/s. Inertias are estimates (solid cylinders of the link's size), shapes
are capsules of the arm's real proportions.

Body frames: body i is DH frame i−1 rotated by θ_i about z, so joint i turns about its body
z axis and body i+1 is placed in body i by ``C_i = Tz(d_i) Tx(a_i) Rx(α_i)``.
"""

from __future__ import annotations

import numpy as np

from legs_f2f.models.description import Body, Geom, Inertial, Joint, Robot, weld
from legs_f2f.models.gripper import build_gripper, robot_with_gripper
from wbc.robots import UR5E_JOINTS
from wbc.se3 import make_T, mat_to_quat, rot_x, rot_y

D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)  # [m]
A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)  # [m]
ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)  # [rad]
BASE_MASS = 4.0  # [kg]
MASSES = (3.7, 8.393, 2.275, 1.219, 1.219, 0.189)  # [kg]
COMS_DH = (  # [m] centre of mass of link i in DH frame i
    (0.0, -0.02561, 0.00193),
    (0.2125, 0.0, 0.11336),
    (0.15, 0.0, 0.0265),
    (0.0, -0.0018, 0.01634),
    (0.0, 0.0018, 0.01634),
    (0.0, 0.0, -0.001159),
)
EFFORTS = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)  # [N·m]
VELOCITY = np.pi  # [rad/s]
LIMITS = ((-2 * np.pi, 2 * np.pi),) * 2 + ((-np.pi, np.pi),) + ((-2 * np.pi, 2 * np.pi),) * 3
ARMATURE = (0.1, 0.1, 0.1, 0.04, 0.04, 0.04)  # [kg·m²] reflected rotor inertia (estimate)
DAMPING = 0.5  # [N·m·s/rad] (estimate)
JOINTS = UR5E_JOINTS
LINKS = (
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)
# (radius, length) of each link for inertia estimates and shapes; the cylinder axis in the
# DH frame: 'z' for the short wrist bodies, 'x' for the two long links.
SHAPES = (
    (0.06, 0.15, "z"),
    (0.054, 0.425, "x"),
    (0.04, 0.392, "x"),
    (0.04, 0.12, "z"),
    (0.04, 0.12, "z"),
    (0.032, 0.04, "z"),
)
UR_COLOR = (0.55, 0.65, 0.75, 1.0)


def dh(i: int) -> np.ndarray:
    """(4, 4) C_i = Tz(d_i) Tx(a_i) Rx(alpha_i), i = 0..5."""
    return make_T(p=(0.0, 0.0, D[i])) @ make_T(p=(A[i], 0.0, 0.0)) @ make_T(rot_x(ALPHA[i]))


def _link(i: int) -> Body:
    c = dh(i)
    r, length, axis = SHAPES[i]
    com_dh = np.array(COMS_DH[i])
    if axis == "x":  # long link along DH x, from the joint at x = -a_i to x = 0
        center = np.array([-A[i] / 2.0, 0.0, com_dh[2]])
        inert = Inertial.cylinder(MASSES[i], r, length, axis=0)
        shape_rot = rot_y(np.pi / 2)
    else:
        center = com_dh
        inert = Inertial.cylinder(MASSES[i], r, length, axis=2)
        shape_rot = np.eye(3)
    rc = c[:3, :3]
    inertia = rc @ inert.I @ rc.T
    shape = c @ make_T(shape_rot, center)
    lo, hi = LIMITS[i]
    return Body(
        name=LINKS[i],
        joint=Joint(
            name=JOINTS[i],
            axis=(0.0, 0.0, 1.0),
            lower=lo,
            upper=hi,
            effort=EFFORTS[i],
            velocity=VELOCITY,
            armature=ARMATURE[i],
            damping=DAMPING,
        ),
        inertial=Inertial(
            mass=MASSES[i],
            com=tuple((c @ np.append(com_dh, 1.0))[:3]),
            inertia=tuple(map(tuple, inertia)),
        ),
        geoms=[
            Geom(
                name=f"{LINKS[i]}_shape",
                kind="capsule",
                size=(r, length / 2.0),
                pos=tuple(shape[:3, 3]),
                quat=tuple(mat_to_quat(shape[:3, :3])),
                rgba=UR_COLOR,
            )
        ],
    )


def build() -> Robot:
    """The UR5e + gripper description (fixed base at the origin of ``base_link``)."""
    root = Body(
        name="base_link",
        inertial=Inertial.cylinder(BASE_MASS, 0.075, 0.09, axis=2, com=(0.0, 0.0, 0.045)),
        geoms=[
            Geom(
                name="base_shape",
                kind="cylinder",
                size=(0.075, 0.045),
                pos=(0.0, 0.0, 0.045),
                rgba=UR_COLOR,
            )
        ],
    )
    parent = root
    for i in range(6):
        body = _link(i)
        if i > 0:
            t = dh(i - 1)
            body.pos, body.quat = tuple(t[:3, 3]), tuple(mat_to_quat(t[:3, :3]))
        parent = parent.add(body)
    weld(parent, build_gripper(), dh(5))  # tool0 = C_6 in wrist_3; gripper z = tool0 z
    robot = robot_with_gripper("ur5e", root, floating=False)
    robot.validate()
    return robot
