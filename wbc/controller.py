"""The whole-body controller: ``LowState`` -> estimate -> trajectory sample -> QP -> ``LowCmd``.

One class for both robots (Go2 + Saber on four feet, UR5e on a fixed base), configured by the
frozen :class:`ControllerConfig`. Each tick (500 Hz)::

    low_state ─▶ StateEstimator.update ─▶ T_odom_base, v, w (base frame)
              ─▶ quadruped (either mode): SlipMonitor (wbc.slip): slip, contact loss,
                 re-latch, EE yield request, safe reaction
              ─▶ TrajectoryBuffer.sample(t) ─▶ EE target in odom (speed / acceleration / jerk
                 shaped per robot, clamped to the workspace)
              ─▶ mode "dynamic":   DynamicsQP (wbc.qp_tasks)  ─▶ tau_ff + low-gain damping
                 mode "kinematic": KinematicIK (wbc.ik_tasks) ─▶ q_des, dq_des for the PD
              ─▶ fingers: GripperController (force limit)
              ─▶ LowCmd

Where the compiled core runs the QP (``qp_backend`` ``core``, or ``auto`` with the library
built) in the dynamic mode, the estimator, the slip monitor, the sample, the clamp and the
command run in the same library (:mod:`wbc.estimator_core`, :mod:`wbc.tick_core`) with the same
results; the decisions and the counting stay here.

Safety: nothing raises out of :meth:`WholeBodyController.step`. An empty trajectory (no chunk
yet) and a watchdog timeout (no chunk for ``watchdog_s``) replace the trajectory by a hold of
the current pose (the QP keeps the robot standing there); a failed or raising QP gives, for
that tick, a joint-space hold (PD on the pose when the hold began plus the last feed-forward).
A lost stance (a foot sliding past ``slip.slip_react``, or without contact too long) holds
the current tcp pose and defers new chunks for ``slip.react_hold_s``. Each is counted in
:attr:`WholeBodyController.stats`, and so is every limit that acted (shaping, clamping, torque
clipping, the EE yielding). Every command respects the torque limits:
``|tau_ff + kp (q_des - q) + kd (dq_des - dq)| <= effort limit`` at the state read.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from wbc.estimator import EstimatorConfig, StateEstimator, _check_T
from wbc.gripper import GripperConfig, GripperController
from wbc.ik_tasks import IKConfig, KinematicIK
from wbc.messages import ChunkError, EEChunk
from wbc.placo_model import PlacoModel, as_index
from wbc.protocol import LowCmd, LowState
from wbc.qp_tasks import DynamicsQP, QPConfig, QPResult
from wbc.robots import RobotSpec, robot_spec
from wbc.slip import SlipConfig, SlipMonitor
from wbc.trajectory import TrajectoryBuffer, TrajectoryConfig, TrajectoryTimeError

__all__ = ["ChunkDeferred", "ControllerConfig", "ControllerStats", "WholeBodyController"]


class ChunkDeferred(ChunkError):
    """A valid chunk not taken in because a safe reaction holds the pose (a lost stance); the
    sender may go on sending: chunks are taken again once ``slip.react_hold_s`` has passed."""


#: the values of :attr:`ControllerConfig.qp_backend`
QP_BACKENDS = ("auto", "core", "osqp", "placo")


# EE gains of the Go2 + Saber carrying things [1/s²] (critically damped). The controller's
# defaults (900 / 600) track free motion well, but a torque-level task's stiffness against a
# force on the object is kp times the small task-space inertia of the wrist: in
# tape_measure_hold a 2-7 N pull at the case's mouth turned the TCP by ~3° (the rule's limit)
# in 24 of 100 seeds. 2500 / 2500 keeps the turn near 1.2°.
GO2_EE_KP = 2500.0
GO2_EE_ROT_KP = 2500.0

# Angular speed limit of the UR5e's EE target [rad/s]. The trajectory buffer's default (6 rad/s)
# is twice what the wrist can turn (3.14 rad/s per joint): on a grasp-yaw flip by ~π the QP
# made up the rest with the shoulder pan (also at its 3.14 rad/s limit), swinging the TCP
# 0.3 m away from a target moving at 1 m/s, and the 3 cm max_pos_err then let it catch up at
# only kp·0.03/kd ≈ 0.45 m/s (0.57 m behind the chunk on moving_banana seed 0).
UR5E_MAX_ANG_SPEED = 2.5


def robot_defaults(robot: str) -> ControllerConfig:
    """The controller settings of ``robot`` (the simulation's driver and ``wbc.serve`` both
    start from them): stiffer EE gains on the Go2 + Saber, the wrist's angular speed limit on
    the UR5e; the plain defaults for any other robot."""
    if robot == "go2_saber":
        return ControllerConfig(qp=QPConfig(ee_kp=GO2_EE_KP, ee_rot_kp=GO2_EE_ROT_KP))
    if robot == "ur5e":
        return ControllerConfig(trajectory=TrajectoryConfig(max_ang_speed=UR5E_MAX_ANG_SPEED))
    return ControllerConfig()


def resolve_qp_backend(name: str) -> str:
    """The backend ``name`` stands for: ``"auto"`` is ``"core"`` where the compiled core loads
    (:func:`wbc.qp_core.core_library`), else ``"placo"``; the others are themselves."""
    if name != "auto":
        return name
    try:
        from wbc.qp_core import core_library

        core_library()
    except ImportError:  # CoreUnavailable: not built here
        return "placo"
    return "core"


@dataclass(frozen=True, kw_only=True)
class ControllerConfig:
    """Settings of :class:`WholeBodyController` (gains in SI units, weights dimensionless).

    Attributes:
        mode: ``"dynamic"`` (torque QP) or ``"kinematic"`` (IK + joint PD).
        qp_backend: the dynamic mode's QP solver: ``"core"`` (the same QP compiled, dynamics,
            assembly and a dense active-set solve in one library, :mod:`wbc.qp_core`),
            ``"osqp"`` (the same QP as one persistent OSQP problem, :mod:`wbc.qp_osqp`),
            ``"placo"`` (PlaCo's DynamicsSolver, which rebuilds it each tick), or ``"auto"``
            (the default): the core where it is built (``python -m wbc.core``; the fastest),
            else PlaCo; :attr:`WholeBodyController.qp_backend` says which. Where the core
            runs, the floating base's state estimator runs compiled too
            (:class:`wbc.estimator_core.CompiledStateEstimator`, the same estimates).
        control_dt: tick period [s].
        damping_kd: low-gain joint damping in dynamic mode, per N·m of effort limit
            [N·m·s/rad per N·m].
        kin_kp, kin_kd: joint PD of the kinematic mode, per N·m of effort limit.
        hold_kp, hold_kd: joint PD of the QP-failure hold, per N·m of effort limit.
        torque_margin: fraction of the effort limit kept in reserve [-].
        watchdog_s: hold after this long without an accepted chunk [s].
        max_ff_acc: bound on the EE acceleration feed-forward [m/s²] (a chunk with a jump
            gives a spline with huge accelerations; they would saturate the motors).
        max_pos_err: the QP's EE position target is kept within this distance of the tcp [m]
            (a far target would ask kp · error of acceleration, beyond what the motors and the
            friction cones give).
        reach_margin: clamp the EE target this far inside the arm's reach [m].
        trunk_reach: extra reach the trunk motion gives on the quadruped [m].
        min_tcp_height: lowest EE target above the feet / base plane [m].
        motor_dynamics: model the motors' armature and damping (from the MJCF).
        gripper: finger PD and force limit.
        trajectory: trajectory buffer settings.
        estimator: estimator settings.
        qp: the dynamic mode's QP (tasks, gains, weights): :class:`wbc.qp_tasks.QPConfig`.
        ik: the kinematic mode's IK: :class:`wbc.ik_tasks.IKConfig`.
        slip: slip / contact detection, re-latching and the stance's EE yield request
            (quadruped; :class:`wbc.slip.SlipConfig`; the friction margin is the QP's).
    """

    mode: Literal["dynamic", "kinematic"] = "dynamic"
    qp_backend: Literal["auto", "core", "osqp", "placo"] = "auto"
    control_dt: float = 0.002
    damping_kd: float = 0.01
    kin_kp: float = 8.0
    kin_kd: float = 0.3
    hold_kp: float = 2.0
    hold_kd: float = 0.05
    torque_margin: float = 0.0
    watchdog_s: float = 0.5
    max_ff_acc: float = 8.0
    max_pos_err: float = 0.03
    reach_margin: float = 0.06
    trunk_reach: float = 0.06
    min_tcp_height: float = 0.05
    motor_dynamics: bool = True
    gripper: GripperConfig = field(default_factory=GripperConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    qp: QPConfig = field(default_factory=QPConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    slip: SlipConfig = field(default_factory=SlipConfig)

    def __post_init__(self) -> None:
        if self.mode not in ("dynamic", "kinematic"):
            raise ValueError(
                f"ControllerConfig.mode must be 'dynamic' or 'kinematic', got {self.mode!r}"
            )
        if self.qp_backend not in QP_BACKENDS:
            raise ValueError(
                "ControllerConfig.qp_backend must be 'auto', 'core', 'osqp' or 'placo', got "
                f"{self.qp_backend!r}"
            )
        for name in ("control_dt", "watchdog_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"ControllerConfig.{name} must be finite and > 0, got {v!r}")
        if not 0.0 <= self.torque_margin < 1.0:
            raise ValueError("ControllerConfig.torque_margin must be in [0, 1)")
        if not isinstance(self.qp, QPConfig) or not isinstance(self.ik, IKConfig):
            raise ValueError("ControllerConfig.qp / .ik must be a QPConfig / an IKConfig")
        if not isinstance(self.slip, SlipConfig):
            raise ValueError("ControllerConfig.slip must be a SlipConfig")


@dataclass
class ControllerStats:
    """Counters of a controller's life.

    Attributes:
        ticks: calls to step.
        qp_failures: ticks whose QP failed or raised (a joint hold was sent instead).
        holds: times a safe hold began (empty trajectory, watchdog, QP failure).
        watchdog_timeouts: times the chunk watchdog fired.
        refused_chunks: chunks the trajectory buffer refused.
        errors: other exceptions caught inside step (a hold was sent).
        clamped: ticks whose EE target was clamped to the workspace.
        shaped: ticks whose EE target the trajectory buffer's speed / acceleration / jerk
            limits held back from the chunks.
        torque_clipped: ticks whose QP torques had to be clipped to the limits afterwards.
        ee_yield_ticks: ticks in which the EE task yielded to the stance or the balance.
        slip_warnings: slip warning episodes (a foot displaced or sliding; wbc.slip).
        slip_reactions: safe reactions to a lost stance (hold, chunks deferred).
        contact_loss_ticks: ticks with a stance foot out of contact.
        relatches: times the stance was re-latched where the feet settled.
        deferred_chunks: chunks not taken in while a safe reaction held (ChunkDeferred).
        estimator_resyncs: times the estimator re-anchored its clock.
        max_slip_mm: largest foot displacement from its latched stance seen [mm].
        last_error: text of the last caught exception.
    """

    ticks: int = 0
    qp_failures: int = 0
    holds: int = 0
    watchdog_timeouts: int = 0
    refused_chunks: int = 0
    errors: int = 0
    clamped: int = 0
    shaped: int = 0
    torque_clipped: int = 0
    ee_yield_ticks: int = 0
    slip_warnings: int = 0
    slip_reactions: int = 0
    contact_loss_ticks: int = 0
    relatches: int = 0
    deferred_chunks: int = 0
    estimator_resyncs: int = 0
    max_slip_mm: float = 0.0
    last_error: str = ""


class WholeBodyController:
    """Tracks timestamped EE chunks in odom with a whole-body QP (or IK).

    Args:
        spec: the robot (a RobotSpec or its registry name).
        config: settings.
        estimator: the base state estimator (``reset(T)``, ``update(low_state, poses)``);
            a :class:`~wbc.estimator.StateEstimator` by default.
        T_odom_base0: the base pose in odom at start (identity by default; on the UR5e this
            is where the base stands in odom for good).
    """

    def __init__(
        self,
        spec: RobotSpec | str,
        config: ControllerConfig | None = None,
        estimator=None,
        T_odom_base0: np.ndarray | None = None,
    ) -> None:
        self.spec = robot_spec(spec) if isinstance(spec, str) else spec
        self.config = config or ControllerConfig()
        cfg, sp = self.config, self.spec
        #: the dynamic mode's QP backend in use (``config.qp_backend`` with "auto" resolved)
        self.qp_backend = resolve_qp_backend(cfg.qp_backend)
        if estimator is None:
            if self.qp_backend == "core" and sp.floating:
                # the compiled core runs the estimator's tick too (the same estimates)
                from wbc.estimator_core import CompiledStateEstimator

                estimator = CompiledStateEstimator(sp, cfg.estimator)
            else:
                estimator = StateEstimator(sp, cfg.estimator)
        self.estimator = estimator
        self._T0 = np.eye(4) if T_odom_base0 is None else np.array(T_odom_base0, dtype=float)
        self._T0_default = self._T0
        self.model = PlacoModel(sp, motor_dynamics=cfg.motor_dynamics)
        self.qp: DynamicsQP | None = None
        self.ik: KinematicIK | None = None
        if cfg.mode == "kinematic":
            self.ik = KinematicIK(
                PlacoModel(sp, motor_dynamics=cfg.motor_dynamics), cfg.ik, cfg.control_dt
            )
        # Command shaping limits left at None take the robot's (wbc.trajectory.SHAPING).
        self.trajectory = TrajectoryBuffer(cfg.trajectory.for_robot(sp.name))
        gi = sp.index(sp.gripper_joints)
        self._gi = as_index(gi)
        lim = sp.effort_limits * (1.0 - cfg.torque_margin)
        self.gripper = GripperController(cfg.gripper, sp.position_limits[gi], lim[gi])
        # Widest opening the fingers allow [m]: a measured width is clamped into [0, this].
        self._width_max = float(np.sum(np.maximum(sp.position_limits[gi, 1], 0.0)))
        self._mi = self.model.spec_idx  # spec indices of the QP joints
        self._lim = lim
        self._lim_m = lim[self._mi].copy()
        self._neg_lim_m = -self._lim_m
        self._kd_damp = cfg.damping_kd * sp.effort_limits[self._mi]
        self._kin_kp = cfg.kin_kp * sp.effort_limits[self._mi]
        self._kin_kd = cfg.kin_kd * sp.effort_limits[self._mi]
        self._hold_kp = cfg.hold_kp * sp.effort_limits[self._mi]
        self._hold_kd = cfg.hold_kd * sp.effort_limits[self._mi]
        self._names = sp.joint_names
        self._n = len(sp.joint_names)
        self.stats = ControllerStats()
        self.timing: dict[str, float] = {}
        self._started = False
        self._hold_q: np.ndarray | None = None  # joint hold after a QP failure
        self._last_tau = np.zeros(self.model.nj)
        self._watchdog_fired = False
        self._width = self._measured_width(sp.nominal_q)
        self._reach_center_local: np.ndarray | None = None
        self._reach_radius = self._arm_reach() - cfg.reach_margin
        self.last_target: np.ndarray | None = None
        self.last_estimate = None
        self.last_qp: QPResult | None = None  # the last QP solve (dynamic mode)
        # Where the compiled core runs the QP, the library runs the trajectory sample, the
        # reach clamp and the slip monitor too (wbc.tick_core: the same results), and PlaCo's
        # model is updated only when something reads it.
        self._compiled = cfg.mode == "dynamic" and self.qp_backend == "core"
        if self._compiled:
            from wbc.tick_core import CompiledSampler, CompiledSlipMonitor

            self.trajectory.attach_sampler(CompiledSampler(self.trajectory.config))
            self.slip = CompiledSlipMonitor(cfg.slip, sp.feet) if sp.floating else None
            self.model.deferred = True
        else:
            self.slip = SlipMonitor(cfg.slip, sp.feet) if sp.floating else None
        self._last_slip = None
        self._cmd = None  # the compiled command (wbc.tick_core), made with the QP
        self._react_until = -math.inf

    @property
    def last_slip(self):
        """The last tick's :class:`wbc.slip.SlipReport` (quadruped), or None."""
        if self._compiled and self.slip is not None:
            return self.slip.report() if self._started else None
        return self._last_slip

    # -- public API ----------------------------------------------------------------------

    @property
    def mode(self) -> str:
        return self.config.mode

    def add_chunk(self, chunk: EEChunk, now: float) -> None:
        """Merge a chunk into the trajectory.

        Raises:
            ChunkDeferred: a safe reaction holds (counted in ``stats.deferred_chunks``); the
                trajectory stays unchanged.
            ChunkError: the chunk is refused (counted in ``stats.refused_chunks``, the reason
                in ``stats.last_error``); the trajectory stays unchanged.
        """
        if now < self._react_until:  # a safe reaction holds: no new targets yet
            self.stats.deferred_chunks += 1
            self.stats.last_error = (
                f"chunk deferred: the stance is recovering until {self._react_until:.3f} s"
            )
            raise ChunkDeferred(self.stats.last_error)
        try:
            self.trajectory.add(chunk, now)
        except (ChunkError, TypeError, ValueError) as e:
            self.stats.refused_chunks += 1
            self.stats.last_error = f"chunk refused: {e}"
            raise ChunkError(self.stats.last_error) from e
        self._watchdog_fired = False

    def reset(self, T_odom_base0: np.ndarray | None = None) -> None:
        """Forget the trajectory and the stance; the next step starts afresh.

        Args:
            T_odom_base0: (4, 4) where the base stands in odom now (a pose sensor's reading:
                odom becomes the sensor's frame); None: the pose given at construction.

        Raises:
            wbc.estimator.EstimatorError: (a ValueError) if ``T_odom_base0`` is not a finite
                rigid (4, 4) transform.
        """
        if T_odom_base0 is None:
            self._T0 = self._T0_default
        else:
            self._T0 = _check_T(T_odom_base0, "T_odom_base0")  # the estimator's own check
        self.trajectory.clear()
        self._started = False
        self._hold_q = None
        self._watchdog_fired = False
        self._react_until = -math.inf

    def step(self, low_state: LowState, pose_measurements=()) -> LowCmd:
        """One tick. Never raises; see the module docstring for the fallbacks."""
        self.stats.ticks += 1
        try:
            return self._step(low_state, pose_measurements)
        except Exception as e:  # noqa: BLE001 - the loop must go on; counted and held
            self.stats.errors += 1
            self.stats.last_error = f"{type(e).__name__}: {e}"
            try:
                return self._joint_hold(low_state)
            except Exception:  # noqa: BLE001 - last resort: no torque, pure damping
                return self._damping_only(low_state)

    # -- internals -----------------------------------------------------------------------

    def _arm_reach(self) -> float:
        """Largest distance shoulder -> tcp over the arm's range (sampled once)."""
        robot = self.model.robot
        sp = self.spec
        arm = [self.model.joints.index(j) for j in sp.arm_joints]
        lo, hi = sp.position_limits[sp.index(sp.arm_joints)].T
        rng = np.random.default_rng(0)
        q = np.zeros(self.model.nq)
        q[6] = 1.0
        best = 0.0
        shoulder = self._shoulder_frame()
        for _ in range(400):
            q[7:] = 0.0
            for k, i in enumerate(arm):
                q[7 + i] = rng.uniform(lo[k], hi[k])
            robot.state.q = q
            robot.update_kinematics()
            d = robot.get_T_world_frame("tcp")[:3, 3] - robot.get_T_world_frame(shoulder)[:3, 3]
            best = max(best, float(np.linalg.norm(d)))
        return best

    def _shoulder_frame(self) -> str:
        import xml.etree.ElementTree as ET

        root = ET.parse(self.spec.urdf).getroot()
        j2 = self.spec.arm_joints[1]
        for j in root.findall("joint"):
            if j.get("name") == j2:
                return j.find("child").get("link")
        raise RuntimeError("no shoulder link")  # pragma: no cover

    def _start(self, low_state: LowState, est) -> None:
        q, dq = low_state.q, low_state.dq
        self.model.write(est.T_odom_base, est.v_base, est.w_base, q, dq)
        if self.config.mode == "dynamic":
            if self.qp is None:
                if self.qp_backend == "osqp":
                    from wbc.qp_osqp import OsqpDynamicsQP as qp_class
                elif self.qp_backend == "core":
                    from wbc.qp_core import CoreDynamicsQP as qp_class
                else:
                    qp_class = DynamicsQP
                self.qp = qp_class(self.model, self.config.qp, self.config.control_dt, self._lim_m)
            else:
                self.qp.latch()
            ref = self.qp
        else:
            self.ik.reset(est.T_odom_base, q)
            ref = self.ik
            # The IK's reset wrote its own model; the controller's holds the measured state.
        if self.slip is not None:
            self.slip.latch(self._feet_odom())
        # Reach sphere centre: the shoulder at the nominal trunk pose (quadruped) or as is.
        T_s = self.model.frame(self._shoulder_frame())
        if self.spec.floating:
            T_b = self.model.frame("base")
            local = np.linalg.solve(T_b, np.append(T_s[:3, 3], 1.0))[:3]
            c = ref.trunk_ref + ref.R_trunk @ local
            self._reach = (c, self._reach_radius + self.config.trunk_reach)
            self._floor_z = ref.ground_z + self.config.min_tcp_height
        else:
            self._reach = (T_s[:3, 3].copy(), self._reach_radius)
            self._floor_z = -math.inf
        if self._compiled:
            self.trajectory.sampler.set_reach(self._reach[0], self._reach[1], self._floor_z)
            if self._cmd is None:
                from wbc.tick_core import CompiledCommand

                self._cmd = CompiledCommand(
                    self.qp, self._n, self._mi, self._gi, self._kd_damp, self._lim_m,
                    self.gripper, self.config.control_dt,
                )  # fmt: skip
        self._width = self._measured_width(q)
        self._started = True

    def _measured_width(self, q: np.ndarray) -> float:
        """Gripper width [m] of joint positions ``q``, clamped at the source into the physical
        range (a finger reading slightly below zero is noise, and a hold chunk refuses it)."""
        w = float(np.sum(q[self._gi]))
        return min(max(w, 0.0), self._width_max) if math.isfinite(w) else 0.0

    def _clamp(self, T: np.ndarray) -> np.ndarray:
        c, r = self._reach
        p = T[:3, 3]
        d = p - c
        n = float(np.sqrt(d @ d))
        clamped = False
        if n > r:
            p = c + d * (r / n)
            clamped = True
        if p[2] < self._floor_z:
            p = p.copy()
            p[2] = self._floor_z
            clamped = True
        if clamped:
            self.stats.clamped += 1
            T = T.copy()
            T[:3, 3] = p
        return T

    def _tcp(self) -> np.ndarray:
        """(4, 4) the tcp in odom at this tick's state (a fresh array)."""
        if self._compiled and self.qp is not None:
            return self.qp.T_tcp_out.copy()
        return self.model.frame("tcp")

    def _feet_odom(self) -> np.ndarray:
        """(n_feet, 3) the feet's contact points in odom at the measured state [m] (the
        controller's model: leg kinematics on the base estimate, in either mode)."""
        m = self.model
        return np.array([m.frame(m.contact_frames[f])[:3, 3] for f in self.spec.feet])

    def _slip_tick(self, t: float, low_state: LowState, est) -> None:
        """Slip / contact detection, re-latching, the EE yield request and the safe reaction
        (wbc.slip); the model holds this tick's state."""
        st = self.stats
        solver = self.qp if self.qp is not None else self.ik
        feet = self._feet_odom()
        rep = self.slip.update(
            t, feet, low_state.foot_force, getattr(self.estimator, "contacts", None)
        )
        self._last_slip = rep
        if not rep.contact.all():
            st.contact_loss_ticks += 1
        st.max_slip_mm = max(st.max_slip_mm, 1e3 * float(rep.slip.max()))
        if rep.warn:
            st.slip_warnings += 1
        if rep.relatch.any():
            if self.qp is not None:
                self.qp.relatch_feet(rep.relatch)
            else:
                self.ik.relatch_feet(rep.relatch, feet)
            self.slip.latch(feet, rep.relatch)
            st.relatches += 1
        solver.stance_excess = rep.yield_excess
        if rep.react:
            st.slip_reactions += 1
            self._react_until = t + self.config.slip.react_hold_s
            self._begin_hold(self.model.frame("tcp"), "stance lost: holding the current pose")

    def _slip_tick_compiled(self, t: float, low_state: LowState) -> None:
        """:meth:`_slip_tick` with the compiled monitor on the compiled core's feet."""
        st = self.stats
        slip = self.slip
        slip.feet_in[...] = self.qp.feet_out
        slip.tick(t, low_state.foot_force, getattr(self.estimator, "contacts", None))
        if slip.any_lost:
            st.contact_loss_ticks += 1
        st.max_slip_mm = max(st.max_slip_mm, 1e3 * slip.slip_now)
        if slip.warn:
            st.slip_warnings += 1
        if slip.relatch_any:
            mask = slip.report().relatch
            feet = self.qp.feet_out.copy()
            self.qp.relatch_feet(mask)
            slip.latch(feet, mask)
            st.relatches += 1
        self.qp.stance_excess = slip.yield_excess
        if slip.react:
            st.slip_reactions += 1
            self._react_until = t + self.config.slip.react_hold_s
            self._begin_hold(self._tcp(), "stance lost: holding the current pose")

    def _begin_hold(self, T: np.ndarray, why: str) -> None:
        self.trajectory.hold(T, self._width)
        self.stats.holds += 1
        self.stats.last_error = why

    def _step(self, low_state: LowState, poses) -> LowCmd:
        tm = self.timing
        t0 = time.perf_counter()
        if low_state.joint_names != self._names:
            perm = [low_state.index(j) for j in self._names]
            low_state = LowState(
                t=low_state.t,
                joint_names=self._names,
                q=low_state.q[perm],
                dq=low_state.dq[perm],
                tau=low_state.tau[perm],
                imu_quat=low_state.imu_quat,
                gyro=low_state.gyro,
                accel=low_state.accel,
                foot_force=low_state.foot_force,
            )
        t = float(low_state.t)
        q, dq = low_state.q, low_state.dq
        # The ndarray methods, not np.all(): the module function's dispatch costs ~2 us a call.
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            raise ValueError("LowState q / dq are not finite")
        if not self._started:
            self.estimator.reset(self._T0)
        try:
            est = self.estimator.update(low_state, tuple(poses))
        finally:
            self.stats.estimator_resyncs = getattr(self.estimator, "n_resyncs", 0)
        self.last_estimate = est
        t1 = time.perf_counter()
        if not self._started:
            self._start(low_state, est)
        self.model.write(est.T_odom_base, est.v_base, est.w_base, q, dq)
        if self._compiled:
            self.qp.prepare()  # the core's kinematics: the tcp and the feet of this tick
        t2 = time.perf_counter()

        # Trajectory: empty -> hold the current pose; watchdog -> hold the last target.
        traj = self.trajectory
        if traj.empty:
            self._begin_hold(self._tcp(), "empty trajectory: holding the current pose")
        elif (
            not self._watchdog_fired
            and traj.last_chunk_time is not None
            and t - traj.last_chunk_time > self.config.watchdog_s
        ):
            self._watchdog_fired = True
            self.stats.watchdog_timeouts += 1
            T_hold = self.last_target if self.last_target is not None else self._tcp()
            self._begin_hold(T_hold, "watchdog: no chunk, holding the last pose")
        if self._compiled:
            if self.slip is not None:
                self._slip_tick_compiled(t, low_state)
            sp = traj.sampler
            if sp.sample(t) != 0:
                raise TrajectoryTimeError(f"the trajectory is not finite at t = {t}")
            flags = int(sp.out[26])
            if flags & 1:
                self.stats.shaped += 1
            if flags & 2:
                self.stats.clamped += 1
            T = sp.T.copy()
            s_v, s_w, s_a = sp.v.copy(), sp.w.copy(), sp.a.copy()
            self._width = float(sp.out[25])
        else:
            if self.slip is not None:
                self._slip_tick(t, low_state, est)
            s = traj.sample(t)
            if s.rate_limited:
                self.stats.shaped += 1
            T = self._clamp(s.T)
            s_v, s_w, s_a = s.v, s.w, s.a
            self._width = float(s.gripper_width)
        self.last_target = T
        t3 = time.perf_counter()

        mi = self._mi
        # One fresh (5, n) block per command (its rows are the LowCmd arrays; a caller may
        # keep a command, so nothing is reused across ticks): one allocation, not five.
        block = np.zeros((5, self._n))
        q_des, dq_des, kp, kd, tau_ff = block
        if self.config.mode == "dynamic":
            qp = self.qp
            a = s_a
            an = math.sqrt(float(a @ a))
            if an > self.config.max_ff_acc:
                a = a * (self.config.max_ff_acc / an)
            p_tcp = qp.T_tcp_out[:3, 3] if self._compiled else self.model.frame("tcp")[:3, 3]
            e = T[:3, 3] - p_tcp
            en = math.sqrt(float(e @ e))
            T_qp = T
            if en > self.config.max_pos_err:
                T_qp = T.copy()
                T_qp[:3, 3] = p_tcp + e * (self.config.max_pos_err / en)
            qp.set_ee_target(T_qp, s_v, s_w, a)
            try:
                res = qp.solve()
                self.last_qp = res
                self.stats.ee_yield_ticks = qp.yield_ticks
            except Exception as e:  # noqa: BLE001 - counted, held
                res = QPResult(success=False, tau=self._last_tau, qdd=np.zeros(self.model.nv))
                self.stats.last_error = f"QP raised {type(e).__name__}: {e}"
            t4 = time.perf_counter()
            if not res.success or not np.isfinite(res.tau).all():
                self.stats.qp_failures += 1
                cmd = self._joint_hold(low_state)
                tm.update(estimator=t1 - t0, state=t2 - t1, trajectory=t3 - t2, qp=t4 - t3)
                return cmd
            self._hold_q = None
            if self._cmd is not None:  # the compiled command: the fingers' rows too
                c = self._cmd
                if c.run(q, dq, self._width) & 1:
                    self.stats.torque_clipped += 1
                self._last_tau = c.last_tau.copy()
                block[...] = c.block
            else:
                dqm = dq[mi]
                step_v = res.qdd[6:] * self.config.control_dt
                dq_des[mi] = dqm + step_v
                kd[mi] = self._kd_damp
                damp = self._kd_damp * step_v  # the damping term at this state: kd (dq_des - dq)
                tau_ff[mi] = np.minimum(
                    np.maximum(res.tau, self._neg_lim_m - damp), self._lim_m - damp
                )
                if np.abs(tau_ff[mi] - res.tau).max() > 1e-6 * self._lim_m.max():
                    self.stats.torque_clipped += 1
                q_des[mi] = q[mi]
                self._last_tau = tau_ff[mi].copy()
        else:
            ik = self.ik
            q_ref, dq_ref = ik.step(T, est.T_odom_base)
            self.stats.ee_yield_ticks = ik.yield_ticks
            ff = ik.feedforward()
            t4 = time.perf_counter()
            q_des[mi] = q_ref
            dq_des[mi] = dq_ref
            kp[mi] = self._kin_kp
            kd[mi] = self._kin_kd
            pd = self._kin_kp * (q_ref - q[mi]) + self._kin_kd * (dq_ref - dq[mi])
            lim = self._lim[mi]
            tau_ff[mi] = np.minimum(np.maximum(ff, -lim - pd), lim - pd)
            self._limit_pd(q_des, dq_des, kp, kd, tau_ff, q, dq)
            self._last_tau = tau_ff[mi].copy()

        if self._cmd is None:
            gi = self._gi
            gq, gdq, gkp, gkd, gff = self.gripper.command(self._width, q[gi], dq[gi])
            q_des[gi], dq_des[gi], kp[gi], kd[gi], tau_ff[gi] = gq, gdq, gkp, gkd, gff
        cmd = self._make_cmd(q_des, dq_des, kp, kd, tau_ff, block)
        t5 = time.perf_counter()
        tm.update(estimator=t1 - t0, state=t2 - t1, trajectory=t3 - t2, qp=t4 - t3, command=t5 - t4)
        if self.qp is not None and self.config.mode == "dynamic":
            tm["qp_solve"] = self.qp.last_solve_s  # inside qp: the compiled solver's share
        return cmd

    def _make_cmd(self, q_des, dq_des, kp, kd, tau_ff, block) -> LowCmd:
        """A LowCmd from arrays this class built (float64, right shape, kp, kd >= 0).

        ``block`` is the (5, n) array whose rows are the five arrays. Checked here with one
        finiteness test (the sum of the block) instead of LowCmd's per-field validation
        (~40 us a tick); anything non-finite goes through the validating constructor, which
        raises, and step turns that into a hold.
        """
        if not math.isfinite(float(block.sum())):
            return LowCmd(
                joint_names=self._names, q_des=q_des, dq_des=dq_des, kp=kp, kd=kd, tau_ff=tau_ff
            )
        cmd = object.__new__(LowCmd)
        setattr_ = object.__setattr__  # LowCmd is frozen: bypass its __setattr__ guard
        setattr_(cmd, "joint_names", self._names)
        setattr_(cmd, "q_des", q_des)
        setattr_(cmd, "dq_des", dq_des)
        setattr_(cmd, "kp", kp)
        setattr_(cmd, "kd", kd)
        setattr_(cmd, "tau_ff", tau_ff)
        return cmd

    def _limit_pd(self, q_des, dq_des, kp, kd, tau_ff, q, dq) -> None:
        """Pull q_des toward q where the PD alone would exceed the torque limit."""
        lim = self._lim
        tot = tau_ff + kp * (q_des - q) + kd * (dq_des - dq)
        over = np.abs(tot) > lim
        if np.any(over):
            excess = tot[over] - np.clip(tot[over], -lim[over], lim[over])
            k = np.where(kp[over] > 0.0, kp[over], 1.0)
            q_des[over] -= np.where(kp[over] > 0.0, excess / k, 0.0)
            tau_ff[over] -= np.where(kp[over] > 0.0, 0.0, excess)

    def _joint_hold(self, low_state: LowState) -> LowCmd:
        """Stand: PD on the joint pose at the start of the hold + the last feed-forward."""
        q = np.asarray(low_state.q, dtype=float)
        dq = np.asarray(low_state.dq, dtype=float)
        if q.shape != (self._n,) or low_state.joint_names != self._names:
            return self._damping_only(low_state)
        if self._hold_q is None:
            self._hold_q = np.where(np.isfinite(q), q, self.spec.nominal_q)
            self.stats.holds += 1
        mi, gi, n = self._mi, self._gi, self._n
        dq = np.where(np.isfinite(dq), dq, 0.0)
        q_des = self._hold_q.copy()
        dq_des = np.zeros(n)
        kp = np.zeros(n)
        kd = np.zeros(n)
        tau_ff = np.zeros(n)
        kp[mi] = self._hold_kp
        kd[mi] = self._hold_kd
        tau_ff[mi] = self._last_tau
        gq, gdq, gkp, gkd, gff = self.gripper.command(
            self._width, np.where(np.isfinite(q[gi]), q[gi], 0.0), dq[gi]
        )
        q_des[gi], dq_des[gi], kp[gi], kd[gi], tau_ff[gi] = gq, gdq, gkp, gkd, gff
        qm = np.where(np.isfinite(q), q, q_des)
        self._limit_pd(q_des, dq_des, kp, kd, tau_ff, qm, dq)
        return LowCmd(
            joint_names=self._names, q_des=q_des, dq_des=dq_des, kp=kp, kd=kd, tau_ff=tau_ff
        )

    def _damping_only(self, low_state: LowState) -> LowCmd:
        z = np.zeros(self._n)
        kd = np.zeros(self._n)
        kd[self._mi] = self._hold_kd
        return LowCmd(joint_names=self._names, q_des=z, dq_des=z, kp=z, kd=kd, tau_ff=z)
