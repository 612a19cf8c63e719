"""The torque-level whole-body QP (PlaCo DynamicsSolver) for both robots.

Decision variables: joint accelerations ``qdd`` (nv = 6 + nj) and, on the quadruped, the four
foot contact forces (3 each). PlaCo writes ``tau = M qdd + h + D qd - Σ Jᵢᵀ fᵢ`` and imposes
``tau_base = 0`` (floating) or masks the base (fixed, UR5e).

Tasks and constraints, with their priority and weight where they are built (see
:meth:`DynamicsQP._build`):

==========================  ========  ===========================================
term                        priority  what
==========================  ========  ===========================================
foot position ×4            hard      zero stance-foot acceleration (kp = kd = 0)
unilateral point contact    hard      fz >= 0, friction pyramid |fx|,|fy| <= μ' fz,
                                      μ' = mu (1 - friction_margin): below the
                                      floor's friction, so a planned force is realised
EE frame task ('tcp')       soft      ee_pos_weight / ee_rot_weight, feed-forward
trunk orientation ('base')  soft      trunk_rot_weight (roll = pitch = 0, yaw held)
trunk position ('base')     soft      trunk_pos_weight (lean and height); both trunk
                                      weights ramp to trunk_bound_weight beyond the
                                      free zone (trunk_free_pos / trunk_free_rot)
CoM xy in support polygon   soft      0 while the capture point c + dc/omega is inside the
                                      shrunk polygon, ramping to com_weight outside (the
                                      EE weights then fall to ee_yield_min: balance first)
posture (joints task)       soft      posture_weight, toward the nominal posture
torque regularisation       soft      torque_cost (PlaCo's own)
torque / joint / velocity   hard      PlaCo's limit inequalities; the torque limits
                                      are the controller's (the effort limits less its
                                      torque_margin: the forces planned are the forces
                                      the motors give)
==========================  ========  ===========================================

The stance follows the feet: :meth:`DynamicsQP.relatch_feet` moves the stance targets, the
support polygon and the trunk reference to where the feet now are (wbc.slip decides when).
The EE task yields (its weights fall to ee_yield_min of theirs) when the capture point leaves
the polygon, the trunk leaves its bounds, or the stance asks it to (``stance_excess``: a foot
sliding or without contact); :attr:`DynamicsQP.yield_ticks` counts the solves where it did.

The trunk weights are small against the EE's, so when the arm alone cannot reach, the QP
moves the trunk (lean, lower, raise, yaw) while the feet stay put.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import placo

from wbc.placo_model import PlacoModel
from wbc.polygon import convex_hull, project_into_polygon, shrink_polygon
from wbc.stance import latch_stance


@dataclass
class QPResult:
    """One solve: success flag, joint torques (model joint order) and accelerations (nv)."""

    success: bool
    tau: np.ndarray
    qdd: np.ndarray


@dataclass(frozen=True, kw_only=True)
class QPConfig:
    """Settings of :class:`DynamicsQP` (the controller's dynamic mode; gains in SI units,
    weights dimensionless).

    Attributes:
        mu: friction coefficient of the floor under the feet [-] (the QP plans with
            ``mu (1 - friction_margin)``).
        friction_margin: fraction of ``mu`` kept in reserve by the friction pyramids [-], in
            [0, 1) (also covers the pyramid's corners, which reach sqrt(2) of its side).
        ee_kp, ee_kd: EE position gains [1/s²], [1/s] (kd None: critically damped).
        ee_rot_kp, ee_rot_kd: EE orientation gains.
        ee_pos_weight, ee_rot_weight: soft weights of the EE frame task.
        trunk_kp: trunk pose gain [1/s²] (critically damped).
        trunk_rot_weight, trunk_pos_weight: soft weights of the trunk orientation / position.
        trunk_height: nominal trunk height above the feet [m] (None: as at start).
        trunk_free_pos, trunk_free_rot: trunk deviation from its reference [m] / tilt [rad]
            allowed at the low trunk weights; beyond, the weights ramp (over
            trunk_bound_ramp [m] / trunk_bound_ramp_rot [rad]) to trunk_bound_weight.
        trunk_x_offset: nominal trunk x offset from its pose at start, trunk frame [m].
        com_kp, com_weight: CoM task gain / weight once the CoM is outside the polygon.
        com_margin: support polygon shrink [m]; com_ramp: weight ramp distance [m].
        com_dcm: judge balance on the capture point c + dc/omega (True) or the CoM (False).
        ee_yield_dist, ee_yield_min: while the capture point is outside the shrunk polygon,
            the EE weights fall linearly to ee_yield_min of theirs over ee_yield_dist [m]
            (balance before tracking; 0: off).
        posture_kp, posture_weight: posture regularisation.
        torque_cost: PlaCo's Σ tau² weight.
        contact_force_weight: Σ f² weight.
        contact_tangential_weight: Σ f_t² weight (keeps the feet from creeping).
        qdd_safe: safe deceleration used by the joint-limit constraint [rad/s²].
    """

    mu: float = 0.9
    friction_margin: float = 1.0 / 3.0
    ee_kp: float = 900.0
    ee_kd: float | None = None
    ee_rot_kp: float = 600.0
    ee_rot_kd: float | None = None
    ee_pos_weight: float = 1.0
    ee_rot_weight: float = 0.3
    trunk_kp: float = 100.0
    trunk_rot_weight: float = 0.2
    trunk_pos_weight: float = 0.2
    trunk_height: float | None = None
    trunk_free_pos: float = 0.06
    trunk_free_rot: float = 0.25
    trunk_bound_weight: float = 5.0
    trunk_bound_ramp: float = 0.03
    trunk_bound_ramp_rot: float = 0.15
    trunk_x_offset: float = 0.0
    com_kp: float = 100.0
    com_weight: float = 10.0
    com_margin: float = 0.04
    com_ramp: float = 0.01
    com_dcm: bool = True
    ee_yield_dist: float = 0.02
    ee_yield_min: float = 0.02
    posture_kp: float = 25.0
    posture_weight: float = 1e-3
    torque_cost: float = 1e-4
    contact_force_weight: float = 1e-6
    contact_tangential_weight: float = 1e-3
    qdd_safe: float = 5.0

    def __post_init__(self) -> None:
        for name in ("mu", "ee_kp", "ee_rot_kp", "trunk_kp"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"QPConfig.{name} must be finite and > 0, got {v!r}")
        fm = self.friction_margin
        if not (isinstance(fm, int | float) and math.isfinite(fm) and 0.0 <= fm < 1.0):
            raise ValueError(f"QPConfig.friction_margin must be in [0, 1), got {fm!r}")

    @property
    def ee_kd_value(self) -> float:
        return 2.0 * math.sqrt(self.ee_kp) if self.ee_kd is None else self.ee_kd

    @property
    def ee_rot_kd_value(self) -> float:
        return 2.0 * math.sqrt(self.ee_rot_kp) if self.ee_rot_kd is None else self.ee_rot_kd


class DynamicsQP:
    """The torque-level QP of one robot (floating base with four feet, or fixed base).

    Args:
        model: the PlaCo model (its state is written by the controller before each solve).
        config: the QP's settings.
        control_dt: the controller's tick period [s].
        torque_limits: (nj,) torque bounds inside the QP, model joint order [N·m], > 0
            (None: the model's effort limits). The controller passes its effort limits less
            its ``torque_margin``.
    """

    def __init__(
        self,
        model: PlacoModel,
        config: QPConfig,
        control_dt: float,
        torque_limits: np.ndarray | None = None,
    ) -> None:
        if torque_limits is None:
            torque_limits = np.asarray(model.effort, dtype=float)
        lim = np.asarray(torque_limits, dtype=float)
        if lim.shape != (len(model.joints),) or not (np.isfinite(lim).all() and (lim > 0).all()):
            raise ValueError(
                f"DynamicsQP torque_limits must be ({len(model.joints)},) finite and > 0, "
                f"got shape {lim.shape}"
            )
        self.torque_limits = lim
        self.model = model
        self.config = config
        self.control_dt = float(control_dt)
        self.floating = model.spec.floating
        self.feet = model.spec.feet
        #: solves that needed the joint / velocity limits relaxed to be feasible
        self.relaxed = 0
        #: solves in which the EE task yielded to the stance / balance
        self.yield_ticks = 0
        #: the stance's request to yield (wbc.slip yield_excess), set before each solve
        self.stance_excess = 0.0
        self.last_solve_s = 0.0
        self._build()
        if self.floating:
            # Balance bookkeeping shared by the backends (set each solve by _balance).
            self.com_on = False
            self._com_inside = 0
            self._com_w = 0.0
            self._wp, self._wr = config.trunk_pos_weight, config.trunk_rot_weight
            self._ee_f = 1.0
            #: capture point's distance outside the shrunk support polygon at the last solve [m]
            self.balance_out = 0.0
        self.latch()

    # -- backend hooks (PlaCo here; wbc.qp_osqp.OsqpDynamicsQP overrides them) ---------------

    def _build(self) -> None:
        cfg, robot = self.config, self.model.robot
        s = placo.DynamicsSolver(robot)
        self.solver = s
        s.dt = self.control_dt
        s.torque_cost = cfg.torque_cost  # soft: Σ tau² (PlaCo's regularisation)
        s.mask_fbase(not self.floating)
        s.enable_torque_limits(True)  # hard
        # Torque limits inside the QP (the controller's: effort limits less its margin).
        for j, e in zip(self.model.joints, self.torque_limits, strict=True):
            self.model.robot.set_torque_limit(j, float(e))
        s.enable_joint_limits(True)  # hard (velocity bound toward each limit)
        s.enable_velocity_limits(True)  # hard
        for j in self.model.joints:
            s.set_qdd_safe(j, cfg.qdd_safe)
        T_tcp = self.model.frame("tcp")

        # EE frame task: soft, ee_pos_weight / ee_rot_weight; feed-forward set each tick.
        self.ee = s.add_frame_task("tcp", T_tcp)
        self.ee.configure("ee", "soft", cfg.ee_pos_weight, cfg.ee_rot_weight)
        self.ee_pos = self.ee.position()
        self.ee_rot = self.ee.orientation()
        self.ee_pos.kp, self.ee_pos.kd = cfg.ee_kp, cfg.ee_kd_value
        self.ee_rot.kp, self.ee_rot.kd = cfg.ee_rot_kp, cfg.ee_rot_kd_value

        # Posture regularisation: soft, posture_weight, toward the nominal posture.
        nominal = self.model.spec.nominal_q[self.model.spec_idx]
        self.posture = s.add_joints_task()
        self.posture.set_joints(
            {j: float(v) for j, v in zip(self.model.joints, nominal, strict=False)}
        )
        self.posture.configure("posture", "soft", cfg.posture_weight)
        self.posture.kp = cfg.posture_kp
        self.posture.kd = 2.0 * math.sqrt(cfg.posture_kp)

        self.foot_tasks = []
        self.contacts = []
        if self.floating:
            for f in self.feet:
                # Stance foot: hard, zero acceleration (no position/velocity feedback, so
                # estimator drift in odom never makes the QP push a foot).
                cf = self.model.contact_frames[f]
                t = s.add_position_task(cf, self.model.frame(cf)[:3, 3])
                t.configure(f, "hard", 1.0)
                t.kp, t.kd = 0.0, 0.0
                c = s.add_unilateral_point_contact(t)  # hard: fz >= 0, friction pyramid
                c.mu = cfg.mu * (1.0 - cfg.friction_margin)  # below the floor's
                c.weight_forces = cfg.contact_force_weight  # soft: small force regulariser
                # soft: tangential forces. MuJoCo's soft contacts creep under a steady
                # tangential load (~30 mm/s at 0.26 fz); without this term the feet splay.
                c.weight_tangentials = cfg.contact_tangential_weight
                self.foot_tasks.append(t)
                self.contacts.append(c)
            T_base = self.model.frame("base")
            # Trunk orientation: soft, trunk_rot_weight (level, yaw held).
            self.trunk_rot = s.add_orientation_task("base", T_base[:3, :3])
            self.trunk_rot.configure("trunk_rot", "soft", cfg.trunk_rot_weight)
            self.trunk_rot.kp = cfg.trunk_kp
            self.trunk_rot.kd = 2.0 * math.sqrt(cfg.trunk_kp)
            # Trunk position: soft, trunk_pos_weight (xyz: lean and height).
            self.trunk_pos = s.add_position_task("base", T_base[:3, 3])
            self.trunk_pos.configure("trunk_pos", "soft", cfg.trunk_pos_weight)
            self.trunk_pos.kp = cfg.trunk_kp
            self.trunk_pos.kd = 2.0 * math.sqrt(cfg.trunk_kp)
            # CoM over the support polygon: soft, weight ramping from 0 to com_weight (large)
            # over com_ramp once the CoM leaves the shrunk polygon; target: its nearest point.
            self.com = None

    def _apply_stance(self) -> None:
        """Write the stance references (``feet_targets``, ``R_trunk``, ``trunk_ref``) into the
        backend's tasks."""
        for t, p in zip(self.foot_tasks, self.feet_targets, strict=True):
            t.target_world = p
            t.dtarget_world = np.zeros(3)
            t.ddtarget_world = np.zeros(3)
        self.trunk_rot.R_world_frame = self.R_trunk
        self.trunk_pos.target_world = self.trunk_ref

    def set_ee_target(self, T: np.ndarray, v: np.ndarray, w: np.ndarray, a: np.ndarray) -> None:
        """EE target pose (4, 4), velocity, angular velocity and acceleration in odom."""
        self.last_ee_target = (T, v, w, a)
        self.ee.T_world_frame = T
        self.ee_pos.dtarget_world = v
        self.ee_pos.ddtarget_world = a
        self.ee_rot.omega_world = w

    def _com_task(self, on: bool) -> None:
        """Add or remove the CoM task (its Jacobian costs ~7 us a tick; it is only in the QP
        while the CoM is outside the shrunk polygon, and a while after)."""
        if on and self.com is None:
            cfg = self.config
            self.com = self.solver.add_com_task(np.asarray(self.model.robot.com_world()))
            self.com.mask.set_axises("xy")
            self.com.configure("com", "soft", 0.0)
            self.com.kp = cfg.com_kp
            self.com.kd = 2.0 * math.sqrt(cfg.com_kp)
        elif not on and self.com is not None:
            self.solver.remove_task(self.com)
            self.com = None

    def _apply_weights(
        self, com_w: float, com_target: np.ndarray | None, wp: float, wr: float, f: float
    ) -> None:
        """Write this solve's weights: CoM (weight, xyz target; None: the task is off), trunk
        position / orientation, and the EE factor ``f`` (its weights times f)."""
        cfg = self.config
        if self.com is not None:
            if com_w != self._com_w:
                self.com.configure("com", "soft", com_w)
            self.com.target_world = com_target
        if wp != self._wp:
            self.trunk_pos.configure("trunk_pos", "soft", wp)
        if wr != self._wr:
            self.trunk_rot.configure("trunk_rot", "soft", wr)
        if f != self._ee_f:
            self.ee.configure("ee", "soft", cfg.ee_pos_weight * f, cfg.ee_rot_weight * f)

    def _solve_backend(self) -> QPResult:
        """Solve at the model's current state with the weights applied."""
        s = self.solver
        s.extra_force = self.model.damping * self.model.qd
        t0 = time.perf_counter()
        r = s.solve(False)
        if not r.success:
            # Joint-position and velocity limits are imposed as bounds on the next velocity;
            # after a fast motion they can conflict with the torque limits. Retry once with
            # the torque limits alone (the command is clipped anyway), counted as relaxed.
            s.enable_joint_limits(False)
            s.enable_velocity_limits(False)
            try:
                r = s.solve(False)
            finally:
                s.enable_joint_limits(True)
                s.enable_velocity_limits(True)
            self.relaxed += 1
        #: time spent inside the backend's compiled solver at the last solve [s]
        self.last_solve_s = time.perf_counter() - t0
        return QPResult(success=bool(r.success), tau=np.asarray(r.tau)[6:], qdd=np.asarray(r.qdd))

    # -- shared stance and balance logic -------------------------------------------------

    def latch(self) -> None:
        """Take the current feet, trunk pose and nominal height as the stance references."""
        if not self.floating:
            return
        cfg = self.config
        st = latch_stance(self.model, cfg.com_margin, cfg.trunk_height, cfg.trunk_x_offset)
        #: (n_feet, 3) stance-foot targets in odom [m]
        self.feet_targets = np.array(st.feet, dtype=float)
        self.support = st.support
        self.feet_xy = [(float(p[0]), float(p[1])) for p in st.feet]
        #: (3, 3) trunk orientation reference (level, yaw held)
        self.R_trunk = st.R_trunk
        # Trunk nominal: where it stands at latch (plus trunk_x_offset), same height.
        self.trunk_ref = st.trunk_ref
        self.ground_z = st.ground_z
        self._apply_stance()

    def feet_odom(self) -> np.ndarray:
        """(n_feet, 3) foot contact points in odom at the model's current state [m]."""
        cf = self.model.contact_frames
        return np.array([self.model.frame(cf[f])[:3, 3] for f in self.feet])

    def relatch_feet(self, which: np.ndarray) -> None:
        """Re-latch the feet of the ``which`` mask (n_feet,) where they are now.

        Their stance targets move there, the support polygon is rebuilt from the feet, and the
        trunk reference follows the mean horizontal displacement of the re-latched feet (it
        stays over the same stance). Orientation and height references are kept.
        """
        if not self.floating:
            return
        cfg = self.config
        p = self.feet_odom()
        shift = np.zeros(2)
        k = 0
        pts = list(self.feet_xy)
        for i in range(len(self.feet)):
            if not which[i]:
                continue
            self.feet_targets[i] = p[i]
            shift += p[i, :2] - np.array(pts[i])
            pts[i] = (float(p[i, 0]), float(p[i, 1]))
            k += 1
        if k == 0:
            return
        self.feet_xy = pts
        self.support = shrink_polygon(convex_hull(pts), cfg.com_margin)
        self.trunk_ref = self.trunk_ref + np.array([*(shift / len(self.feet)), 0.0])
        self._apply_stance()

    def _com_state(self) -> tuple[float, float, float, float, float]:
        """The CoM (x, y, z) in odom and its horizontal velocity (0 unless ``com_dcm``) at the
        model's current state (a backend with its own dynamics overrides this)."""
        robot = self.model.robot
        cx, cy, cz = robot.com_world().tolist()
        vx = vy = 0.0
        if self.config.com_dcm:
            vx, vy = (robot.com_jacobian()[:2] @ self.model.qd).tolist()
        return cx, cy, cz, vx, vy

    def _balance(self) -> None:
        """This solve's balance weights (floating base): the CoM task, the trunk bounds and the
        EE yield, from the model's current state; written through :meth:`_apply_weights`."""
        cfg = self.config
        cx, cy, cz, vx, vy = self._com_state()
        # Balance is judged on the divergent component of motion (capture point)
        # xi = c + dc/omega, omega = sqrt(g / h): a CoM still inside the polygon but moving
        # out fast (an arm flung by a jumping target drags the trunk) is already lost.
        xi_x, xi_y = cx, cy
        if cfg.com_dcm:
            om = math.sqrt(9.81 / max(cz - self.ground_z, 0.1))
            xi_x, xi_y = cx + vx / om, cy + vy / om
        px, py, out = project_into_polygon(xi_x, xi_y, self.support)
        self.balance_out = out
        if out > 0.0:
            self._com_inside = 0
            if not self.com_on:
                self._com_task(True)
                self.com_on = True
                self._com_w = 0.0
        elif self.com_on:
            self._com_inside += 1
            if self._com_inside > 250:  # 0.5 s back inside: drop the task
                self._com_task(False)
                self.com_on = False
        com_w, com_target = 0.0, None
        if self.com_on:
            com_w = cfg.com_weight * min(out / cfg.com_ramp, 1.0)
            # CoM target shifted by the capture point's excess (zero-velocity target: the
            # task's damping brakes the CoM while its stiffness pulls it back in).
            com_target = np.array([cx + px - xi_x, cy + py - xi_y, cz])
        # Trunk bounds: the trunk may move freely within trunk_free_pos / trunk_free_rot of
        # its reference; beyond, its weights ramp up to trunk_bound_weight (> the EE's), so
        # an EE target the trunk cannot safely help with is given up instead of the stance.
        T_b = self.model.T_base
        # Python floats: numpy scalar indexing and arithmetic cost ~0.1 us an operation.
        bx, by, bz = T_b[:3, 3].tolist()
        rx, ry, rz = self.trunk_ref.tolist()
        dx, dy, dz = bx - rx, by - ry, bz - rz
        dev = math.sqrt(dx * dx + dy * dy + dz * dz)
        wp = cfg.trunk_pos_weight
        if dev > cfg.trunk_free_pos:
            wp += cfg.trunk_bound_weight * min(
                (dev - cfg.trunk_free_pos) / cfg.trunk_bound_ramp, 1.0
            )
        tilt = math.acos(min(1.0, max(-1.0, float(T_b[2, 2]))))
        wr = cfg.trunk_rot_weight
        if tilt > cfg.trunk_free_rot:
            wr += cfg.trunk_bound_weight * min(
                (tilt - cfg.trunk_free_rot) / cfg.trunk_bound_ramp_rot, 1.0
            )
        # Balance over the EE: while the capture point is outside the shrunk polygon the
        # EE task's weights fall (to ee_yield_min of theirs over ee_yield_dist), so a far
        # or jumping target cannot outweigh the CoM / trunk tasks with a stiff EE gain.
        # Likewise once the trunk is past its bound ramp (the bound weights are full and the
        # trunk still goes: legs straightening, tipping), over one more ramp.
        excess = 0.0
        if cfg.ee_yield_dist > 0.0:
            excess = max(
                out / cfg.ee_yield_dist,
                (dev - cfg.trunk_free_pos - cfg.trunk_bound_ramp) / cfg.trunk_bound_ramp,
                (tilt - cfg.trunk_free_rot) / cfg.trunk_bound_ramp_rot,
                self.stance_excess,
            )
        f = max(cfg.ee_yield_min, 1.0 - excess) if excess > 0.0 else 1.0
        if f < 1.0:
            self.yield_ticks += 1
        self._apply_weights(com_w, com_target, wp, wr, f)
        #: the weights of the last solve: (com_w, com_target, wp, wr, ee factor)
        self.last_weights = (com_w, com_target, wp, wr, f)
        self._com_w, self._wp, self._wr, self._ee_f = com_w, wp, wr, f

    def solve(self) -> QPResult:
        """Solve at the model's current state (the controller wrote it)."""
        if self.floating:
            self._balance()
        return self._solve_backend()
