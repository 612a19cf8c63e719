"""The compiled estimator tick gives the Python estimator's estimates (wbc.estimator_core)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wbc.bench import default_recording, load_recording
from wbc.estimator import EstimatorConfig, EstimatorError, StateEstimator
from wbc.robots import robot_spec


@pytest.fixture(scope="module", autouse=True)
def core_built():
    import wbc.core

    return wbc.core.ensure()


def _pair(config=None):
    from wbc.estimator_core import CompiledStateEstimator

    spec = robot_spec("go2_saber")
    return StateEstimator(spec, config), CompiledStateEstimator(spec, config)


@pytest.mark.parametrize(
    "config",
    [None, EstimatorConfig(pose_spread_s=0.05, pose_yaw_gain=0.2)],
    ids=["default", "spread-corrections"],
)
def test_the_shipped_recording_gives_the_same_estimates(config):
    """Every tick of the Go2 recording (standing, stepping, figure-8, approach, a push; the
    pose sensor's 359 delayed readings among them) through both: the same pose, velocity,
    angular velocity and contacts to rounding."""
    rec = load_recording(default_recording("go2_saber"))
    a, b = _pair(config)
    T0 = np.array(rec.meta["T_odom_base0"])
    a.reset(T0)
    b.reset(T0)
    worst = 0.0
    for ls, poses in zip(rec.states, rec.poses, strict=True):
        ea, eb = a.update(ls, tuple(poses)), b.update(ls, tuple(poses))
        assert eb.t == ea.t
        worst = max(
            worst,
            float(np.abs(ea.T_odom_base - eb.T_odom_base).max()),
            float(np.abs(ea.v_base - eb.v_base).max()),
            float(np.abs(ea.w_base - eb.w_base).max()),
        )
        assert (a.contacts == b.contacts).all()
    assert worst <= 1e-12, worst
    assert a.n_measurements_used == b.n_measurements_used > 300
    assert b.yaw_offset == pytest.approx(a.yaw_offset, abs=1e-12)


def test_bad_input_is_refused_as_the_python_estimator_refuses_it():
    rec = load_recording(default_recording("go2_saber"))
    a, b = _pair()
    for est in (a, b):
        with pytest.raises(EstimatorError, match="before reset"):
            est.update(rec.states[0])
        est.reset(np.array(rec.meta["T_odom_base0"]))
        est.update(rec.states[0])
    ls = rec.states[1]
    bad = {
        "non-finite": dataclasses.replace(ls, dq=np.r_[np.nan, ls.dq[1:]]),
        "imu_quat": dataclasses.replace(ls, imu_quat=np.zeros(4)),
        "non-decreasing": dataclasses.replace(ls, t=ls.t - 1.0),
    }
    for what, x in bad.items():
        for est in (a, b):
            with pytest.raises(EstimatorError, match=what):
                est.update(x)
    # nothing moved: the next good tick agrees
    ea, eb = a.update(ls), b.update(ls)
    assert np.abs(ea.T_odom_base - eb.T_odom_base).max() <= 1e-12


def test_a_clock_jump_resyncs_both_alike():
    rec = load_recording(default_recording("go2_saber"))
    cfg = EstimatorConfig(resync_ticks=3)
    a, b = _pair(cfg)
    T0 = np.array(rec.meta["T_odom_base0"])
    for est in (a, b):
        est.reset(T0)
    for ls in rec.states[:50]:
        a.update(ls)
        b.update(ls)
    jumped = [dataclasses.replace(ls, t=ls.t + 100.0) for ls in rec.states[50:60]]
    for est in (a, b):
        for k, ls in enumerate(jumped):
            if k < 2:
                with pytest.raises(EstimatorError):
                    est.update(ls)
            else:
                est.update(ls)
    assert a.n_resyncs == b.n_resyncs == 1
    ea, eb = a.update(jumped[-1]), b.update(jumped[-1])
    assert np.abs(ea.T_odom_base - eb.T_odom_base).max() <= 1e-12


def test_the_controller_runs_the_compiled_estimator_with_the_core():
    from wbc.controller import ControllerConfig, WholeBodyController
    from wbc.estimator_core import CompiledStateEstimator

    go2 = WholeBodyController("go2_saber", ControllerConfig(qp_backend="core"))
    assert isinstance(go2.estimator, CompiledStateEstimator)
    placo = WholeBodyController("go2_saber", ControllerConfig(qp_backend="placo"))
    assert type(placo.estimator) is StateEstimator
    ur = WholeBodyController("ur5e", ControllerConfig(qp_backend="core"))
    assert type(ur.estimator) is StateEstimator  # a fixed base estimates nothing per tick
