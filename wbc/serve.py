"""``python -m wbc.serve``: the whole-body controller as its own process, on the robot's links.

::

    python -m wbc.serve --robot go2_saber --robot-link dds:lo \\
        --chunk-link tcp://127.0.0.1:5555 [--keys DIR] [--rate 500] [--log FILE]

Each tick, driven by the robot's LowState (at most ``--rate`` ticks a second)::

    chunk link ─▶ EEChunk ─▶ controller.add_chunk      Control("estop") ─▶ damping, latched
               ─▶ PoseReading (VIO) ─┐                 Control("reset") ─▶ controller.reset
    robot link ─▶ LowState ─▶ controller.step ─▶ LowCmd ─▶ robot link
                              └─▶ RobotState (50 Hz) ─▶ chunk link

Odom and the pose sensor: without pose readings, odom is where the base stood (gravity
aligned) at the last ``reset``, and the estimate drifts with leg odometry. A pose sensor (a
VIO) whose readings come over the chunk link (:class:`wbc.messages.PoseReading`, from any
client) makes odom its own frame: a ``reset`` with a reading received in the last
``pose_fresh_s`` starts the estimator at the newest one (the robot stands still at a reset),
and from then on every reading is handed to the estimator at the first tick whose state is
not older than its capture (it corrects the drift). Readings while odom is the legs' own
frame only count (``poses_unused``) until a reset adopts the newest (switching frames under
a moving robot would move its targets).

Safety:

- chunk-link loss (no chunk for the controller's ``watchdog_s``): the controller's own
  watchdog holds the last pose (counted in the status line's fallbacks);
- robot-link loss (no LowState for ``--robot-timeout``): the server stops commanding, says
  so on the console and in the log, and when state comes back starts afresh (a new hold
  of the pose it finds);
- an e-stop over the chunk link: joint damping (kp = 0, kd > 0, no torque) until restarted;
- SIGINT / SIGTERM: a few damping commands (the robot settles, whatever it does with the
  last command it got), then a clean exit with the summary.

Real-time hygiene: the garbage collector is frozen after start-up (young generation
collected once a second, at the status print), link buffers are preallocated, and
``--cpu N`` / ``--fifo PRIO`` pin the process and ask for SCHED_FIFO where permitted.
``--spin`` polls the links between ticks instead of sleeping: a process that sleeps between
ticks wakes to cold caches and an idle core (``python -m wbc.bench --pace sleep`` measures
what that costs a tick), so on a core of its own (``--cpu`` on an isolated CPU) spinning
keeps the tick at its replayed time; it takes that whole core.
Needs only ``pip install -e .[wbc,robot]`` (no mujoco, no torch).
"""

from __future__ import annotations

import argparse
import gc
import logging
import math
import os
import signal
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from wbc.chunk_link import ChunkLinkConfig, ChunkLinkError, ChunkLinkServer
from wbc.controller import ControllerConfig, WholeBodyController, robot_defaults
from wbc.estimator import PoseMeasurement
from wbc.frames import RobotFrames
from wbc.messages import ChunkError, Control, EEChunk, PoseReading, RobotState
from wbc.protocol import LowCmd, LowState
from wbc.robots import robot_spec

__all__ = ["ServeConfig", "ServeStatus", "Server", "main"]

log = logging.getLogger("wbc.serve")


@dataclass(frozen=True, kw_only=True)
class ServeConfig:
    """Settings of :class:`Server`.

    Attributes:
        robot: robot registry name.
        rate_hz: most ticks per second (the controller's control_dt is 1 / rate_hz).
        robot_timeout_s: no LowState for this long is a lost robot link [s].
        status_period_s: status line period [s].
        damping_kd: e-stop / shutdown damping per N·m of effort limit [N·m·s/rad per N·m].
        shutdown_cmds: damping commands sent on the way out.
        ee_kp, ee_rot_kp: EE gains of the controller (None: the robot's,
            :func:`wbc.controller.robot_defaults`).
        qp_backend: the controller's QP backend (None: the controller's default;
            :attr:`wbc.controller.ControllerConfig.qp_backend`).
        gc_freeze: freeze the start-up objects and keep the garbage collector off between
            the once-a-second status reports (False: leave it running, to measure its cost).
        spin: poll the links between ticks instead of sleeping (a core of its own).
        pose_fresh_s: a ``reset`` starts odom at the newest pose reading if it came within
            this long [s of wall time] (see the module docstring).
        max_pending_poses: most pose readings waiting for their tick (the oldest go first).
        pose_gate_m: a reading farther than this from the estimate of the base [m] is
            refused as an outlier (counted in ``poses_dropped``); the base moves a few cm in
            a VIO's latency.
    """

    robot: str = "go2_saber"
    rate_hz: float = 500.0
    robot_timeout_s: float = 0.1
    status_period_s: float = 1.0
    damping_kd: float = 0.05
    shutdown_cmds: int = 10
    ee_kp: float | None = None
    ee_rot_kp: float | None = None
    qp_backend: str | None = None
    gc_freeze: bool = True
    spin: bool = False
    pose_fresh_s: float = 0.25
    max_pending_poses: int = 64
    pose_gate_m: float = 0.5

    def __post_init__(self) -> None:
        if self.qp_backend not in (None, "auto", "core", "osqp", "placo"):
            raise ValueError(
                f"qp_backend must be 'auto', 'core', 'osqp' or 'placo', got {self.qp_backend!r}"
            )
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 5000.0):
            raise ValueError(f"rate_hz must be in [1, 5000], got {self.rate_hz!r}")
        if isinstance(self.max_pending_poses, bool) or not (
            isinstance(self.max_pending_poses, int) and self.max_pending_poses >= 1
        ):
            raise ValueError(
                f"max_pending_poses must be an int >= 1, got {self.max_pending_poses!r}"
            )
        for name in (
            "robot_timeout_s",
            "status_period_s",
            "damping_kd",
            "pose_fresh_s",
            "pose_gate_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ServeConfig.{name} must be finite and > 0, got {v!r}")

    def controller_config(self) -> ControllerConfig:
        """The robot's controller settings (:func:`wbc.controller.robot_defaults`, as the
        simulation's in-process driver runs them) with this server's rate, gains and backend."""
        base = robot_defaults(self.robot)
        qp = {}
        if self.ee_kp is not None:
            qp["ee_kp"] = self.ee_kp
        if self.ee_rot_kp is not None:
            qp["ee_rot_kp"] = self.ee_rot_kp
        kw = {} if self.qp_backend is None else {"qp_backend": self.qp_backend}
        return replace(base, control_dt=1.0 / self.rate_hz, qp=replace(base.qp, **qp), **kw)


@dataclass
class ServeStatus:
    """What the server has done so far (the status line and the exit summary).

    Attributes:
        ticks: controller ticks.
        chunks: chunks the controller accepted.
        chunks_refused: chunks the controller refused or deferred plus frames the link dropped.
        estop: True once an e-stop was asked.
        robot_link_lost: times the robot link was lost.
        robot_link_ok: whether the robot link is up now.
        controller_p50_us, controller_p99_us: the controller's step alone in those ticks [µs].
        tick_p50_us, tick_p99_us: one tick, robot link included (reading the LowState,
            the controller step, writing the LowCmd) over the last status period [µs].
        rate_hz: ticks per second over the last status period.
        fallbacks: the controller's holds, watchdog timeouts, QP failures and errors.
        poses: pose readings handed to the estimator.
        poses_unused: pose readings that came while odom was the legs' own frame (each is
            only a candidate start for the next reset).
        poses_dropped: pose readings dropped: ``max_pending_poses`` were waiting, or one
            was farther than ``pose_gate_m`` from the estimate.
        pose_odom: whether odom is the pose sensor's frame now.
    """

    ticks: int = 0
    chunks: int = 0
    chunks_refused: int = 0
    estop: bool = False
    robot_link_lost: int = 0
    robot_link_ok: bool = False
    tick_p50_us: float = float("nan")
    tick_p99_us: float = float("nan")
    controller_p50_us: float = float("nan")
    controller_p99_us: float = float("nan")
    rate_hz: float = 0.0
    fallbacks: dict = field(default_factory=dict)
    poses: int = 0
    poses_unused: int = 0
    poses_dropped: int = 0
    pose_odom: bool = False


class Server:
    """The served controller: a robot link, a chunk link and a :class:`WholeBodyController`.

    Args:
        config: settings.
        robot: the robot link: ``read() -> LowState | None`` (None: nothing new),
            ``write(LowCmd)``, ``wait(timeout_s)``, ``last_state_time`` (monotonic s) --
            :class:`wbc.robot_link_dds.DdsRobotLink`.
        chunks: the chunk link's server end.
    """

    def __init__(self, config: ServeConfig, robot, chunks: ChunkLinkServer) -> None:
        self.config = config
        self.spec = robot_spec(config.robot)
        self.robot = robot
        self.chunks = chunks
        self.controller = WholeBodyController(self.spec, config.controller_config())
        self.frames = RobotFrames(self.spec)
        self.status = ServeStatus()
        n = len(self.spec.joint_names)
        z = np.zeros(n)
        kd = config.damping_kd * self.spec.effort_limits
        self._damping = LowCmd(
            joint_names=self.spec.joint_names, q_des=z, dq_des=z, kp=z, kd=kd, tau_ff=z
        )
        self._ring = np.zeros(max(16, int(2 * config.rate_hz * config.status_period_s)))
        self._ring_ctrl = np.zeros_like(self._ring)  # the controller's step alone
        self._nring = 0
        self._t: float | None = None  # robot clock of the last state [s] (None: since reset)
        self._last_state: LowState | None = None
        self._stop = False
        self._lost = False
        self._t_status, self._ticks_status = time.monotonic(), 0
        self._read_s = 0.0  # [s] the last robot.read
        self._ctrl_s = 0.0  # [s] the last controller step
        self._pose_newest: tuple[float, PoseReading] | None = None  # (monotonic s, reading)
        self._poses: list[PoseReading] = []  # readings waiting for their tick

    # -- the loop ------------------------------------------------------------------------

    def stop(self, *_args) -> None:
        """Ask :meth:`run` to finish after the current tick (a signal handler)."""
        self._stop = True

    def _reset(self) -> None:
        """The chunk link's reset: odom at the newest pose reading if fresh, else re-zeroed."""
        newest = self._pose_newest
        fresh = newest is not None and time.monotonic() - newest[0] <= self.config.pose_fresh_s
        self._poses.clear()
        self._t = None
        self.status.pose_odom = fresh
        if fresh:
            self.controller.reset(T_odom_base0=newest[1].T_odom_base)
            log.info("reset over the chunk link: odom is the pose sensor's frame")
        else:
            self.controller.reset()
            log.info("reset over the chunk link: odom re-zeroed at the current base pose")

    def _due_poses(self, t: float) -> list[PoseMeasurement]:
        """The waiting readings captured at or before ``t``, as arriving at ``t``."""
        if not self._poses:
            return []
        due = [m for m in self._poses if m.t_capture <= t]
        if not due:
            return []
        self._poses = [m for m in self._poses if m.t_capture > t]
        est = self.controller.last_estimate
        if est is not None:
            p, gate = est.T_odom_base[:3, 3], self.config.pose_gate_m
            n = len(due)
            due = [m for m in due if np.linalg.norm(m.T_odom_base[:3, 3] - p) <= gate]
            if len(due) < n:
                self.status.poses_dropped += n - len(due)
                log.warning(
                    "%d pose reading(s) over %.2f m from the estimate refused", n - len(due), gate
                )
        self.status.poses += len(due)
        return [
            PoseMeasurement(t_capture=m.t_capture, t_arrival=t, T_odom_base=m.T_odom_base)
            for m in due
        ]

    def _service_link(self) -> None:
        cfg = self.config
        for m in self.chunks.poll():
            if isinstance(m, EEChunk):
                # Merged at the robot time of the last state (before any: the chunk's start).
                now = m.t_start if self._t is None else self._t
                try:
                    self.controller.add_chunk(m, now)
                except ChunkError as e:
                    self.status.chunks_refused += 1
                    log.warning("chunk %d refused: %s", m.seq, e)
                else:
                    self.status.chunks += 1
            elif isinstance(m, PoseReading):
                self._pose_newest = (time.monotonic(), m)
                if not self.status.pose_odom:
                    self.status.poses_unused += 1
                elif len(self._poses) >= cfg.max_pending_poses:
                    self.status.poses_dropped += 1
                else:
                    self._poses.append(m)
            elif isinstance(m, Control) and m.command == "reset":
                self._reset()
            elif isinstance(m, Control) and m.command == "estop" and not self.status.estop:
                self.status.estop = True
                log.error("E-STOP requested over the chunk link (%s): joint damping", m.reason)
                print(f"E-STOP ({m.reason or 'no reason given'}): joint damping", flush=True)
        ls = self._last_state
        self.chunks.flush_syncs(self._robot_state(ls) if ls is not None else None)

    def _robot_state(self, ls: LowState) -> RobotState:
        est = self.controller.last_estimate
        T_odom_base = np.eye(4) if est is None else est.T_odom_base
        return self.frames.robot_state(ls, T_odom_base)

    def _wait_state(self, slice_s: float, t_stop: float) -> LowState | None:
        """Poll the links until a LowState comes, or stop (or ``t_stop``, monotonic s)."""
        while not self._stop and time.monotonic() < t_stop:
            self._service_link()
            t0 = time.perf_counter()
            ls = self.robot.read()
            self._read_s = time.perf_counter() - t0
            if ls is not None:
                if self._lost:
                    self._lost = False
                    self._reset()
                    log.warning("robot link back: starting afresh from the pose found")
                    print("robot link back: holding the pose found", flush=True)
                self.status.robot_link_ok = True
                return ls
            age = time.monotonic() - self.robot.last_state_time
            if age > self.config.robot_timeout_s and not self._lost and self.status.ticks > 0:
                self._lost = True
                self.status.robot_link_ok = False
                self.status.robot_link_lost += 1
                log.error("robot link lost: no LowState for %.0f ms; not commanding", age * 1e3)
                print(
                    f"robot link lost: no LowState for {age * 1e3:.0f} ms; not commanding",
                    flush=True,
                )
            self._maybe_report(time.monotonic())
            if not self.config.spin:
                self.robot.wait(slice_s)
        return None

    def tick(self, ls: LowState) -> LowCmd:
        """One controller tick on a fresh LowState (command written to the robot)."""
        self._t = float(ls.t)
        t0 = time.perf_counter()
        poses = self._due_poses(self._t)
        cmd = self._damping if self.status.estop else self.controller.step(ls, poses)
        self._ctrl_s = time.perf_counter() - t0
        self.robot.write(cmd)
        self._last_state = ls
        self.status.ticks += 1
        return cmd

    def run(self, duration_s: float | None = None) -> ServeStatus:
        """Serve until :meth:`stop` (or ``duration_s`` of wall time); the final status."""
        cfg = self.config
        period = 1.0 / cfg.rate_hz
        slice_s = min(period / 4, 0.0005)
        if cfg.gc_freeze:
            gc.collect()
            gc.freeze()  # start-up objects leave the collector's sight
            gc.disable()
        t_start = time.monotonic()
        t_stop = math.inf if duration_s is None else t_start + duration_s
        self._t_status, self._ticks_status = t_start, 0
        next_tick = t_start
        try:
            while not self._stop:
                ls = self._wait_state(slice_s, t_stop)
                if ls is None:
                    break
                t0 = time.perf_counter()
                self.tick(ls)
                k = self._nring % self._ring.size
                self._ring[k] = time.perf_counter() - t0 + self._read_s
                self._ring_ctrl[k] = self._ctrl_s
                self._nring += 1
                if self.chunks.peers:
                    self.chunks.publish(self._robot_state(ls))
                now = time.monotonic()
                self._maybe_report(now)
                # At most rate_hz: a robot publishing faster is read at this rate.
                next_tick = max(next_tick + period, now - period)
                d = next_tick - time.monotonic()
                if d > 0:
                    self._sleep_serving(d)
        finally:
            gc.enable()
            self._shutdown()
        return self.status

    def _sleep_serving(self, d: float) -> None:
        t_end = time.monotonic() + d
        while not self._stop:
            self._service_link()
            left = t_end - time.monotonic()
            if left <= 0:
                return
            if not self.config.spin:
                time.sleep(min(left, 0.0005))

    def _maybe_report(self, now: float) -> None:
        if now - self._t_status >= self.config.status_period_s:
            self._report(now - self._t_status, self.status.ticks - self._ticks_status)
            self._t_status, self._ticks_status = now, self.status.ticks
            gc.collect(0)

    def _report(self, dt: float, ticks: int) -> None:
        st = self.status
        n = min(self._nring, self._ring.size)
        if n:
            p50, p99 = np.percentile(self._ring[:n], [50, 99]) * 1e6
            st.tick_p50_us, st.tick_p99_us = float(p50), float(p99)
            c50, c99 = np.percentile(self._ring_ctrl[:n], [50, 99]) * 1e6
            st.controller_p50_us, st.controller_p99_us = float(c50), float(c99)
        self._nring = 0
        st.rate_hz = ticks / dt if dt > 0 else 0.0
        cs = self.controller.stats
        st.fallbacks = {
            "holds": cs.holds,
            "watchdog": cs.watchdog_timeouts,
            "qp_failures": cs.qp_failures,
            "errors": cs.errors,
        }
        ls = self.chunks.stats
        st.chunks_refused = cs.refused_chunks + cs.deferred_chunks + ls.refused
        robot = "ok" if st.robot_link_ok else ("LOST" if st.ticks else "waiting for LowState")
        line = (
            f"rate {st.rate_hz:6.1f} Hz | tick p50 {st.tick_p50_us:5.0f} us"
            f" p99 {st.tick_p99_us:5.0f} us"
            f" (controller p50 {st.controller_p50_us:5.0f} p99 {st.controller_p99_us:5.0f})"
            f" | chunks {st.chunks} received, {st.chunks_refused} refused"
            f" ({ls.malformed} malformed, {ls.rate_limited} over rate, {ls.auth_failures} auth)"
            f" | fallbacks holds {cs.holds} watchdog {cs.watchdog_timeouts} qp {cs.qp_failures}"
            f" errors {cs.errors} | robot {robot}"
            + (f" | VIO {st.poses} used, {st.poses_dropped} dropped" if st.pose_odom else "")
            + (
                " | VIO readings coming: odom is the legs' until a reset"
                if not st.pose_odom and st.poses_unused
                else ""
            )
            + (" | E-STOP" if st.estop else "")
        )
        print(line, flush=True)
        log.info(line)

    def _shutdown(self) -> None:
        if self._last_state is not None and not self._lost:
            for _ in range(self.config.shutdown_cmds):
                self.robot.write(self._damping)
                time.sleep(1.0 / self.config.rate_hz)
            log.info("stopped: %d damping commands sent", self.config.shutdown_cmds)


def _realtime(cpu: int | None, fifo: int | None) -> None:
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            log.info("pinned to CPU %d", cpu)
        except (OSError, AttributeError) as e:
            log.warning("CPU affinity not set: %s", e)
            print(f"note: CPU affinity not set ({e})", flush=True)
    if fifo is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
            log.info("SCHED_FIFO priority %d", fifo)
        except (OSError, AttributeError) as e:
            log.warning("SCHED_FIFO not permitted: %s", e)
            print(
                f"note: SCHED_FIFO not permitted ({e}); running with the normal scheduler",
                flush=True,
            )


def _robot_link(spec: str, joint_names: tuple[str, ...], domain_id: int, feet: tuple[str, ...]):
    kind, _, arg = spec.partition(":")
    if kind != "dds":
        raise ValueError(f"--robot-link must be dds:IFACE (e.g. dds:lo, dds:eth0), got {spec!r}")
    from wbc.robot_link_dds import DdsRobotLink

    # The feet's foot_force comes with each state (the slip / contact monitor reads it).
    return DdsRobotLink(joint_names, iface=arg or None, domain_id=domain_id, feet=feet)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m wbc.serve", description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="go2_saber")
    ap.add_argument("--robot-link", default="dds:lo", help="dds:IFACE (the Go2's SDK2 topics)")
    ap.add_argument("--dds-domain", type=int, default=0, help="DDS domain id")
    ap.add_argument(
        "--chunk-link", default="tcp://127.0.0.1:5555", help="where the policy connects"
    )
    ap.add_argument(
        "--keys", type=Path, default=None, help="CurveZMQ keys (python -m wbc.keys DIR)"
    )
    ap.add_argument("--rate", type=float, default=500.0, help="[Hz] most ticks a second")
    ap.add_argument("--robot-timeout", type=float, default=0.1, help="[s] robot link loss")
    ap.add_argument("--ee-kp", type=float, default=None, help="[1/s²] EE position gain")
    ap.add_argument("--ee-rot-kp", type=float, default=None, help="[1/s²] EE orientation gain")
    ap.add_argument(
        "--qp-backend",
        default=None,
        choices=("auto", "core", "osqp", "placo"),
        help="the controller's QP",
    )
    ap.add_argument(
        "--gc-live",
        action="store_true",
        help="leave the garbage collector running in the loop (to measure what freezing saves)",
    )
    ap.add_argument(
        "--spin",
        action="store_true",
        help="poll between ticks instead of sleeping (warm caches; takes a whole core: with --cpu)",
    )
    ap.add_argument("--log", type=Path, default=Path("wbc_serve.log"), help="log file")
    ap.add_argument("--cpu", type=int, default=None, help="pin to this CPU")
    ap.add_argument("--fifo", type=int, default=None, help="SCHED_FIFO priority (1-99)")
    ap.add_argument("--duration", type=float, default=None, help="[s] stop after this long")
    args = ap.parse_args(argv)
    logging.basicConfig(
        filename=args.log, level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s"
    )
    try:
        cfg = ServeConfig(
            robot=args.robot,
            rate_hz=args.rate,
            robot_timeout_s=args.robot_timeout,
            ee_kp=args.ee_kp,
            ee_rot_kp=args.ee_rot_kp,
            qp_backend=args.qp_backend,
            gc_freeze=not args.gc_live,
            spin=args.spin,
        )
        spec = robot_spec(cfg.robot)
        chunks = ChunkLinkServer(ChunkLinkConfig(endpoint=args.chunk_link, keys_dir=args.keys))
    except (ValueError, ChunkLinkError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        robot = _robot_link(args.robot_link, spec.joint_names, args.dds_domain, spec.feet)
    except (ValueError, RuntimeError) as e:
        chunks.close()
        print(f"error: {e}", file=sys.stderr)
        return 2
    server = Server(cfg, robot, chunks)
    signal.signal(signal.SIGINT, server.stop)
    signal.signal(signal.SIGTERM, server.stop)
    _realtime(args.cpu, args.fifo)
    msg = (
        f"wbc.serve: {cfg.robot} at <= {cfg.rate_hz:g} Hz, robot link {args.robot_link}, "
        f"chunk link {chunks.endpoint}{' (CurveZMQ)' if args.keys else ' (loopback, plain)'}, "
        f"QP {server.controller.qp_backend}; log {args.log}"
    )
    print(msg, flush=True)
    log.info(msg)
    try:
        st = server.run(args.duration)
    finally:
        chunks.close()
        robot.close()
    summary = asdict(st)
    log.info("summary %s", summary)
    print(
        f"stopped after {st.ticks} ticks: {st.chunks} chunks, {st.chunks_refused} refused, "
        f"robot link lost {st.robot_link_lost} time(s){', E-STOP' if st.estop else ''}",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
