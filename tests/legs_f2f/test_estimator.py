"""wbc.estimator: closed loop with the MuJoCo simulation, the pose sensor, noise and latency."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

import wbc.estimator
from legs_f2f.sim.backend import Simulation
from legs_f2f.sim.composer import compose
from legs_f2f.sim.pose_sensor import PoseSensor, PoseSensorConfig
from wbc.estimator import (
    BaseEstimate,
    EstimatorConfig,
    EstimatorError,
    PoseMeasurement,
    StateEstimator,
)
from wbc.protocol import LowCmd, LowState
from wbc.robots import robot_spec
from wbc.se3 import inv_T, make_T, quat_exp, quat_mul, rot_z, rotation_angle

KP, KD = 120.0, 3.0  # [N·m/rad], [N·m·s/rad] joint PD at the nominal posture


@pytest.fixture(scope="module")
def spec():
    return robot_spec("go2_saber")


def _noisy(ls: LowState, rng: np.random.Generator, accel_bias: np.ndarray) -> LowState:
    """Encoder, differentiated-velocity and IMU noise of a Go2-class robot (estimates)."""
    n = len(ls.q)
    dq_att = quat_exp(0.002 * rng.normal(size=3))  # [rad] IMU attitude noise
    return dataclasses.replace(
        ls,
        q=ls.q + 0.001 * rng.normal(size=n),  # [rad]
        dq=ls.dq + 0.03 * rng.normal(size=n),  # [rad/s]
        imu_quat=quat_mul(ls.imu_quat, dq_att),
        gyro=ls.gyro + 0.005 * rng.normal(size=3),  # [rad/s]
        accel=ls.accel + accel_bias + 0.05 * rng.normal(size=3),  # [m/s²]
    )


def _slide(sim: Simulation) -> None:
    """Sinusoidal pushes on the trunk: x, then y with a yaw torque; the feet slide cm."""
    t, f = sim.data.time, np.zeros(6)
    s = np.sin(np.pi * (t - 1.0))
    if 1.0 < t < 4.0:
        f[0] = 60.0 * s  # [N]
    elif 5.0 < t < 8.0:
        f[1], f[5] = 60.0 * s, 8.0 * s  # [N], [N·m]
    sim.data.xfrc_applied[sim.model.body("base").id] = f


def _run(spec, seconds, *, sensor, disturbance=None, posture=False, est_config=None, seed=0,
         naive_latency=False, T_reset=None):  # fmt: skip
    """Closed loop; returns (t, pos err [m], rot err [rad]) against truth mapped into odom."""
    sim = Simulation(compose("go2_saber"))
    sim.reset(spec.nominal_q)
    n = len(spec.joint_names)
    legs = np.array([j.startswith(("FL", "FR", "RL", "RR")) for j in spec.joint_names])
    squat = np.where(legs, np.tile([0.0, 0.25, -0.5], 7)[:n], 0.0)  # thigh/calf bend
    if disturbance is not None:
        sim.add_pre_step_hook(disturbance)
    rng = np.random.default_rng(seed)
    ps = PoseSensor(sensor, rng.spawn(1)[0])
    noise_rng = rng.spawn(1)[0]
    bias = noise_rng.normal(size=3) * 0.02  # [m/s²] accelerometer bias
    est = StateEstimator(spec, est_config or EstimatorConfig())
    est.reset(sim.truth().T_world_base if T_reset is None else T_reset)
    out = []
    for _ in range(int(round(seconds / sim.config.control_dt))):
        t = sim.time
        q_des = spec.nominal_q + (0.5 - 0.5 * np.cos(2 * np.pi * 0.4 * t)) * squat * posture
        sim.robot.write(
            LowCmd(joint_names=spec.joint_names, q_des=q_des, dq_des=np.zeros(n),
                   kp=np.full(n, KP), kd=np.full(n, KD), tau_ff=np.zeros(n))
        )  # fmt: skip
        sim.step()
        ls = _noisy(sim.robot.read(), noise_rng, bias)
        T_wb = sim.truth().T_world_base
        meas = ps.poll(ls.t, T_wb)
        if naive_latency:
            meas = [dataclasses.replace(m, t_capture=m.t_arrival) for m in meas]
        e = est.update(ls, meas)
        T_ob = inv_T(ps.T_world_odom(ls.t)) @ T_wb
        out.append(
            (ls.t, np.linalg.norm(e.T_odom_base[:3, 3] - T_ob[:3, 3]),
             rotation_angle(e.T_odom_base[:3, :3], T_ob[:3, :3]),
             np.linalg.norm(e.T_odom_base[:3, 3] - T_wb[:3, 3]))
        )  # fmt: skip
    return np.array(out), ps, sim


def test_all_is_true():
    for name in wbc.estimator.__all__:
        assert hasattr(wbc.estimator, name)


def test_tracks_odom_while_sliding_with_noise_latency_and_drift(spec):
    sensor = PoseSensorConfig(drift_pos_m_per_sqrt_s=0.01, drift_yaw_rad_per_sqrt_s=0.005)
    r, ps, sim = _run(spec, 10.0, sensor=sensor, disturbance=_slide, seed=3)
    moved = np.linalg.norm(sim.truth().T_world_base[:2, 3])
    drift = np.linalg.norm(ps.T_world_odom(10.0)[:2, 3])
    assert drift > 0.02, "precondition: odom and world really differ"
    assert r[:, 1].max() < 0.05  # [m] a few cm, while the feet slide
    assert np.degrees(r[:, 2].max()) < 3.0
    assert r[-500:, 1].mean() < 0.02
    # It tracks odom, not world: against world the error is about the drift.
    assert r[-1, 3] > 2.0 * r[-1, 1]
    print(f"slide: base moved {moved * 1e3:.0f} mm, odom drift {drift * 1e3:.0f} mm, max err "
          f"{r[:, 1].max() * 1e3:.1f} mm / {np.degrees(r[:, 2].max()):.2f} deg")  # fmt: skip


def test_latency_compensation_beats_using_measurements_as_if_current(spec):
    sensor = PoseSensorConfig(latency_s=0.2, drift_pos_m_per_sqrt_s=0.0,
                              drift_yaw_rad_per_sqrt_s=0.0)  # fmt: skip
    cfg = EstimatorConfig(pose_pos_gain=0.2)
    good, _, _ = _run(spec, 4.0, sensor=sensor, disturbance=_slide, est_config=cfg, seed=4)
    naive, _, _ = _run(spec, 4.0, sensor=sensor, disturbance=_slide, est_config=cfg, seed=4,
                       naive_latency=True)  # fmt: skip
    sl = slice(500, None)  # from t = 1 s, when the pushing starts
    assert good[sl, 1].mean() < 0.7 * naive[sl, 1].mean()


def test_without_pose_sensor_drifts_slowly_but_stays_bounded(spec):
    off = PoseSensorConfig(enabled=False)
    r, _, _ = _run(spec, 4.0, sensor=off, posture=True, seed=5)
    assert r[:, 1].max() < 0.03  # [m] posture changes only: legs are exact, slow drift
    assert np.degrees(r[:, 2].max()) < 1.0
    r, _, _ = _run(spec, 4.0, sensor=off, disturbance=_slide, seed=5)
    assert r[:, 1].max() < 0.15  # [m] sliding feet break the static-foot assumption
    assert r[:, 1].max() > 0.005  # and nothing corrects it: it did drift


def test_converges_from_a_wrong_reset(spec):
    sensor = PoseSensorConfig(drift_pos_m_per_sqrt_s=0.0, drift_yaw_rad_per_sqrt_s=0.0)
    T0 = make_T(rot_z(0.15), np.array([0.05, -0.04, 0.30]))
    r, _, _ = _run(spec, 5.0, sensor=sensor, seed=6, T_reset=T0)
    assert r[0, 1] > 0.04 and r[0, 2] > 0.1
    assert r[-250:, 1].max() < 0.005
    assert np.degrees(r[-250:, 2].max()) < 1.0  # IMU attitude noise included


def test_fixed_base_returns_the_reset_pose():
    ur = robot_spec("ur5e")
    est = StateEstimator(ur, EstimatorConfig())
    T0 = make_T(rot_z(0.3), np.array([-0.45, 0.0, 0.75]))
    est.reset(T0)
    n = len(ur.joint_names)
    for k in range(3):
        ls = LowState(t=0.002 * k, joint_names=ur.joint_names, q=ur.nominal_q,
                      dq=np.ones(n), tau=np.zeros(n))  # fmt: skip
        e = est.update(ls, [PoseMeasurement(t_capture=0.0, t_arrival=0.0, T_odom_base=np.eye(4))])
        assert isinstance(e, BaseEstimate)
        np.testing.assert_array_equal(e.T_odom_base, T0)
        np.testing.assert_array_equal(e.v_base, 0.0)
        np.testing.assert_array_equal(e.w_base, 0.0)


def _still_state(spec, t: float) -> LowState:
    n = len(spec.joint_names)
    return LowState(t=t, joint_names=spec.joint_names, q=spec.nominal_q.copy(), dq=np.zeros(n),
                    tau=np.zeros(n), accel=np.array([0.0, 0.0, 9.81]))  # fmt: skip


def test_update_is_cheap(spec):
    est = StateEstimator(spec, EstimatorConfig())
    est.reset(make_T(p=np.array([0.0, 0.0, 0.27])))
    states = [_still_state(spec, 0.002 * k) for k in range(3000)]
    dts = []
    for ls in states:
        t0 = time.thread_time()
        est.update(ls)
        dts.append(time.thread_time() - t0)
    med = np.median(dts[500:]) * 1e6
    print(f"StateEstimator.update median {med:.1f} us")
    # [µs] ≈ 33 µs measured here (benchmarks/wbc_tick_profile.py gives the figure); the bound
    # only catches a gross regression on a loaded 2-core machine.
    assert med < 150.0


def test_bad_input_is_refused(spec):
    est = StateEstimator(spec, EstimatorConfig())
    with pytest.raises(EstimatorError, match="before reset"):
        est.update(_still_state(spec, 0.0))
    with pytest.raises(EstimatorError, match="rotation"):
        est.reset(np.diag([1.0, 1.0, -1.0, 1.0]))
    est.reset(np.eye(4))
    est.update(_still_state(spec, 1.0))
    with pytest.raises(EstimatorError, match="non-decreasing"):
        est.update(_still_state(spec, 0.5))
    bad = dataclasses.replace(_still_state(spec, 1.1), gyro=np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(EstimatorError, match="non-finite"):
        est.update(bad)
    ur = robot_spec("ur5e")
    n = len(ur.joint_names)
    with pytest.raises(EstimatorError, match="joints"):
        est.update(LowState(t=1.2, joint_names=ur.joint_names, q=np.zeros(n), dq=np.zeros(n),
                            tau=np.zeros(n)))  # fmt: skip
    future = PoseMeasurement(t_capture=2.0, t_arrival=2.0, T_odom_base=np.eye(4))
    with pytest.raises(EstimatorError, match="after the current time"):
        est.update(_still_state(spec, 1.3), [future])
    with pytest.raises(EstimatorError, match="before its capture"):
        PoseMeasurement(t_capture=1.0, t_arrival=0.9, T_odom_base=np.eye(4))
    with pytest.raises(EstimatorError, match="finite"):
        PoseMeasurement(t_capture=1.0, t_arrival=1.1, T_odom_base=np.full((4, 4), np.nan))
    for kw in (dict(vel_time_constant_s=0.0), dict(pose_pos_gain=1.5), dict(history_s=-1.0)):
        with pytest.raises(EstimatorError):
            EstimatorConfig(**kw)


def test_stale_measurements_are_dropped_and_counted(spec):
    est = StateEstimator(spec, EstimatorConfig(history_s=0.2))
    est.reset(make_T(p=np.array([0.0, 0.0, 0.27])))
    for k in range(200):
        est.update(_still_state(spec, 0.002 * k))
    old = PoseMeasurement(t_capture=0.0, t_arrival=0.398, T_odom_base=make_T(p=np.ones(3)))
    e = est.update(_still_state(spec, 0.4), [old])
    assert est.n_measurements_dropped == 1 and est.n_measurements_used == 0
    np.testing.assert_allclose(e.T_odom_base[:3, 3], [0.0, 0.0, 0.27], atol=1e-9)
