"""wbc.frames: the transform chain against se3 axioms, MuJoCo site poses and the model constants."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

import wbc.frames
from legs_f2f.models.go2_saber import T_BASE_ARM_BASE
from legs_f2f.models.gripper import T_TCP_CAM
from wbc.frames import FramesError, RobotFrames, base_velocity_world_to_body
from wbc.protocol import LowState
from wbc.robots import ROBOTS, robot_spec
from wbc.se3 import inv_T, make_T, quat_to_mat, quat_xyzw_to_wxyz, so3_exp


@pytest.fixture(scope="module", params=ROBOTS)
def frames(request) -> RobotFrames:
    return RobotFrames(robot_spec(request.param))


def _random_q(spec, rng: np.random.Generator) -> np.ndarray:
    lo, hi = spec.position_limits[:, 0], spec.position_limits[:, 1]
    lo, hi = np.maximum(lo, -3.0), np.minimum(hi, 3.0)
    return rng.uniform(lo, hi)


def _random_T(rng: np.random.Generator) -> np.ndarray:
    return make_T(so3_exp(rng.normal(size=3)), rng.normal(size=3))


def test_all_is_true():
    for name in wbc.frames.__all__:
        assert hasattr(wbc.frames, name)


def test_constants_equal_the_model_constants():
    go2 = RobotFrames(robot_spec("go2_saber"))
    np.testing.assert_allclose(go2.T_base_arm_base, T_BASE_ARM_BASE, atol=1e-12)
    np.testing.assert_allclose(go2.T_tcp_cam, T_TCP_CAM, atol=1e-12)
    ur = RobotFrames(robot_spec("ur5e"))
    np.testing.assert_allclose(ur.T_base_arm_base, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(ur.T_tcp_cam, T_TCP_CAM, atol=1e-12)
    with pytest.raises(ValueError):
        go2.T_tcp_cam[0, 3] = 1.0  # read-only


def test_chain_composes(frames: RobotFrames):
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = _random_q(frames.spec, rng)
        T_ob = _random_T(rng)
        T_bt = frames.T_base_tcp(q)
        np.testing.assert_allclose(
            T_bt, frames.T_base_arm_base @ frames.T_arm_base_tcp(q), atol=1e-12
        )
        np.testing.assert_allclose(frames.T_odom_tcp(T_ob, q), T_ob @ T_bt, atol=1e-12)
        np.testing.assert_allclose(
            frames.T_odom_cam(T_ob, q), frames.T_odom_tcp(T_ob, q) @ frames.T_tcp_cam, atol=1e-12
        )
        # Round trip: odom -> tcp -> odom.
        np.testing.assert_allclose(
            inv_T(frames.T_odom_tcp(T_ob, q)) @ T_ob @ T_bt, np.eye(4), atol=1e-10
        )
        r = T_bt[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)


def test_robot_state_reports_the_chain_and_the_finger_sum(frames: RobotFrames):
    rng = np.random.default_rng(3)
    spec = frames.spec
    n = len(spec.joint_names)
    q = _random_q(spec, rng)
    T = _random_T(rng)
    ls = LowState(t=1.25, joint_names=spec.joint_names, q=q, dq=np.zeros(n), tau=np.zeros(n))
    st = frames.robot_state(ls, T)
    assert st.t == 1.25 and st.joint_names == spec.joint_names
    np.testing.assert_allclose(st.T_odom_tcp, T @ frames.T_base_tcp(q), atol=1e-12)
    np.testing.assert_array_equal(st.T_odom_base, T)
    np.testing.assert_array_equal(st.q, q)
    assert st.gripper_width == pytest.approx(
        sum(q[spec.joint_names.index(j)] for j in spec.gripper_joints)
    )


@pytest.mark.parametrize("name", ROBOTS)
def test_agrees_with_mujoco_sites(name):
    spec = robot_spec(name)
    fr = RobotFrames(spec)
    m = mujoco.MjModel.from_xml_path(str(spec.mjcf))
    d = mujoco.MjData(m)
    qadr = [m.joint(j).qposadr[0] for j in spec.joint_names]
    root = m.body(spec.root_body).id
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = _random_q(spec, rng)
        d.qpos[qadr] = q
        if spec.floating:
            d.qpos[0:3] = rng.normal(size=3)
            quat = rng.normal(size=4)
            d.qpos[3:7] = quat / np.linalg.norm(quat)
        mujoco.mj_kinematics(m, d)
        T_wb = make_T(d.xmat[root].reshape(3, 3), d.xpos[root])

        def site(n):
            s = m.site(n).id
            return make_T(d.site_xmat[s].reshape(3, 3), d.site_xpos[s])

        np.testing.assert_allclose(fr.T_odom_tcp(T_wb, q), site("tcp"), atol=1e-9)
        np.testing.assert_allclose(fr.T_odom_cam(T_wb, q), site("cam"), atol=1e-9)
        if spec.floating:
            np.testing.assert_allclose(T_wb @ fr.T_base_arm_base, site("arm_base"), atol=1e-9)
            np.testing.assert_allclose(T_wb @ fr.T_base_imu, site("imu"), atol=1e-9)
            feet_w = (T_wb[:3, :3] @ fr.foot_positions_base(q).T).T + T_wb[:3, 3]
            for k, foot in enumerate(spec.feet):
                np.testing.assert_allclose(feet_w[k], site(foot)[:3, 3], atol=1e-9)
        else:
            assert fr.foot_positions_base(q).shape == (0, 3)


def test_pin_q_and_velocity_conversion_against_mujoco():
    spec = robot_spec("go2_saber")
    fr = RobotFrames(spec)
    m = mujoco.MjModel.from_xml_path(str(spec.mjcf))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(2)
    qadr = [m.joint(j).qposadr[0] for j in spec.joint_names]
    vadr = [m.joint(j).dofadr[0] for j in spec.joint_names]
    quat = rng.normal(size=4)
    d.qpos[0:3], d.qpos[3:7] = rng.normal(size=3), quat / np.linalg.norm(quat)
    d.qpos[qadr] = _random_q(spec, rng)
    d.qvel[:] = rng.normal(size=m.nv)
    mujoco.mj_forward(m, d)
    T_wb = make_T(quat_to_mat(d.qpos[3:7]), d.qpos[0:3])
    q = fr.pin_q(T_wb, d.qpos[qadr])
    np.testing.assert_allclose(quat_xyzw_to_wxyz(q[3:7]), d.qpos[3:7], atol=1e-12)
    np.testing.assert_allclose(fr.joints_from_pin(q), d.qpos[qadr], atol=0)
    twist = base_velocity_world_to_body(T_wb, d.qvel[0:3], d.qvel[3:6])
    v = fr.pin_v(twist[:3], twist[3:], d.qvel[vadr])
    np.testing.assert_allclose(fr.joints_from_pin(v, velocity=True), d.qvel[vadr], atol=0)
    # MuJoCo's body-frame velocity of the base = Pinocchio's root joint velocity.
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_XBODY, m.body("base").id, vel, 1)
    pin.forwardKinematics(fr.model, fr.data, q, v)
    np.testing.assert_allclose(fr.data.v[1].linear, vel[3:], atol=1e-9)
    np.testing.assert_allclose(fr.data.v[1].angular, vel[:3], atol=1e-9)
    # And the TCP's world velocity agrees too.
    tcp = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, m.site("tcp").id, tcp, 0)
    vt = pin.getFrameVelocity(
        fr.model, fr.data, fr.model.getFrameId("tcp"), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    )
    np.testing.assert_allclose(vt.linear, tcp[3:], atol=1e-9)


def test_feet_kinematics_matches_finite_differences():
    spec = robot_spec("go2_saber")
    fr = RobotFrames(spec)
    rng = np.random.default_rng(3)
    q = spec.nominal_q + 0.2 * rng.normal(size=len(spec.joint_names))
    dq, w = rng.normal(size=len(q)), rng.normal(size=3)
    p, v = fr.feet_kinematics_base(q, dq, w)
    h = 1e-6
    fd = (fr.foot_positions_base(q + h * dq) - fr.foot_positions_base(q - h * dq)) / (2 * h)
    np.testing.assert_allclose(p, fr.foot_positions_base(q), atol=1e-12)
    np.testing.assert_allclose(v, np.cross(w, p) + fd, atol=1e-7)


def test_bad_input_is_refused(frames: RobotFrames):
    nj = len(frames.spec.joint_names)
    with pytest.raises(FramesError, match="q_joints"):
        frames.T_base_tcp(np.zeros(nj + 1))
    with pytest.raises(FramesError, match="dq_joints"):
        frames.pin_v(np.zeros(3), np.zeros(3), np.zeros(nj - 1))
    with pytest.raises(FramesError, match="R_world_base"):
        base_velocity_world_to_body(np.eye(2), np.zeros(3), np.zeros(3))
    if frames.spec.floating:
        with pytest.raises(FramesError, match="T_odom_base"):
            frames.pin_q(np.eye(3), np.zeros(nj))
