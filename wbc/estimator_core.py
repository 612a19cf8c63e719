"""The state estimator's tick compiled: :class:`CompiledStateEstimator`.

:class:`~wbc.estimator.StateEstimator` with its common path (IMU orientation, the legs'
kinematics, the complementary filter, the position integration, the history push) in the
compiled core's library (``wbc_est_tick`` in ``wbc/core/wbc_core.cpp``). Python keeps the
checks and their errors, the clock (refusals, resyncs), the pose corrections and the fixed
base. Both sides work on the same float64 arrays, bound once: the position, the pending
correction, the IMU-point velocity, the yaw and the pose history. The estimates equal the
Python estimator's to rounding (tests/wbc/test_estimator_core.py replays the shipped Go2
recording through both).

The controller uses it wherever the compiled QP core runs (``qp_backend`` resolving to
``"core"``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from wbc.estimator import BaseEstimate, EstimatorConfig, EstimatorError, StateEstimator, _wrap
from wbc.protocol import LowState
from wbc.qp_core import _dp, _ip, core_library, export_model
from wbc.robots import RobotSpec

__all__ = ["CompiledStateEstimator"]

# state array: p 3, pending 3, v_imu 3, cy, sy, yaw, spreading, R0 (9)
_P, _PEND, _VIMU, _CY, _SY, _YAW, _SPREAD, _R0 = 0, 3, 6, 9, 10, 11, 12, 13


class CompiledStateEstimator(StateEstimator):
    """:class:`~wbc.estimator.StateEstimator` whose tick runs in the compiled core.

    Raises:
        wbc.qp_core.CoreUnavailable: the library is not built.
    """

    def __init__(self, spec: RobotSpec, config: EstimatorConfig | None = None) -> None:
        lib = core_library()
        # The bound state first: the base class's __init__ already writes through it.
        self._st = np.zeros(22)
        s = self._st
        self._sp = s[_P : _P + 3]  # the views StateEstimator's _p / _pending / _v_imu name
        self._spend = s[_PEND : _PEND + 3]
        self._svimu = s[_VIMU : _VIMU + 3]
        super().__init__(spec, config)
        self._lib = lib
        fr = self.frames
        pm = fr.model
        feet = [pm.frames[f].name for f in fr._fid_feet]
        t, p, pl, ax, ine, fp, fpl = export_model(pm, feet)
        nj = len(self._names)
        idx_q = np.ascontiguousarray(fr._idx_q, dtype=np.int32)
        idx_v = np.ascontiguousarray(fr._idx_v, dtype=np.int32)
        cfg = self.config
        params = np.array(
            [
                cfg.contact_height_m,
                cfg.vel_time_constant_s,
                cfg.gravity,
                cfg.pose_spread_s,
                float(self._imu_is_base),
                float(spec.floating),
            ]
        )
        R_bi = np.ascontiguousarray(self._R_bi, dtype=float)
        r_imu = np.ascontiguousarray(self._r_imu, dtype=float)
        self._keep = [t, p, pl, ax, ine, fp, fpl, idx_q, idx_v, params, R_bi, r_imu]
        h = lib.wbc_est_new(
            pm.njoints, _ip(t), _ip(p), _dp(pl), _dp(ax), _dp(ine), len(feet), _ip(fp),
            _dp(fpl), nj, _ip(idx_q), _ip(idx_v), _dp(params), _dp(R_bi), _dp(r_imu),
            self._hist.n,
        )  # fmt: skip
        if not h:
            raise ValueError("the compiled core refused the estimator's model")
        self._h = h
        self._in = np.zeros(3 + 2 * nj + 10)
        self._out = np.zeros(46 + len(spec.feet))
        hist = self._hist
        for a in (hist.t, hist.p, hist.R):
            assert a.flags.c_contiguous and a.dtype == np.float64
        lib.wbc_est_bind(
            h, _dp(self._in), _dp(self._st), _dp(self._out), _dp(hist.t), _dp(hist.p),
            _dp(hist.R),
        )  # fmt: skip
        self._tick = lib.wbc_est_tick
        i = self._in
        self._i_q = i[3 : 3 + nj]
        self._i_dq = i[3 + nj : 3 + 2 * nj]
        self._i_quat = i[3 + 2 * nj : 7 + 2 * nj]
        self._i_gyro = i[7 + 2 * nj : 10 + 2 * nj]
        self._i_accel = i[10 + 2 * nj : 13 + 2 * nj]
        o = self._out
        self._o_ob = o[0:9]
        self._o_b = o[9:12]
        self._o_w = o[12:15]
        self._o_wb = o[15:24]
        nf = len(spec.feet)
        self._o_c = o[27 : 27 + nf]
        self._o_T = o[27 + nf : 43 + nf].reshape(4, 4)
        self._o_v = o[43 + nf : 46 + nf]

    def __del__(self) -> None:
        h, lib = getattr(self, "_h", None), getattr(self, "_lib", None)
        if h and lib is not None:
            lib.wbc_est_free(h)
            self._h = None

    # The state the base class reads and writes, kept in the bound array.
    @property
    def _p(self) -> np.ndarray:
        return self._sp

    @_p.setter
    def _p(self, v) -> None:
        self._sp[:] = v

    @property
    def _pending(self) -> np.ndarray:
        return self._spend

    @_pending.setter
    def _pending(self, v) -> None:
        self._spend[:] = v

    @property
    def _v_imu(self) -> np.ndarray:
        return self._svimu

    @_v_imu.setter
    def _v_imu(self, v) -> None:
        self._svimu[:] = v

    @property
    def _spreading(self) -> bool:
        return bool(self._st[_SPREAD])

    @_spreading.setter
    def _spreading(self, v: bool) -> None:
        self._st[_SPREAD] = 1.0 if v else 0.0

    @property
    def _yaw(self) -> float:
        return float(self._st[_YAW])

    @_yaw.setter
    def _yaw(self, v: float) -> None:
        self._st[_YAW] = v

    @property
    def _cy(self) -> float:
        return float(self._st[_CY])

    @_cy.setter
    def _cy(self, v: float) -> None:
        self._st[_CY] = v

    @property
    def _sy(self) -> float:
        return float(self._st[_SY])

    @_sy.setter
    def _sy(self, v: float) -> None:
        self._st[_SY] = v

    def reset(self, T_odom_base: np.ndarray) -> None:
        super().reset(T_odom_base)
        self._st[_R0 : _R0 + 9] = self._T0[:3, :3].ravel()
        self._lib.wbc_est_clear(self._h)

    def _resync(self) -> None:
        super()._resync()
        self._lib.wbc_est_clear(self._h)

    def update(self, low_state: LowState, pose_measurements: Sequence = ()) -> BaseEstimate:
        """One tick of estimation (:meth:`StateEstimator.update`; the same checks, errors and
        result)."""
        t = self._checked_time(low_state)
        if not self.spec.floating:
            self._t = t
            return BaseEstimate(
                t=t, T_odom_base=self._T0.copy(), v_base=np.zeros(3), w_base=np.zeros(3)
            )
        first = self._t is None
        i = self._in
        i[0] = t
        i[1] = 0.0 if first else min(t - self._t, self.config.max_dt_s)
        i[2] = 1.0 if first else 0.0
        self._i_q[:] = low_state.q
        self._i_dq[:] = low_state.dq
        self._i_quat[:] = low_state.imu_quat
        self._i_gyro[:] = low_state.gyro
        self._i_accel[:] = low_state.accel
        err = self._tick(self._h)
        if err:
            raise EstimatorError(
                "LowState.imu_quat is zero or not finite"
                if err == 2
                else "LowState q, dq, gyro or accel has non-finite values"
            )
        self._t = t
        self._contacts = self._o_c > 0.5
        if pose_measurements:
            for m in pose_measurements:
                self._correct(m, t)
            c, s = self._cy, self._sy
            r = self._o_wb
            ob = [
                [c * r[0] - s * r[3], c * r[1] - s * r[4], c * r[2] - s * r[5]],
                [s * r[0] + c * r[3], s * r[1] + c * r[4], s * r[2] + c * r[5]],
                [r[6], r[7], r[8]],
            ]
            o0, o1, o2 = ob
        else:  # the library's T and v_base
            return BaseEstimate(
                t=t, T_odom_base=self._o_T.copy(), v_base=self._o_v.copy(), w_base=self._o_w.copy()
            )
        px, py, pz = self._sp.tolist()
        T = np.array([[*o0, px], [*o1, py], [*o2, pz], [0.0, 0.0, 0.0, 1.0]])
        bx, by, bz = self._o_b.tolist()
        v_base = np.array(
            [
                o0[0] * bx + o1[0] * by + o2[0] * bz,
                o0[1] * bx + o1[1] * by + o2[1] * bz,
                o0[2] * bx + o1[2] * by + o2[2] * bz,
            ]
        )
        return BaseEstimate(t=t, T_odom_base=T, v_base=v_base, w_base=self._o_w.copy())

    def _set_yaw(self, yaw: float) -> None:
        y = _wrap(yaw)
        self._st[_YAW] = y
        self._st[_CY] = math.cos(y)
        self._st[_SY] = math.sin(y)
