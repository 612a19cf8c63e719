"""wbc.slip.SlipMonitor on synthetic feet (no simulator): thresholds, hysteresis,
re-latching, contact loss and hostile readings."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from wbc.slip import SlipConfig, SlipMonitor

FEET = ("FL", "FR", "RL", "RR")
P0 = np.array([[0.19, 0.14, 0.0], [0.19, -0.14, 0.0], [-0.19, 0.14, 0.0], [-0.19, -0.14, 0.0]])
DT = 0.002
LOAD = np.full(4, 40.0)  # [N]


def _monitor(**kw) -> SlipMonitor:
    m = SlipMonitor(SlipConfig(**kw), FEET)
    m.latch(P0)
    return m


def test_config_is_validated():
    with pytest.raises(ValueError, match="slip_react"):
        SlipConfig(slip_warn=0.02, slip_react=0.01)
    with pytest.raises(ValueError, match="contact_force_min"):
        SlipConfig(contact_force_min=math.nan)
    SlipConfig(yield_speed=math.inf)  # inf: never yield


def test_still_feet_and_common_mode_motion_are_no_slip():
    m = _monitor()
    rng = np.random.default_rng(0)
    for k in range(1000):
        # The whole stance moves in odom (pose-sensor corrections) plus 0.05 mm of jitter.
        shift = np.array([0.01 * math.sin(k * DT), 0.005 * k * DT, 0.0])
        r = m.update(k * DT, P0 + shift + rng.normal(0, 5e-5, (4, 3)), LOAD)
        assert not r.warn and not r.react and not r.relatch.any()
        assert r.yield_excess == 0.0
    assert m.max_slip < 1e-3


def test_a_sliding_foot_warns_once_reacts_once_then_is_relatched(caplog):
    m = _monitor()
    p = P0.copy()
    warns = reacts = relatched = 0
    yielded = False
    with caplog.at_level(logging.WARNING, logger="wbc.slip"):
        for k in range(600):
            t = k * DT
            if 50 <= k < 150:
                p[0, 1] += 0.03 / 100  # FL slides 30 mm in 0.2 s (0.15 m/s)
            r = m.update(t, p, LOAD)
            warns += r.warn
            reacts += r.react
            yielded |= r.yield_excess > 0.0
            if r.relatch.any():
                relatched += 1
                m.latch(p, r.relatch)
    assert warns == 1 and reacts == 1 and yielded
    assert relatched == 1
    np.testing.assert_allclose(m.latched[0], p[0, :2], atol=1e-12)  # the stance followed
    assert any("foot slip: FL" in rec.message for rec in caplog.records)


def test_contact_loss_yields_at_once_and_reacts_when_long():
    m = _monitor(contact_loss_react_s=0.05)
    f = LOAD.copy()
    m.update(0.0, P0, f)  # stance established
    f[3] = 0.0
    r = m.update(DT, P0, f)
    assert not r.contact[3] and r.yield_excess >= 1.0 and not r.react
    reacted = [m.update(DT * k, P0, f).react for k in range(2, 40)]
    assert sum(reacted) == 1


def test_no_contact_loss_before_the_stance_bears_load():
    m = _monitor()
    r = m.update(0.0, P0, np.zeros(4))  # the first reading after a reset: no load yet
    assert r.contact.all() and r.yield_excess == 0.0


@pytest.mark.parametrize("seed", range(5))
def test_hostile_readings_never_raise_and_report_finite_values(seed):
    rng = np.random.default_rng(seed)
    m = _monitor()
    t = 0.0
    for _ in range(300):
        t += float(rng.choice([DT, 0.0, -DT, 1.0]))
        p = P0 + rng.normal(0, float(rng.choice([1e-4, 0.05, 1e3])), (4, 3))
        forces = [LOAD, np.zeros(4), np.full(4, np.nan), np.full(4, -5.0), None, np.zeros(0)]
        f = forces[int(rng.integers(len(forces)))]
        r = m.update(t, p, f)
        assert np.isfinite(r.slip).all() and np.isfinite(r.speed).all()
        assert math.isfinite(r.yield_excess) and r.yield_excess >= 0.0
