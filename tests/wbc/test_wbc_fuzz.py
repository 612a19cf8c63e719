"""Property-based tests of the controller's promises under hostile input (no simulator).

The promises, as the module docstrings of wbc.controller and wbc.trajectory state them:

- the trajectory buffer refuses bad input with its own error (ChunkError on ``add``,
  TrajectoryTimeError on ``sample``), never emits a non-finite pose, and never moves its
  output faster than its speed limit (nor, with shaping, accelerates beyond its limit);
- the gripper command never exceeds the finger's effort limit, whatever the reading;
- one LowState stamped far from the estimator's clock costs one tick, and a clock that jumps
  for good is re-anchored (the estimator recovers);
- ``WholeBodyController.step`` never raises, and every command is finite and within the
  torque limits at the state read.

Hypothesis draws random and adversarial chunks, times and sensor values; its database is off
and its runs derandomised, so a failure reproduces from the printed example.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from wbc import se3  # noqa: E402
from wbc.estimator import EstimatorConfig, EstimatorError, StateEstimator  # noqa: E402
from wbc.gripper import GripperConfig, GripperController  # noqa: E402
from wbc.messages import ChunkError, EEChunk  # noqa: E402
from wbc.protocol import LowState  # noqa: E402
from wbc.robots import robot_spec  # noqa: E402
from wbc.trajectory import (  # noqa: E402
    TrajectoryBuffer,
    TrajectoryConfig,
    TrajectoryEmptyError,
    TrajectoryTimeError,
)

FUZZ = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

# Adversarial floats: huge, tiny, signed zeros, the edges of float64, and ordinary values.
HUGE = st.sampled_from([1e305, -1e305, 1e300, 1e200, 1e12, 1e6, 1e4 + 1.0, 9.9e3, -1e-300])
COORD = st.one_of(st.floats(-2.0, 2.0), HUGE, st.floats(-1e6, 1e6))
TIME = st.one_of(
    st.floats(-20.0, 20.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e9 + 1.0, 0.0, -0.0]),
)


@st.composite
def chunks(draw, seq=None):
    """A chunk that EEChunk accepts (finite, rigid, widths >= 0), possibly absurd."""
    n = draw(st.integers(1, 12))
    t0 = draw(st.one_of(st.floats(-5.0, 5.0), st.sampled_from([1e12, -1e12, 1e9 + 5.0])))
    dts = draw(
        st.lists(
            st.one_of(st.floats(1e-6, 0.5), st.sampled_from([1e-4, 2e-4, 1e-3, 20.0])),
            min_size=n - 1,
            max_size=n - 1,
        )
    )
    ts = t0 + np.concatenate([[0.0], np.cumsum(dts)]) if n > 1 else np.array([t0])
    if n > 1 and np.any(np.diff(ts) <= 0.0):
        ts = t0 + np.arange(n) * 0.01
    pos = np.array([[draw(COORD) for _ in range(3)] for _ in range(n)])
    rv = np.array([[draw(st.floats(-4.0, 4.0)) for _ in range(3)] for _ in range(n)])
    T = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        T[i, :3, :3] = se3.so3_exp(rv[i])
        T[i, :3, 3] = pos[i]
    w = np.array(
        [
            draw(st.one_of(st.floats(0.0, 0.1), st.sampled_from([0.0, 5e-5, 2.0, 1e300])))
            for _ in range(n)
        ]
    )
    s = draw(st.integers(0, 50)) if seq is None else seq
    return EEChunk(seq=s, timestamps=ts, T_odom_tcp=T, gripper_width=w)


def _configs():
    return st.sampled_from(
        [
            TrajectoryConfig(),
            TrajectoryConfig(blend_s=0.0),
            TrajectoryConfig().for_robot("go2_saber"),
            TrajectoryConfig(max_lin_acc=3.0, max_lin_jerk=20.0, blend_s=0.05),
        ]
    )


def _check_sample(s, buf: TrajectoryBuffer) -> None:
    for a in (s.T, s.v, s.w, s.a):
        assert np.isfinite(a).all(), s
    assert math.isfinite(s.gripper_width)
    R = s.T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    cfg = buf.config
    assert np.linalg.norm(s.v) <= cfg.max_lin_speed * (1 + 1e-9)
    assert np.linalg.norm(s.w) <= cfg.max_ang_speed * (1 + 1e-9)
    if cfg.max_lin_acc is not None:
        k = cfg.vertical_acc_scale or 1.0  # vertical limit k times the horizontal one
        assert np.linalg.norm(s.a / [1.0, 1.0, k]) <= cfg.max_lin_acc * (1 + 1e-9)


@FUZZ
@given(
    cfg=_configs(),
    ops=st.lists(
        st.one_of(
            st.tuples(st.just("add"), chunks(), TIME),
            st.tuples(st.just("sample"), TIME),
            st.tuples(st.just("step"), st.floats(0.0, 0.3)),
            st.tuples(st.just("hold"), st.floats(-1.0, 1.0)),
        ),
        min_size=1,
        max_size=40,
    ),
)
def test_trajectory_buffer_keeps_its_promises(cfg, ops):
    """Any sequence of adds, samples (at any time) and holds: refusals are ChunkError /
    TrajectoryTimeError / TrajectoryEmptyError, and every sample is finite and within the
    speed (and shaping acceleration) limits, its position moving at most vmax · Δt."""
    buf = TrajectoryBuffer(cfg)
    t = 0.0
    last = None  # (t, position) of the last emitted sample
    t_seen = -math.inf
    for op in ops:
        if op[0] == "add":
            _, chunk, now = op
            try:
                buf.add(chunk, now)
            except ChunkError:
                pass
        elif op[0] == "hold":
            T = np.eye(4)
            T[:3, 3] = op[1]
            buf.hold(T, 0.05)
            last = None  # a hold resets the limiter (the held pose is where the robot is)
        else:
            ts = t + op[1] if op[0] == "step" else op[1]
            if op[0] == "step":
                t = ts
            try:
                s = buf.sample(ts)
            except TrajectoryTimeError:
                assert not math.isfinite(ts)
                continue
            except TrajectoryEmptyError:
                assert buf.empty
                continue
            _check_sample(s, buf)
            if last is not None:
                dt = max(ts - t_seen, 0.0)
                step = np.linalg.norm(s.T[:3, 3] - last)
                assert step <= cfg.max_lin_speed * dt * (1 + 1e-6) + 1e-9, (step, dt)
            t_seen = max(t_seen, ts)
            last = s.T[:3, 3].copy()


def test_sample_at_nan_and_inf_is_refused_and_changes_nothing():
    buf = TrajectoryBuffer(TrajectoryConfig(max_lin_speed=1.0))
    buf.hold(np.eye(4), 0.0)
    buf.sample(0.0)
    far = se3.make_T(p=np.array([0.0, 3.0, 0.0]))
    buf.add(EEChunk(seq=1, timestamps=[0.0], T_odom_tcp=far[None], gripper_width=[0.0]), now=0.0)
    for bad in (math.nan, math.inf, -math.inf, None, "1.0", True):
        with pytest.raises(TrajectoryTimeError):
            buf.sample(bad)
        with pytest.raises(TrajectoryTimeError):
            buf.evaluate(bad)
    s = buf.sample(0.01)  # still limited from t = 0: 1 cm, not a jump
    np.testing.assert_allclose(s.T[:3, 3], [0.0, 0.01, 0.0], atol=1e-12)
    assert s.rate_limited
    buf.sample(-100.0)  # a step back moves nothing and buys nothing
    s = buf.sample(0.02)
    np.testing.assert_allclose(s.T[:3, 3], [0.0, 0.02, 0.0], atol=1e-12)


def test_huge_translations_and_widths_are_refused_at_validation():
    buf = TrajectoryBuffer(TrajectoryConfig())
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, 0, 3] = [0.0, 1e305, -1e305]
    c = EEChunk(seq=0, timestamps=[0.0, 0.1, 0.2], T_odom_tcp=T, gripper_width=[0.0] * 3)
    with pytest.raises(ChunkError, match="max_abs_pos"):
        buf.add(c, now=0.0)
    T[:, 0, 3] = 0.0
    c = EEChunk(seq=0, timestamps=[0.0, 0.1, 0.2], T_odom_tcp=T, gripper_width=[0.0, 1e300, 0])
    with pytest.raises(ChunkError, match="max_gripper_width"):
        buf.add(c, now=0.0)
    assert buf.empty


@pytest.mark.parametrize("now", [None, "0.0", [0.0], math.nan, math.inf, 1e300, True])
def test_add_refuses_a_bad_now_with_its_own_error(now):
    buf = TrajectoryBuffer(TrajectoryConfig())
    c = EEChunk(seq=0, timestamps=[0.0], T_odom_tcp=np.eye(4)[None], gripper_width=[0.0])
    with pytest.raises(ChunkError):
        buf.add(c, now)
    with pytest.raises(ChunkError):
        buf.add("not a chunk", 0.0)
    assert buf.empty


@settings(FUZZ, max_examples=25)
@given(
    amp=st.floats(0.0, 0.5),
    hz=st.floats(0.1, 6.0),
    jump=st.floats(-0.2, 0.2),
)
def test_shaping_bounds_acceleration_and_jerk_and_passes_feasible_motion(amp, hz, jump):
    """Chunks of a sine with seams that jump: the shaped output keeps |a| <= a_max and
    |Δa| <= j_max Δt; a slow sine (within the limits) is followed to < 0.1 mm."""
    cfg = TrajectoryConfig(max_lin_acc=10.0, max_lin_jerk=200.0)
    buf = TrajectoryBuffer(cfg)
    dt = 0.002
    a_prev = None
    err = []
    for k in range(int(1.5 / dt)):
        t = k * dt
        if k % 50 == 0:
            ts = t + np.arange(16) * 0.02
            pos = np.zeros((16, 3))
            pos[:, 1] = amp * np.sin(2 * math.pi * hz * ts) + (jump if k % 100 == 0 else 0.0)
            buf.add(
                EEChunk.from_pos_quat(k, ts, pos, np.tile([1.0, 0, 0, 0], (16, 1)), np.zeros(16)),
                now=t,
            )
        s = buf.sample(t)
        _check_sample(s, buf)
        if a_prev is not None:
            assert np.linalg.norm(s.a - a_prev) <= cfg.max_lin_jerk * dt * (1 + 1e-9)
        a_prev = s.a
        err.append(np.linalg.norm(s.T[:3, 3] - buf.evaluate(t).T[:3, 3]))
    w = 2 * math.pi * hz
    feasible = amp * w < 1.2 and amp * w**2 < 5.0 and amp * w**3 < 100.0
    if feasible and jump == 0.0:
        assert max(err[300:]) < 1e-4


# ---------------------------------------------------------------------------- gripper


@FUZZ
@given(
    width=st.one_of(st.floats(-1.0, 1.0), st.sampled_from([math.nan, math.inf, -5e-5, 1e300])),
    q=st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)),
    dq=st.tuples(st.floats(-50.0, 50.0), st.sampled_from([0.0, 5.0, -19.6, 1e6])),
    kd=st.sampled_from([0.0, 8.0, 100.0]),
)
def test_finger_force_never_exceeds_its_effort_limit(width, q, dq, kd):
    lim = np.array([20.0, 12.0])
    g = GripperController(GripperConfig(kd=kd), np.array([[0.0, 0.04], [0.0, 0.04]]), lim)
    q, dq = np.array(q), np.array(dq)
    q_des, dq_des, kp, kdv, ff = g.command(width, q, dq)
    f = ff + kp * (q_des - q) + kdv * (dq_des - dq)
    assert np.isfinite(f).all()
    assert np.all(np.abs(f) <= lim * (1 + 1e-9) + 1e-9), f
    # The squeezing (stiffness) part stays within the force limit.
    assert np.all(np.abs(kp * (q_des - q)) <= g.force_limit + 1e-9 + np.abs(kdv * dq))


# -------------------------------------------------------------------------- estimator


@pytest.fixture(scope="module")
def go2():
    return robot_spec("go2_saber")


def _low_state(spec, t, q=None, dq=None) -> LowState:
    n = len(spec.joint_names)
    return LowState(
        t=t,
        joint_names=spec.joint_names,
        q=spec.nominal_q.copy() if q is None else q,
        dq=np.zeros(n) if dq is None else dq,
        tau=np.zeros(n),
        imu_quat=np.array([1.0, 0.0, 0.0, 0.0]),
        gyro=np.zeros(3),
        accel=np.array([0.0, 0.0, 9.81]),
    )


@FUZZ
@given(
    bad_t=st.one_of(st.floats(-1e6, 1e6), st.sampled_from([1000.0, -1000.0, 1e300, math.nan])),
    at=st.integers(1, 30),
)
def test_one_bad_stamp_costs_at_most_the_resync(go2, bad_t, at):
    """A stamp far off the clock costs one tick; one close ahead (accepted) makes the next
    readings look backwards until the clock is re-anchored: never a lock-out."""
    cfg = EstimatorConfig()
    est = StateEstimator(go2, cfg)
    est.reset(np.eye(4))
    fails = []
    for k in range(at + cfg.resync_ticks + 10):
        t = 0.002 * k
        try:
            e = est.update(_low_state(go2, bad_t if k == at else t))
        except EstimatorError:
            fails.append(k)
            continue
        assert np.isfinite(e.T_odom_base).all()
    assert len(fails) <= cfg.resync_ticks
    assert not fails or fails[-1] < at + cfg.resync_ticks  # the last ten ticks pass
    far = not (0.002 * (at - 1) <= bad_t <= 0.002 * (at - 1) + cfg.max_time_jump_s)
    if far:
        assert fails == [at] and est.n_resyncs == 0


def test_a_clock_that_jumps_for_good_is_reanchored(go2):
    cfg = EstimatorConfig(resync_ticks=10)
    est = StateEstimator(go2, cfg)
    est.reset(np.eye(4))
    for k in range(20):
        est.update(_low_state(go2, 1000.0 + 0.002 * k))  # the clock started at 1000 s
    fails = 0
    for k in range(40):  # ... and restarts at 0 s: refused 9 times, then re-anchored
        try:
            e = est.update(_low_state(go2, 0.002 * k))
        except EstimatorError:
            fails += 1
    assert fails == cfg.resync_ticks - 1 and est.n_resyncs == 1
    assert np.isfinite(e.T_odom_base).all() and abs(e.T_odom_base[2, 3]) < 1e-6


# ------------------------------------------------------------------------- controller


@pytest.fixture(scope="module")
def go2_ctrl():
    from wbc.controller import WholeBodyController

    spec = robot_spec("go2_saber")
    return spec, lambda: WholeBodyController(spec)


def _assert_command_ok(spec, cmd, ls) -> None:
    for name in ("q_des", "dq_des", "kp", "kd", "tau_ff"):
        assert np.isfinite(getattr(cmd, name)).all(), name
    if np.isfinite(ls.q).all() and np.isfinite(ls.dq).all():
        tau = cmd.torque(ls.q, ls.dq)
        assert np.all(np.abs(tau) <= spec.effort_limits * (1 + 1e-9) + 1e-9), (
            np.abs(tau) - spec.effort_limits
        ).max()


def test_a_gripper_reading_below_zero_does_not_raise(go2_ctrl):
    spec, make = go2_ctrl
    ctrl = make()
    gi = spec.index(spec.gripper_joints)
    for k in range(20):
        q = spec.nominal_q.copy()
        q[gi] = -5e-5
        ls = _low_state(spec, 0.002 * k, q=q)
        cmd = ctrl.step(ls)
        _assert_command_ok(spec, cmd, ls)
    assert ctrl.stats.errors == 0 and ctrl.stats.qp_failures == 0, ctrl.stats.last_error


def test_a_lowstate_from_the_future_does_not_lock_the_controller_out(go2_ctrl):
    spec, make = go2_ctrl
    ctrl = make()
    for k in range(60):
        t = 1000.0 if k == 10 else 0.002 * k
        cmd = ctrl.step(_low_state(spec, t))
        _assert_command_ok(spec, cmd, _low_state(spec, t))
    assert ctrl.stats.errors == 1  # the one bad tick, held
    assert ctrl.stats.qp_failures == 0


@settings(FUZZ, max_examples=40)
@given(data=st.data())
def test_step_never_raises_and_commands_stay_in_limits(go2_ctrl, data):
    """A hostile client and a glitchy robot at once: random chunks (some absurd), times that
    jump, joint readings with noise, spikes, NaN and the fingers below zero."""
    spec, make = go2_ctrl
    ctrl = make()
    n = len(spec.joint_names)
    gi = spec.index(spec.gripper_joints)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31)))
    t = 0.0
    for _ in range(data.draw(st.integers(5, 25))):
        if data.draw(st.booleans()):
            with contextlib.suppress(ChunkError):  # a refusal is a ChunkError, nothing else
                ctrl.add_chunk(data.draw(chunks()), data.draw(TIME))
        kind = data.draw(st.sampled_from(["ok", "ok", "ok", "noise", "spike", "nan", "time"]))
        q = spec.nominal_q + rng.normal(0.0, 0.01, n)
        dq = rng.normal(0.0, 0.1, n)
        tt = t
        if kind == "noise":
            q[gi] = data.draw(st.floats(-1e-3, 0.05))
            dq = rng.normal(0.0, 5.0, n)
        elif kind == "spike":
            dq[rng.integers(n)] = data.draw(st.sampled_from([50.0, -1e3, 1e6]))
        elif kind == "nan":
            q[rng.integers(n)] = math.nan
        elif kind == "time":
            tt = data.draw(TIME)
        ls = _low_state(spec, tt, q=q, dq=dq)
        cmd = ctrl.step(ls)  # never raises
        _assert_command_ok(spec, cmd, ls)
        t += 0.002
