"""The dense QP backend (wbc.dense_qp) and its shared kinematics pass (wbc.kinematics_cache)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from wbc.controller import ControllerConfig
from wbc.dense_qp import DenseQP
from wbc.frames import RobotFrames
from wbc.kinematics_cache import KinematicsPass
from wbc.placo_model import PlacoModel
from wbc.qp_tasks import DynamicsQP
from wbc.robots import robot_spec
from wbc.se3 import rot_z

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _rot(rx: float, ry: float, rz: float) -> np.ndarray:
    return pin.rpy.rpyToMatrix(rx, ry, 0.0) @ rot_z(rz)


@pytest.fixture(scope="module")
def go2():
    spec = robot_spec("go2_saber")
    pm = PlacoModel(spec)
    return spec, pm, KinematicsPass(pm)


def _state(spec, seed: int = 0):
    rng = np.random.default_rng(seed)
    q = spec.nominal_q + rng.normal(0.0, 0.05, len(spec.nominal_q))
    dq = rng.normal(0.0, 0.5, len(q))
    T = np.eye(4)
    T[:3, :3] = _rot(0.05, -0.04, 0.7)
    T[:3, 3] = [0.3, -0.2, 0.31]
    v_b = rng.normal(0.0, 0.2, 3)
    w_b = rng.normal(0.0, 0.3, 3)
    return q, dq, T, v_b, w_b


def _pin_world(pm, kin, q, dq, T, v_b, w_b):
    """Pinocchio's own world-frame model (gravity on) at the full state."""
    m = pin.buildModelFromXML(pm.urdf_text, pin.JointModelFreeFlyer())
    m.armature = pm.armature.copy()
    d = m.createData()
    qf = np.concatenate([T[:3, 3], pin.Quaternion(T[:3, :3]).coeffs(), q[pm.spec_idx]])
    vf = np.concatenate([v_b, w_b, dq[pm.spec_idx]])
    return m, d, qf, vf


def _vel(m, q, v, fid):
    dd = m.createData()
    pin.forwardKinematics(m, dd, q, v)
    return pin.getFrameVelocity(m, dd, fid, LWA).linear


def test_pass_matches_pinocchio_world_and_finite_differences(go2):
    spec, pm, kin = go2
    q, dq, T, v_b, w_b = _state(spec)
    kin.update(q, dq, w_b)
    R = T[:3, :3]
    m, d, qf, vf = _pin_world(pm, kin, q, dq, T, v_b, w_b)
    pin.forwardKinematics(m, d, qf, vf, np.zeros(m.nv))
    pin.updateFramePlacements(m, d)
    pin.computeJointJacobians(m, d, qf)
    wxv = np.cross(w_b, v_b)
    eps = 1e-6
    for k, name in enumerate(kin.contact_names):
        fid = m.getFrameId(name)
        J_w = pin.getFrameJacobian(m, d, fid, LWA)[:3]
        np.testing.assert_allclose(R @ kin.Jc[3 * k : 3 * k + 3], J_w, atol=1e-10)
        a_w = pin.getFrameClassicalAcceleration(m, d, fid, LWA).linear
        np.testing.assert_allclose(R @ (kin.drift_c[3 * k : 3 * k + 3] + wxv), a_w, atol=1e-9)
        # finite differences along the motion (v constant in its local coordinates)
        fd = (
            _vel(m, pin.integrate(m, qf, vf * eps), vf, fid)
            - _vel(m, pin.integrate(m, qf, -vf * eps), vf, fid)
        ) / (2 * eps)
        np.testing.assert_allclose(R @ (kin.drift_c[3 * k : 3 * k + 3] + wxv), fd, atol=2e-5)
        dd = m.createData()
        pin.framesForwardKinematics(m, dd, pin.integrate(m, qf, vf * eps))
        p1 = dd.oMf[fid].translation.copy()
        pin.framesForwardKinematics(m, dd, pin.integrate(m, qf, -vf * eps))
        fd_v = (p1 - dd.oMf[fid].translation) / (2 * eps)
        J_b = kin.Jc[3 * k : 3 * k + 3]
        np.testing.assert_allclose(R @ (J_b @ kin.v + v_b), fd_v, atol=1e-6)
    fid = m.getFrameId("tcp")
    a_w = pin.getFrameClassicalAcceleration(m, d, fid, LWA)
    np.testing.assert_allclose(R @ (kin.drift_tcp[:3] + wxv), a_w.linear, atol=1e-9)
    np.testing.assert_allclose(R @ kin.drift_tcp[3:], a_w.angular, atol=1e-9)
    # mass matrix and non-linear effects (gravity and the base velocity in closed form)
    M = pin.crba(m, d, qf)
    M = np.triu(M) + np.triu(M, 1).T
    np.testing.assert_allclose(kin.M, M, atol=1e-10)
    nle = pin.nonLinearEffects(m, d, qf, vf)
    h = kin.h0 + kin.mass * (np.cross(w_b, v_b) + 9.81 * R[2]) @ kin.Jcom
    np.testing.assert_allclose(h, nle, atol=1e-8)


def test_pass_matches_placo_dynamics_and_the_estimator_kinematics(go2):
    spec, pm, kin = go2
    q, dq, T, v_b, w_b = _state(spec, 1)
    kin.update(q, dq, w_b)
    pm.write(T, v_b, w_b, q, dq)
    np.testing.assert_allclose(kin.M, np.asarray(pm.robot.mass_matrix()), atol=1e-10)
    frames = RobotFrames(spec)
    p_ref, v_ref = frames.feet_kinematics_base(q, dq, w_b)
    p, v = kin.feet_kinematics_base(q, dq, w_b)
    np.testing.assert_allclose(p, p_ref, atol=1e-12)
    np.testing.assert_allclose(v, v_ref, atol=1e-12)


def _solve_both(spec, pm, kin, cfg, seed, a_ee=(0.0, 0.0, 0.0)):
    q, dq, T, v_b, w_b = _state(spec, seed)
    pm.write(T, v_b, w_b, q, dq)
    kin.update(q, dq, w_b)
    dense = DenseQP(pm, cfg, kin)
    dense.set_base(T, v_b)
    dense.latch()
    ref = DynamicsQP(pm, cfg)
    T_ee = dense.frame("tcp")
    T_ee[:3, 3] += [0.02, -0.01, 0.01]
    args = (T_ee, np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.2, 0.0]), np.array(a_ee))
    dense.set_ee_target(*args)
    ref.set_ee_target(*args)
    return dense, dense.solve(), ref.solve(), (q, dq, T, v_b, w_b)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_same_solution_as_placo(go2, seed):
    spec, pm, kin = go2
    dense, r, r_ref, _ = _solve_both(spec, pm, kin, ControllerConfig(), seed)
    assert r.success and r_ref.success
    np.testing.assert_allclose(r.tau, r_ref.tau, atol=2e-3 * np.abs(r_ref.tau).max())
    np.testing.assert_allclose(r.qdd, r_ref.qdd, atol=2e-3 * np.abs(r_ref.qdd).max())


@pytest.mark.parametrize("mu", [0.6, 0.05])
def test_dynamics_friction_and_torque_limits_on_solutions(go2, mu):
    spec, pm, kin = go2
    cfg = ControllerConfig(mu=mu)
    dense, r, r_ref, (q, dq, T, v_b, w_b) = _solve_both(spec, pm, kin, cfg, 3, (0.0, 6.0, 0.0))
    assert r.success
    if mu < 0.1:
        assert dense.qp_solves >= 1  # the closed form broke the cone: proxsuite solved it
        np.testing.assert_allclose(r.tau, r_ref.tau, atol=5e-3 * np.abs(r_ref.tau).max())
    R = T[:3, :3]
    x = dense.last_x
    f_b = x[dense.nqdd :]
    m, d, qf, vf = _pin_world(pm, kin, q, dq, T, v_b, w_b)
    M = pin.crba(m, d, qf)
    M = np.triu(M) + np.triu(M, 1).T
    h = pin.nonLinearEffects(m, d, qf, vf) + pm.damping * vf
    pin.computeJointJacobians(m, d, qf)
    pin.updateFramePlacements(m, d)
    Jc = np.vstack(
        [pin.getFrameJacobian(m, d, m.getFrameId(n), LWA)[:3] for n in kin.contact_names]
    )
    f_w = (f_b.reshape(-1, 3) @ R.T).ravel()
    tau_full = np.concatenate([np.zeros(6), r.tau])
    np.testing.assert_allclose(M @ r.qdd + h, tau_full + Jc.T @ f_w, atol=1e-6)
    fw = f_w.reshape(-1, 3)
    assert (fw[:, 2] >= -1e-6).all()
    assert (np.abs(fw[:, :2]) <= mu * fw[:, 2:3] + 1e-6).all()
    assert (np.abs(r.tau) <= pm.effort + 1e-6).all()


def test_fixed_base_matches_placo():
    spec = robot_spec("ur5e")
    pm = PlacoModel(spec)
    kin = KinematicsPass(pm)
    cfg = ControllerConfig()
    q = spec.nominal_q + 0.05
    dq = np.full(len(q), 0.2)
    pm.write(np.eye(4), np.zeros(3), np.zeros(3), q, dq)
    kin.update(q, dq, np.zeros(3))
    dense = DenseQP(pm, cfg, kin)
    dense.set_base(np.eye(4), np.zeros(3))
    ref = DynamicsQP(pm, cfg)
    T_ee = dense.frame("tcp")
    T_ee[:3, 3] += [0.01, 0.0, -0.01]
    args = (T_ee, np.zeros(3), np.zeros(3), np.zeros(3))
    dense.set_ee_target(*args)
    ref.set_ee_target(*args)
    r, r_ref = dense.solve(), ref.solve()
    assert r.success and r_ref.success
    np.testing.assert_allclose(r.tau, r_ref.tau, atol=2e-3 * np.abs(r_ref.tau).max())


def test_closed_loop_standing_and_figure8():
    pytest.importorskip("mujoco")
    from wbc.bench import run_bench

    res = run_bench("go2_saber", ControllerConfig(qp_backend="dense"), scale=0.3)
    res.pop("log")
    res.pop("details")
    assert res["qp_failures"] == 0
    assert res["push"]["fell"] is False
    assert res["tracking"]["hold"]["pos_err_mm_mean"] < 5.0
    assert res["tracking"]["figure8"]["pos_err_mm_mean"] < 6.0
