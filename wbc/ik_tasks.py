"""Kinematic mode: a PlaCo KinematicsSolver on an internal reference state -> joint targets.

What UMI and PlaCo's own deployments run: each tick the IK moves its own copy of the robot
toward the targets (one QP step, integrated), and the robot's joint PD tracks the result
(``q_des``, ``dq_des = Δq / dt``), with a static gravity / stance-force feed-forward.

Tasks (priority, weight declared where built in :meth:`KinematicIK._build`): feet position
(hard), CoM in the shrunk support polygon (hard constraint), EE frame (soft, ee_pos_weight /
ee_rot_weight), trunk orientation and position (soft, trunk_*_weight), posture (soft,
posture_weight), joint position and velocity limits (hard).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import placo

from wbc.placo_model import PlacoModel
from wbc.qp_tasks import convex_hull, shrink_polygon
from wbc.se3 import rot_z

if TYPE_CHECKING:  # pragma: no cover
    from wbc.controller import ControllerConfig


class KinematicIK:
    """IK on an internal reference robot.

    Args:
        model: a PlacoModel used only by the IK (its state is the reference).
        config: the controller configuration.
    """

    def __init__(self, model: PlacoModel, config: ControllerConfig) -> None:
        self.model = model
        self.config = config
        self.floating = model.spec.floating
        self.feet = model.spec.feet
        self._built = False

    def reset(self, T_odom_base: np.ndarray, q: np.ndarray) -> None:
        """Start the reference at the measured state (spec-order joints ``q``), at rest."""
        self.model.write(T_odom_base, np.zeros(3), np.zeros(3), q, np.zeros_like(q))
        if not self._built:
            self._build()
            self._built = True
        self._latch()
        self.q_prev = self.model.robot.state.q[7:].copy()

    def _build(self) -> None:
        cfg, robot = self.config, self.model.robot
        s = placo.KinematicsSolver(robot)
        self.solver = s
        s.dt = cfg.control_dt
        s.mask_fbase(not self.floating)
        s.enable_joint_limits(True)  # hard
        s.enable_velocity_limits(True)  # hard
        # EE frame task: soft, ee_pos_weight / ee_rot_weight.
        self.ee = s.add_frame_task("tcp", self.model.frame("tcp"))
        self.ee.configure("ee", "soft", cfg.ee_pos_weight, cfg.ee_rot_weight)
        # Posture: soft, posture_weight (toward nominal).
        self.posture = s.add_joints_task()
        nominal = self.model.spec.nominal_q[self.model.spec_idx]
        self.posture.set_joints(
            {j: float(v) for j, v in zip(self.model.joints, nominal, strict=False)}
        )
        self.posture.configure("posture", "soft", cfg.kin_posture_weight)
        self.foot_tasks = []
        if self.floating:
            for f in self.feet:
                cf = self.model.contact_frames[f]
                t = s.add_position_task(cf, self.model.frame(cf)[:3, 3])
                t.configure(f, "hard", 1.0)  # hard: stance feet stay put
                self.foot_tasks.append(t)
            T_base = self.model.frame("base")
            # Trunk orientation and position: soft, trunk_rot_weight / trunk_pos_weight.
            self.trunk_rot = s.add_orientation_task("base", T_base[:3, :3])
            self.trunk_rot.configure("trunk_rot", "soft", cfg.trunk_rot_weight)
            self.trunk_pos = s.add_position_task("base", T_base[:3, 3])
            self.trunk_pos.configure("trunk_pos", "soft", cfg.trunk_pos_weight)
            # CoM over the support polygon: hard inequality with margin com_margin.
            self.com_poly = s.add_com_polygon_constraint(
                [np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0])], cfg.com_margin
            )

    def _latch(self) -> None:
        if not self.floating:
            return
        cfg = self.config
        pts = []
        for f, t in zip(self.feet, self.foot_tasks, strict=False):
            p = self.model.frame(self.model.contact_frames[f])[:3, 3]
            t.target_world = p
            pts.append((float(p[0]), float(p[1])))
        hull = convex_hull(pts)
        # PlaCo wants the polygon clockwise; convex_hull gives it counter-clockwise.
        self.com_poly.polygon = [np.array(p) for p in reversed(hull)]
        self.support = shrink_polygon(hull, cfg.com_margin)
        T_base = self.model.frame("base")
        yaw = math.atan2(T_base[1, 0], T_base[0, 0])
        self.trunk_rot.R_world_frame = rot_z(yaw)
        ground = float(np.mean([self.model.frame(f)[2, 3] for f in self.feet]))
        off = rot_z(yaw) @ np.array([cfg.trunk_x_offset, 0.0, 0.0])
        h = T_base[2, 3] - ground if cfg.trunk_height is None else cfg.trunk_height
        ref = np.array([T_base[0, 3] + off[0], T_base[1, 3] + off[1], ground + h])
        self.trunk_pos.target_world = ref
        self.trunk_ref = ref
        self.ground_z = ground

    def step(self, T_target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One IK step toward ``T_target`` (odom); returns model-order (q_ref, dq_ref)."""
        self.ee.T_world_frame = T_target
        self.solver.solve(True)
        self.model.robot.update_kinematics()
        q = np.asarray(self.model.robot.state.q[7:])
        dq = (q - self.q_prev) / self.config.control_dt
        self.q_prev = q.copy()
        return q, dq

    def feedforward(self) -> np.ndarray:
        """(nj,) static torques at the reference: gravity, and on the quadruped the stance forces
        that hold the weight (minimum-norm split over the four feet)."""
        robot = self.model.robot
        g = np.asarray(robot.generalized_gravity())
        if not self.floating:
            return g[6:]
        J = np.vstack(
            [
                robot.frame_jacobian(self.model.contact_frames[f], "local_world_aligned")[2:3]
                for f in self.feet
            ]
        )
        # Vertical forces only (tangential ones make MuJoCo's soft contacts creep):
        # Σ J_z,i,baseᵀ f_i = g_base in the least-squares sense (weight and tilt moments).
        f = np.linalg.lstsq(J[:, :6].T, g[:6], rcond=None)[0]
        return g[6:] - J[:, 6:].T @ f
