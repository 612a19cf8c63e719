"""The estimation-floor benchmark's filter against cases with a known answer."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np


def _bench():
    p = Path(__file__).parents[2] / "benchmarks" / "pose_sensor_floor.py"
    spec = importlib.util.spec_from_file_location("pose_sensor_floor", p)
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    return m


def test_the_floor_filter_matches_the_known_cases() -> None:
    kf = _bench().kalman_floor
    rng = np.random.default_rng(0)
    # noise-free samples: what remains is the walk since the newest delivered capture,
    # latency L plus up to one sample period: var = σ² (L + period / 2) on average
    e = kf(0.004, 0.0, 60.0, 0.12, 400.0, rng)
    want = 0.004 * np.sqrt(0.12 + 0.5 / 60.0)
    assert abs(e.std() / want - 1.0) < 0.1
    # no walk: the filter averages the noise away
    e = kf(0.0, 0.003, 60.0, 0.12, 60.0, rng)
    assert np.abs(e).mean() < 2e-4
    # the steady state of a walk in noise: P⁻ solves P² − qP − qr = 0 (per sample); the
    # held estimate adds the walk over the latency and the hold
    q, r = 0.004**2 / 60.0, 0.003**2
    p_prior = (q + np.sqrt(q * q + 4 * q * r)) / 2
    p_post = p_prior * r / (p_prior + r)
    want = np.sqrt(p_post + 0.004**2 * (0.12 + 0.5 / 60.0))
    e = kf(0.004, 0.003, 60.0, 0.12, 400.0, rng)
    assert abs(e.std() / want - 1.0) < 0.1
