"""The whole-body QP of :mod:`wbc.qp_tasks` as one persistent OSQP problem.

PlaCo's ``DynamicsSolver`` rebuilds its problem each tick (expressions, QR elimination of the
equalities, a dense active-set solve). This backend poses the same QP once, with a fixed
sparsity, and each tick only writes the values (``update``), warm-started from the last
solution. The stance, balance and yield logic is :class:`~wbc.qp_tasks.DynamicsQP`'s (this
class only replaces its backend hooks), so both backends take the same decisions.

Decision variables ``x = [qdd (nv), f (3 n_feet)]``; ``tau = M qdd + h + D qd - Jfᵀ f`` is an
affine expression of them, as in PlaCo. Constraints (rows of ``l <= A x <= u``)::

    rows            what                                          PlaCo's
    6               floating: tau_base = 0; fixed: qdd_base = 0     hard equality
    3 n_feet        stance feet: J_i qdd + dJ_i qd = 0              hard task (kp = kd = 0)
    nj              -lim <= tau_joints <= lim                       torque limits
    nj              qdd bounds of the velocity and joint limits     (merged per joint)
    5 n_feet        fz >= 0, |fx|, |fy| <= mu' fz                   unilateral point contact

Cost ``1/2 xᵀ P x + qᵀ x = Σ w_k / 2 |A_k x - b_k|²`` over PlaCo's soft terms with PlaCo's
weights and the same task errors (EE position / orientation, trunk orientation / position,
CoM xy, posture, Σ tau², Σ f², Σ f_t²), plus PlaCo's 1e-8 regularisation.

Agreement with PlaCo: the same minimiser up to OSQP's tolerances (``eps_abs`` / ``eps_rel``);
``python -m legs_f2f.wbc_bench --qp-compare`` measures it on the closed loop (every tick solved
by both at the same state and targets) and tests/wbc/test_qp_osqp.py holds it at random states.

An infeasible or unsolved problem is retried once without the velocity and joint limits
(counted in ``relaxed``, as PlaCo's backend does); still unsolved, the result says
``success=False`` and the controller holds.
"""

from __future__ import annotations

import math
import time

import numpy as np
import osqp
from pinocchio import log3
from scipy import sparse

from wbc.placo_model import PlacoModel
from wbc.qp_tasks import DynamicsQP, QPConfig, QPResult

__all__ = ["OSQP_SETTINGS", "OsqpDynamicsQP"]

#: OSQP settings of the backend: tolerances tight enough that the torques agree with PlaCo's
#: (see the module docstring), warm-started.
OSQP_SETTINGS = dict(
    eps_abs=1e-5,
    eps_rel=1e-5,
    max_iter=400,
    rho=5e-4,  # near where OSQP's adaptive rho settles on this problem
    polishing=False,  # +10 % torque agreement, +20 % solve time: off
    warm_starting=True,
    adaptive_rho=True,
    check_termination=5,
    verbose=False,
)

_INF = 1e30  # OSQP's infinity
_REG = 1e-8  # PlaCo's Problem.regularization


def _indptr(cols: np.ndarray, n: int) -> np.ndarray:
    """CSC column pointers of nonzeros listed column by column (``cols`` sorted)."""
    return np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=n))])


class OsqpDynamicsQP(DynamicsQP):
    """:class:`~wbc.qp_tasks.DynamicsQP` solved by a persistent OSQP problem.

    Args:
        model: the PlaCo model (its state is written by the controller before each solve).
        config: the QP's settings (the same as PlaCo's backend).
        control_dt: the controller's tick period [s].
        torque_limits: (nj,) torque bounds, model joint order [N·m] (None: the model's).
        settings: OSQP settings replacing :data:`OSQP_SETTINGS`' (None: those).
    """

    def __init__(
        self,
        model: PlacoModel,
        config: QPConfig,
        control_dt: float,
        torque_limits: np.ndarray | None = None,
        settings: dict | None = None,
    ) -> None:
        self._settings = {**OSQP_SETTINGS, **(settings or {})}
        #: OSQP iterations of the last solve
        self.iterations = 0
        super().__init__(model, config, control_dt, torque_limits)

    # -- the problem's layout --------------------------------------------------------------

    def _build(self) -> None:
        cfg, m = self.config, self.model
        robot = m.robot
        # PlaCo's update_kinematics computes dJ only once asked (its DynamicsSolver asks).
        robot.compute_jacobian_time_variation = True
        robot.update_kinematics()
        nv, nj = m.nv, m.nj
        nf = len(self.feet) if self.floating else 0
        n = nv + 3 * nf
        self._nv, self._nj, self._nf, self._nx = nv, nj, nf, n
        self._cf = [m.contact_frames[f] for f in self.feet] if self.floating else []
        # Row blocks of A.
        # Rows 0..nv: the equation of motion (the base's 6 rows: tau_base = 0, or qdd_base = 0
        # on a fixed base; the joints' rows: the torque limits), then the feet, the qdd
        # bounds and the friction pyramids.
        r_dyn = slice(0, 6)
        r_tau = slice(6, nv)
        r_feet = slice(nv, nv + 3 * nf)
        r_box = slice(r_feet.stop, r_feet.stop + nj)
        r_fric = slice(r_box.stop, r_box.stop + 5 * nf)
        self._r = (r_dyn, r_feet, r_tau, r_box, r_fric)
        mrows = r_fric.stop
        self._A = np.zeros((mrows, n))
        self._l = np.zeros(mrows)
        self._u = np.zeros(mrows)
        A = self._A
        if not self.floating:
            A[r_dyn, :6] = np.eye(6)  # the base does not move
        A[r_box, 6:nv] = np.eye(nj)
        mu = cfg.mu * (1.0 - cfg.friction_margin)  # below the floor's
        for i in range(nf):
            c = nv + 3 * i
            r = r_fric.start + 5 * i
            A[r, c + 2] = 1.0  # fz >= 0
            A[r + 1, c], A[r + 1, c + 2] = 1.0, -mu  # fx - mu fz <= 0
            A[r + 2, c], A[r + 2, c + 2] = 1.0, mu  # fx + mu fz >= 0
            A[r + 3, c + 1], A[r + 3, c + 2] = 1.0, -mu
            A[r + 4, c + 1], A[r + 4, c + 2] = 1.0, mu
            self._l[r : r + 5] = (0.0, -_INF, 0.0, -_INF, 0.0)
            self._u[r : r + 5] = (_INF, 0.0, _INF, 0.0, _INF)
        # The velocity and joint limits (PlaCo's compute_limits_inequalities).
        pm = robot.model
        self._vmax = np.asarray(pm.velocityLimit, dtype=float)[6:].copy()
        self._qmax = np.asarray(pm.upperPositionLimit, dtype=float)[7:].copy()
        self._qmin = np.asarray(pm.lowerPositionLimit, dtype=float)[7:].copy()
        self._qdd_safe = np.full(nj, float(cfg.qdd_safe))
        self._2safe = 2.0 * self._qdd_safe
        self._Jf = np.zeros((3 * nf, nv))
        self._dJf = np.zeros((3 * nf, nv))
        self._wpost = cfg.posture_weight
        self._com_rows = True
        self._ee_kp, self._ee_kd = cfg.ee_kp, cfg.ee_kd_value
        self._ee_rkp, self._ee_rkd = cfg.ee_rot_kp, cfg.ee_rot_kd_value
        self._ee_kd6 = np.array([self._ee_kd] * 3 + [self._ee_rkd] * 3)
        self._tkp, self._tkd = cfg.trunk_kp, 2.0 * math.sqrt(cfg.trunk_kp)
        self._ckp, self._ckd = cfg.com_kp, 2.0 * math.sqrt(cfg.com_kp)
        self._wt = math.sqrt(cfg.torque_cost)
        # Constant cost: posture (joints), Σ f², Σ f_t², regularisation.
        D = np.full(n, _REG)
        D[6:nv] += cfg.posture_weight
        for i in range(nf):
            c = nv + 3 * i
            D[c : c + 3] += cfg.contact_force_weight
            D[c : c + 2] += cfg.contact_tangential_weight
        self._D = D
        self._posture = m.spec.nominal_q[m.spec_idx].astype(float)
        self._pkp, self._pkd = cfg.posture_kp, 2.0 * math.sqrt(cfg.posture_kp)
        # Targets (written by latch / set_ee_target).
        self._T_ee = m.frame("tcp").copy()
        self._v_ee = np.zeros(3)
        self._w_ee = np.zeros(3)
        self._a_ee = np.zeros(3)
        self._com_target = np.zeros(3)
        self._lim = self.torque_limits
        # Cost rows that change with the state: EE (6), trunk (6), CoM xy (2), torques (nj).
        nr = 6 + (8 if self.floating else 0) + nj
        self._S = np.zeros((nr, n))
        self._s = np.zeros(nr)
        # Sparsity: the union of the patterns at a few random states, base orientation
        # included (the Jacobians, the mass matrix and the torque rows have structural zeros
        # that never fill; the rest is nonzero almost surely).
        rng = np.random.default_rng(0)
        q0, qd0 = robot.state.q.copy(), robot.state.qd.copy()
        A_pat = np.zeros(A.shape, dtype=bool)
        P_pat = np.eye(n, dtype=bool)
        self.com_on, self._com_w, self._wp, self._wr, self._ee_f = True, 1.0, 1.0, 1.0, 1.0
        self._R_ref = np.eye(3)
        self._trunk_target = np.zeros(3)
        for _ in range(3):
            q = q0.copy()
            q[7:] += rng.uniform(-0.3, 0.3, nj)
            quat = rng.normal(size=4)  # any base orientation: R_base fills the base columns
            q[3:7] = quat / np.linalg.norm(quat)
            qd = rng.uniform(-1.0, 1.0, nv)
            robot.state.q = q
            robot.state.qd = qd
            robot.update_kinematics()
            self._fill(q, qd)
            A_pat |= self._A != 0.0
            P_pat |= (self._S.T @ self._S) != 0.0
        robot.state.q, robot.state.qd = q0, qd0
        robot.update_kinematics()
        P_pat = np.triu(P_pat)
        A_pat[r_box, 6:nv] = np.eye(nj, dtype=bool)
        # CSC order (column-major): the value arrays are the dense matrices at these indices.
        pc, pr = np.nonzero(P_pat.T)
        self._Pr, self._Pc = pr, pc
        ac, ar = np.nonzero(A_pat.T)
        self._Ar, self._Ac = ar, ac
        self.com_on, self._com_w, self._wp, self._wr, self._ee_f = False, 0.0, 1.0, 1.0, 1.0
        self._wp, self._wr = cfg.trunk_pos_weight, cfg.trunk_rot_weight
        self._Dx = np.where(pr == pc, self._D[pr], 0.0)
        self._fill(q0, qd0)
        Px, qv = self._cost()
        Ps = sparse.csc_matrix((Px, pr, _indptr(pc, n)), shape=(n, n))
        As = sparse.csc_matrix((self._A[ar, ac], ar, _indptr(ac, n)), shape=A.shape)
        self._prob = osqp.OSQP()
        self._prob.setup(Ps, qv, As, self._l.copy(), self._u.copy(), **self._settings)
        #: (n_feet, 3) contact forces of the last successful solve, world axes [N]
        self.forces = np.zeros((nf, 3))
        self.n_variables, self.n_constraints = n, mrows
        self.nnz_P, self.nnz_A = int(pr.size), int(ar.size)

    # -- backend hooks -----------------------------------------------------------------------

    def _apply_stance(self) -> None:
        self._R_ref = np.array(self.R_trunk, dtype=float)
        self._trunk_target = np.array(self.trunk_ref, dtype=float)

    def set_ee_target(self, T: np.ndarray, v: np.ndarray, w: np.ndarray, a: np.ndarray) -> None:
        """EE target pose (4, 4), velocity, angular velocity and acceleration in odom."""
        self.last_ee_target = (T, v, w, a)
        self._T_ee = T
        self._v_ee = v
        self._w_ee = w
        self._a_ee = a

    def _com_task(self, on: bool) -> None:
        pass  # the CoM rows are always in the problem; weight 0 while off

    def _apply_weights(
        self, com_w: float, com_target: np.ndarray | None, wp: float, wr: float, f: float
    ) -> None:
        if com_target is not None:
            self._com_target = com_target

    # -- one tick --------------------------------------------------------------------------

    def _fill(self, q: np.ndarray | None = None, qd: np.ndarray | None = None) -> None:
        """Write this state's values into the dense A, l, u and the cost rows S, s.

        Args:
            q, qd: (nq,), (nv,) the state in the PlaCo model (None: the controller's, which
                it wrote into the model this tick).
        """
        cfg, m = self.config, self.model
        robot = m.robot
        if q is None:
            q, qd = m.q, m.qd
        nv, nf, nj = self._nv, self._nf, self._nj
        A, lo, up, S, s = self._A, self._l, self._u, self._S, self._s
        M = robot.mass_matrix()
        h = robot.non_linear_effects()
        h += m.damping * qd
        self._M, self._h = M, h
        fjac, fjtv = robot.frame_jacobian, robot.frame_jacobian_time_variation
        lwa = "local_world_aligned"
        # The equation of motion: tau = M qdd + h - Jfᵀ f, rows 0..nv.
        if self.floating:
            A[:nv, :nv] = M
            lo[:nv] = -h
        else:
            A[6:nv, :nv] = M[6:]
            lo[6:nv] = -h[6:]
        hj = h[6:]
        up[:nv] = lo[:nv]
        lo[6:nv] -= self._lim
        up[6:nv] += self._lim
        if nf:
            Jf, dJf = self._Jf, self._dJf
            for i, cf in enumerate(self._cf):
                Jf[3 * i : 3 * i + 3] = fjac(cf, lwa)[:3]
                dJf[3 * i : 3 * i + 3] = fjtv(cf, lwa)[:3]
            JfT = Jf.T
            self._JfT = JfT
            np.negative(JfT, out=A[:nv, nv:])
            e1 = nv + 3 * nf
            A[nv:e1, :nv] = Jf
            np.negative(dJf @ qd, out=lo[nv:e1])
            up[nv:e1] = lo[nv:e1]
        # Velocity and joint limits as bounds on qdd (PlaCo's, merged per joint).
        qj, qdj = q[7:], qd[6:]
        idt = 1.0 / self.control_dt
        vmax = self._vmax
        ub = np.minimum(vmax, np.sqrt(self._2safe * np.maximum(self._qmax - qj, 0.0)))
        lb = np.minimum(vmax, np.sqrt(self._2safe * np.maximum(qj - self._qmin, 0.0)))
        over, under = qj > self._qmax, qj < self._qmin
        if over.any() or under.any():  # past a limit: decelerate at least at qdd_safe
            ub_v, lb_v = (vmax - qdj) * idt, (-vmax - qdj) * idt
            ub = (ub - qdj) * idt
            lb = (-lb - qdj) * idt
            ub[over] = np.minimum(ub_v[over], -self._qdd_safe[over])
            lb[under] = np.maximum(lb_v[under], self._qdd_safe[under])
        else:
            ub = (ub - qdj) * idt
            lb = (-lb - qdj) * idt
        b0 = self._r[3].start
        lo[b0 : b0 + nj] = lb
        up[b0 : b0 + nj] = ub
        self._infeasible_box = bool((lb > ub).any())
        # Soft rows, weighted by sqrt(w): 1/2 |S x - s|² = Σ w/2 |A_k x - b_k|².
        ee_f = self._ee_f
        T = robot.get_T_world_frame("tcp")
        J = fjac("tcp", lwa)
        # The task's desired acceleration less dJ qd, and kd times the velocity.
        acc = self._ee_kd6 * (J @ qd) + fjtv("tcp", lwa) @ qd
        wpos = math.sqrt(cfg.ee_pos_weight * ee_f)
        wrot = math.sqrt(cfg.ee_rot_weight * ee_f)
        np.multiply(J, np.array([[wpos], [wpos], [wpos], [wrot], [wrot], [wrot]]), out=S[0:6, :nv])
        Tt = self._T_ee
        s[0:3] = wpos * (
            self._ee_kp * (Tt[:3, 3] - T[:3, 3]) + self._ee_kd * self._v_ee + self._a_ee - acc[:3]
        )
        s[3:6] = wrot * (
            self._ee_rkp * log3(Tt[:3, :3] @ T[:3, :3].T) + self._ee_rkd * self._w_ee - acc[3:]
        )
        k = 6
        if self.floating:
            Tb = robot.get_T_world_frame("base")
            Jb = fjac("base", lwa)
            ab = self._tkd * (Jb @ qd) + fjtv("base", lwa) @ qd
            wr, wp = math.sqrt(self._wr), math.sqrt(self._wp)
            np.multiply(Jb[3:], wr, out=S[6:9, :nv])
            np.multiply(Jb[:3], wp, out=S[9:12, :nv])
            kp = self._tkp
            s[6:9] = wr * (kp * log3(self._R_ref @ Tb[:3, :3].T) - ab[3:])
            s[9:12] = wp * (kp * (self._trunk_target - Tb[:3, 3]) - ab[:3])
            if self.com_on and self._com_w > 0.0:
                wc = math.sqrt(self._com_w)
                Jc = robot.com_jacobian()[:2]
                ac = self._ckd * (Jc @ qd) + robot.com_jacobian_time_variation()[:2] @ qd
                c = robot.com_world()[:2]
                np.multiply(Jc, wc, out=S[12:14, :nv])
                s[12:14] = wc * (self._ckp * (self._com_target[:2] - c) - ac)
                self._com_rows = True
            elif self._com_rows:
                S[12:14] = 0.0
                s[12:14] = 0.0
                self._com_rows = False
            k = 14
        # Σ tau² over the joints: the torque rows of A (tau_j = M_j qdd + h_j - Jfᵀ_j f).
        wt = self._wt
        np.multiply(A[6:nv], wt, out=S[k:])
        np.multiply(hj, -wt, out=s[k:])
        # Posture: the constant diagonal is in D; its target enters the linear term.
        self._b_post = self._pkp * (self._posture - qj) - self._pkd * qdj

    def _cost(self) -> tuple[np.ndarray, np.ndarray]:
        """(Px, q): the upper-triangle values of P in CSC order and the linear term."""
        S, s = self._S, self._s
        Px = (S.T @ S)[self._Pr, self._Pc]
        Px += self._Dx
        qv = S.T @ s
        np.negative(qv, out=qv)
        qv[6 : self._nv] -= self._wpost * self._b_post
        return Px, qv

    def _solve_backend(self) -> QPResult:
        self._fill()
        Px, qv = self._cost()
        lo, up = self._l, self._u
        r_box = self._r[3]
        relaxed = self._infeasible_box
        if relaxed:  # the limits alone are infeasible: PlaCo's retry, at once
            lo[r_box], up[r_box] = -_INF, _INF
        prob = self._prob
        Ax = self._A[self._Ar, self._Ac]
        t0 = time.perf_counter()
        prob.update(Px=Px, Ax=Ax, q=qv, l=lo, u=up)
        res = prob.solve(raise_error=False)
        ok = res.info.status_val in (1, 2)  # solved, solved inaccurate
        if not ok and not relaxed:
            lo[r_box], up[r_box] = -_INF, _INF
            prob.update(l=lo, u=up)
            res = prob.solve(raise_error=False)
            ok = res.info.status_val in (1, 2)
            relaxed = True
        self.last_solve_s = time.perf_counter() - t0
        if relaxed:
            self.relaxed += 1
        self.iterations = int(res.info.iter)
        #: OSQP's status of the last solve (1: solved, 2: solved inaccurate, ...)
        self.status = int(res.info.status_val)
        x = res.x
        self.x = x
        if not ok or x is None or not np.isfinite(x).all():
            prob.warm_start(x=np.zeros(self._nx))
            return QPResult(success=False, tau=np.zeros(self._nj), qdd=np.zeros(self._nv))
        nv = self._nv
        qdd = x[:nv]
        tau = self._M[6:] @ qdd + self._h[6:]
        if self._nf:
            tau -= self._JfT[6:] @ x[nv:]
        self.forces = x[nv:].reshape(self._nf, 3) if self._nf else np.zeros((0, 3))
        return QPResult(success=True, tau=tau, qdd=qdd.copy())
