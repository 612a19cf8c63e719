"""The whole-body QP of :mod:`wbc.qp_tasks` compiled: the ``core`` backend.

:mod:`wbc.qp_osqp` poses PlaCo's QP once and writes its values each tick, but the writing is
Python: some forty numpy calls and PlaCo getters, ~100 us a tick on the Go2 before OSQP
starts. This backend moves the whole term into one compiled library (``wbc/core/wbc_core.cpp``,
built by ``python -m wbc.core`` into ``wbc/core/libwbc_core.<machine>.so``): Pinocchio's
kinematics and dynamics at the controller's state, the same QP as
:class:`~wbc.qp_osqp.OsqpDynamicsQP` (variables ``[qdd, f]``, the same cost rows and weights,
the same hard rows), and a dense dual active-set solve (Goldfarb and Idnani's method, the
family of PlaCo's own solver) instead of OSQP's ADMM, so the minimiser is PlaCo's to solver
precision rather than to OSQP's tolerances.

Python keeps the decisions (stance, balance, yield: :class:`~wbc.qp_tasks.DynamicsQP`'s
logic, shared by all backends); each tick it writes the state and targets into one float64
buffer the library reads, and reads tau, qdd and the forces from another. The library
allocates nothing per tick.

The library is optional: where it was not built (no compiler at install time), importing
this module raises :class:`CoreUnavailable`, ``ControllerConfig(qp_backend="core")`` says
so, and the PlaCo backend is the default anyway.
"""

from __future__ import annotations

import ctypes
import math
import os
import time
from pathlib import Path

import numpy as np

from wbc.placo_model import PlacoModel
from wbc.qp_tasks import DynamicsQP, QPConfig, QPResult

__all__ = ["CoreDynamicsQP", "CoreUnavailable", "core_library", "export_model", "MAX_ITER"]

#: the active-set iterations allowed a solve (a Go2 tick takes 10-30)
MAX_ITER = 400
_REG = 1e-8  # PlaCo's Problem.regularization, as wbc.qp_osqp

_JOINT_TYPES = {
    "JointModelFreeFlyer": 0,
    "JointModelRX": 1,
    "JointModelRY": 2,
    "JointModelRZ": 3,
    "JointModelRevoluteUnaligned": 4,
    "JointModelPX": 5,
    "JointModelPY": 6,
    "JointModelPZ": 7,
    "JointModelPrismaticUnaligned": 8,
}
_UNALIGNED = ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned")
_STATUS = {
    1: "infeasible",
    2: "cost not positive definite",
    3: "iteration limit",
    4: "dependent equalities",
    5: "no state computed",
}


class CoreUnavailable(ImportError):
    """The compiled core (``wbc/core/libwbc_core.<machine>.so``) is not built or does not load."""


_LIB: ctypes.CDLL | None = None


def core_library() -> ctypes.CDLL:
    """The compiled core, loaded once (``WBC_CORE_LIB`` overrides where it is looked for).

    Raises:
        CoreUnavailable: not built here, or it does not load.
    """
    global _LIB
    if _LIB is not None:
        return _LIB
    from wbc.core import is_current, library_path

    env = os.environ.get("WBC_CORE_LIB")
    path = Path(env) if env else library_path()
    if not path.is_file():
        raise CoreUnavailable(
            f"the compiled QP core is not built ({path}): `python -m wbc.core` builds it "
            "(a C++17 compiler and the wbc extra's headers), or use qp_backend='placo'"
        )
    if not env and not is_current(path):
        raise CoreUnavailable(
            f"the compiled QP core {path} was built from another wbc_core.cpp: rebuild it with "
            "`python -m wbc.core`"
        )
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as e:
        raise CoreUnavailable(f"the compiled QP core {path} does not load: {e}") from None
    vp, ip, dp = ctypes.c_void_p, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_double)
    lib.wbc_core_new.restype = vp
    lib.wbc_core_new.argtypes = [
        ctypes.c_int, ip, ip, dp, dp, dp, ctypes.c_int, ip, dp, ctypes.c_int, ctypes.c_int, dp, dp
    ]  # fmt: skip
    lib.wbc_core_free.argtypes = [vp]
    lib.wbc_core_free.restype = None
    lib.wbc_core_sizes.argtypes = [vp, ip]
    lib.wbc_core_sizes.restype = None
    lib.wbc_core_configure.argtypes = [vp, dp, dp, dp, dp, dp, dp]
    lib.wbc_core_configure.restype = None
    lib.wbc_core_bind.argtypes = [vp, dp, dp]
    lib.wbc_core_bind.restype = None
    lib.wbc_core_compute.argtypes = [vp]
    lib.wbc_core_compute.restype = None
    lib.wbc_core_solve.argtypes = [vp]
    lib.wbc_core_solve.restype = ctypes.c_int
    lib.wbc_core_dynamics.argtypes = [vp, dp, dp, dp]
    lib.wbc_core_dynamics.restype = None
    lib.wbc_est_new.restype = vp
    lib.wbc_est_new.argtypes = [
        ctypes.c_int, ip, ip, dp, dp, dp, ctypes.c_int, ip, dp, ctypes.c_int, ip, ip, dp, dp, dp,
        ctypes.c_int,
    ]  # fmt: skip
    lib.wbc_est_free.argtypes = [vp]
    lib.wbc_est_free.restype = None
    lib.wbc_est_bind.argtypes = [vp, dp, dp, dp, dp, dp, dp]
    lib.wbc_est_bind.restype = None
    lib.wbc_est_clear.argtypes = [vp]
    lib.wbc_est_clear.restype = None
    lib.wbc_est_tick.argtypes = [vp]
    lib.wbc_est_tick.restype = ctypes.c_int
    _LIB = lib
    return lib


def _dp(a: np.ndarray):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def _ip(a: np.ndarray):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_int))


def _se3_12(M) -> list[float]:
    """A Pinocchio SE3 as R row-major (9) then p (3)."""
    return [*np.asarray(M.rotation, dtype=float).ravel(), *np.asarray(M.translation, dtype=float)]


def export_model(pm, frames: list[str]) -> tuple[np.ndarray, ...]:
    """A Pinocchio model as the library's model description: joints 1.. (type, parent,
    placement R|p, axis, inertia m|c|I), then the named frames (parent joint, placement).

    Raises:
        ValueError: a joint type the library does not know.
    """
    types, parents, place, axes, inert = [], [], [], [], []
    for i in range(1, pm.njoints):
        jm = pm.joints[i]
        name = jm.shortname()
        if name not in _JOINT_TYPES:
            raise ValueError(f"the compiled core has no joint type {name} ({pm.names[i]})")
        types.append(_JOINT_TYPES[name])
        parents.append(int(pm.parents[i]))
        place += _se3_12(pm.jointPlacements[i])
        axes += list(jm.extract().axis) if name in _UNALIGNED else [0.0] * 3
        Y = pm.inertias[i]
        Ic = np.asarray(Y.inertia, dtype=float)
        inert += [float(Y.mass), *np.asarray(Y.lever, dtype=float)]
        inert += [Ic[0, 0], Ic[0, 1], Ic[1, 1], Ic[0, 2], Ic[1, 2], Ic[2, 2]]
    fpar, fplace = [], []
    for f in frames:
        fr = pm.frames[pm.getFrameId(f)]
        fpar.append(int(fr.parentJoint))
        fplace += _se3_12(fr.placement)
    i32 = np.int32
    return (
        np.array(types, dtype=i32),
        np.array(parents, dtype=i32),
        np.array(place, dtype=float),
        np.array(axes, dtype=float),
        np.array(inert, dtype=float),
        np.array(fpar, dtype=i32),
        np.array(fplace, dtype=float),
    )


class CoreDynamicsQP(DynamicsQP):
    """:class:`~wbc.qp_tasks.DynamicsQP` solved by the compiled core.

    Args:
        model: the PlaCo model (its state is written by the controller before each solve; the
            core rebuilds the same Pinocchio model from it, rotor inertia and damping included).
        config: the QP's settings (the same as PlaCo's backend).
        control_dt: the controller's tick period [s].
        torque_limits: (nj,) torque bounds, model joint order [N·m] (None: the model's).

    Raises:
        CoreUnavailable: the compiled core is not built.
        ValueError: a joint type the core does not know.
    """

    def __init__(
        self,
        model: PlacoModel,
        config: QPConfig,
        control_dt: float,
        torque_limits: np.ndarray | None = None,
    ) -> None:
        self._lib = core_library()
        self._h = None
        #: active-set iterations of the last solve
        self.iterations = 0
        #: the last solve's status (0: solved; see the library's codes)
        self.status = 0
        super().__init__(model, config, control_dt, torque_limits)

    def __del__(self) -> None:
        h, lib = getattr(self, "_h", None), getattr(self, "_lib", None)
        if h and lib is not None:
            lib.wbc_core_free(h)
            self._h = None

    # -- the core --------------------------------------------------------------------------

    def _build(self) -> None:
        cfg, m = self.config, self.model
        pm = m.robot.model
        # feet, tcp, base (a fixed base has no 'base' frame and no trunk task: tcp again)
        frames = [m.contact_frames[f] for f in self.feet] + ["tcp"]
        frames.append("base" if self.floating else "tcp")
        types, parents, place, axes, inert, fpar, fplace = export_model(pm, frames)
        nv = pm.nv
        rotor = np.asarray(pm.rotorInertia, dtype=float) * np.asarray(pm.rotorGearRatio) ** 2
        rotor[:6] = 0.0
        self._keep = [
            types,
            parents,
            place,
            axes,
            inert,
            fpar,
            fplace,
            np.ascontiguousarray(rotor),
            np.ascontiguousarray(m.damping, dtype=float),
        ]
        t, p, pl, ax, ine, fp, fpl, ro, da = self._keep
        nf = len(self.feet) if self.floating else 0
        lib = self._lib
        h = lib.wbc_core_new(
            pm.njoints, _ip(t), _ip(p), _dp(pl), _dp(ax), _dp(ine), len(frames), _ip(fp),
            _dp(fpl), len(self.feet), int(self.floating), _dp(ro), _dp(da),
        )  # fmt: skip
        if not h:
            raise ValueError("the compiled QP core refused the model")
        self._h = h
        sizes = np.zeros(8, dtype=np.int32)
        lib.wbc_core_sizes(h, _ip(sizes))
        nv_c, nj, nf_c, n, n_eq, n_in, n_inbuf, n_out = (int(x) for x in sizes)
        if nv_c != nv or nj != m.nj or nf_c != nf:
            raise ValueError(f"the compiled QP core built nv={nv_c}, nj={nj}, nf={nf_c}")
        self._nv, self._nj, self._nf = nv, nj, nf
        #: decision variables and constraint rows (equalities, inequalities) of the QP
        self.n_variables, self.n_constraints = n, n_eq + n_in
        params = np.array(
            [
                cfg.ee_kp, cfg.ee_kd_value, cfg.ee_rot_kp, cfg.ee_rot_kd_value,
                cfg.ee_pos_weight, cfg.ee_rot_weight, cfg.trunk_kp, 2.0 * math.sqrt(cfg.trunk_kp),
                cfg.com_kp, 2.0 * math.sqrt(cfg.com_kp), cfg.posture_kp,
                2.0 * math.sqrt(cfg.posture_kp), cfg.posture_weight, cfg.torque_cost,
                cfg.contact_force_weight, cfg.contact_tangential_weight,
                cfg.mu * (1.0 - cfg.friction_margin), float(cfg.qdd_safe), self.control_dt,
                _REG, float(MAX_ITER),
            ],
            dtype=float,
        )  # fmt: skip
        lim = np.ascontiguousarray(self.torque_limits, dtype=float)
        vmax = np.asarray(pm.velocityLimit, dtype=float)[6:].copy()
        qmax = np.asarray(pm.upperPositionLimit, dtype=float)[7:].copy()
        qmin = np.asarray(pm.lowerPositionLimit, dtype=float)[7:].copy()
        posture = np.ascontiguousarray(m.spec.nominal_q[m.spec_idx], dtype=float)
        lib.wbc_core_configure(h, _dp(params), _dp(lim), _dp(vmax), _dp(qmin), _dp(qmax),
                               _dp(posture))  # fmt: skip
        # The two buffers, bound once; numpy views name their fields (layout: wbc_core.cpp).
        self._in = np.zeros(n_inbuf)
        self._out = np.zeros(n_out)
        lib.wbc_core_bind(h, _dp(self._in), _dp(self._out))
        self._keep += [params, lim, vmax, qmin, qmax, posture]
        b, o = self._in, 0

        def take(k: int, shape=None):
            nonlocal o
            v = b[o : o + k]
            o += k
            return v.reshape(shape) if shape else v

        self._i_T_base = take(16, (4, 4))
        self._i_qj = take(nj)
        self._i_qd = take(nv)
        self._i_T_ee = take(16, (4, 4))
        self._i_v = take(3)
        self._i_w = take(3)
        self._i_a = take(3)
        self._i_com_w = take(1)
        self._i_com_t = take(3)
        self._i_wp = take(1)
        self._i_wr = take(1)
        self._i_ee_f = take(1)
        self._i_R_ref = take(9, (3, 3))
        self._i_trunk = take(3)
        assert o == n_inbuf, (o, n_inbuf)
        b, o = self._out, 0
        self._o_tau = take(nj)
        self._o_qdd = take(nv)
        self._o_f = take(3 * nf)
        self._o_com = take(3)
        self._o_vcom = take(3)
        self._o_T_tcp = take(16, (4, 4))
        self._o_T_base = take(16, (4, 4))
        self._o_info = take(6)
        #: (n_feet, 3) the contact frames in odom after :meth:`prepare` (floating base)
        self.feet_out = take(3 * nf, (nf, 3))
        assert o == n_out, (o, n_out)
        #: (4, 4) the tcp frame in odom after :meth:`prepare`
        self.T_tcp_out = self._o_T_tcp
        self._prepared = False
        self._i_T_ee[...] = m.frame("tcp")
        self._i_ee_f[0] = 1.0
        self._i_wp[0] = cfg.trunk_pos_weight
        self._i_wr[0] = cfg.trunk_rot_weight
        self._i_R_ref[...] = np.eye(3)
        #: (n_feet, 3) contact forces of the last successful solve, world axes [N]
        self.forces = np.zeros((nf, 3))
        self._compute = lib.wbc_core_compute
        self._solve = lib.wbc_core_solve

    def dynamics(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M, h, Jf) of the core at the model's current state (tests compare them with
        PlaCo's): mass matrix with rotor inertia, h = nle + D qd, contact Jacobians."""
        self._write_state()
        self._compute(self._h)
        nv, nf = self._nv, self._nf
        M, h, Jf = np.zeros((nv, nv)), np.zeros(nv), np.zeros((3 * nf, nv))
        self._lib.wbc_core_dynamics(self._h, _dp(M), _dp(h), _dp(Jf))
        return M, h, Jf

    # -- backend hooks -----------------------------------------------------------------------

    def _apply_stance(self) -> None:
        self._i_R_ref[...] = self.R_trunk
        self._i_trunk[:] = self.trunk_ref

    def set_ee_target(self, T: np.ndarray, v: np.ndarray, w: np.ndarray, a: np.ndarray) -> None:
        """EE target pose (4, 4), velocity, angular velocity and acceleration in odom."""
        self.last_ee_target = (T, v, w, a)
        self._i_T_ee[...] = T
        self._i_v[:] = v
        self._i_w[:] = w
        self._i_a[:] = a

    def _com_task(self, on: bool) -> None:
        pass  # the CoM rows enter the cost while their weight is > 0

    def _apply_weights(
        self, com_w: float, com_target: np.ndarray | None, wp: float, wr: float, f: float
    ) -> None:
        self._i_com_w[0] = com_w
        if com_target is not None:
            self._i_com_t[:] = com_target
        self._i_wp[0] = wp
        self._i_wr[0] = wr
        self._i_ee_f[0] = f

    def _com_state(self) -> tuple[float, float, float, float, float]:
        """The CoM (x, y, z) and its horizontal velocity, from the core's last compute."""
        cx, cy, cz = self._o_com.tolist()
        vx, vy, _ = self._o_vcom.tolist()
        return cx, cy, cz, vx, vy

    def _write_state(self) -> None:
        m = self.model
        self._i_T_base[...] = m.T_base
        self._i_qj[:] = m.q[7:]
        self._i_qd[:] = m.qd

    def prepare(self) -> None:
        """Kinematics and dynamics at the model's current state now (the controller then reads
        the tcp and the feet from :attr:`T_tcp_out` and :attr:`feet_out`); the next
        :meth:`solve` uses them instead of computing again."""
        self._write_state()
        self._compute(self._h)
        self._prepared = True

    def solve(self) -> QPResult:
        """Solve at the model's current state (the controller wrote it; or prepared)."""
        if not self._prepared:
            self._write_state()
            self._compute(self._h)
        self._prepared = False
        if self.floating:
            self._balance()
        return self._solve_backend()

    def _solve_backend(self) -> QPResult:
        t0 = time.perf_counter()
        st = self._solve(self._h)
        self.last_solve_s = time.perf_counter() - t0
        info = self._o_info
        self.status = st
        self.iterations = int(info[1])
        if info[2]:
            self.relaxed += 1
        if st != 0:
            self.last_error = _STATUS.get(st, f"status {st}")
            return QPResult(success=False, tau=np.zeros(self._nj), qdd=np.zeros(self._nv))
        nf = self._nf
        self.forces = self._o_f.reshape(nf, 3).copy() if nf else np.zeros((0, 3))
        return QPResult(success=True, tau=self._o_tau.copy(), qdd=self._o_qdd.copy())
