"""Closed-loop benchmark of the whole-body controller on the MuJoCo backend.

    python -m legs_f2f.wbc_bench --robot go2_saber --json out.json            # classic + hostile
    python -m legs_f2f.wbc_bench --robot ur5e --json out.json --suite classic
    python -m legs_f2f.wbc_bench --robot go2_saber --qp-compare --json out.json  # the backends

``--qp-compare`` adds ``qp_backends`` to the JSON: the suite once per QP backend (PlaCo, OSQP and
the compiled core where it is built: tick p50 / p99, the qp term, tracking, failures), each
one's tick ratio over PlaCo's from the same invocation, and for each of OSQP and the core a run
in which every tick's QP is also solved by PlaCo at the same state, targets and weights
(``torque_agreement[backend]``: |tau_backend - tau_placo| p50 / p99 / max [N·m] and as a
fraction of the joint's effort limit).

Importing this module pulls neither mujoco nor legs_f2f: the simulator is imported inside
:func:`run_bench` (the documented exception to the one-way import rule), so the reference
generator and the scoring below can be reused anywhere.

The suite, chunks arriving at 10 Hz (1 s of points at 20 ms, sampled from the reference):

- ``hold``: keep the start pose 5 s;
- ``step``: a 10 cm step of the target (+z on the Go2, +x on the UR5e), 2 s;
- ``figure8``: a figure-8 in the y-z plane, ±15 cm lateral, ±7.5 cm vertical, 0.5 Hz,
  4 s (the first 0.5 s, a smooth amplitude ramp, is not scored);
- ``approach``: 1 s to retreat 0.25 m (not scored), then a straight 0.4 m line forward at
  0.5 m/s (smootherstep 0.1 s speed ramps), then 0.5 s still (ends 0.15 m beyond the start
  pose: on the Go2 past the arm-only reach, so the trunk has to lean in);
- ``push`` (Go2 only): a lateral 10 N·s impulse on the trunk (100 N for 0.1 s through
  ``data.xfrc_applied``) while holding; ``fell`` if the trunk drops below 0.15 m or tilts past
  60°; ``recovered_s``: from the push until the tcp error stays under 10 mm.

Hostile segments (``--suite all`` or ``hostile``; after the classic ones, each starting with
1 s back to the start pose that is not scored), chunks of 16 points at 20 ms sent at 10 Hz,
the way a policy sends them:

- ``lateral_reversal``: the target jumps ±4 cm laterally 5 times a second;
- ``vertical_reversal``: the same vertically, ±3 cm;
- ``seams``: a 0.5 Hz ±10 cm lateral sine whose chunks alternate between the present and a
  0.2 s stale copy (a naive-async seam that jumps ~6 cm at each chunk);
- ``figure8_1hz``: a figure-8 at 1 Hz, ±8 cm lateral, ±4 cm vertical (scored after its
  0.5 s amplitude ramp).

Each segment also reports (``segments`` in the JSON; a segment that starts with a jump, the
step, from ``JUMP_LEAD`` before its start: its chunks' spline moves ahead of the jump) its max
foot slip [mm] (ground truth:
horizontal motion of each foot from where it stood at the segment's start), contact-loss
ticks (a foot's contact force under 1 N, once the feet have borne load), torque saturation
ticks (a leg or arm joint at its limit), whether the robot fell, and the controller's counters
over the segment.

Errors are measured in world against the target mapped through the pose sensor's true
odom -> world transform (the Go2's odom drifts; the UR5e's odom is the world).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from wbc.bench import TickRecorder
from wbc.controller import ControllerConfig, WholeBodyController, resolve_qp_backend
from wbc.messages import ChunkError, EEChunk
from wbc.robots import robot_spec
from wbc.se3 import inv_T, mat_to_quat_batch, rotation_angle

CHUNK_DT = 0.1  # [s] chunk period (10 Hz)
CHUNK_HORIZON = 1.0  # [s] each chunk's span
CHUNK_STEP = 0.02  # [s] point spacing

SEGMENTS = ("hold", "step", "figure8", "approach")
HOSTILE = ("lateral_reversal", "vertical_reversal", "seams", "figure8_1hz")
HOSTILE_LEAD = 1.0  # [s] back to the start pose and still, not scored
HOSTILE_POINTS = 16  # points per chunk in the hostile segments (a policy's chunk)
JUMP_SEGMENTS = ("step",)  # segments whose reference starts with a jump
# [s] a jump's record starts this early: the chunk spline between the last point before the
# jump and the first after it moves within that 20 ms, and rings ahead of it over a few more
# points (decaying by 2 - sqrt(3) a point: 0.1 m -> 0.14 mm five points, 0.1 s, before).
JUMP_LEAD = 0.1
COUNTERS = (
    "qp_failures",
    "holds",
    "refused_chunks",
    "errors",
    "clamped",
    "shaped",
    "torque_clipped",
    "ee_yield_ticks",
    "slip_warnings",
    "slip_reactions",
    "contact_loss_ticks",
    "relatches",
    "deferred_chunks",
)
"""Controller counters reported per segment."""


def _smooth(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


@dataclass
class Segment:
    """One part of the suite: its name, duration [s] and scoring window start [s]."""

    name: str
    duration: float
    score_from: float = 0.0


@dataclass
class ReferenceGenerator:
    """The EE reference of the suite in odom, a pure function of time.

    Args:
        T_home: (4, 4) start pose of the tcp in odom.
        step_axis: unit direction of the step and of the approach.
        scale: duration scale (< 1 for smoke runs).
        push: append a push segment (hold) after the classic segments.
        classic: the classic segments (hold, step, figure8, approach).
        hostile: append the hostile segments.
    """

    T_home: np.ndarray
    step_axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    approach_axis: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    scale: float = 1.0
    push: bool = True
    step: float = 0.10
    fig_amp: float = 0.15
    fig_hz: float = 0.5
    approach_len: float = 0.4
    approach_speed: float = 0.5
    approach_back: float = 0.25
    classic: bool = True
    hostile: bool = False
    rev_amp: float = 0.04
    rev_amp_z: float = 0.03
    rev_hz: float = 2.5
    seam_amp: float = 0.10
    seam_hz: float = 0.5
    seam_lag: float = 0.2
    fig1_amp: float = 0.08
    hostile_s: float = 4.0
    hostile_segments: tuple[str, ...] = HOSTILE

    def __post_init__(self) -> None:
        s = self.scale
        self.segments = []
        if self.classic:
            self.segments += [
                Segment("hold", 5.0 * s),
                Segment("step", 2.0 * s),
                Segment("figure8", 4.0 * s, min(0.5, 1.0 * s)),
                Segment("approach", 1.0 + self.approach_len / self.approach_speed + 0.1 + 0.5, 1.0),
            ]
        if self.push:
            self.segments.append(Segment("push", max(3.0 * s, 1.5)))
        if self.hostile:
            d = max(self.hostile_s * s, 1.0)
            unknown = set(self.hostile_segments) - set(HOSTILE)
            if unknown:
                raise ValueError(f"unknown hostile segments {sorted(unknown)}; one of {HOSTILE}")
            for name in self.hostile_segments:
                lead = HOSTILE_LEAD + (0.5 if name == "figure8_1hz" else 0.0)
                self.segments.append(Segment(name, HOSTILE_LEAD + d + 0.3, lead))
        if not self.segments:
            raise ValueError("ReferenceGenerator: no segments (classic, push, hostile all off)")
        t = 0.0
        self.starts = {}
        for seg in self.segments:
            self.starts[seg.name] = t
            t += seg.duration
        self.duration = t

    def record_segment_at(self, t: float) -> Segment:
        """The segment whose record (counters, slip, saturation) the tick at ``t`` goes to:
        :meth:`segment_at`, except that a segment that starts with a jump (the step) takes the
        ticks from JUMP_LEAD before it: its chunks reach back over the jump, and the spline
        through their points moves (and rings) ahead of it, which the shaping rightly holds
        back; that limit is the step's, not the hold's."""
        seg = self.segment_at(t)
        nxt = self.segment_at(t + JUMP_LEAD)
        return nxt if nxt.name in JUMP_SEGMENTS and nxt.name != seg.name else seg

    def segment_at(self, t: float) -> Segment:
        for seg in self.segments:
            if t < self.starts[seg.name] + seg.duration:
                return seg
        return self.segments[-1]

    def offset(self, t: float) -> np.ndarray:
        """(3,) position offset from home at time ``t`` [m]."""
        seg = self.segment_at(t)
        if seg.name in HOSTILE:
            return self._hostile_offset(seg, t)
        if seg.name == "push":
            # Hold where the classic segments ended (home without them).
            p = self.starts["push"]
            return self._classic_offset(p - 1e-9) if self.classic else np.zeros(3)
        return self._classic_offset(t)

    def _axes(self) -> tuple[np.ndarray, np.ndarray]:
        ax = np.asarray(self.step_axis, float)
        lat = np.cross(ax, np.asarray(self.approach_axis, float))
        return ax, lat / (np.linalg.norm(lat) + 1e-12)

    def _hostile_offset(self, seg: Segment, t: float) -> np.ndarray:
        t0 = self.starts[seg.name]
        u = t - t0
        if u < HOSTILE_LEAD:
            prev = self.offset(t0 - 1e-9) if t0 > 0.0 else np.zeros(3)
            return (1.0 - _smooth(u / (0.6 * HOSTILE_LEAD))) * prev
        u -= HOSTILE_LEAD
        ax, lat = self._axes()
        end = seg.duration - HOSTILE_LEAD - 0.3
        if u >= end:
            return np.zeros(3)
        if seg.name in ("lateral_reversal", "vertical_reversal"):
            amp = self.rev_amp if seg.name == "lateral_reversal" else self.rev_amp_z
            d = lat if seg.name == "lateral_reversal" else ax
            sign = 1.0 if int(math.floor(2.0 * self.rev_hz * u)) % 2 == 0 else -1.0
            return sign * amp * d
        if seg.name == "seams":
            w = 2.0 * math.pi * self.seam_hz
            env = _smooth(u / 0.5) * _smooth((end - u) / 0.5)
            return env * self.seam_amp * math.sin(w * u) * lat
        # figure8_1hz: y = A sin(wt), z = A/2 sin(2wt), amplitude ramps of 0.5 s.
        w = 2.0 * math.pi
        env = _smooth(u / 0.5) * _smooth((end - u) / 0.5)
        return env * self.fig1_amp * (math.sin(w * u) * lat + 0.5 * math.sin(2.0 * w * u) * ax)

    def _classic_offset(self, t: float) -> np.ndarray:
        st = self.starts
        ax, ap = np.asarray(self.step_axis, float), np.asarray(self.approach_axis, float)
        if t < st["step"]:
            return np.zeros(3)
        if t < st["figure8"]:
            return self.step * ax
        if t < st["approach"]:
            u = t - st["figure8"]
            env = _smooth(u / 0.5)
            w = 2.0 * math.pi * self.fig_hz
            lat = np.cross(ax, ap)  # lateral axis
            lat = lat / (np.linalg.norm(lat) + 1e-12)
            # Back to the step point through a smooth envelope: y = A sin(wt), z = A/2 sin(2wt)
            end = st["approach"]
            env *= _smooth((end - t) / 0.5)
            return self.step * ax + env * self.fig_amp * (
                math.sin(w * u) * lat + 0.5 * math.sin(2.0 * w * u) * ax
            )
        # Approach: retreat to the start point in 1 s (not scored), then a straight line of
        # approach_len at approach_speed (smootherstep speed ramps of 0.1 s), then still.
        u = t - st["approach"]
        base = self.step * ax
        back = -self.approach_back * ap
        if u < 1.0:
            return base + _smooth(u) * back
        u -= 1.0
        ramp = 0.1
        v = self.approach_speed
        L = self.approach_len
        T_move = L / v + ramp
        if u < ramp:
            s = v * _ramp_pos(u, ramp)
        elif u < T_move - ramp:
            s = v * (_ramp_pos(ramp, ramp) + (u - ramp))
        elif u < T_move:
            s = L - v * _ramp_pos(T_move - u, ramp)
        else:
            s = L
        return base + back + s * ap

    def pose(self, t: float) -> np.ndarray:
        T = np.array(self.T_home, dtype=float)
        T[:3, 3] = T[:3, 3] + self.offset(t)
        return T

    def chunk(self, seq: int, now: float, width: float = 0.06) -> EEChunk:
        seg = self.segment_at(now)
        lag = 0.0
        if seg.name in HOSTILE:
            ts = now + np.arange(HOSTILE_POINTS) * CHUNK_STEP
            if seg.name == "seams" and seq % 2 == 1:
                lag = self.seam_lag  # a stale chunk: the world as it was seam_lag ago
        else:
            ts = now + np.arange(0.0, CHUNK_HORIZON + 1e-9, CHUNK_STEP)
        T = np.stack([self.pose(float(t) - lag) for t in ts])
        q = mat_to_quat_batch(T[:, :3, :3])
        return EEChunk.from_pos_quat(seq, ts, T[:, :3, 3], q, np.full(len(ts), width))


def _ramp_pos(u: float, ramp: float) -> float:
    """Distance covered (per unit speed) after u in a speed ramp 0 -> 1 of length ramp whose
    speed profile is smootherstep."""
    x = min(max(u / ramp, 0.0), 1.0)
    # ∫ (10x³ - 15x⁴ + 6x⁵) dx = 2.5x⁴ - 3x⁵ + x⁶
    return ramp * (2.5 * x**4 - 3.0 * x**5 + x**6)


@dataclass
class TickLog:
    t: list = field(default_factory=list)
    seg: list = field(default_factory=list)
    pos_err: list = field(default_factory=list)
    rot_err: list = field(default_factory=list)
    tick: list = field(default_factory=list)
    terms: list = field(default_factory=list)
    tau_frac: list = field(default_factory=list)
    base_z: list = field(default_factory=list)
    base_tilt: list = field(default_factory=list)
    trunk_dev: list = field(default_factory=list)
    feet_drift: list = field(default_factory=list)
    stance_slip: list = field(default_factory=list)  # the controller's estimate [m]
    stance_speed: list = field(default_factory=list)  # fastest foot, its estimate [m/s]


def run_bench(
    robot: str = "go2_saber",
    config: ControllerConfig | None = None,
    *,
    scale: float = 1.0,
    push: bool | None = None,
    pose_sensor: bool = True,
    seed: int = 0,
    impulse_Ns: float = 10.0,
    suite: str = "classic",
    hostile_segments: tuple[str, ...] = HOSTILE,
    qp_compare: bool = False,
    record: Path | str | None = None,
) -> dict:
    """Run the suite; returns the JSON-ready result (plus a ``log`` entry: per-tick arrays).

    Args:
        record: write a tick recording of the controller's inputs here
            (:class:`wbc.bench.TickRecorder`; ``python -m wbc.bench`` replays it without a
            simulator).
        qp_compare: also solve each tick's QP with PlaCo's backend (OSQP's when the controller
            runs PlaCo), at the same state, targets and weights, and report the torque
            difference under ``qp_compare`` (slows the ticks: time the backends in runs
            without it).
        suite: ``"classic"`` (hold, step, figure8, approach, push), ``"hostile"`` (the hostile
            segments alone), or ``"all"`` (both, the hostile ones after the push).
        hostile_segments: which hostile segments, in this order.
    """
    if suite not in ("classic", "hostile", "all"):
        raise ValueError(f"suite must be 'classic', 'hostile' or 'all', got {suite!r}")
    from legs_f2f.sim.backend import Simulation
    from legs_f2f.sim.composer import compose
    from legs_f2f.sim.pose_sensor import PoseSensor, PoseSensorConfig

    cfg = config or ControllerConfig()
    scene = compose(robot)
    sim = Simulation(scene)
    spec = robot_spec(robot)
    sim.reset(spec.nominal_q)
    floating = spec.floating
    push = floating and suite != "hostile" if push is None else push
    gen = dict(
        classic=suite != "hostile",
        hostile=suite != "classic",
        hostile_segments=tuple(hostile_segments),
    )
    truth0 = sim.truth()
    if floating:
        sensor = PoseSensor(PoseSensorConfig(enabled=pose_sensor), np.random.default_rng(seed))
        T_world_odom = sensor.T_world_odom
        T0 = inv_T(T_world_odom(0.0)) @ truth0.T_world_base
    else:
        sensor = None
        T_world_odom = lambda t: np.eye(4)  # noqa: E731 - odom is the world on a fixed base
        T0 = truth0.T_world_base
    ctrl = WholeBodyController(spec, cfg, T_odom_base0=T0)
    recorder = TickRecorder(robot, cfg, T0) if record is not None else None
    T_home = inv_T(T_world_odom(0.0)) @ truth0.T_world_tcp
    if floating:
        ref = ReferenceGenerator(T_home, scale=scale, push=push, **gen)
    else:
        ref = ReferenceGenerator(
            T_home,
            step_axis=np.array([0.0, 0.0, 1.0]),
            approach_axis=np.array([1.0, 0.0, 0.0]),
            scale=scale,
            push=push,
            **gen,
        )
    base_id = sim.model.body(scene.root_body).id
    t_push = ref.starts["push"] + 0.5 if push else math.inf
    push_T = 0.1
    push_F = impulse_Ns / push_T

    def hook(s) -> None:
        tt = s.data.time
        s.data.xfrc_applied[base_id, :] = 0.0
        if t_push <= tt < t_push + push_T:
            s.data.xfrc_applied[base_id, 1] = push_F

    sim.add_pre_step_hook(hook)
    foot_sites = [sim.model.site(f).id for f in spec.feet]
    feet0 = np.array([sim.data.site_xpos[i].copy() for i in foot_sites]) if floating else None
    lim = spec.effort_limits
    body = np.ones(len(lim), dtype=bool)  # legs and arm: the joints the QP commands
    body[spec.index(spec.gripper_joints)] = False
    segs: dict[str, dict] = {}
    cur = None
    loaded = False
    log = TickLog()
    n_ticks = int(round(ref.duration / sim.config.control_dt))
    seq = 0
    next_chunk = 0.0
    fell = False
    shadow = None
    cmp_log: list[tuple[float, float, bool]] = []
    for _ in range(n_ticks):
        t = sim.time
        if t >= next_chunk - 1e-9:
            chunk = ref.chunk(seq, t)
            if recorder is not None:
                recorder.chunk(chunk, t)
            try:
                ctrl.add_chunk(chunk, t)
            except ChunkError:  # counted in the stats; the old trajectory goes on
                pass
            seq += 1
            next_chunk += CHUNK_DT
        truth = sim.truth()
        poses = sensor.poll(t, truth.T_world_base) if sensor is not None else ()
        c0 = time.perf_counter()
        ls = sim.robot.read()
        c1 = time.perf_counter()
        cmd = ctrl.step(ls, poses)
        sim.robot.write(cmd)
        c2 = time.perf_counter()
        if recorder is not None:
            recorder.tick(ls, poses, cmd)
        if qp_compare and ctrl.qp is not None and ctrl.last_qp is not None:
            if shadow is None:
                shadow = _shadow_qp(ctrl)
            cmp_log.append(_compare_qp(ctrl, shadow))
        # Score against the target of this tick, mapped to world.
        T_target = T_world_odom(t) @ ref.pose(t)
        e_p = float(np.linalg.norm(truth.T_world_tcp[:3, 3] - T_target[:3, 3]))
        e_r = float(np.degrees(rotation_angle(truth.T_world_tcp[:3, :3], T_target[:3, :3])))
        log.t.append(t)
        log.seg.append(ref.segment_at(t).name)
        log.pos_err.append(e_p)
        log.rot_err.append(e_r)
        log.tick.append(c2 - c0)
        log.terms.append(dict(ctrl.timing, state_copy=c1 - c0))
        tau = cmd.torque(ls.q, ls.dq)
        log.tau_frac.append(float(np.max(np.abs(tau) / lim)))
        name = ref.record_segment_at(t).name
        if cur is None or cur["name"] != name:
            if cur is not None:
                cur["counters_end"] = dict(vars(ctrl.stats))
            cur = segs[name] = {
                "name": name,
                "counters_start": dict(vars(ctrl.stats)),
                "feet0": np.array([sim.data.site_xpos[i].copy() for i in foot_sites]),
                "slip": 0.0,
                "contact_loss": 0,
                "saturated": 0,
                "fell": False,
            }
        rep = ctrl.last_slip
        log.stance_slip.append(float(rep.slip.max()) if rep is not None else 0.0)
        log.stance_speed.append(float(rep.speed.max()) if rep is not None else 0.0)
        if float(np.max(np.abs(tau[body]) / lim[body])) >= 0.999:
            cur["saturated"] += 1
        Tb = truth.T_world_base
        log.base_z.append(float(Tb[2, 3]))
        log.base_tilt.append(float(np.degrees(math.acos(min(1.0, max(-1.0, Tb[2, 2]))))))
        log.trunk_dev.append(float(np.linalg.norm(Tb[:3, 3] - truth0.T_world_base[:3, 3])))
        if floating:
            feet = np.array([sim.data.site_xpos[i] for i in foot_sites])
            log.feet_drift.append(float(np.max(np.linalg.norm((feet - feet0)[:, :2], axis=1))))
            slip = float(np.max(np.linalg.norm((feet - cur["feet0"])[:, :2], axis=1)))
            cur["slip"] = max(cur["slip"], slip)
            if ls.foot_force.size:
                low = float(np.min(ls.foot_force)) < 1.0
                loaded = loaded or not low  # the first readings, before the feet bear load
                cur["contact_loss"] += int(low and loaded)
            if Tb[2, 3] < 0.15 or log.base_tilt[-1] > 60.0:
                fell = True
                cur["fell"] = True
        sim.step()
        if fell:
            break
    sim.close()
    if recorder is not None:
        recorder.save(record, source=f"legs_f2f.wbc_bench suite={suite} scale={scale} seed={seed}")
    if cur is not None:
        cur["counters_end"] = dict(vars(ctrl.stats))
    out = _summarize(robot, ctrl, ref, log, fell, push, t_push, impulse_Ns, sim.config)
    out["segments"] = {
        k: {
            "max_foot_slip_mm": round(1e3 * v["slip"], 3),
            "contact_loss_ticks": v["contact_loss"],
            "torque_saturation_ticks": v["saturated"],
            "fell": v["fell"],
            "counters": {c: v["counters_end"][c] - v["counters_start"][c] for c in COUNTERS},
        }
        for k, v in segs.items()
    }
    if qp_compare:
        out["qp_compare"] = _compare_summary(ctrl, cmp_log)
    return out


def _against(backend: str) -> str:
    """The backend a run of ``backend`` is compared with: PlaCo's (OSQP for PlaCo itself)."""
    return "osqp" if backend == "placo" else "placo"


def _shadow_qp(ctrl: WholeBodyController):
    """The compared backend's QP on the controller's model (its stance copied each tick)."""
    from wbc.qp_osqp import OsqpDynamicsQP
    from wbc.qp_tasks import DynamicsQP

    cls = OsqpDynamicsQP if _against(ctrl.qp_backend) == "osqp" else DynamicsQP
    return cls(ctrl.model, ctrl.config.qp, ctrl.config.control_dt, ctrl._lim_m)


def _compare_qp(ctrl: WholeBodyController, shadow) -> tuple[float, float, bool]:
    """Solve this tick's QP with ``shadow`` as the controller's QP posed it.

    Returns:
        (max |tau_a - tau_b| [N·m], the same as a fraction of the joint's effort limit [-],
        whether both solved).
    """
    qp = ctrl.qp
    ctrl.model.sync()  # the core's controller writes PlaCo's model only when it is read
    if qp.floating:
        shadow.feet_targets = qp.feet_targets.copy()
        shadow.R_trunk, shadow.trunk_ref = qp.R_trunk, qp.trunk_ref
        shadow.support, shadow.ground_z = qp.support, qp.ground_z
        shadow._apply_stance()
        if shadow.com_on != qp.com_on:
            shadow._com_task(qp.com_on)
            shadow.com_on = qp.com_on
            shadow._com_w = 0.0
        w = qp.last_weights
        shadow._apply_weights(*w)
        shadow._com_w, shadow._wp, shadow._wr, shadow._ee_f = w[0], w[2], w[3], w[4]
    shadow.set_ee_target(*qp.last_ee_target)
    res = shadow._solve_backend()
    a = ctrl.last_qp
    if not (res.success and a.success):
        return (math.nan, math.nan, False)
    d = np.abs(res.tau - a.tau)
    return (float(d.max()), float((d / ctrl._lim_m).max()), True)


def _compare_summary(ctrl: WholeBodyController, log: list) -> dict:
    d = np.array([r[0] for r in log if r[2]])
    f = np.array([r[1] for r in log if r[2]])
    other = _against(ctrl.qp_backend)
    if not d.size:
        return {"backend": ctrl.qp_backend, "against": other, "ticks": 0}
    return {
        "backend": ctrl.qp_backend,
        "against": other,
        "ticks": int(d.size),
        "both_failed_or_one_failed": int(sum(1 for r in log if not r[2])),
        "tau_diff_Nm_p50": round(float(np.percentile(d, 50)), 5),
        "tau_diff_Nm_p99": round(float(np.percentile(d, 99)), 5),
        "tau_diff_Nm_max": round(float(d.max()), 5),
        "tau_diff_frac_max": round(float(f.max()), 6),
    }


def _summarize(robot, ctrl, ref, log, fell, push, t_push, impulse_Ns, simcfg) -> dict:
    t = np.array(log.t)
    seg = np.array(log.seg)
    pe = np.array(log.pos_err)
    re = np.array(log.rot_err)
    tick = np.array(log.tick) * 1e6
    warm = tick[50:] if tick.size > 100 else tick
    tracking, tracking_max = {}, {}
    for s in SEGMENTS + HOSTILE:
        m = seg == s
        if s in ref.starts:
            m &= t >= ref.starts[s] + ref.segment_at(ref.starts[s]).score_from
        if np.any(m):
            tracking[s] = {
                "pos_err_mm_mean": round(float(np.mean(pe[m]) * 1e3), 3),
                "rot_err_deg_mean": round(float(np.mean(re[m])), 3),
            }
            tracking_max[s] = {
                "pos_err_mm_max": round(float(np.max(pe[m]) * 1e3), 3),
                "rot_err_deg_max": round(float(np.max(re[m])), 3),
            }
    terms = {}
    if log.terms:
        keys = set().union(*[d.keys() for d in log.terms[50:]] or [set()])
        for k in sorted(keys):
            v = np.array([d.get(k, 0.0) for d in log.terms[50:]]) * 1e6
            terms[k] = {
                "p50": round(float(np.percentile(v, 50)), 1),
                "p99": round(float(np.percentile(v, 99)), 1),
            }
    # The format, exactly; everything else goes under "details".
    out = {
        "robot": robot,
        "control_hz": int(round(1.0 / simcfg.control_dt)),
        "tick_us": {
            "p50": round(float(np.percentile(warm, 50)), 1),
            "p99": round(float(np.percentile(warm, 99)), 1),
        },
        "tracking": tracking,
    }
    if push:
        recovered = None
        if not fell:
            after = (t >= t_push) & (seg == "push")
            bad = np.nonzero(after & (pe > 0.010))[0]
            recovered = round(float(t[bad[-1]] - t_push), 3) if bad.size else 0.0
            if bad.size and bad[-1] == np.flatnonzero(after)[-1]:
                recovered = None
        out["push"] = {"impulse_Ns": impulse_Ns, "fell": bool(fell), "recovered_s": recovered}
    out["qp_failures"] = ctrl.stats.qp_failures
    details = {
        "mode": ctrl.config.mode,
        "tick_terms_us": terms,
        "tracking_max": tracking_max,
        "stats": {k: v for k, v in vars(ctrl.stats).items() if k != "last_error"},
        "qp_relaxed": ctrl.qp.relaxed if ctrl.qp is not None else 0,
        "max_torque_fraction": round(float(np.max(log.tau_frac)), 4) if log.tau_frac else 0.0,
    }
    if log.feet_drift:
        details["feet_drift_mm_max"] = round(float(np.max(log.feet_drift)) * 1e3, 3)
    out["details"] = details
    out["log"] = {k: np.asarray(v) for k, v in vars(log).items() if k != "terms"}
    return out


def compare_backends(robot: str, base: ControllerConfig, res: dict, details: dict, **kw) -> dict:
    """The QP backends side by side: ``res`` is ``base``'s run; every other backend (the
    compiled core where it is built) runs the same suite (same seed) for its tick time and
    tracking, and a run of each non-PlaCo backend solves every tick with PlaCo too, at the
    same state and targets, for the torque difference. Returns the JSON entry
    ``qp_backends``."""
    backends = ["placo", "osqp"]
    try:
        from wbc.qp_core import core_library

        core_library()
        backends.append("core")
    except ImportError as e:  # CoreUnavailable: said in the JSON, the others compared
        core_missing = str(e)
    else:
        core_missing = None
    runs = {base.qp_backend: (res, details)}
    for b in backends:
        if b not in runs:
            r = run_bench(robot, replace(base, qp_backend=b), **kw)
            r.pop("log")
            runs[b] = (r, r["details"])
    out = {
        k: {
            "tick_us": r["tick_us"],
            "qp_term_us": d["tick_terms_us"].get("qp"),
            "tracking": r["tracking"],
            "qp_failures": r["qp_failures"],
            "qp_relaxed": d["qp_relaxed"],
        }
        for k, (r, d) in runs.items()
    }
    t_p = out["placo"]["tick_us"]
    out["tick_ratio_over_placo"] = {
        b: {
            q: round(out[b]["tick_us"][q] / t_p[q], 3) if t_p[q] > 0 else None
            for q in ("p50", "p99")
        }
        for b in runs
        if b != "placo"
    }
    out["torque_agreement"] = {}
    for b in runs:
        if b == "placo":
            continue
        cmp = run_bench(robot, replace(base, qp_backend=b), qp_compare=True, **kw)
        out["torque_agreement"][b] = cmp["qp_compare"]
        out["torque_agreement"][b]["tracking_with_shadow"] = cmp["tracking"]
    if core_missing:
        out["core"] = {"unavailable": core_missing}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robot", default="go2_saber", choices=("go2_saber", "ur5e"))
    p.add_argument("--json", default=None, help="write the result here")
    p.add_argument("--mode", default="dynamic", choices=("dynamic", "kinematic"))
    p.add_argument("--scale", type=float, default=1.0, help="segment duration scale")
    p.add_argument("--no-pose-sensor", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--details", default=None, help="write the per-term timings etc. here")
    p.add_argument(
        "--suite",
        default="all",
        choices=("classic", "hostile", "all"),
        help="classic segments, hostile segments (Go2), or both",
    )
    p.add_argument(
        "--qp-backend",
        default=None,
        choices=("core", "osqp", "placo"),
        help="the dynamic mode's QP backend (default: the controller's)",
    )
    p.add_argument(
        "--qp-compare",
        action="store_true",
        help="dynamic mode: run the suite once per QP backend (tick p50 / p99 of each, their "
        "ratio, tracking), then once more solving each tick with both (torque agreement)",
    )
    p.add_argument(
        "--record",
        type=Path,
        default=None,
        help="write a tick recording of the controller's inputs here (replayed by "
        "`python -m wbc.bench --recording FILE`, no simulator needed)",
    )
    a = p.parse_args(argv)
    base = ControllerConfig(mode=a.mode)
    # "auto" (the default) resolved here: the JSON names the backend that ran.
    base = replace(base, qp_backend=resolve_qp_backend(a.qp_backend or base.qp_backend))
    kw = dict(scale=a.scale, pose_sensor=not a.no_pose_sensor, seed=a.seed, suite=a.suite)
    # The simulator is imported here only (run_bench), never at module import.
    res = run_bench(a.robot, base, record=a.record, **kw)
    res.pop("log")
    details = res.pop("details")
    if a.qp_compare and a.mode == "dynamic":
        res["qp_backends"] = compare_backends(a.robot, base, res, details, **kw)
    text = json.dumps(res, indent=2)
    print(text)
    print(json.dumps({"details": details}, indent=2))
    if a.json:
        with open(a.json, "w") as f:
            f.write(text + "\n")
    if a.details:
        with open(a.details, "w") as f:
            f.write(json.dumps(details, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
