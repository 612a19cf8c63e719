"""The compiled trajectory sample and slip monitor (wbc.tick_core, wbc/core/wbc_tick.cpp) give
what the Python ones give, sample for sample, on hostile sequences."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest

from wbc import se3
from wbc.messages import EEChunk
from wbc.slip import SlipConfig, SlipMonitor
from wbc.trajectory import SHAPING, TrajectoryBuffer, TrajectoryConfig, TrajectoryTimeError

FEET = ("FL", "FR", "RL", "RR")
P0 = np.array([[0.19, 0.14, 0.0], [0.19, -0.14, 0.0], [-0.19, 0.14, 0.0], [-0.19, -0.14, 0.0]])


@pytest.fixture(scope="module", autouse=True)
def core_built():
    import wbc.core

    return wbc.core.ensure()


def _chunk(rng, seq: int, t0: float, n: int, far: float) -> EEChunk:
    """A random chunk: jittered spacing, a wandering position (a jump of up to ``far`` from
    the origin area), rotations far apart, widths in range."""
    dts = rng.uniform(0.005, 0.08, n - 1) if n > 1 else np.zeros(0)
    ts = t0 + np.concatenate([[0.0], np.cumsum(dts)])
    p = rng.uniform(-far, far, 3) + np.cumsum(rng.normal(0.0, 0.03, (n, 3)), axis=0)
    T = np.tile(np.eye(4), (n, 1, 1))
    w0 = rng.normal(0.0, 1.5, 3)
    for i in range(n):
        T[i, :3, :3] = se3.so3_exp(w0 + rng.normal(0.0, 0.6, 3))
        T[i, :3, 3] = p[i]
    g = rng.uniform(0.0, 0.08, n)
    return EEChunk(seq=seq, timestamps=ts, T_odom_tcp=T, gripper_width=g)


def _pair(config: TrajectoryConfig):
    from wbc.tick_core import CompiledSampler

    py, c = TrajectoryBuffer(config), TrajectoryBuffer(config)
    c.attach_sampler(CompiledSampler(config))
    return py, c


CONFIGS = {
    "go2_shaping": TrajectoryConfig().for_robot("go2_saber"),
    "ur5e_shaping": TrajectoryConfig().for_robot("ur5e"),
    "speed_limit_only": TrajectoryConfig(max_lin_speed=0.4, max_ang_speed=1.0),
    "no_blend": TrajectoryConfig(blend_s=0.0, **SHAPING["go2_saber"]),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_the_compiled_sample_is_pythons(name):
    """Chunks arriving faster and slower than the blend (nested blends, the layer cap), late
    chunks, holds, clears, time going back: every sample's pose, velocities, acceleration,
    width and flag as the Python buffer's."""
    cfg = CONFIGS[name]
    py, c = _pair(cfg)
    rng = np.random.default_rng(hash(name) % 2**32)
    t, seq, worst = 0.0, 0, 0.0
    limited = 0
    for k in range(4000):
        t += 0.002 if rng.random() > 0.01 else -0.01  # now and then a step back in time
        r = rng.random()
        if k == 0 or r < 0.04:
            seq += 1
            ch = _chunk(rng, seq, t + rng.uniform(-0.2, 0.1), int(rng.integers(1, 24)),
                        far=0.3 if rng.random() > 0.1 else 2.0)  # fmt: skip
            for b in (py, c):
                b.add(ch, t)
        elif r < 0.042:
            T = se3.make_T(se3.so3_exp(rng.normal(0, 1, 3)), rng.uniform(-0.5, 0.5, 3))
            for b in (py, c):
                b.hold(T, 0.03)
        elif r < 0.043:
            for b in (py, c):
                b.clear()
        if py.empty:
            with pytest.raises(LookupError):
                c.sample(t)
            continue
        a, b = py.sample(t), c.sample(t)
        assert a.rate_limited == b.rate_limited
        limited += a.rate_limited
        for f in ("T", "v", "w", "a"):
            worst = max(worst, float(np.abs(getattr(a, f) - getattr(b, f)).max()))
        worst = max(worst, abs(a.gripper_width - b.gripper_width))
    assert worst < 1e-12, worst
    assert limited > 20  # the limits were exercised, not only the raw trajectory


def test_compiled_sample_refuses_what_python_refuses():
    py, c = _pair(CONFIGS["go2_shaping"])
    with pytest.raises(LookupError, match="empty"):
        c.sample(0.0)
    with pytest.raises(TrajectoryTimeError):
        c.sample(math.nan)
    c.hold(np.eye(4), 0.02)
    s = c.sample(1.0)
    np.testing.assert_array_equal(s.T, np.eye(4))


def test_the_reach_clamp_moves_the_target_not_the_limiter():
    from wbc.tick_core import CompiledSampler

    cfg = TrajectoryConfig(max_lin_speed=100.0, max_ang_speed=100.0)
    sp = CompiledSampler(cfg)
    buf = TrajectoryBuffer(cfg)
    buf.attach_sampler(sp)
    sp.set_reach(np.zeros(3), 0.5, 0.1)
    T = np.eye(4)
    T[:3, 3] = (1.0, 0.0, 0.0)
    buf.hold(T, 0.0)
    assert sp.sample(0.0) == 0
    assert sp.clamped
    np.testing.assert_allclose(sp.T[:3, 3], (0.5, 0.0, 0.1))  # sphere, then the floor
    np.testing.assert_allclose(sp.p_raw, (1.0, 0.0, 0.0))
    np.testing.assert_allclose(buf.sample(0.001).T[:3, 3], (1.0, 0.0, 0.0))  # the buffer's API


def _feet_sequence(rng, n: int):
    """Feet that jitter, slide one at a time, jump (a pose correction), and lose contact."""
    base = P0.copy()
    for k in range(n):
        phase = (k // 300) % 5
        if phase == 1 and k % 300 < (60 if k < 1500 else 150):
            base[(k // 1500) % 4, 0] += 2e-4  # one foot slides 12 mm, then 30 mm
        if phase == 3 and k % 300 == 0:
            base = base + np.array([0.01, -0.004, 0.0])  # a common-mode correction
        force = np.full(4, 40.0)
        if phase == 4 and k % 300 < 50:
            force[2] = (0.0, math.nan, 2.0)[k % 3]  # a foot off the ground 0.1 s
        yield k * 0.002, base + rng.normal(0.0, 4e-5, (4, 3)), force


@pytest.mark.parametrize("contacts", ["force", "kinematic", "none"])
def test_the_compiled_slip_monitor_is_pythons(contacts, caplog):
    from wbc.tick_core import CompiledSlipMonitor

    cfg = SlipConfig()
    py, c = SlipMonitor(cfg, FEET), CompiledSlipMonitor(cfg, FEET)
    for m in (py, c):
        m.latch(P0)
    rng = np.random.default_rng(3)
    n_warn = n_react = n_relatch = 0
    caplog.set_level(logging.WARNING, logger="wbc.slip")
    for t, p, force in _feet_sequence(rng, 3000):
        ff = force if contacts == "force" else None
        kin = (np.isfinite(force) & (force > 5.0)) if contacts == "kinematic" else None
        a, b = py.update(t, p, ff, kin), c.update(t, p, ff, kin)
        np.testing.assert_allclose(b.slip, a.slip, rtol=0, atol=1e-15)
        np.testing.assert_allclose(b.speed, a.speed, rtol=0, atol=1e-12)
        for f in ("contact", "relatch"):
            np.testing.assert_array_equal(getattr(b, f), getattr(a, f))
        assert (a.warn, a.react) == (b.warn, b.react)
        assert abs(a.yield_excess - b.yield_excess) < 1e-9
        n_warn += a.warn
        n_react += a.react
        if a.relatch.any():
            n_relatch += 1
            for m in (py, c):
                m.latch(p, a.relatch)
        if a.react and rng.random() < 0.5:
            for m in (py, c):
                m.latch(p)  # the controller's restart
    np.testing.assert_allclose(c.latched, py.latched, rtol=0, atol=0)
    assert c.max_slip == pytest.approx(py.max_slip, abs=1e-15)
    assert n_warn > 0 and n_relatch > 0
    if contacts != "none":
        assert n_react > 0
    # Both log the same warnings (each line twice: once per monitor).
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) % 2 == 0 and len(lines) >= 2 * n_warn


def test_the_compiled_slip_monitor_refuses_too_many_feet():
    from wbc.tick_core import CompiledSlipMonitor

    with pytest.raises(ValueError, match="at most 8 feet"):
        CompiledSlipMonitor(SlipConfig(), tuple(f"f{i}" for i in range(9)))


def test_the_controller_uses_them_with_the_core():
    from wbc.controller import ControllerConfig, WholeBodyController
    from wbc.tick_core import CompiledSlipMonitor

    ctrl = WholeBodyController("go2_saber", ControllerConfig(qp_backend="core"))
    assert isinstance(ctrl.slip, CompiledSlipMonitor)
    assert ctrl.trajectory.sampler is not None
    assert ctrl.model.deferred
    placo = WholeBodyController("go2_saber", ControllerConfig(qp_backend="placo"))
    assert isinstance(placo.slip, SlipMonitor) and placo.trajectory.sampler is None
    kin = WholeBodyController(
        "go2_saber", dataclasses.replace(ControllerConfig(qp_backend="core"), mode="kinematic")
    )
    assert kin.trajectory.sampler is None and not kin.model.deferred
