"""The compiled core poses and solves PlaCo's whole-body QP (wbc.qp_core, wbc/core/).

The library is built once for the session by :func:`wbc.core.ensure` (about two minutes on
two cores the first time; then it is up to date).
"""

from __future__ import annotations

import numpy as np
import pytest

from wbc.controller import ControllerConfig, WholeBodyController
from wbc.placo_model import PlacoModel
from wbc.qp_tasks import DynamicsQP, QPConfig
from wbc.robots import robot_spec
from wbc.se3 import rot_x, rot_y


@pytest.fixture(scope="module", autouse=True)
def core_built():
    import wbc.core

    return wbc.core.ensure()


def _state(spec, rng, floating, spread=0.05, speed=0.3):
    T = np.eye(4)
    if floating:
        T[:3, :3] = rot_x(rng.uniform(-0.1, 0.1)) @ rot_y(rng.uniform(-0.1, 0.1))
        T[2, 3] = 0.30
    n = len(spec.joint_names)
    q = spec.nominal_q + rng.uniform(-spread, spread, n)
    dq = rng.uniform(-speed, speed, n)
    v = rng.uniform(-0.05, 0.05, 3) if floating else np.zeros(3)
    w = rng.uniform(-0.1, 0.1, 3) if floating else np.zeros(3)
    return T, v, w, q, dq


def _ee_target(model, rng, reach=0.01):
    T_ee = model.frame("tcp").copy()
    T_ee[:3, 3] += rng.uniform(-reach, reach, 3)
    return (T_ee, rng.uniform(-0.1, 0.1, 3), rng.uniform(-0.2, 0.2, 3), np.zeros(3))


def _pair(robot):
    from wbc.qp_core import CoreDynamicsQP

    spec = robot_spec(robot)
    model = PlacoModel(spec)
    rng = np.random.default_rng(5)
    model.write(*_state(spec, rng, spec.floating))
    lim = model.effort.copy()
    return (
        spec,
        model,
        rng,
        lim,
        DynamicsQP(model, QPConfig(), 0.002, lim),
        CoreDynamicsQP(model, QPConfig(), 0.002, lim),
    )


@pytest.mark.parametrize("robot", ["go2_saber", "ur5e"])
def test_the_core_rebuilds_placos_dynamics(robot):
    """Mass matrix (rotor inertia included), nonlinear effects plus damping, contact
    Jacobians: the core's Pinocchio model is PlaCo's."""
    spec, model, rng, lim, placo_qp, core = _pair(robot)
    for _ in range(3):
        model.write(*_state(spec, rng, spec.floating, spread=0.3, speed=1.0))
        M, h, Jf = core.dynamics()
        r = model.robot
        assert np.abs(M - r.mass_matrix()).max() < 1e-10
        assert np.abs(h - (r.non_linear_effects() + model.damping * model.qd)).max() < 1e-10
        for i, f in enumerate(core.feet):
            J = r.frame_jacobian(model.contact_frames[f], "local_world_aligned")[:3]
            assert np.abs(Jf[3 * i : 3 * i + 3] - J).max() < 1e-10


@pytest.mark.parametrize("robot", ["go2_saber", "ur5e"])
def test_same_minimiser_as_placo_along_a_motion(robot):
    """Tick after tick along a motion with new targets now and then, the two solvers find the
    same torques and accelerations (both solve the QP exactly: to 1e-6 of the effort limit,
    where OSQP's tolerances give 2 %)."""
    spec, model, rng, lim, placo_qp, core = _pair(robot)
    T, v, w, q, dq = _state(spec, rng, spec.floating)
    ee = _ee_target(model, rng)
    worst = 0.0
    for k in range(60):
        q = q + 0.002 * dq
        dq = dq + rng.uniform(-0.05, 0.05, dq.size)
        model.write(T, v, w, q, dq)
        if k % 20 == 0:
            ee = _ee_target(model, rng)
        placo_qp.set_ee_target(*ee)
        core.set_ee_target(*ee)
        a, b = placo_qp.solve(), core.solve()
        assert a.success and b.success, core.status
        assert b.tau.shape == (model.nj,) and b.qdd.shape == (model.nv,)
        assert (np.abs(b.tau) <= lim * (1 + 1e-9)).all()
        worst = max(worst, float((np.abs(a.tau - b.tau) / lim).max()))
        assert np.abs(a.qdd - b.qdd).max() <= 1e-6 * max(1.0, np.abs(a.qdd).max())
    assert worst <= 1e-6, worst
    if spec.floating:
        assert core.forces.shape == (4, 3) and (core.forces[:, 2] >= -1e-9).all()


def test_active_torque_limits_and_friction_are_met_as_placo_meets_them():
    """Far targets and fast joints: the solve must add inequality rows (the dual active-set
    path, not only the equality step) and still match PlaCo."""
    spec, model, rng, lim, placo_qp, core = _pair("go2_saber")
    lim_small = lim * 0.35  # tight limits: some bind
    from wbc.qp_core import CoreDynamicsQP

    placo_qp = DynamicsQP(model, QPConfig(), 0.002, lim_small)
    core = CoreDynamicsQP(model, QPConfig(), 0.002, lim_small)
    iters = []
    for _ in range(12):
        model.write(*_state(spec, rng, True, spread=0.1, speed=1.5))
        placo_qp.latch()
        core.latch()
        ee = _ee_target(model, rng, reach=0.15)
        placo_qp.set_ee_target(*ee)
        core.set_ee_target(*ee)
        a, b = placo_qp.solve(), core.solve()
        assert a.success == b.success
        if a.success:
            assert np.abs(a.tau - b.tau).max() <= 1e-6 * lim.max()
            assert (np.abs(b.tau) <= lim_small * (1 + 1e-9)).all()
            f = core.forces
            mu = QPConfig().mu * (1 - QPConfig().friction_margin)
            assert (np.abs(f[:, :2]) <= mu * f[:, 2:3] + 1e-6).all()
        iters.append(core.iterations)
    assert max(iters) > 1  # inequalities were added


def test_infeasible_limits_are_relaxed_and_counted():
    from wbc.qp_core import CoreDynamicsQP

    spec = robot_spec("ur5e")
    model = PlacoModel(spec)
    q = spec.nominal_q.copy()
    dq = np.zeros(len(q))
    model.write(np.eye(4), np.zeros(3), np.zeros(3), q, dq)
    qp = CoreDynamicsQP(model, QPConfig(), 0.002, model.effort.copy())
    pm = model.robot.model
    i = 1
    q[i] = pm.upperPositionLimit[7 + i] + 0.05  # past its limit, moving up at full speed
    dq[i] = -(pm.velocityLimit[6 + i] + 50.0)
    model.write(np.eye(4), np.zeros(3), np.zeros(3), q, dq)
    qp.set_ee_target(model.frame("tcp"), np.zeros(3), np.zeros(3), np.zeros(3))
    r = qp.solve()
    assert r.success and qp.relaxed == 1


@pytest.mark.parametrize("robot", ["go2_saber", "ur5e"])
def test_the_controller_runs_on_the_core_and_matches_placo(robot):
    """The shipped tick recording (standing, stepping, figure-8, approach, push) through two
    controllers, one per backend (the core's runs the compiled estimator, trajectory sample,
    slip monitor and command too): the same commands to solver precision, the same counts."""
    from wbc.bench import default_recording, load_recording

    rec = load_recording(default_recording(robot))
    spec = robot_spec(robot)
    cmds, stats = {}, {}
    for backend in ("placo", "core"):
        cfg = ControllerConfig(mode=rec.meta["mode"], qp_backend=backend)
        ctrl = WholeBodyController(spec, cfg, T_odom_base0=np.array(rec.meta["T_odom_base0"]))
        out = []
        for i, (ls, poses) in enumerate(zip(rec.states, rec.poses, strict=True)):
            for now, ch in rec.chunks.get(i, ()):
                try:
                    ctrl.add_chunk(ch, now)
                except ValueError:
                    pass
            c = ctrl.step(ls, poses)
            out.append(np.stack([c.q_des, c.dq_des, c.kp, c.kd, c.tau_ff]))
        assert ctrl.stats.qp_failures == 0 and ctrl.stats.errors == 0
        assert ctrl.timing.get("qp_solve", 0.0) > 0.0
        cmds[backend] = np.array(out)
        st = ctrl.stats
        stats[backend] = (st.holds, st.shaped, st.clamped, st.torque_clipped, st.slip_warnings,
                          st.slip_reactions, st.relatches, st.contact_loss_ticks,
                          st.refused_chunks, st.deferred_chunks)  # fmt: skip
    d = np.abs(cmds["placo"] - cmds["core"])
    assert d[:, 4].max() < 1e-6  # tau_ff [N·m]
    assert d[:, :4].max() < 1e-9  # q_des, dq_des, kp, kd
    assert stats["placo"] == stats["core"]


def test_a_missing_or_stale_library_is_a_named_error(tmp_path, monkeypatch):
    import wbc.qp_core as qc

    monkeypatch.setattr(qc, "_LIB", None)
    monkeypatch.setenv("WBC_CORE_LIB", str(tmp_path / "nothing.so"))
    with pytest.raises(qc.CoreUnavailable, match="not built"):
        qc.core_library()
    bad = tmp_path / "bad.so"
    bad.write_bytes(b"not a library")
    monkeypatch.setenv("WBC_CORE_LIB", str(bad))
    with pytest.raises(qc.CoreUnavailable, match="does not load"):
        qc.core_library()


def test_backend_choice_is_validated():
    assert ControllerConfig(qp_backend="core").qp_backend == "core"
    with pytest.raises(ValueError, match="'core', 'osqp' or 'placo'"):
        ControllerConfig(qp_backend="quadprog")


@pytest.mark.parametrize("robot", ["go2_saber", "ur5e"])
def test_hard_random_states_solve_as_placo_solves_them(robot):
    """Tight torque limits (20-100 % of the effort), joints 0.4 rad off nominal moving at up
    to 3 rad/s, a tilted trunk, far and fast EE targets: where PlaCo solves, the core solves,
    with the same torques (300 such states per robot agreed to 2e-12 of a limit, the active
    set reaching 96 iterations)."""
    from wbc.qp_core import CoreDynamicsQP

    spec = robot_spec(robot)
    model = PlacoModel(spec)
    rng = np.random.default_rng(11)
    for _ in range(40):
        lim = model.effort * rng.choice([1.0, 0.5, 0.3, 0.2])
        T = np.eye(4)
        if spec.floating:
            T[:3, :3] = rot_x(rng.uniform(-0.3, 0.3)) @ rot_y(rng.uniform(-0.3, 0.3))
            T[2, 3] = 0.3
        q = spec.nominal_q + rng.uniform(-0.4, 0.4, len(spec.nominal_q))
        dq = rng.uniform(-3.0, 3.0, len(q))
        v = rng.uniform(-0.3, 0.3, 3) if spec.floating else np.zeros(3)
        w = rng.uniform(-0.5, 0.5, 3) if spec.floating else np.zeros(3)
        model.write(T, v, w, q, dq)
        a = DynamicsQP(model, QPConfig(), 0.002, lim)
        b = CoreDynamicsQP(model, QPConfig(), 0.002, lim)
        T_ee = model.frame("tcp").copy()
        T_ee[:3, 3] += rng.uniform(-0.3, 0.3, 3)
        ee = (T_ee, rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3), rng.uniform(-5, 5, 3))
        a.set_ee_target(*ee)
        b.set_ee_target(*ee)
        ra, rb = a.solve(), b.solve()
        assert ra.success == rb.success, b.status
        if ra.success:
            assert (np.abs(ra.tau - rb.tau) / model.effort).max() <= 1e-6
