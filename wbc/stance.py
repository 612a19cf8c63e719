"""The stance of a legged robot, latched once when the controller (re)starts.

Both solvers (:class:`~wbc.qp_tasks.DynamicsQP`, :class:`~wbc.ik_tasks.KinematicIK`) hold the
feet where they stand and the trunk at a nominal pose above them; :func:`latch_stance` takes
those references from the model's current state, in one place::

    feet        contact points of the stance feet, odom [m]
    hull        CCW convex hull of their (x, y) (the support polygon)
    support     the hull shrunk by ``com_margin`` toward its centroid
    yaw         the trunk's heading; the trunk orientation reference is rot_z(yaw)
    ground_z    mean height of the feet frames [m]
    trunk_ref   nominal trunk position: where it stands (+ trunk_x_offset along its heading),
                at ``trunk_height`` above ground_z (as it stands when None) [m]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wbc.placo_model import PlacoModel
from wbc.polygon import convex_hull, shrink_polygon
from wbc.se3 import rot_z


@dataclass(frozen=True, kw_only=True)
class Stance:
    """The latched stance (see the module docstring).

    Attributes:
        feet: (n_feet, 3) contact point positions in odom [m].
        hull: CCW support polygon [(x, y), ...] [m].
        support: ``hull`` shrunk by the margin [m].
        R_trunk: (3, 3) trunk orientation reference (level, yaw held).
        ground_z: mean feet-frame height [m].
        trunk_ref: (3,) nominal trunk position [m].
    """

    feet: np.ndarray
    hull: list[tuple[float, float]]
    support: list[tuple[float, float]]
    R_trunk: np.ndarray
    ground_z: float
    trunk_ref: np.ndarray


def latch_stance(
    model: PlacoModel, com_margin: float, trunk_height: float | None, trunk_x_offset: float
) -> Stance:
    """The stance of ``model``'s current state (a floating-base robot with feet).

    Args:
        model: the PlaCo model, its state written.
        com_margin: support polygon shrink [m].
        trunk_height: nominal trunk height above the feet [m], None: as it stands.
        trunk_x_offset: nominal trunk offset along its heading [m].
    """
    feet = [model.frame(model.contact_frames[f])[:3, 3] for f in model.spec.feet]
    pts = [(float(p[0]), float(p[1])) for p in feet]
    hull = convex_hull(pts)
    T_base = model.frame("base")
    yaw = math.atan2(T_base[1, 0], T_base[0, 0])
    ground = float(np.mean([model.frame(f)[2, 3] for f in model.spec.feet]))
    off = rot_z(yaw) @ np.array([trunk_x_offset, 0.0, 0.0])
    h = T_base[2, 3] - ground if trunk_height is None else trunk_height
    ref = np.array([T_base[0, 3] + off[0], T_base[1, 3] + off[1], ground + h])
    return Stance(
        feet=np.array(feet),
        hull=hull,
        support=shrink_polygon(hull, com_margin),
        R_trunk=rot_z(yaw),
        ground_z=ground,
        trunk_ref=ref,
    )
