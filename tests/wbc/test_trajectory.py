"""wbc.trajectory: interpolation, merging, holds, refusal, speed limit and cost."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from wbc import se3
from wbc.messages import ChunkError, EEChunk
from wbc.trajectory import (
    MAX_LAYERS,
    EESample,
    TrajectoryBuffer,
    TrajectoryConfig,
    TrajectoryEmptyError,
)

# A config without a speed limit in the way, for the tests of the raw trajectory.
FAST = TrajectoryConfig(max_lin_speed=1e3, max_ang_speed=1e3)


def _make_chunk(
    seq: int,
    ts: np.ndarray,
    offset: np.ndarray | None = None,
    rot_offset: np.ndarray | None = None,
    speed: float = 1.0,
) -> EEChunk:
    """A smooth curve sampled at ``ts``: pos (N, 3) [m], rotation from a rotation vector."""
    ts = np.asarray(ts, dtype=float)
    off = np.zeros(3) if offset is None else offset
    pos = np.stack([0.3 * np.sin(speed * ts), 0.2 * np.cos(1.3 * speed * ts), 0.05 * ts], -1) + off
    r0 = np.eye(3) if rot_offset is None else se3.so3_exp(rot_offset)
    tf = np.tile(np.eye(4), (len(ts), 1, 1))
    for i, t in enumerate(ts):
        w = np.array([0.4 * np.sin(speed * t), 0.3 * speed * t, -0.2 * np.cos(speed * t)])
        tf[i, :3, :3] = r0 @ se3.so3_exp(w)
        tf[i, :3, 3] = pos[i]
    width = 0.04 + 0.03 * np.sin(ts) ** 2
    return EEChunk(seq=seq, timestamps=ts, T_odom_tcp=tf, gripper_width=width)


def _fd_check(buf: TrajectoryBuffer, t: float, h: float = 1e-5, tol: float = 1e-5) -> None:
    """Velocity, acceleration and angular velocity of ``evaluate`` vs central differences."""
    s, sm, sp = buf.evaluate(t), buf.evaluate(t - h), buf.evaluate(t + h)
    np.testing.assert_allclose(s.v, (sp.T[:3, 3] - sm.T[:3, 3]) / (2 * h), atol=tol)
    np.testing.assert_allclose(s.a, (sp.v - sm.v) / (2 * h), atol=50 * tol)
    w_fd = se3.so3_log(sp.T[:3, :3] @ sm.T[:3, :3].T) / (2 * h)  # odom frame
    np.testing.assert_allclose(s.w, w_fd, atol=tol)


def _same(a: EESample, b: EESample) -> bool:
    return all(
        np.array_equal(getattr(a, f), getattr(b, f)) for f in ("T", "v", "w", "a", "gripper_width")
    )


# ------------------------------------------------------------------------ config, state


def test_config_validation() -> None:
    TrajectoryConfig()
    TrajectoryConfig(blend_s=0.0)
    for bad in (
        {"blend_s": -0.1},
        {"blend_s": float("nan")},
        {"max_lin_speed": 0.0},
        {"max_ang_speed": -1.0},
        {"max_horizon_s": float("inf")},
        {"min_dt_s": 0.0},
        {"max_chunk_len": 0},
        {"max_chunk_len": 257},
        {"max_chunk_len": 2.0},
        {"max_lin_speed": True},
        {"require_increasing_seq": 1},
    ):
        with pytest.raises(ValueError, match="TrajectoryConfig"):
            TrajectoryConfig(**bad)
    with pytest.raises(dataclasses.FrozenInstanceError):
        TrajectoryConfig().blend_s = 1.0  # type: ignore[misc]


def test_empty_clear_hold_and_properties() -> None:
    buf = TrajectoryBuffer(TrajectoryConfig())
    assert buf.empty and buf.depth == 0 and buf.last_chunk_time is None and buf.end_time is None
    with pytest.raises(TrajectoryEmptyError):
        buf.sample(0.0)
    with pytest.raises(TrajectoryEmptyError):
        buf.evaluate(0.0)
    buf.add(_make_chunk(4, np.arange(5) * 0.1), now=0.05)
    assert not buf.empty and buf.last_chunk_time == 0.05 and buf.last_seq == 4
    assert buf.end_time == pytest.approx(0.4)
    t_hold = se3.make_T(se3.rot_x(0.5), np.array([0.1, 0.2, 0.3]))
    buf.hold(t_hold, 0.02)
    assert buf.depth == 1 and buf.last_chunk_time == 0.05  # kept for the watchdog
    for t in (-100.0, 0.0, 3.0):
        s = buf.sample(t)
        np.testing.assert_allclose(s.T, t_hold, atol=1e-15)
        assert s.gripper_width == 0.02 and not s.v.any() and not s.w.any() and not s.a.any()
    with pytest.raises(ChunkError):
        buf.hold(2.0 * np.eye(4), 0.0)
    with pytest.raises(ChunkError):
        buf.hold(np.eye(4), -1.0)
    buf.clear()
    assert buf.empty and buf.last_seq is None and buf.last_chunk_time is None
    with pytest.raises(TypeError):
        TrajectoryBuffer({"blend_s": 0.1})  # type: ignore[arg-type]


# ------------------------------------------------------------------------ one chunk


def test_passes_through_points_and_holds_ends() -> None:
    ts = 2.0 + np.cumsum(np.r_[0.0, np.linspace(0.05, 0.15, 11)])  # non-uniform spacing
    c = _make_chunk(0, ts)
    buf = TrajectoryBuffer(FAST)
    buf.add(c, now=0.0)
    for i, t in enumerate(ts):
        s = buf.evaluate(t)
        np.testing.assert_allclose(s.T, c.T_odom_tcp[i], atol=1e-12)
        assert s.gripper_width == pytest.approx(c.gripper_width[i], abs=1e-15)
    for t in (ts[0] - 5.0, ts[0] - 1e-9):  # before the first point: hold it
        s = buf.evaluate(t)
        np.testing.assert_allclose(s.T, c.T_odom_tcp[0], atol=1e-12)
        assert not s.v.any() and not s.w.any() and not s.a.any()
    for t in (ts[-1], ts[-1] + 1e-9, ts[-1] + 100.0):  # past the last point: hold it
        s = buf.evaluate(t)
        np.testing.assert_allclose(s.T, c.T_odom_tcp[-1], atol=1e-12)
        assert not s.v.any() and not s.w.any() and not s.a.any()
        assert s.gripper_width == c.gripper_width[-1]


def test_derivatives_match_finite_differences() -> None:
    ts = np.cumsum(np.r_[0.0, np.linspace(0.05, 0.15, 15)])
    buf = TrajectoryBuffer(FAST)
    buf.add(_make_chunk(0, ts), now=0.0)
    rng = np.random.default_rng(0)
    for t in rng.uniform(ts[0], ts[-1], size=40):
        if np.min(np.abs(ts - t)) > 1e-4:  # angular velocity is constant per interval only
            _fd_check(buf, t)


def test_spline_is_c2_at_knots_and_rotation_c0() -> None:
    ts = np.arange(10) * 0.1
    buf = TrajectoryBuffer(FAST)
    buf.add(_make_chunk(0, ts), now=0.0)
    e = 1e-9
    for tk in ts[1:-1]:
        a, b = buf.evaluate(tk - e), buf.evaluate(tk + e)
        np.testing.assert_allclose(a.T, b.T, atol=1e-8)
        np.testing.assert_allclose(a.v, b.v, atol=1e-7)
        np.testing.assert_allclose(a.a, b.a, atol=1e-6)


def test_single_point_and_two_point_chunks() -> None:
    buf = TrajectoryBuffer(FAST)
    one = _make_chunk(0, np.array([1.0]))
    buf.add(one, now=0.0)
    s = buf.evaluate(5.0)
    np.testing.assert_allclose(s.T, one.T_odom_tcp[0], atol=1e-12)
    buf.clear()
    two = EEChunk(
        seq=0,
        timestamps=[0.0, 2.0],
        T_odom_tcp=np.stack([np.eye(4), se3.make_T(se3.rot_z(1.0), np.array([2.0, 0.0, 0.0]))]),
        gripper_width=[0.0, 0.08],
    )
    buf.add(two, now=0.0)
    s = buf.evaluate(0.5)  # linear in position, slerp in rotation, linear in width
    np.testing.assert_allclose(s.T[:3, 3], [0.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.T[:3, :3], se3.rot_z(0.25), atol=1e-12)
    np.testing.assert_allclose(s.v, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.w, [0.0, 0.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(s.a, 0.0, atol=1e-12)
    assert s.gripper_width == pytest.approx(0.02)


def test_quaternion_sign_flips_do_not_spin() -> None:
    ts = np.arange(4) * 0.1
    q = np.tile(se3.quat_exp(np.array([0.0, 0.0, 0.3])), (4, 1))
    q[1] *= -1.0
    q[3] *= -1.0
    buf = TrajectoryBuffer(FAST)
    buf.add(EEChunk.from_pos_quat(0, ts, np.zeros((4, 3)), q, np.zeros(4)), now=0.0)
    for t in np.linspace(0.0, 0.3, 31):
        s = buf.evaluate(t)
        np.testing.assert_allclose(s.T[:3, :3], se3.rot_z(0.3), atol=1e-12)
        np.testing.assert_allclose(s.w, 0.0, atol=1e-12)


# ------------------------------------------------------------------------ merging


def _two_chunk_buffer(config: TrajectoryConfig = FAST) -> tuple[TrajectoryBuffer, float]:
    """Old chunk over [0, 2]; a disagreeing new chunk arrives at now = 0.63 (past points)."""
    buf = TrajectoryBuffer(config)
    buf.add(_make_chunk(0, np.arange(21) * 0.1), now=0.0)
    new = _make_chunk(
        1,
        0.4 + np.arange(16) * 0.1,
        offset=np.array([0.05, -0.03, 0.02]),
        rot_offset=np.array([0.2, -0.1, 0.3]),
        speed=1.7,
    )
    now = 0.63
    buf.add(new, now=now)
    return buf, now


def test_seam_is_continuous_when_chunks_disagree() -> None:
    buf, t_cut = _two_chunk_buffer()
    assert buf.depth == 2
    blend = FAST.blend_s
    e = 1e-7
    for seam in (t_cut, t_cut + blend):
        a, b = buf.evaluate(seam - e), buf.evaluate(seam + e)
        np.testing.assert_allclose(a.T, b.T, atol=1e-6)
        np.testing.assert_allclose(a.v, b.v, atol=1e-5)
        np.testing.assert_allclose(a.w, b.w, atol=1e-5)
        np.testing.assert_allclose(a.a, b.a, atol=1e-3)
        assert abs(a.gripper_width - b.gripper_width) < 1e-6
    # Over the whole window the position moves no faster than its velocity says.
    ts = np.linspace(t_cut - 0.05, t_cut + blend + 0.05, 2001)
    p = np.array([buf.evaluate(t).T[:3, 3] for t in ts])
    vmax = max(np.linalg.norm(buf.evaluate(t).v) for t in ts)
    assert np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)) <= 1.01 * vmax * (ts[1] - ts[0])


def test_blend_derivatives_match_finite_differences() -> None:
    buf, t_cut = _two_chunk_buffer()
    for x in (0.05, 0.2, 0.37, 0.5, 0.71, 0.95):
        t = t_cut + x * FAST.blend_s
        _fd_check(buf, t, h=1e-6, tol=1e-6)


def test_old_before_cut_new_after_blend() -> None:
    buf, now = _two_chunk_buffer()
    old = TrajectoryBuffer(FAST)
    old.add(_make_chunk(0, np.arange(21) * 0.1), now=0.0)
    new = TrajectoryBuffer(FAST)
    new_chunk = _make_chunk(
        1,
        0.4 + np.arange(16) * 0.1,
        offset=np.array([0.05, -0.03, 0.02]),
        rot_offset=np.array([0.2, -0.1, 0.3]),
        speed=1.7,
    )
    new.add(new_chunk, now=0.0)
    for t in (0.0, 0.3, now):
        assert _same(buf.evaluate(t), old.evaluate(t))
    for t in (now + FAST.blend_s, 1.0, 1.7, 5.0):
        assert _same(buf.evaluate(t), new.evaluate(t))
    # The past points were not executed, but the curve after the cut is the chunk's own.
    s = buf.evaluate(1.0)
    np.testing.assert_allclose(s.T, new_chunk.T_odom_tcp[6], atol=1e-12)


def test_future_chunk_is_cut_at_its_first_point() -> None:
    buf = TrajectoryBuffer(FAST)
    old_chunk = _make_chunk(0, np.arange(21) * 0.1)
    buf.add(old_chunk, now=0.0)
    ref = TrajectoryBuffer(FAST)
    ref.add(old_chunk, now=0.0)
    new = _make_chunk(1, 0.8 + np.arange(5) * 0.1, offset=np.array([0.1, 0.0, 0.0]))
    buf.add(new, now=0.5)
    for t in (0.5, 0.6, 0.8):
        assert _same(buf.evaluate(t), ref.evaluate(t))
    assert not _same(buf.evaluate(0.85), ref.evaluate(0.85))
    np.testing.assert_allclose(buf.evaluate(1.0).T, new.T_odom_tcp[2], atol=1e-12)
    # A newer chunk that starts earlier supersedes the one that has not started yet.
    newer = _make_chunk(2, 0.7 + np.arange(3) * 0.1, offset=np.array([0.0, 0.2, 0.0]))
    buf.add(newer, now=0.55)
    assert buf.depth == 2
    np.testing.assert_allclose(buf.evaluate(3.0).T, newer.T_odom_tcp[-1], atol=1e-12)


def test_chunk_wholly_in_the_past_means_go_to_its_last_point() -> None:
    buf = TrajectoryBuffer(FAST)
    buf.add(_make_chunk(0, np.arange(21) * 0.1), now=0.0)
    before = buf.evaluate(1.0)
    late = _make_chunk(1, 0.2 + np.arange(5) * 0.1, offset=np.array([0.0, 0.0, 0.1]))
    buf.add(late, now=1.0)  # all of it lies before now
    assert _same(buf.evaluate(1.0), before)  # continuous at now
    for t in (1.0 + FAST.blend_s, 2.0, 9.0):
        s = buf.evaluate(t)
        np.testing.assert_allclose(s.T, late.T_odom_tcp[-1], atol=1e-12)
        assert not s.v.any() and not s.a.any()


def test_nested_blends_are_continuous_and_depth_is_bounded() -> None:
    buf = TrajectoryBuffer(FAST)
    buf.add(_make_chunk(0, np.arange(30) * 0.1), now=0.0)
    rng = np.random.default_rng(1)
    for k, now in enumerate((0.50, 0.53, 0.56)):  # each arrives inside the previous blend
        off = rng.normal(scale=0.05, size=3)
        buf.add(_make_chunk(k + 1, np.arange(30) * 0.1, offset=off), now=now)
    assert buf.depth == 4
    ts = np.linspace(0.45, 0.75, 3001)
    p = np.array([buf.evaluate(t).T[:3, 3] for t in ts])
    step = np.max(np.linalg.norm(np.diff(p, axis=0), axis=1))
    assert step < 5.0 * (ts[1] - ts[0])  # < 5 m/s: no jump anywhere
    for t in (0.505, 0.535, 0.57, 0.61, 0.64):
        _fd_check(buf, t, h=1e-6, tol=1e-6)
    # Chunks every millisecond: depth stays bounded, and collapses once blends are over.
    for k in range(50):
        buf.add(_make_chunk(10 + k, np.arange(30) * 0.1), now=0.8 + 1e-3 * k)
        assert buf.depth <= MAX_LAYERS
    buf.add(_make_chunk(100, np.arange(30) * 0.1), now=1.5)
    assert buf.depth == 2


def test_zero_blend_switches_at_the_cut() -> None:
    cfg = dataclasses.replace(FAST, blend_s=0.0)
    buf = TrajectoryBuffer(cfg)
    buf.add(_make_chunk(0, np.arange(21) * 0.1), now=0.0)
    new = _make_chunk(1, 1.0 + np.arange(5) * 0.1, offset=np.array([0.1, 0.0, 0.0]))
    buf.add(new, now=0.5)
    np.testing.assert_allclose(buf.evaluate(1.0).T, new.T_odom_tcp[0], atol=1e-12)
    assert np.linalg.norm(buf.evaluate(1.0 - 1e-9).T[:3, 3] - new.T_odom_tcp[0, :3, 3]) > 0.05


# ------------------------------------------------------------------------ refusal


def test_refused_chunks_leave_the_trajectory_untouched() -> None:
    cfg = dataclasses.replace(FAST, max_chunk_len=10, max_horizon_s=2.0, min_dt_s=1e-3)
    buf = TrajectoryBuffer(cfg)
    buf.add(_make_chunk(5, np.arange(10) * 0.1), now=0.0)
    probe = (0.0, 0.33, 0.6, 0.95, 3.0)
    before = [buf.evaluate(t) for t in probe]
    state = (buf.depth, buf.last_seq, buf.last_chunk_time, buf.end_time)
    bad = [
        (_make_chunk(6, np.arange(11) * 0.1), 0.1, "max_chunk_len"),
        (_make_chunk(6, np.arange(10) * 0.25), 0.1, "max_horizon_s"),
        (_make_chunk(6, np.r_[0.0, 5e-4, 0.1]), 0.1, "min_dt_s"),
        (_make_chunk(6, 1e9 + np.arange(3) * 0.1), 0.1, "wrong clock"),
        (_make_chunk(6, np.arange(3) * 0.1), 1e6, "wrong clock"),
        (_make_chunk(5, np.arange(3) * 0.1), 0.1, "not newer"),
        (_make_chunk(4, np.arange(3) * 0.1), 0.1, "not newer"),
        (_make_chunk(6, np.arange(3) * 0.1), float("nan"), "now is not finite"),
        ("not a chunk", 0.1, "expected an EEChunk"),
    ]
    for chunk, now, match in bad:
        with pytest.raises(ChunkError, match=match):
            buf.add(chunk, now=now)  # type: ignore[arg-type]
        assert (buf.depth, buf.last_seq, buf.last_chunk_time, buf.end_time) == state
        for t, b in zip(probe, before, strict=True):
            assert _same(buf.evaluate(t), b)
    # Malformed chunks never get as far as the buffer: EEChunk refuses to exist.
    with pytest.raises(ChunkError):
        EEChunk(seq=7, timestamps=[0.0, 0.0], T_odom_tcp=np.tile(np.eye(4), (2, 1, 1)),
                gripper_width=[0.0, 0.0])  # fmt: skip
    buf.add(_make_chunk(6, np.arange(3) * 0.1), now=0.1)  # still accepts a good one
    relaxed = TrajectoryBuffer(dataclasses.replace(cfg, require_increasing_seq=False))
    relaxed.add(_make_chunk(0, np.arange(3) * 0.1), now=0.0)
    relaxed.add(_make_chunk(0, np.arange(3) * 0.1), now=0.0)


# ------------------------------------------------------------------------ speed limit


def test_rate_limit_bounds_position_and_angle_steps_and_catches_up() -> None:
    cfg = TrajectoryConfig(max_lin_speed=1.5, max_ang_speed=6.0, blend_s=0.1)
    buf = TrajectoryBuffer(cfg)
    buf.hold(np.eye(4), 0.0)
    target = se3.make_T(se3.rot_y(2.5), np.array([0.6, -0.5, 0.4]))  # 0.92 m, 2.5 rad away
    dt = 1e-3
    buf.sample(0.0)
    buf.add(
        EEChunk(seq=0, timestamps=[0.01], T_odom_tcp=target[None], gripper_width=[0.0]),
        now=0.0,
    )
    prev = buf.sample(0.0)
    flags = []
    for k in range(1, 1200):
        s = buf.sample(k * dt)
        dp = np.linalg.norm(s.T[:3, 3] - prev.T[:3, 3])
        da = se3.rotation_angle(prev.T[:3, :3], s.T[:3, :3])
        assert dp <= cfg.max_lin_speed * dt * (1 + 1e-9) + 1e-12
        assert da <= cfg.max_ang_speed * dt * (1 + 1e-6) + 1e-12
        assert np.linalg.norm(s.v) <= cfg.max_lin_speed * (1 + 1e-12)
        assert np.linalg.norm(s.w) <= cfg.max_ang_speed * (1 + 1e-12)
        np.testing.assert_allclose(s.T[:3, :3].T @ s.T[:3, :3], np.eye(3), atol=1e-12)
        flags.append(s.rate_limited)
        prev = s
    assert not flags[-1]
    first = flags.index(True)  # the old hold is followed until the cut at 0.01 s
    last = len(flags) - 1 - flags[::-1].index(True)
    assert 0.01 <= (first + 1) * dt < 0.02 and all(flags[first : last + 1])
    t_pos = np.linalg.norm(target[:3, 3]) / cfg.max_lin_speed  # ~0.61 s at the limit
    assert t_pos < (last + 1) * dt < t_pos + 0.1
    np.testing.assert_allclose(prev.T, target, atol=1e-9)  # caught up with the raw target
    assert _same(prev, buf.evaluate(prev.t))


def test_rate_limit_velocity_points_at_target_and_time_going_back() -> None:
    buf = TrajectoryBuffer(TrajectoryConfig(max_lin_speed=1.0))
    buf.hold(np.eye(4), 0.0)
    buf.sample(0.0)
    far = se3.make_T(p=np.array([0.0, 3.0, 0.0]))
    buf.add(EEChunk(seq=1, timestamps=[0.0], T_odom_tcp=far[None], gripper_width=[0.0]), now=0.0)
    s = buf.sample(0.1)
    assert s.rate_limited
    np.testing.assert_allclose(s.T[:3, 3], [0.0, 0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.v, [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.a, 0.0)
    back = buf.sample(0.05)  # time went backwards: nothing moves
    np.testing.assert_allclose(back.T, s.T, atol=1e-15)
    # hold resets the limiter: the held pose is where the robot is.
    buf.hold(far, 0.0)
    np.testing.assert_allclose(buf.sample(0.2).T, far)


def test_fast_spline_velocity_is_clamped_while_reachable() -> None:
    buf = TrajectoryBuffer(TrajectoryConfig(max_lin_speed=0.5))
    tf = np.stack([np.eye(4), se3.make_T(p=np.array([1.0, 0.0, 0.0]))])
    buf.add(EEChunk(seq=0, timestamps=[0.0, 1.0], T_odom_tcp=tf, gripper_width=[0, 0]), now=0.0)
    s = buf.sample(0.0)  # first sample: raw pose, velocity scaled to the limit
    np.testing.assert_allclose(s.v, [0.5, 0.0, 0.0])
    s = buf.sample(0.5)  # 1 m/s asked, 0.5 m/s allowed
    assert s.rate_limited
    np.testing.assert_allclose(s.T[:3, 3], [0.25, 0.0, 0.0], atol=1e-12)


# ------------------------------------------------------------------------ cost


def _median_us(fn, ts: np.ndarray) -> float:
    out = []
    for t in ts:
        t0 = time.perf_counter()
        fn(t)
        out.append(time.perf_counter() - t0)
    return 1e6 * float(np.median(out))


def test_sample_is_cheap() -> None:
    buf = TrajectoryBuffer(TrajectoryConfig())
    buf.add(_make_chunk(0, np.arange(256) * 0.01), now=0.0)
    plain = _median_us(buf.sample, np.linspace(0.0, 2.5, 2000))
    buf, t_cut = _two_chunk_buffer(TrajectoryConfig())
    blend = _median_us(buf.sample, np.linspace(t_cut, t_cut + 0.1, 2000))
    print(f"sample(): median {plain:.1f} µs plain, {blend:.1f} µs in a blend")
    assert plain < 200.0 and blend < 200.0


def test_add_is_cheap_enough() -> None:
    buf = TrajectoryBuffer(TrajectoryConfig())
    chunks = [_make_chunk(k, k * 0.1 + np.arange(256) * 0.01) for k in range(5)]
    t0 = time.perf_counter()
    for k, c in enumerate(chunks):
        buf.add(c, now=k * 0.1)
    per_add = (time.perf_counter() - t0) / len(chunks)
    assert per_add < 0.05  # [s]; a 256-point chunk, called at ~10 Hz


def test_wbc_math_and_messages_import_no_heavy_dependencies() -> None:
    import subprocess
    import sys

    code = (
        "import sys, wbc.se3, wbc.messages, wbc.trajectory\n"
        "bad = [m for m in ('torch', 'mujoco', 'policy', 'legs_f2f') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
