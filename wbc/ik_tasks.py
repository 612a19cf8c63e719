"""Kinematic mode: a PlaCo KinematicsSolver on an internal reference state -> joint targets.

What UMI and PlaCo's own deployments run: each tick the IK moves its own copy of the robot
toward the targets (one QP step, integrated), and the robot's joint PD tracks the result
(``q_des``, ``dq_des = Δq / dt``), with the reference's inverse dynamics (gravity, stance
forces, low-passed inertial terms) as feed-forward. The EE target is corrected by the
measured base (odom drift, PD sag) and rate-limited.

Tasks (priority, weight declared where built in :meth:`KinematicIK._build`): feet position
(hard), CoM in the shrunk support polygon (hard constraint), EE frame (soft, ee_pos_weight /
ee_rot_weight), trunk orientation and position (soft, trunk_*_weight), posture (soft,
posture_weight), joint position and velocity limits (hard).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import placo

from wbc.placo_model import PlacoModel
from wbc.polygon import convex_hull, shrink_polygon
from wbc.se3 import inv_T, so3_exp, so3_log
from wbc.stance import latch_stance


@dataclass(frozen=True, kw_only=True)
class IKConfig:
    """Settings of :class:`KinematicIK` (the controller's kinematic mode).

    Attributes:
        ee_pos_weight, ee_rot_weight: soft weights of the EE frame task.
        trunk_rot_weight, trunk_pos_weight: soft weights of the trunk orientation / position.
        trunk_height: nominal trunk height above the feet [m] (None: as at start).
        trunk_x_offset: nominal trunk x offset from its pose at start, trunk frame [m].
        com_margin: margin of the CoM polygon constraint [m].
        posture_weight: posture regularisation.
        correction_tau: time constant of the base correction [s] (reference base <-
            estimated base, applied to the EE target; 0: off).
        correction_max, correction_max_rot: bounds of that correction [m], [rad].
        max_speed, max_rot_speed: fastest the reference's tcp moves toward its target
            [m/s], [rad/s].
        ff_acc_tau: low-pass time constant of the reference acceleration in the
            inverse-dynamics feed-forward [s] (0: gravity and stance forces only).
        ee_yield_min: while the stance asks the EE task to yield (``stance_excess``, a foot
            sliding or without contact: wbc.slip), its weights fall to this fraction [-].
    """

    ee_pos_weight: float = 1.0
    ee_rot_weight: float = 0.3
    trunk_rot_weight: float = 0.2
    trunk_pos_weight: float = 0.2
    trunk_height: float | None = None
    trunk_x_offset: float = 0.0
    com_margin: float = 0.04
    posture_weight: float = 1e-4
    correction_tau: float = 0.02
    correction_max: float = 0.02
    correction_max_rot: float = 0.05
    max_speed: float = 0.8
    max_rot_speed: float = 3.0
    ee_yield_min: float = 0.02
    ff_acc_tau: float = 0.02


class KinematicIK:
    """IK on an internal reference robot.

    Args:
        model: a PlacoModel used only by the IK (its state is the reference).
        config: the IK's settings.
        control_dt: the controller's tick period [s].
    """

    def __init__(self, model: PlacoModel, config: IKConfig, control_dt: float) -> None:
        self.model = model
        self.config = config
        self.control_dt = float(control_dt)
        self.floating = model.spec.floating
        self.feet = model.spec.feet
        self._built = False
        #: the stance's request to yield (wbc.slip yield_excess), set before each step
        self.stance_excess = 0.0
        #: steps in which the EE task yielded to the stance
        self.yield_ticks = 0
        self._ee_f = 1.0

    def reset(self, T_odom_base: np.ndarray, q: np.ndarray) -> None:
        """Start the reference at the measured state (spec-order joints ``q``), at rest."""
        self.model.write(T_odom_base, np.zeros(3), np.zeros(3), q, np.zeros_like(q))
        if not self._built:
            self._build()
            self._built = True
        self._latch()
        self.q_prev = self.model.robot.state.q[7:].copy()
        self.corr_p = np.zeros(3)  # filtered base correction: position [m]
        self.corr_w = np.zeros(3)  # and rotation vector [rad]
        self.v_prev = np.zeros(self.model.nv)  # reference velocity of the last step
        self.acc = np.zeros(self.model.nv)  # its low-passed acceleration

    def _build(self) -> None:
        cfg, robot = self.config, self.model.robot
        s = placo.KinematicsSolver(robot)
        self.solver = s
        s.dt = self.control_dt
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
        self.posture.configure("posture", "soft", cfg.posture_weight)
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
        st = latch_stance(self.model, cfg.com_margin, cfg.trunk_height, cfg.trunk_x_offset)
        for t, p in zip(self.foot_tasks, st.feet, strict=True):
            t.target_world = p
        # PlaCo wants the polygon clockwise; the hull is counter-clockwise.
        self.com_poly.polygon = [np.array(p) for p in reversed(st.hull)]
        self.support = st.support
        self.trunk_rot.R_world_frame = st.R_trunk
        self.R_trunk = st.R_trunk
        self.trunk_pos.target_world = st.trunk_ref
        self.trunk_ref = st.trunk_ref
        self.ground_z = st.ground_z
        self.feet_xy = [(float(p[0]), float(p[1])) for p in st.feet]

    def relatch_feet(self, which: np.ndarray, feet_odom: np.ndarray) -> None:
        """Re-latch the feet of the ``which`` mask (n_feet,) at ``feet_odom`` (n_feet, 3), the
        measured feet in odom: the reference's stance targets and the CoM polygon follow them,
        and the trunk reference the mean horizontal displacement (as the dynamic QP's)."""
        if not self.floating:
            return
        pts = list(self.feet_xy)
        shift = np.zeros(2)
        k = 0
        for i, t in enumerate(self.foot_tasks):
            if which[i]:
                t.target_world = np.array(feet_odom[i], dtype=float)
                shift += feet_odom[i][:2] - np.array(pts[i])
                pts[i] = (float(feet_odom[i][0]), float(feet_odom[i][1]))
                k += 1
        if k == 0:
            return
        self.feet_xy = pts
        hull = convex_hull(pts)
        self.com_poly.polygon = [np.array(p) for p in reversed(hull)]
        self.support = shrink_polygon(hull, self.config.com_margin)
        self.trunk_ref = self.trunk_ref + np.array([*(shift / len(self.feet)), 0.0])
        self.trunk_pos.target_world = self.trunk_ref

    def step(
        self, T_target: np.ndarray, T_meas_base: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """One IK step toward ``T_target`` (odom); returns model-order (q_ref, dq_ref).

        ``T_meas_base`` (the estimated base pose in odom; quadruped only): the target is moved
        by the low-passed (bounded) transform reference base <- measured base, so that the
        *real* tcp (measured base ∘ reference joints) lands on the target: it absorbs the odom
        drift under the feet and the trunk's sag / tilt on the PD's compliance, which the
        open-loop reference does not see. The reference tcp then moves toward it at most
        max_speed / max_rot_speed (a jump in the target would otherwise move the
        reference in one tick and the stiff PD would kick the feet).
        """
        cfg = self.config
        dt = self.control_dt
        robot = self.model.robot
        if self.floating and T_meas_base is not None and cfg.correction_tau > 0.0:
            E = robot.get_T_world_frame("base") @ inv_T(T_meas_base)
            a = dt / (cfg.correction_tau + dt)
            self.corr_p += a * (E[:3, 3] - self.corr_p)
            self.corr_w += a * (so3_log(E[:3, :3]) - self.corr_w)
            # Bounded: it is there for drift and sag, not to chase a push.
            n = math.sqrt(float(self.corr_p @ self.corr_p))
            if n > cfg.correction_max:
                self.corr_p *= cfg.correction_max / n
            n = math.sqrt(float(self.corr_w @ self.corr_w))
            if n > cfg.correction_max_rot:
                self.corr_w *= cfg.correction_max_rot / n
            R = so3_exp(self.corr_w)
            T = np.empty((4, 4))
            T[:3, :3] = R @ T_target[:3, :3]
            T[:3, 3] = R @ T_target[:3, 3] + self.corr_p
            T[3] = (0.0, 0.0, 0.0, 1.0)
            T_target = T
        T_tcp = robot.get_T_world_frame("tcp")
        e = T_target[:3, 3] - T_tcp[:3, 3]
        en = math.sqrt(float(e @ e))
        w = so3_log(T_target[:3, :3] @ T_tcp[:3, :3].T)
        wn = math.sqrt(float(w @ w))
        dp, dr = cfg.max_speed * dt, cfg.max_rot_speed * dt
        if en > dp or wn > dr:
            T = np.array(T_target, dtype=float)
            if en > dp:
                T[:3, 3] = T_tcp[:3, 3] + e * (dp / en)
            if wn > dr:
                T[:3, :3] = so3_exp(w * (dr / wn)) @ T_tcp[:3, :3]
            T_target = T
        self.ee.T_world_frame = T_target
        # The stance before tracking: a sliding or unloaded foot lowers the EE weights.
        f = max(cfg.ee_yield_min, 1.0 - self.stance_excess) if self.stance_excess > 0.0 else 1.0
        if f < 1.0:
            self.yield_ticks += 1
        if f != self._ee_f:
            self.ee.configure("ee", "soft", cfg.ee_pos_weight * f, cfg.ee_rot_weight * f)
            self._ee_f = f
        self.solver.solve(True)
        robot.update_kinematics()
        q = np.asarray(robot.state.q[7:])
        dq = (q - self.q_prev) / dt
        self.q_prev = q.copy()
        if cfg.ff_acc_tau > 0.0:
            v = np.array(robot.state.qd)
            a = dt / (cfg.ff_acc_tau + dt)
            self.acc += a * ((v - self.v_prev) / dt - self.acc)
            self.v_prev = v
        return q, dq

    def feedforward(self) -> np.ndarray:
        """(nj,) feed-forward torques at the reference: its inverse dynamics (gravity, and with
        ff_acc_tau > 0 the inertial and Coriolis terms of its low-passed motion plus the
        motors' armature and damping), and on the quadruped minus the stance forces that
        carry the base's share (vertical, minimum-norm split over the four feet)."""
        robot = self.model.robot
        if self.config.ff_acc_tau > 0.0:
            tau = robot.mass_matrix() @ self.acc + robot.non_linear_effects()
            tau[6:] += self.model.damping[6:] * robot.state.qd[6:]
        else:
            tau = np.asarray(robot.generalized_gravity())
        if not self.floating:
            return tau[6:]
        J = np.vstack(
            [
                robot.frame_jacobian(self.model.contact_frames[f], "local_world_aligned")[2:3]
                for f in self.feet
            ]
        )
        # Vertical forces only (tangential ones make MuJoCo's soft contacts creep):
        # Σ J_z,i,baseᵀ f_i = tau_base in the least-squares sense (weight and tilt moments).
        f = np.linalg.lstsq(J[:, :6].T, tau[:6], rcond=None)[0]
        return tau[6:] - J[:, 6:].T @ f
