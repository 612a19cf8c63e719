"""The OSQP backend poses PlaCo's whole-body QP: same torques at random states (wbc.qp_osqp)."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.controller import ControllerConfig
from wbc.placo_model import PlacoModel
from wbc.qp_osqp import OsqpDynamicsQP
from wbc.qp_tasks import DynamicsQP, QPConfig
from wbc.robots import robot_spec
from wbc.se3 import rot_x, rot_y

# Torque agreement asked of the backends: a fraction of each joint's effort limit. Measured in
# the closed loop by ``python -m legs_f2f.wbc_bench --qp-compare`` (max 1.5 % there).
TAU_TOL = 0.02


def _state(spec, rng, floating):
    T = np.eye(4)
    if floating:
        T[:3, :3] = rot_x(rng.uniform(-0.1, 0.1)) @ rot_y(rng.uniform(-0.1, 0.1))
        T[2, 3] = 0.30
    n = len(spec.joint_names)
    q = spec.nominal_q + rng.uniform(-0.05, 0.05, n)
    dq = rng.uniform(-0.3, 0.3, n)
    v = rng.uniform(-0.05, 0.05, 3) if floating else np.zeros(3)
    w = rng.uniform(-0.1, 0.1, 3) if floating else np.zeros(3)
    return T, v, w, q, dq


@pytest.mark.parametrize("robot", ["go2_saber", "ur5e"])
def test_same_minimiser_as_placo_at_random_states(robot):
    """Solved to tight tolerances from a cold start, the two backends find the same torques."""
    spec = robot_spec(robot)
    model = PlacoModel(spec)
    rng = np.random.default_rng(3)
    model.write(*_state(spec, rng, spec.floating))
    lim = model.effort.copy()
    placo_qp = DynamicsQP(model, QPConfig(), 0.002, lim)
    tight = dict(eps_abs=1e-8, eps_rel=1e-8, max_iter=20000)
    osqp_qp = OsqpDynamicsQP(model, QPConfig(), 0.002, lim, settings=tight)
    assert osqp_qp.n_variables == model.nv + (12 if spec.floating else 0)
    for _ in range(4):
        model.write(*_state(spec, rng, spec.floating))
        ee = _ee_target(model, rng)
        placo_qp.set_ee_target(*ee)
        osqp_qp.set_ee_target(*ee)
        a, b = placo_qp.solve(), osqp_qp.solve()
        assert a.success and b.success
        # The fixed sparsity holds every nonzero of this state's constraint matrix.
        pattern = np.zeros(osqp_qp._A.shape, dtype=bool)
        pattern[osqp_qp._Ar, osqp_qp._Ac] = True
        assert not osqp_qp._A[~pattern].any()
        assert np.abs(a.tau - b.tau).max() <= 1e-3 * lim.max()
        assert np.abs(a.qdd - b.qdd).max() <= 1e-3 * max(1.0, np.abs(a.qdd).max())


@pytest.mark.parametrize("robot", ["go2_saber", "ur5e"])
def test_torques_agree_with_placo_along_a_motion(robot):
    """With the controller's settings, warm-started tick after tick along a motion, as in the
    loop: within TAU_TOL of each joint's effort limit."""
    spec = robot_spec(robot)
    model = PlacoModel(spec)
    rng = np.random.default_rng(4)
    T, v, w, q, dq = _state(spec, rng, spec.floating)
    model.write(T, v, w, q, dq)
    lim = model.effort.copy()
    placo_qp = DynamicsQP(model, QPConfig(), 0.002, lim)
    osqp_qp = OsqpDynamicsQP(model, QPConfig(), 0.002, lim)
    ee = _ee_target(model, rng)
    worst = 0.0
    for k in range(60):
        q = q + 0.002 * dq
        dq = dq + rng.uniform(-0.05, 0.05, dq.size)
        model.write(T, v, w, q, dq)
        if k % 20 == 0:  # a new target now and then
            ee = _ee_target(model, rng)
        placo_qp.set_ee_target(*ee)
        osqp_qp.set_ee_target(*ee)
        a, b = placo_qp.solve(), osqp_qp.solve()
        assert a.success and b.success
        assert np.isfinite(b.tau).all() and b.tau.shape == (model.nj,)
        assert (np.abs(b.tau) <= lim * (1 + 1e-3)).all()
        if k >= 3:
            worst = max(worst, float((np.abs(a.tau - b.tau) / lim).max()))
    assert worst <= TAU_TOL, worst


def _ee_target(model, rng):
    T_ee = model.frame("tcp").copy()
    T_ee[:3, 3] += rng.uniform(-0.01, 0.01, 3)
    return (T_ee, rng.uniform(-0.1, 0.1, 3), rng.uniform(-0.2, 0.2, 3), np.zeros(3))


def test_infeasible_limits_are_relaxed_and_counted():
    spec = robot_spec("ur5e")
    model = PlacoModel(spec)
    q = spec.nominal_q.copy()
    dq = np.zeros(len(q))
    model.write(np.eye(4), np.zeros(3), np.zeros(3), q, dq)
    qp = OsqpDynamicsQP(model, QPConfig(), 0.002, model.effort.copy())
    # A joint past its upper limit moving up at full speed: its qdd bounds cross.
    i = 1
    q[i] = qp._qmax[i] + 0.05
    dq[i] = -(qp._vmax[i] + 50.0)
    model.write(np.eye(4), np.zeros(3), np.zeros(3), q, dq)
    qp.set_ee_target(model.frame("tcp"), np.zeros(3), np.zeros(3), np.zeros(3))
    r = qp.solve()
    assert r.success and qp.relaxed == 1


def test_backend_is_a_validated_config_field():
    assert ControllerConfig(qp_backend="osqp").qp_backend == "osqp"
    with pytest.raises(ValueError, match="qp_backend"):
        ControllerConfig(qp_backend="cvxpy")


def test_each_backend_times_its_compiled_solve_inside_the_qp_term():
    """``last_solve_s`` (the controller's ``qp_solve`` term) is the backend's compiled call
    alone: positive, and below the whole solve (balance, values written, result read)."""
    import time

    spec = robot_spec("go2_saber")
    model = PlacoModel(spec)
    rng = np.random.default_rng(5)
    model.write(*_state(spec, rng, True))
    for cls in (DynamicsQP, OsqpDynamicsQP):
        qp = cls(model, QPConfig(), 0.002, model.effort.copy())
        assert qp.last_solve_s == 0.0
        qp.set_ee_target(*_ee_target(model, rng))
        whole = []
        for _ in range(5):
            t0 = time.perf_counter()
            assert qp.solve().success
            whole.append(time.perf_counter() - t0)
            assert 0.0 < qp.last_solve_s < whole[-1]
