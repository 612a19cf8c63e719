"""The MJCF and the URDF of each robot describe the same robot."""

from __future__ import annotations

import importlib.util

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from legs_f2f.models import build as model_build
from legs_f2f.models import gripper
from legs_f2f.models.saber import SABER, VENDOR_JOINT_SPEED, VENDOR_LIMITS
from legs_f2f.sim.robots import ROBOTS, robot_spec
from wbc.se3 import quat_to_mat, quat_wxyz_to_xyzw, rotation_angle

N_CONFIGS = 500


def _models(name):
    spec = robot_spec(name)
    mj = mujoco.MjModel.from_xml_path(str(spec.mjcf))
    root = pin.JointModelFreeFlyer() if spec.floating else None
    pm = (
        pin.buildModelFromUrdf(str(spec.urdf), root)
        if root
        else pin.buildModelFromUrdf(str(spec.urdf))
    )
    return spec, mj, pm


@pytest.mark.skipif(
    importlib.util.find_spec("example_robot_data") is None and not model_build.ROBOTS_DIR.exists(),
    reason="no vendor data",
)
def test_committed_models_are_generated():
    try:
        files = model_build.generated()
    except model_build.go2_saber.DescriptionError as e:  # example-robot-data missing
        pytest.skip(str(e))
    for rel, text in files.items():
        committed = (model_build.ROBOTS_DIR / rel).read_text()
        assert model_build.same_model_text(committed, text), f"{rel} is out of date"


def test_model_text_comparison_tolerates_last_digits_only():
    same = model_build.same_model_text
    a = '<inertia ixx="0.0006512797619047619" ixy="0" mass="0.7" />'
    assert same(a, a.replace("0.0006512797619047619", "0.000651279761904762"))
    assert not same(a, a.replace("0.0006512797619047619", "0.0006512797"))  # a real change
    assert not same(a, a.replace('mass="0.7"', 'mass="0.8"'))
    assert not same(a, a.replace("ixy", "ixz"))


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_joint_names_order_and_limits_agree(name):
    spec, mj, pm = _models(name)
    first = 2 if spec.floating else 1
    pin_names = list(pm.names)[first:]
    mj_names = [mj.joint(i).name for i in range(mj.njnt) if mj.jnt_type[i] != 0]
    assert pin_names == mj_names == list(spec.joint_names)
    off = 7 if spec.floating else 0
    voff = 6 if spec.floating else 0
    for k, jn in enumerate(mj_names):
        j = mj.joint(jn)
        lo, hi = j.range
        assert pm.lowerPositionLimit[off + k] == pytest.approx(lo, abs=1e-12)
        assert pm.upperPositionLimit[off + k] == pytest.approx(hi, abs=1e-12)
        a = mj.actuator(jn)
        assert a.ctrlrange[1] == pytest.approx(pm.effortLimit[voff + k], abs=1e-12)
        assert spec.effort_limits[k] == pytest.approx(a.ctrlrange[1])
        assert spec.velocity_limits[k] == pytest.approx(pm.velocityLimit[voff + k])


def _mj_inertia(mj, b):
    r = quat_to_mat(mj.body_iquat[b])
    return mj.body_mass[b], mj.body_ipos[b].copy(), r @ np.diag(mj.body_inertia[b]) @ r.T


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_mass_and_every_link_inertia_agree(name):
    spec, mj, pm = _models(name)
    pdata = pm.createData()
    total_pin = pin.computeTotalMass(pm, pdata) + pm.inertias[0].mass
    assert sum(mj.body_mass) == pytest.approx(total_pin, abs=1e-9)
    for jid in range(1, pm.njoints):
        jn = pm.names[jid]
        b = mj.body(spec.root_body).id if jn == "root_joint" else mj.joint(jn).bodyid[0]
        m, c, inertia = _mj_inertia(mj, b)
        pi = pm.inertias[jid]
        assert pi.mass == pytest.approx(m, abs=1e-9), jn
        np.testing.assert_allclose(pi.lever, c, atol=1e-9, err_msg=jn)
        np.testing.assert_allclose(pi.inertia, inertia, atol=1e-9, err_msg=jn)


def _random_q(rng, spec, mj):
    qpos = np.zeros(mj.nq)
    off = 0
    if spec.floating:
        qpos[:3] = rng.uniform(-1, 1, 3)
        q = rng.normal(size=4)
        qpos[3:7] = q / np.linalg.norm(q)
        off = 7
    for k, jn in enumerate(spec.joint_names):
        lo, hi = mj.joint(jn).range
        qpos[off + k] = rng.uniform(lo, hi)
    return qpos


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_frames_agree_over_random_configurations(name):
    spec, mj, pm = _models(name)
    md = mujoco.MjData(mj)
    pdata = pm.createData()
    rng = np.random.default_rng(0)
    frames = [f for f in spec.frames if pm.existFrame(f)]
    assert {"tcp", "cam"} <= set(frames)
    worst_p, worst_r = 0.0, 0.0
    for _ in range(N_CONFIGS):
        qpos = _random_q(rng, spec, mj)
        md.qpos[:] = qpos
        mujoco.mj_kinematics(mj, md)
        q = qpos.copy()
        if spec.floating:
            q[3:7] = quat_wxyz_to_xyzw(qpos[3:7])
        pin.framesForwardKinematics(pm, pdata, q)
        for f in frames:
            s = mj.site(f).id
            oMf = pdata.oMf[pm.getFrameId(f)]
            worst_p = max(worst_p, np.max(np.abs(oMf.translation - md.site_xpos[s])))
            worst_r = max(worst_r, rotation_angle(oMf.rotation, md.site_xmat[s].reshape(3, 3)))
    assert worst_p < 1e-6 and worst_r < 1e-6, (worst_p, worst_r)


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_wrist_camera_sits_at_t_tcp_cam(name):
    spec, mj, _ = _models(name)
    md = mujoco.MjData(mj)
    mujoco.mj_kinematics(mj, md)
    t = {}
    for f in ("tcp", "cam"):
        s = mj.site(f).id
        t[f] = np.eye(4)
        t[f][:3, :3] = md.site_xmat[s].reshape(3, 3)
        t[f][:3, 3] = md.site_xpos[s]
    np.testing.assert_allclose(np.linalg.inv(t["tcp"]) @ t["cam"], gripper.T_TCP_CAM, atol=1e-9)
    # The MuJoCo camera looks along the OpenCV frame's +z.
    cam = mj.camera("wrist_cam").id
    mujoco.mj_forward(mj, md)
    look = -md.cam_xmat[cam].reshape(3, 3)[:, 2]
    np.testing.assert_allclose(look, t["cam"][:3, 2], atol=1e-9)


def test_saber_numbers():
    spec, mj, _ = _models("go2_saber")
    for k in range(6):
        j = mj.joint(f"arm_j{k + 1}")
        np.testing.assert_allclose(j.range, VENDOR_LIMITS[k])
    assert spec.velocity_limits[spec.joint_names.index("arm_j1")] == VENDOR_JOINT_SPEED
    assert 0.6 <= SABER.reach <= 0.7
    assert 3.0 <= SABER.mass <= 4.0
    stroke = sum(mj.joint(j).range[1] for j in gripper.FINGER_JOINTS)
    assert stroke == pytest.approx(0.08)


def test_go2_vendor_numbers():
    spec, mj, _ = _models("go2_saber")
    for leg in ("FL", "FR", "RL", "RR"):
        assert mj.actuator(f"{leg}_hip_joint").ctrlrange[1] == pytest.approx(23.7)
        assert mj.actuator(f"{leg}_thigh_joint").ctrlrange[1] == pytest.approx(23.7)
        assert mj.actuator(f"{leg}_calf_joint").ctrlrange[1] == pytest.approx(45.43)
        g = mj.geom(f"{leg}_foot")
        assert g.type == mujoco.mjtGeom.mjGEOM_SPHERE and g.size[0] == pytest.approx(0.022)
    md = mujoco.MjData(mj)
    mujoco.mj_kinematics(mj, md)
    arm = md.site_xpos[mj.site("arm_base").id] - md.xpos[mj.body("base").id]
    np.testing.assert_allclose(arm, [0.085, 0.0, 0.094], atol=1e-12)


def test_ur5e_dh_kinematics():
    """Flange pose from the DH chain equals the model's, with the official parameters."""
    from legs_f2f.models import ur5e

    spec, mj, pm = _models("ur5e")
    pdata = pm.createData()
    rng = np.random.default_rng(1)
    for _ in range(50):
        th = rng.uniform(-np.pi, np.pi, 6)
        t = np.eye(4)
        for i in range(6):
            c, s = np.cos(th[i]), np.sin(th[i])
            rz = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
            t = t @ rz @ ur5e.dh(i)
        q = np.zeros(pm.nq)
        q[:6] = th
        pin.framesForwardKinematics(pm, pdata, q)
        tcp = pdata.oMf[pm.getFrameId("tcp")]
        expected = t[:3, 3] + t[:3, 2] * gripper.TCP_OFFSET
        np.testing.assert_allclose(tcp.translation, expected, atol=1e-9)
        np.testing.assert_allclose(tcp.rotation[:, 2], t[:3, 2], atol=1e-9)


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_placo_loads_the_urdf(name):
    import placo

    spec = robot_spec(name)
    robot = placo.RobotWrapper(str(spec.urdf), placo.Flags.ignore_collisions)
    assert tuple(robot.joint_names()) == spec.joint_names
    robot.update_kinematics()
    _, _, pm = _models(name)
    pdata = pm.createData()
    q = pin.neutral(pm)
    pin.framesForwardKinematics(pm, pdata, q)
    tcp = pdata.oMf[pm.getFrameId("tcp")].homogeneous
    # PlaCo puts a free-flyer (at the identity here) under fixed-base robots too.
    np.testing.assert_allclose(robot.get_T_world_frame("tcp"), tcp, atol=1e-9)
