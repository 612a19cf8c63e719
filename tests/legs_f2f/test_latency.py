"""legs_f2f.runtime.latency: H arithmetic, jitter draws, parsing, scaling; observation delay."""

from __future__ import annotations

import numpy as np
import pytest

from legs_f2f.runtime.latency import (
    PAPER_LATENCY,
    Delay,
    LatencyError,
    LatencyModel,
    horizon_steps,
    parse_latency,
)
from legs_f2f.runtime.obs_buffer import Observation, ObservationBuffer, ObservationError


def test_paper_horizon_is_four() -> None:
    assert PAPER_LATENCY.total == pytest.approx(0.375)
    assert PAPER_LATENCY.horizon(0.1) == 4


@pytest.mark.parametrize(
    ("total", "dt", "h"),
    [
        (0.0, 0.1, 0),
        (0.05, 0.1, 1),
        (0.1, 0.1, 1),
        (0.1000001, 0.1, 2),
        (0.4, 0.1, 4),
        (0.3, 0.1, 3),
        (0.6, 0.1, 6),
        (0.8, 0.1, 8),
        (0.375, 0.05, 8),
        (0.7, 0.1, 7),
    ],
)
def test_horizon_is_ceil_with_float_slack(total: float, dt: float, h: int) -> None:
    assert horizon_steps(total, dt) == h


def test_horizon_rejects_bad_input() -> None:
    with pytest.raises(LatencyError, match="dt"):
        horizon_steps(0.3, 0.0)
    with pytest.raises(LatencyError, match=">= 0"):
        horizon_steps(-0.1, 0.1)


def test_jitter_draws_stay_in_range_and_are_reproducible() -> None:
    d = Delay(mean=0.2, jitter=0.05)
    a = [d.sample(np.random.default_rng(3)) for _ in range(3)]
    assert a[0] == a[1] == a[2]
    x = np.array([d.sample(r) for r in [np.random.default_rng(0)] for _ in range(2000)])
    assert x.min() >= 0.15 and x.max() <= 0.25 and abs(x.mean() - 0.2) < 0.005
    n = Delay(mean=0.01, jitter=0.05, distribution="normal")
    y = np.array([n.sample(np.random.default_rng(i)) for i in range(500)])
    assert y.min() == 0.0  # clipped at zero, never negative
    assert Delay(mean=0.3).sample(np.random.default_rng(0)) == 0.3


def test_parse_latency() -> None:
    m = parse_latency("0.125,0.2,0.05")
    assert m.as_dict() == {"obs": 0.125, "inference": 0.2, "controller": 0.05}
    assert m.fixed and m.horizon(0.1) == 4
    j = parse_latency("0.125, 0.2+-0.05 ,0.05~0.01")
    assert j.inference == Delay(mean=0.2, jitter=0.05, distribution="uniform")
    assert j.controller.distribution == "normal" and not j.fixed
    assert str(j) == "0.125,0.2+-0.05,0.05~0.01"
    assert parse_latency(str(j)) == j
    for bad in ("0.1,0.2", "a,b,c", "0.1,-0.2,0.05", "0.1,0.2,0.05,0.1", "0.1,0.2+-,0.05", ""):
        with pytest.raises(LatencyError, match="latency|delay"):
            parse_latency(bad)


def test_config_validation() -> None:
    with pytest.raises(LatencyError, match="distribution"):
        Delay(mean=0.1, jitter=0.01, distribution="cauchy")
    with pytest.raises(LatencyError, match="number"):
        LatencyModel(obs="0.1", inference=0.2, controller=0.05)
    with pytest.raises(LatencyError, match=">= 0"):
        LatencyModel(obs=0.1, inference=float("nan"), controller=0.05)


def test_scaled_to_total_keeps_the_split() -> None:
    for total in (0.1, 0.2, 0.4, 0.6, 0.8):
        m = PAPER_LATENCY.scaled_to_total(total)
        assert m.total == pytest.approx(total)
        assert m.obs.mean / m.inference.mean == pytest.approx(0.125 / 0.2)
    assert PAPER_LATENCY.scaled_to_total(0.8).horizon(0.1) == 8


def _frame(t: float, dt_obs: float) -> Observation:
    T = np.eye(4)
    T[0, 3] = t  # the robot moves 1 m/s along x: the pose encodes its capture time
    return Observation(
        t_capture=t, t_arrival=t + dt_obs, T_odom_tcp=T, gripper_width=0.05, objects={"box": T}
    )


def test_observation_is_delta_o_old() -> None:
    buf = ObservationBuffer(capacity=100)
    for k in range(30):
        buf.push(_frame(0.1 * k, 0.125))
    for t in np.arange(0.13, 2.9, 0.01):
        w = buf.window(float(t), 1)
        # what is delivered at t shows the world at t_capture <= t - Δo, the newest such frame
        assert w.t <= t - 0.125 + 1e-12
        assert t - 0.125 - w.t < 0.1 + 1e-9
        assert w.T_odom_tcp[-1, 0, 3] == pytest.approx(w.t)
        assert w.age >= 0.125 - 1e-12
    with pytest.raises(ObservationError, match="no observation"):
        buf.window(0.1, 1)


def test_window_pads_and_orders() -> None:
    buf = ObservationBuffer()
    for k in range(3):
        buf.push(_frame(0.1 * k, 0.05))
    w = buf.window(0.26, 6)
    assert len(w) == 6 and w.n_valid == 3
    np.testing.assert_allclose(w.timestamps, [0, 0, 0, 0, 0.1, 0.2])
    assert w.objects["box"].shape == (6, 4, 4)


def test_jittered_frames_never_overtake() -> None:
    buf = ObservationBuffer()
    buf.push(_frame(0.0, 0.3))
    f = buf.push(_frame(0.1, 0.1))  # would arrive at 0.2, before the first (0.3)
    assert f.t_arrival == pytest.approx(0.3)
    with pytest.raises(ObservationError, match="no observation"):
        buf.window(0.25, 1)
    assert buf.window(0.3, 2).n_valid == 2
    with pytest.raises(ObservationError, match="not after"):
        buf.push(_frame(0.05, 0.1))


def test_runtime_all_is_true() -> None:
    import legs_f2f.runtime as rt

    for name in rt.__all__:
        assert hasattr(rt, name), name
