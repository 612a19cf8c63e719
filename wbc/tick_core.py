"""The trajectory sample and the slip monitor compiled (``wbc/core/wbc_tick.cpp``, in the core's
library): the Python around the QP that the compiled core leaves in a tick.

- :class:`CompiledSampler` is what :meth:`wbc.trajectory.TrajectoryBuffer.sample` runs once a
  sampler is attached (:meth:`~wbc.trajectory.TrajectoryBuffer.attach_sampler`): the merged
  pieces evaluated and blended, the speed limit and the acceleration / jerk shaping, and,
  for the controller, its reach clamp. The buffer keeps the chunks' checks and the layers
  (add, hold, clear) and hands the fitted pieces over when they change, a few times a second.
- :class:`CompiledSlipMonitor` is :class:`wbc.slip.SlipMonitor` with the same interface; its
  tick reads the feet where the caller wrote them (the controller copies the compiled QP
  core's contact frames) and writes its report into a bound buffer.

Both follow the Python code operation for operation; the tests compare them sample for sample
(the two differ by rounding only where Python's ``math.hypot`` and C's do). The controller uses
them where the compiled core runs (``qp_backend`` ``core`` or ``auto`` with the library built).
"""

from __future__ import annotations

import ctypes
import logging
import math

import numpy as np

from wbc.qp_core import CoreUnavailable, core_library
from wbc.slip import SlipConfig, SlipReport

__all__ = ["CompiledCommand", "CompiledSampler", "CompiledSlipMonitor", "CoreUnavailable"]

_log = logging.getLogger("wbc.slip")
_dp = ctypes.POINTER(ctypes.c_double)


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_dp)


def _declare(lib: ctypes.CDLL) -> ctypes.CDLL:
    """The tick functions' signatures (once per process)."""
    if getattr(lib, "_wbc_tick_declared", False):
        return lib
    vp, ip, c_int, c_double = (
        ctypes.c_void_p,
        ctypes.POINTER(ctypes.c_int),
        ctypes.c_int,
        ctypes.c_double,
    )
    lib.wbc_traj_new.restype = vp
    lib.wbc_traj_new.argtypes = [_dp]
    lib.wbc_traj_free.argtypes = [vp]
    lib.wbc_traj_free.restype = None
    lib.wbc_traj_configure.argtypes = [vp, _dp]
    lib.wbc_traj_configure.restype = None
    lib.wbc_traj_out_size.argtypes = []
    lib.wbc_traj_out_size.restype = c_int
    lib.wbc_traj_bind.argtypes = [vp, _dp]
    lib.wbc_traj_bind.restype = None
    lib.wbc_traj_set.argtypes = [vp, c_int, ip, _dp, c_int]
    lib.wbc_traj_set.restype = None
    lib.wbc_traj_reset.argtypes = [vp]
    lib.wbc_traj_reset.restype = None
    lib.wbc_traj_sample.argtypes = [vp, c_double]
    lib.wbc_traj_sample.restype = c_int
    lib.wbc_cmd_new.restype = vp
    lib.wbc_cmd_new.argtypes = [c_int, c_int, ip, ip, _dp, _dp, _dp, _dp, _dp, _dp]
    lib.wbc_cmd_free.argtypes = [vp]
    lib.wbc_cmd_free.restype = None
    lib.wbc_cmd_bind.argtypes = [vp, _dp, _dp, _dp, _dp]
    lib.wbc_cmd_bind.restype = None
    lib.wbc_cmd_dynamic.argtypes = [vp]
    lib.wbc_cmd_dynamic.restype = c_int
    lib.wbc_slip_new.restype = vp
    lib.wbc_slip_new.argtypes = [c_int, _dp]
    lib.wbc_slip_free.argtypes = [vp]
    lib.wbc_slip_free.restype = None
    lib.wbc_slip_bind.argtypes = [vp, _dp, _dp]
    lib.wbc_slip_bind.restype = None
    lib.wbc_slip_latch.argtypes = [vp, _dp]
    lib.wbc_slip_latch.restype = None
    lib.wbc_slip_update.argtypes = [vp]
    lib.wbc_slip_update.restype = None
    lib.wbc_slip_latched.argtypes = [vp, _dp]
    lib.wbc_slip_latched.restype = None
    lib._wbc_tick_declared = True
    return lib


class _Owned:
    """A handle made by the library, freed with it (``_free``: the library's free function)."""

    _free = ""
    _h = None
    _lib = None

    def __del__(self) -> None:
        h, lib = self._h, self._lib
        if h and lib is not None:
            getattr(lib, self._free)(h)
            self._h = None


class CompiledSampler(_Owned):
    """The compiled sample of a :class:`~wbc.trajectory.TrajectoryBuffer` (its config's limits).

    After :meth:`sample` the views hold the result: :attr:`T` (4, 4, reach-clamped when a
    clamp is set), :attr:`v`, :attr:`w`, :attr:`a`, :attr:`p_raw` (the position before the
    clamp), and :attr:`gripper_width`, :attr:`rate_limited`, :attr:`clamped` read them.

    Args:
        config: the buffer's :class:`~wbc.trajectory.TrajectoryConfig`.
        reach: optional (centre (3,), radius [m], floor z [m]) of the controller's reach
            clamp, applied to :attr:`T` only (the limiter follows the unclamped position).

    Raises:
        CoreUnavailable: the compiled core's library is not built.
    """

    _free = "wbc_traj_free"

    def __init__(self, config, reach: tuple[np.ndarray, float, float] | None = None) -> None:
        self._lib = _declare(core_library())
        self._h = None

        def lim(v):
            return math.inf if v is None else float(v)

        c = config
        centre, radius, floor = reach if reach is not None else ((0.0, 0.0, 0.0), 0.0, 0.0)
        self._params = np.array(
            [
                c.blend_s, c.max_lin_speed, c.max_ang_speed, lim(c.max_lin_acc),
                lim(c.max_lin_jerk), float(c.shaping), 1.0 / (c.vertical_acc_scale or 1.0),
                c.shaping_omega, c.max_gripper_width, float(reach is not None),
                *(float(x) for x in centre), float(radius), float(floor),
            ],
            dtype=float,
        )  # fmt: skip
        h = self._lib.wbc_traj_new(_ptr(self._params))
        if not h:
            raise MemoryError("the compiled trajectory sampler could not be made")
        self._h = h
        self.out = np.zeros(int(self._lib.wbc_traj_out_size()))
        self._lib.wbc_traj_bind(h, _ptr(self.out))
        o = self.out
        self.T = o[0:16].reshape(4, 4)
        self.v, self.w, self.a = o[16:19], o[19:22], o[22:25]
        self.p_raw = o[27:30]
        self._keep: list[np.ndarray] = []
        self._sample = self._lib.wbc_traj_sample

    def set_layers(self, layers, keep_limiter: bool) -> None:
        """Hand over the buffer's layers ``[(piece, t_cut), ...]`` (oldest first).

        Args:
            keep_limiter: False resets the limiter (a hold or a clear), True keeps it (an add).
        """
        ns = np.array([p.n for p, _ in layers], dtype=np.int32)
        data = (
            np.concatenate([np.concatenate(([t_cut], p.packed())) for p, t_cut in layers])
            if layers
            else np.zeros(1)
        )
        self._keep = [ns, data]
        self._lib.wbc_traj_set(
            self._h, len(layers), ns.ctypes.data_as(ctypes.POINTER(ctypes.c_int)), _ptr(data),
            int(keep_limiter),
        )  # fmt: skip

    def set_reach(self, centre: np.ndarray, radius: float, floor: float) -> None:
        """The controller's reach clamp: sphere (centre (3,), radius [m]) and floor z [m]."""
        self._params[9] = 1.0
        self._params[10:13] = centre
        self._params[13] = radius
        self._params[14] = floor
        self._lib.wbc_traj_configure(self._h, _ptr(self._params))

    def reset(self) -> None:
        """Forget the last sample (the limiter starts afresh)."""
        self._lib.wbc_traj_reset(self._h)

    def sample(self, t: float) -> int:
        """Sample at ``t`` (a finite float); 0: sampled, 1: no layers, 2: not finite with no
        last sample to hold."""
        return self._sample(self._h, t)

    @property
    def gripper_width(self) -> float:
        return float(self.out[25])

    @property
    def rate_limited(self) -> bool:
        return int(self.out[26]) & 1 == 1

    @property
    def clamped(self) -> bool:
        return int(self.out[26]) & 2 == 2


class CompiledCommand(_Owned):
    """The dynamic mode's command after the QP, compiled: the controller's torque clipping and
    velocity target for the QP's joints and :class:`~wbc.gripper.GripperController`'s finger
    command, from the compiled QP core's output buffer.

    After :meth:`run`, :attr:`block` (5, n) holds ``q_des, dq_des, kp, kd, tau_ff`` (spec
    joint order) and :attr:`last_tau` (nj,) the clipped QP torques.

    Args:
        qp: the :class:`~wbc.qp_core.CoreDynamicsQP` whose output it reads.
        n: number of spec joints; mi: (nj,) spec index of each QP joint; gi: (2,) the fingers'.
        kd_damp, lim: (nj,) damping gains and torque limits of the QP joints.
        gripper: the :class:`~wbc.gripper.GripperController` (its gains, limits).
        control_dt: the tick period [s].
    """

    _free = "wbc_cmd_free"

    def __init__(self, qp, n: int, mi, gi, kd_damp, lim, gripper, control_dt: float) -> None:
        self._lib = _declare(core_library())
        self._h = None
        mi = np.ascontiguousarray(np.arange(n)[mi], dtype=np.int32)
        gi = np.ascontiguousarray(np.arange(n)[gi], dtype=np.int32)
        if gi.shape != (2,):
            raise ValueError(f"the compiled command drives two fingers, not {gi.size}")
        nj = mi.size
        g = gripper
        self._keep = [
            mi,
            gi,
            np.ascontiguousarray(kd_damp, dtype=float),
            np.ascontiguousarray(lim, dtype=float),
            np.ascontiguousarray(g._lo, dtype=float),
            np.ascontiguousarray(g._hi, dtype=float),
            np.ascontiguousarray(g._lim, dtype=float),
            np.array([control_dt, g.config.kp, g.config.kd, g.force_limit, 1e-6], dtype=float),
        ]
        k = self._keep
        ip = ctypes.POINTER(ctypes.c_int)
        h = self._lib.wbc_cmd_new(
            n, nj, mi.ctypes.data_as(ip), gi.ctypes.data_as(ip), *(_ptr(a) for a in k[2:])
        )
        if not h:
            raise MemoryError("the compiled command could not be made")
        self._h = h
        self._in = np.zeros(2 * n + 1)
        self._out = np.zeros(5 * n + nj)
        self.q_in, self.dq_in = self._in[:n], self._in[n : 2 * n]
        self.block = self._out[: 5 * n].reshape(5, n)
        self.last_tau = self._out[5 * n :]
        self._qp = qp  # its output buffer is read by the library
        self._lib.wbc_cmd_bind(h, _ptr(self._in), _ptr(self._out), _ptr(qp._o_tau),
                               _ptr(qp._o_qdd))  # fmt: skip
        self._run = self._lib.wbc_cmd_dynamic

    def run(self, q: np.ndarray, dq: np.ndarray, width: float) -> int:
        """The command at the measured ``q``, ``dq`` (n,) and the finger ``width`` [m];
        returns 1 if a torque was clipped, else 0 (the caller checks the block's finiteness,
        as for the Python command)."""
        self.q_in[:] = q
        self.dq_in[:] = dq
        self._in[-1] = width
        return self._run(self._h)


class CompiledSlipMonitor(_Owned):
    """:class:`wbc.slip.SlipMonitor` compiled: the same interface, reports and log lines.

    The fast path (the controller's): write the feet into :attr:`feet_in` (n, 3) and call
    :meth:`tick`; :meth:`report` builds the :class:`~wbc.slip.SlipReport` when asked.

    Raises:
        CoreUnavailable: the compiled core's library is not built.
        ValueError: more than 8 feet.
    """

    _free = "wbc_slip_free"

    def __init__(self, config: SlipConfig, feet: tuple[str, ...]) -> None:
        self._lib = _declare(core_library())
        self._h = None
        self.config = config
        self.feet = tuple(feet)
        n = len(self.feet)
        self._n = n
        c = config
        self._params = np.array(
            [
                c.contact_force_min, c.slip_warn, c.speed_warn, c.slip_react,
                c.contact_loss_react_s, c.speed_tau, c.relatch_dist, c.settle_speed, c.settle_s,
                c.yield_speed, c.yield_ramp,
            ],
            dtype=float,
        )  # fmt: skip
        h = self._lib.wbc_slip_new(n, _ptr(self._params))
        if not h:
            raise ValueError(f"the compiled slip monitor takes at most 8 feet, not {n}")
        self._h = h
        self._in = np.zeros(2 + 5 * n)
        self._out = np.zeros(4 * n + 7)
        self._lib.wbc_slip_bind(h, _ptr(self._in), _ptr(self._out))
        #: (n, 3) where the caller writes the feet in odom before :meth:`tick`
        self.feet_in = self._in[1 : 1 + 3 * n].reshape(n, 3)
        self._force = self._in[1 + 3 * n : 1 + 4 * n]
        self._kin = self._in[1 + 4 * n : 1 + 5 * n]
        self._which = np.zeros(n)
        self._update = self._lib.wbc_slip_update
        self._latched = np.zeros(2 * n)

    def latch(self, feet_odom: np.ndarray, which: np.ndarray | None = None) -> None:
        """Take the feet (n, 3) in odom as the latched stance (all, or the ``which`` mask)."""
        self.feet_in[...] = feet_odom
        if which is None:
            self._lib.wbc_slip_latch(self._h, None)
        else:
            self._which[:] = np.asarray(which, dtype=bool)
            self._lib.wbc_slip_latch(self._h, _ptr(self._which))

    @property
    def latched(self) -> np.ndarray:
        """(n, 2) latched foot positions in odom [m]."""
        self._lib.wbc_slip_latched(self._h, _ptr(self._latched))
        return self._latched.reshape(self._n, 2).copy()

    @property
    def max_slip(self) -> float:
        """Largest displacement seen since construction [m]."""
        return float(self._out[4 * self._n + 5])

    def tick(self, t: float, foot_force, kin_contact) -> None:
        """One tick on the feet in :attr:`feet_in` (arguments as :meth:`update`'s)."""
        n = self._n
        inp = self._in
        inp[0] = t
        if foot_force is not None and len(foot_force) == n:
            self._force[:] = foot_force
            inp[-1] = 0.0
        elif kin_contact is not None:
            self._kin[:] = kin_contact
            inp[-1] = 1.0
        else:
            inp[-1] = 2.0
        self._update(self._h)
        o = self._out
        if o[4 * n] or o[4 * n + 1]:
            self._log()

    def _log(self) -> None:
        n, o = self._n, self._out
        if o[4 * n]:
            i = int(o[4 * n + 2])
            _log.warning(
                "foot slip: %s displaced %.1f mm from its stance, %.0f mm/s",
                self.feet[i] if self.feet else i,
                1e3 * o[i],
                1e3 * o[n + i],
            )
        if o[4 * n + 1]:
            _log.warning("stance lost (slip %.1f mm or contact): safe hold", 1e3 * o[4 * n + 4])

    # The last tick's report, field by field (the controller reads these without a report).
    @property
    def warn(self) -> bool:
        return bool(self._out[4 * self._n])

    @property
    def react(self) -> bool:
        return bool(self._out[4 * self._n + 1])

    @property
    def relatch_any(self) -> bool:
        return bool(self._out[3 * self._n]) if self._n else False

    @property
    def yield_excess(self) -> float:
        return float(self._out[4 * self._n + 3])

    @property
    def slip_now(self) -> float:
        """Largest displacement this tick [m]."""
        return float(self._out[4 * self._n + 4])

    @property
    def any_lost(self) -> bool:
        return bool(self._out[4 * self._n + 6])

    def report(self) -> SlipReport:
        """The last tick as a :class:`~wbc.slip.SlipReport` (fresh arrays)."""
        n, o = self._n, self._out
        return SlipReport(
            slip=o[0:n].copy(),
            speed=o[n : 2 * n].copy(),
            contact=o[2 * n : 3 * n] != 0.0,
            warn=self.warn,
            react=self.react,
            relatch=o[3 * n : 4 * n] != 0.0,
            yield_excess=self.yield_excess,
        )

    def update(
        self,
        t: float,
        feet_odom: np.ndarray,
        foot_force: np.ndarray | None,
        kin_contact: np.ndarray | None = None,
    ) -> SlipReport:
        """One tick (:meth:`wbc.slip.SlipMonitor.update`)."""
        self.feet_in[...] = feet_odom
        self.tick(float(t), foot_force, kin_contact)
        return self.report()
