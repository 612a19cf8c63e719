"""legs_f2f.sim.pose_sensor: rate, latency, noise statistics, drift growth, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from legs_f2f.sim.pose_sensor import PoseSensor, PoseSensorConfig, PoseSensorError
from wbc.se3 import inv_T, make_T, mat_to_rpy, rot_z, so3_log

DT = 0.002  # [s] control tick


def _run(cfg: PoseSensorConfig, seed: int, seconds: float, T_wb=None):
    ps = PoseSensor(cfg, np.random.default_rng(seed))
    T_wb = np.eye(4) if T_wb is None else T_wb
    got = []  # (poll time, measurement)
    for k in range(int(round(seconds / DT)) + 1):
        t = k * DT
        got += [(t, m) for m in ps.poll(t, T_wb)]
    return ps, got


def test_rate_and_latency_exactly_as_configured():
    cfg = PoseSensorConfig(rate_hz=60.0, latency_s=0.12)
    _, got = _run(cfg, 0, 5.0)
    tc = np.array([m.t_capture for _, m in got])
    ta = np.array([m.t_arrival for _, m in got])
    tp = np.array([t for t, _ in got])
    np.testing.assert_allclose(ta - tc, 0.12, atol=1e-12)
    assert np.all(tp >= ta - 1e-9) and np.all(tp - ta < DT)  # returned at the first tick due
    rate = (len(tc) - 1) / (tc[-1] - tc[0])
    assert abs(rate - 60.0) < 0.5
    assert np.all(np.diff(tc) > 0.0)
    assert abs(len(got) - (5.0 - 0.12) * 60.0) <= 2


def test_noise_statistics_without_drift():
    cfg = PoseSensorConfig(
        pos_noise_m=0.003, rot_noise_rad=0.005, drift_pos_m_per_sqrt_s=0.0,
        drift_yaw_rad_per_sqrt_s=0.0, latency_s=0.0,
    )  # fmt: skip
    T_wb = make_T(rot_z(0.3), np.array([1.0, -2.0, 0.3]))
    _, got = _run(cfg, 1, 40.0, T_wb)
    dp = np.array([m.T_odom_base[:3, 3] - T_wb[:3, 3] for _, m in got])
    dr = np.array([so3_log(T_wb[:3, :3].T @ m.T_odom_base[:3, :3]) for _, m in got])
    assert len(dp) > 2000
    np.testing.assert_allclose(dp.std(axis=0), 0.003, rtol=0.1)
    np.testing.assert_allclose(dr.std(axis=0), 0.005, rtol=0.1)
    assert np.all(np.abs(dp.mean(axis=0)) < 3 * 0.003 / np.sqrt(len(dp)) + 1e-5)


def test_drift_grows_as_a_random_walk_in_x_y_yaw_only():
    cfg = PoseSensorConfig(drift_pos_m_per_sqrt_s=0.01, drift_yaw_rad_per_sqrt_s=0.004)
    xs, yaws, rest = [], [], []
    for seed in range(200):
        ps = PoseSensor(cfg, np.random.default_rng(seed))
        row_x, row_yaw = [], []
        for t in (1.0, 4.0, 16.0):
            T = ps.T_world_odom(t)
            row_x.append(T[:2, 3])
            row_yaw.append(mat_to_rpy(T[:3, :3])[2])
            rest.append(np.r_[T[2, 3], mat_to_rpy(T[:3, :3])[:2]])
        xs.append(row_x)
        yaws.append(row_yaw)
    xs, yaws = np.array(xs), np.array(yaws)  # (200, 3, 2), (200, 3)
    for k, t in enumerate((1.0, 4.0, 16.0)):
        np.testing.assert_allclose(xs[:, k].std(), 0.01 * np.sqrt(t), rtol=0.2)
        np.testing.assert_allclose(yaws[:, k].std(), 0.004 * np.sqrt(t), rtol=0.2)
    np.testing.assert_allclose(np.array(rest), 0.0, atol=1e-12)  # gravity kept: no z/roll/pitch


def test_measurements_are_in_the_drifting_odom_frame():
    cfg = PoseSensorConfig(pos_noise_m=0.0, rot_noise_rad=0.0, drift_pos_m_per_sqrt_s=0.05)
    T_wb = make_T(rot_z(0.5), np.array([0.3, 0.2, 0.27]))
    ps, got = _run(cfg, 2, 3.0, T_wb)
    for _, m in got[::20]:
        expected = inv_T(ps.T_world_odom(m.t_capture)) @ T_wb
        np.testing.assert_allclose(m.T_odom_base, expected, atol=1e-12)
    assert np.linalg.norm(ps.T_world_odom(3.0)[:2, 3]) > 1e-3  # it really drifted


def test_deterministic_for_a_seed_and_independent_of_query_order():
    cfg = PoseSensorConfig()
    a, ga = _run(cfg, 7, 2.0)
    b, gb = _run(cfg, 7, 2.0)
    _, gc = _run(cfg, 8, 2.0)
    assert len(ga) == len(gb)
    for (_, ma), (_, mb) in zip(ga, gb, strict=True):
        np.testing.assert_array_equal(ma.T_odom_base, mb.T_odom_base)
    assert not np.array_equal(ga[-1][1].T_odom_base, gc[-1][1].T_odom_base)
    fresh = PoseSensor(cfg, np.random.default_rng(7))
    late = fresh.T_world_odom(1.5)  # queried before the earlier times: same drift
    np.testing.assert_array_equal(late, a.T_world_odom(1.5))


def test_disabled_sensor_returns_nothing_and_odom_stays():
    T0 = make_T(rot_z(0.1), np.array([1.0, 0.0, 0.0]))
    ps = PoseSensor(PoseSensorConfig(enabled=False), np.random.default_rng(0), T0)
    assert all(ps.poll(k * DT, np.eye(4)) == [] for k in range(500))
    np.testing.assert_array_equal(ps.T_world_odom(10.0), T0)


def test_bad_settings_and_inputs_are_refused():
    for kw in (
        dict(rate_hz=0.0),
        dict(latency_s=-0.1),
        dict(pos_noise_m=float("nan")),
        dict(drift_yaw_rad_per_sqrt_s=-1.0),
    ):
        with pytest.raises(PoseSensorError):
            PoseSensorConfig(**kw)
    with pytest.raises(PoseSensorError, match="Generator"):
        PoseSensor(PoseSensorConfig(), 0)
    ps = PoseSensor(PoseSensorConfig(), np.random.default_rng(0))
    ps.poll(1.0, np.eye(4))
    with pytest.raises(PoseSensorError, match="non-decreasing"):
        ps.poll(0.5, np.eye(4))
    with pytest.raises(PoseSensorError, match="T_world_base"):
        ps.poll(1.1, np.full((4, 4), np.nan))
    with pytest.raises(PoseSensorError, match="t >= 0"):
        ps.T_world_odom(-1.0)
