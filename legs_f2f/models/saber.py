"""The Hexfellow Saber 6-DoF arm: every number of the model in one place.

Vendor facts: the joint limits and the joint speed (4.5 rad/s). No public model gives the
link lengths, masses or torque limits: :data:`SABER` holds plausible estimates (reach from
the shoulder to the flange 0.63 m, arm mass 3.2 kg, close to the ARX5 that UMI-on-Legs uses).
Replace them with the vendor's URDF numbers when it is published;
robots/go2_saber/README.md lists each with its source.

Kinematics at zero position: every link frame is aligned with ``arm_base`` (x forward, z up),
the arm stretched straight forward. j1 yaws about z, j2 pitches the upper arm up (axis −y),
j3 bends the elbow down (axis +y), j4 rolls the forearm (x), j5 pitches the wrist (y), j6
rolls the flange (x).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from legs_f2f.models.description import Body, Geom, Inertial, Joint

VENDOR_LIMITS = (  # [rad] (lower, upper), Hexfellow Saber datasheet
    (-2.967, 2.967),
    (-1.57, 2.094),
    (-0.393, np.pi),
    (-2.967, 2.967),
    (-1.6, 1.6),
    (-1.57, 1.57),
)
VENDOR_JOINT_SPEED = 4.5  # [rad/s] datasheet


@dataclass(frozen=True, kw_only=True)
class SaberParams:
    """Estimated geometry and mass properties of the Saber arm.

    Attributes:
        shoulder_height: j1 -> j2 along z [m].
        upper_arm: j2 -> j3 along x [m].
        forearm: j3 -> j4 ... j5 along x [m] (j4 sits at the elbow end of the forearm).
        wrist1: j5 -> j6 along x [m].
        flange: j6 -> flange along x [m].
        masses: (6,) link masses j1..j6 [kg].
        radii: (6,) link radii used for the shapes and the inertia estimates [m].
        efforts: (6,) torque limits [N·m].
        armature: (6,) reflected rotor inertia [kg·m²].
        damping: viscous joint damping in the simulator [N·m·s/rad].
    """

    shoulder_height: float = 0.065
    upper_arm: float = 0.28
    forearm: float = 0.22
    wrist1: float = 0.05
    wrist2: float = 0.05
    flange: float = 0.03
    masses: tuple[float, ...] = (0.60, 0.90, 0.70, 0.40, 0.35, 0.25)
    radii: tuple[float, ...] = (0.045, 0.04, 0.035, 0.03, 0.03, 0.03)
    efforts: tuple[float, ...] = (30.0, 40.0, 30.0, 10.0, 10.0, 10.0)
    armature: tuple[float, ...] = (0.02, 0.02, 0.02, 0.005, 0.005, 0.005)
    damping: float = 0.1

    def __post_init__(self) -> None:
        for name in ("masses", "radii", "efforts", "armature"):
            v = getattr(self, name)
            if len(v) != 6 or min(v) < 0.0:
                raise ValueError(f"SaberParams.{name} needs 6 non-negative values, got {v}")

    @property
    def reach(self) -> float:
        """Shoulder (j2) to flange, arm stretched [m]."""
        return self.upper_arm + self.forearm + self.wrist1 + self.wrist2 + self.flange

    @property
    def mass(self) -> float:
        return float(sum(self.masses))


SABER = SaberParams()

ARM_JOINTS = tuple(f"arm_j{i}" for i in range(1, 7))
ARM_COLOR = (0.85, 0.85, 0.88, 1.0)


def _link_x(name: str, joint: Joint, pos, length: float, mass: float, radius: float) -> Body:
    """A link whose body runs ``length`` along +x from its joint."""
    rot_y90 = (np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0)  # capsule z -> x
    return Body(
        name=name,
        pos=pos,
        joint=joint,
        inertial=Inertial.cylinder(
            mass, radius, max(length, 2 * radius), axis=0, com=(length / 2.0, 0.0, 0.0)
        ),
        geoms=[
            Geom(
                name=f"{name}_shape",
                kind="capsule",
                size=(radius, max(length / 2.0, 1e-3)),
                pos=(length / 2.0, 0.0, 0.0),
                quat=rot_y90,
                rgba=ARM_COLOR,
            )
        ],
    )


def build_saber(p: SaberParams = SABER) -> tuple[Body, Body]:
    """The arm from j1 to j6.

    Returns:
        (link1, link6): the first moving body (to attach under ``arm_base``) and the last (the
        flange is at ``(p.flange, 0, 0)`` in link6, for the gripper).
    """

    def joint(i: int, axis) -> Joint:
        lo, hi = VENDOR_LIMITS[i]
        return Joint(
            name=ARM_JOINTS[i],
            axis=axis,
            lower=lo,
            upper=hi,
            effort=p.efforts[i],
            velocity=VENDOR_JOINT_SPEED,
            armature=p.armature[i],
            damping=p.damping,
        )

    m, r = p.masses, p.radii
    link1 = Body(
        name="arm_link1",
        joint=joint(0, (0.0, 0.0, 1.0)),
        inertial=Inertial.cylinder(
            m[0], r[0], p.shoulder_height, axis=2, com=(0.0, 0.0, p.shoulder_height / 2.0)
        ),
        geoms=[
            Geom(
                name="arm_link1_shape",
                kind="cylinder",
                size=(r[0], p.shoulder_height / 2),
                pos=(0.0, 0.0, p.shoulder_height / 2.0),
                rgba=ARM_COLOR,
            )
        ],
    )
    link2 = link1.add(
        _link_x(
            "arm_link2",
            joint(1, (0.0, -1.0, 0.0)),
            (0.0, 0.0, p.shoulder_height),
            p.upper_arm,
            m[1],
            r[1],
        )
    )
    link3 = link2.add(
        _link_x(
            "arm_link3", joint(2, (0.0, 1.0, 0.0)), (p.upper_arm, 0.0, 0.0), p.forearm, m[2], r[2]
        )
    )
    link4 = link3.add(
        _link_x("arm_link4", joint(3, (1.0, 0.0, 0.0)), (p.forearm, 0.0, 0.0), p.wrist1, m[3], r[3])
    )
    link5 = link4.add(
        _link_x("arm_link5", joint(4, (0.0, 1.0, 0.0)), (p.wrist1, 0.0, 0.0), p.wrist2, m[4], r[4])
    )
    link6 = link5.add(
        _link_x("arm_link6", joint(5, (1.0, 0.0, 0.0)), (p.wrist2, 0.0, 0.0), p.flange, m[5], r[5])
    )
    return link1, link6


# Gripper on the flange: gripper z (approach) = link6 x, gripper x (finger opening, image
# right) = −link6 y, gripper y (image down) = −link6 z; the camera is above the fingers.
R_LINK6_GRIPPER = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
