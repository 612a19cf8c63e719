"""The MuJoCo backend of the protocol, cameras, masks, determinism and bad names."""

from __future__ import annotations

import numpy as np
import pytest

from legs_f2f.sim.backend import Simulation
from legs_f2f.sim.composer import ObjectSpec, SceneError, compose
from legs_f2f.sim.config import SimConfig, SimConfigError
from legs_f2f.sim.demo import arm_gravity, pd_hold
from wbc.protocol import LowCmd, ProtocolError
from wbc.robots import RobotSpecError, robot_spec


def _sim(name, objects=(), **cfg):
    config = SimConfig(**cfg)
    return Simulation(compose(name, objects, config=config), config)


def test_go2_stands_10s_under_joint_pd():
    spec = robot_spec("go2_saber")
    sim = _sim("go2_saber")
    sim.reset(spec.nominal_q)
    nominal = sim.truth().T_world_base[2, 3]  # feet on the floor at the nominal posture
    assert 0.26 < nominal < 0.32
    sim.robot.write(pd_hold(spec, tau_ff=arm_gravity(sim, spec)))
    heights, feet0 = [], None
    for k in range(5000):  # 10 s at 500 Hz
        sim.step()
        if k == 250:
            feet0 = _feet(sim)
        heights.append(sim.truth().T_world_base[2, 3])
    heights = np.array(heights)
    assert np.all(np.abs(heights[250:] - nominal) < 0.02), (heights.min(), heights.max())
    assert np.max(np.abs(_feet(sim) - feet0)) < 0.005  # no foot slides
    up = sim.truth().T_world_base[:3, 2]
    assert up[2] > np.cos(np.deg2rad(5.0))


def _feet(sim):
    return np.array(
        [
            sim.data.geom_xpos[sim.model.geom(f"{leg}_foot").id][:2].copy()
            for leg in ("FL", "FR", "RL", "RR")
        ]
    )


def test_ur5e_holds_a_pose():
    spec = robot_spec("ur5e")
    sim = _sim("ur5e")
    sim.reset(spec.nominal_q)
    tcp0 = sim.truth().T_world_tcp.copy()
    sim.robot.write(pd_hold(spec, tau_ff=arm_gravity(sim, spec)))
    sim.step(3000)
    tcp = sim.truth().T_world_tcp
    assert np.linalg.norm(tcp[:3, 3] - tcp0[:3, 3]) < 0.002
    assert tcp0[2, 3] > 0.75  # above the table top


def test_lowcmd_semantics_and_torque_clipping():
    spec = robot_spec("ur5e")
    sim = _sim("ur5e")
    sim.reset(spec.nominal_q)
    n = len(spec.joint_names)
    kp = np.full(n, 10.0)
    q_des = spec.nominal_q + 0.1
    cmd = LowCmd(
        joint_names=spec.joint_names,
        q_des=q_des,
        dq_des=np.zeros(n),
        kp=kp,
        kd=np.zeros(n),
        tau_ff=np.full(n, 0.5),
    )
    sim.robot.write(cmd)
    sim.step(1)
    st = sim.robot.read()
    # The first physics step applies tau = tau_ff + kp (q* - q) at the reset state.
    np.testing.assert_allclose(st.tau, np.minimum(0.5 + 10.0 * 0.1, spec.effort_limits))
    big = LowCmd(
        joint_names=spec.joint_names,
        q_des=q_des,
        dq_des=np.zeros(n),
        kp=kp,
        kd=np.zeros(n),
        tau_ff=np.full(n, 1e4),
    )
    sim.robot.write(big)
    sim.step(1)
    np.testing.assert_allclose(sim.robot.read().tau, spec.effort_limits)
    # Joints by name: a command for a subset leaves the others at zero torque.
    sub = LowCmd(
        joint_names=("elbow_joint",),
        q_des=np.zeros(1),
        dq_des=np.zeros(1),
        kp=np.zeros(1),
        kd=np.zeros(1),
        tau_ff=np.array([3.0]),
    )
    sim.robot.write(sub)
    sim.step(1)
    tau = sim.robot.read().tau
    assert tau[spec.joint_names.index("elbow_joint")] == 3.0 and np.count_nonzero(tau) == 1


def test_bad_commands_and_names_are_refused():
    sim = _sim("ur5e")
    with pytest.raises(ProtocolError, match="unknown joints"):
        sim.robot.write(LowCmd.zeros(("nope",)))
    with pytest.raises(ProtocolError, match="non-finite"):
        LowCmd(
            joint_names=("a",),
            q_des=np.array([np.nan]),
            dq_des=np.zeros(1),
            kp=np.zeros(1),
            kd=np.zeros(1),
            tau_ff=np.zeros(1),
        )
    with pytest.raises(ProtocolError, match=">= 0"):
        LowCmd(
            joint_names=("a",),
            q_des=np.zeros(1),
            dq_des=np.zeros(1),
            kp=-np.ones(1),
            kd=np.zeros(1),
            tau_ff=np.zeros(1),
        )
    with pytest.raises(RobotSpecError, match="valid robots: go2_saber, ur5e"):
        robot_spec("go3")
    with pytest.raises(SceneError, match="valid robots"):
        compose("spot")
    with pytest.raises(SceneError, match="duplicate"):
        compose("ur5e", (ObjectSpec(name="a"), ObjectSpec(name="a")))
    with pytest.raises(SceneError, match="taken by the robot"):
        compose("ur5e", (ObjectSpec(name="wrist_1_link"),))
    with pytest.raises(ValueError, match="unknown camera"):
        sim.render("top_cam")


def test_rates_must_be_whole_multiples_of_physics():
    SimConfig(physics_dt=0.001, control_dt=0.002, camera_dt=0.1)
    with pytest.raises(SimConfigError, match="whole multiple"):
        SimConfig(physics_dt=0.001, control_dt=0.0015)
    with pytest.raises(SimConfigError, match="whole multiple"):
        SimConfig(camera_dt=0.0333)


@pytest.mark.parametrize("name", ["go2_saber", "ur5e", "gripper"])
def test_cameras_and_masks(name):
    # A box in front of the gripper, in view of the wrist camera.
    sim = _sim(
        name, (ObjectSpec(name="box", size=(0.05, 0.05, 0.05), free=False),), image_size=(96, 128)
    )
    sim.reset(robot_spec(name).nominal_q if name != "gripper" else None)
    tcp = sim.truth().T_world_tcp
    sim.model.body_pos[sim.model.body("box").id] = tcp[:3, 3] + 0.25 * tcp[:3, 2]
    sim.data.mocap_pos[sim.model.body("box").mocapid[0]] = tcp[:3, 3] + 0.25 * tcp[:3, 2]
    sim.step(1)
    for cam in ("wrist_cam", "scene_cam"):
        img = sim.render(cam)
        assert img.shape == (96, 128, 3) and img.dtype == np.uint8
        assert img.std() > 5.0  # not a blank frame
    labels = sim.segment("wrist_cam")
    assert labels.shape == (96, 128)
    gripper = labels == -1
    assert gripper.mean() > 0.01, "the gripper fingers are visible in the wrist view"
    assert gripper[48:].mean() > gripper[:48].mean()  # fingers in the lower half
    masks = sim.masks("wrist_cam")
    assert set(masks) == {"box"} and masks["box"].mean() > 0.01
    assert masks["box"].dtype == bool and not np.any(masks["box"] & gripper)
    scene = sim.segment("scene_cam")
    assert (scene == 1).any() and (scene == -1).any()


def test_floating_gripper_follows_its_mocap_target():
    sim = _sim("gripper")
    sim.reset()
    p0 = sim.truth().T_world_tcp[:3, 3].copy()
    sim.data.mocap_pos[0] += np.array([0.1, 0.0, -0.05])
    sim.step(500)
    p1 = sim.truth().T_world_tcp[:3, 3]
    np.testing.assert_allclose(p1 - p0, [0.1, 0.0, -0.05], atol=0.003)


def test_same_seed_same_run_bit_for_bit():
    def run(seed):
        rng = np.random.default_rng(seed)
        spec = robot_spec("go2_saber")
        obj = ObjectSpec(
            name="ball",
            shape="sphere",
            size=(0.03,),
            pos=(0.5 + rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.5),
        )
        sim = _sim("go2_saber", (obj,))
        sim.reset(spec.nominal_q + rng.normal(0.0, 0.01, len(spec.nominal_q)))
        sim.robot.write(pd_hold(spec))
        sim.step(400)
        return sim.data.qpos.copy(), sim.render("wrist_cam", (64, 64))

    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


def test_ground_truth_is_apart_from_sensing():
    spec = robot_spec("go2_saber")
    sim = _sim(
        "go2_saber", (ObjectSpec(name="ball", shape="sphere", size=(0.03,), pos=(0.6, 0.0, 0.03)),)
    )
    sim.reset(spec.nominal_q)
    st = sim.robot.read()
    fields = set(vars(st))
    assert fields == {
        "t",
        "joint_names",
        "q",
        "dq",
        "tau",
        "imu_quat",
        "gyro",
        "accel",
        "foot_force",  # what the Go2's foot sensors give: contact normal forces
    }
    truth = sim.truth()
    assert set(truth.objects) == {"ball"} and truth.T_world_base.shape == (4, 4)
    sim.robot.write(pd_hold(spec))
    sim.step(500)  # settled on its feet: the accelerometer reads 1 g
    np.testing.assert_allclose(np.linalg.norm(sim.robot.read().accel), 9.81, atol=0.3)
    # ... and the feet carry the robot's weight.
    mass = float(np.sum(sim.model.body_mass) - sim.model.body("ball").mass[0])  # the robot
    weight = mass * 9.81
    assert sim.robot.read().foot_force.shape == (4,)
    assert abs(float(np.sum(sim.robot.read().foot_force)) - weight) < 0.1 * weight
