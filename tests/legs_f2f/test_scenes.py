"""Scenes and experts: one smoke test per registered scene and robot, determinism, expert
success on fixed seeds with the floating gripper, and staged failures."""

from __future__ import annotations

import numpy as np
import pytest

from legs_f2f.episode import EpisodeConfig, run_episode
from legs_f2f.experts import EXPERTS, make_expert
from legs_f2f.experts.base import ExpertConfigError
from legs_f2f.scenes import FAILURES, SCENES, SceneConfigError, make_scene
from legs_f2f.scenes.carrot_handover import CarrotHandoverConfig
from legs_f2f.scenes.human_hand import HandConfig

CASES = [(n, r) for n, cls in SCENES.items() for r in cls.robots]
NO_VIDEO = EpisodeConfig(record_video=False, tail_s=0.0)


def test_registry_is_complete():
    assert set(SCENES) == {
        "carrot_handover",
        "tape_measure_hold",
        "hammer_handover",
        "pullback_car",
        "moving_banana",
        "rolling_bottle",
    }
    assert set(EXPERTS) == set(SCENES)
    for cls in SCENES.values():
        assert "gripper" in cls.robots


@pytest.mark.parametrize("name,robot", CASES)
def test_smoke(name, robot):
    scene = make_scene(name, robot=robot)
    scene.reset(seed=0)
    p0 = scene.target_pose()
    for _ in range(50):
        ev = scene.step()
    d = scene.data
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    assert scene.target_pose().shape == (4, 4) and scene.target_velocity().shape == (6,)
    assert np.isfinite(scene.target_pose()).all() and np.isfinite(p0).all()
    assert not ev.done or ev.failure in FAILURES
    truth = scene.sim.truth()
    assert scene.target in truth.objects
    assert scene.sim.masks("wrist_cam", (32, 32))[scene.target].shape == (32, 32)
    scene.close()


@pytest.mark.parametrize("name", list(SCENES))
def test_same_seed_same_episode(name):
    scene = make_scene(name, robot="gripper")
    runs = []
    for seed in (4, 4, 5):
        scene.reset(seed)
        traj = []
        for _ in range(10):
            scene.step(25)
            traj.append(scene.target_pose()[:3, 3].copy())
        runs.append(np.array(traj))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.allclose(runs[0], runs[2])


@pytest.mark.parametrize("name", list(SCENES))
def test_expert_succeeds(name):
    scene = make_scene(name, robot="gripper")
    expert = make_expert(name)
    for seed in (0, 1):
        r = run_episode(scene, expert, seed, NO_VIDEO)
        d = r.to_dict()
        assert d["success"], (name, seed, d, r.evaluation.info)
        assert d["failure"] is None and 0.0 < d["execution_time_s"] < scene.config.timeout_s


def test_dropped_carrot_is_a_failure():
    """The expert clamps the carrot; after the human lets go the fingers open: dropped."""
    scene = make_scene("carrot_handover", robot="gripper")
    expert = make_expert("carrot_handover")

    class Opens:
        period_s = expert.period_s

        def reset(self, s):
            expert.reset(s)

        def act(self, t):
            c = expert.act(t)
            if s_ref.hand.t_release is not None:
                object.__setattr__(c, "gripper_width", np.full(len(c), 0.08))
            return c

    s_ref = scene
    r = run_episode(scene, Opens(), 0, NO_VIDEO)
    assert not r.evaluation.success and r.evaluation.failure == "dropped"


def test_never_closing_is_missed():
    """A gripper that never closes: the human takes the carrot back."""
    cfg = CarrotHandoverConfig(hand=HandConfig(patience_s=(0.5, 0.6)))
    scene = make_scene("carrot_handover", robot="gripper", config=cfg)
    expert = make_expert("carrot_handover")

    class Open:
        period_s = expert.period_s

        def reset(self, s):
            expert.reset(s)

        def act(self, t):
            c = expert.act(t)
            object.__setattr__(c, "gripper_width", np.full(len(c), 0.08))
            return c

    r = run_episode(scene, Open(), 0, NO_VIDEO)
    assert r.evaluation.failure == "missed"


def test_bad_names_list_valid_ones():
    with pytest.raises(SceneConfigError, match="valid scenes: carrot_handover"):
        make_scene("nope")
    with pytest.raises(SceneConfigError, match="valid robots: go2_saber, gripper"):
        make_scene("carrot_handover", robot="ur5e")
    with pytest.raises(ExpertConfigError, match="experts exist for"):
        make_expert("nope")
    with pytest.raises(SceneConfigError):
        CarrotHandoverConfig(timeout_s=-1.0)
    with pytest.raises(SceneConfigError):
        CarrotHandoverConfig(handover_x=(0.6, 0.4))


@pytest.mark.parametrize(
    ("name", "robot"), [("carrot_handover", "go2_saber"), ("moving_banana", "ur5e")]
)
def test_arm_robots_start_where_the_floating_gripper_starts(name: str, robot: str) -> None:
    """The demonstrations (floating gripper) start at tcp_start; an arm robot starts its tcp
    there too, legs at their nominal angles, so a learned policy sees its first view."""
    from wbc.se3 import rotation_angle

    s = make_scene(name, robot=robot)
    try:
        s.reset(3)
        T = s.sim.truth().T_world_tcp
        T0 = type(s).tcp_start()
        assert np.linalg.norm(T[:3, 3] - T0[:3, 3]) < 5e-3
        assert np.degrees(rotation_angle(T[:3, :3], T0[:3, :3])) < 2.0
        q = s.sim.robot.read().q
        ends = ("hip_joint", "thigh_joint", "calf_joint")
        legs = [j for j in s.spec.joint_names if j.endswith(ends)]
        idx = s.spec.index(tuple(legs))
        np.testing.assert_allclose(q[idx], s.spec.nominal_q[idx], atol=1e-6)
        assert (robot == "go2_saber") == bool(legs)
    finally:
        s.close()


def test_an_unreachable_start_keeps_the_nominal_posture() -> None:
    from legs_f2f.scenes.base import arm_start_q

    s = make_scene("moving_banana", robot="ur5e")
    try:
        s.sim.reset(s.spec.nominal_q)
        far = type(s).tcp_start().copy()
        far[:3, 3] += np.array([3.0, 0.0, 0.0])  # 3 m beyond the UR5e's reach
        assert arm_start_q(s.spec, s.sim.truth().T_world_base, far) is None
    finally:
        s.close()


def test_the_hand_lets_go_only_of_an_object_held_between_the_fingers(monkeypatch) -> None:
    """Shut fingers whose pads brush the carrot (a close in front of it or beside it) do not
    hold it: the human keeps it. The same pad forces with the carrot between the fingers do."""
    from legs_f2f.scenes.contacts import MIN_HELD_OPENING

    s = make_scene("carrot_handover", robot="gripper")
    try:
        s.reset(0)
        c = s.contacts
        monkeypatch.setattr(type(c), "finger_forces", lambda self, data: (2.0, 2.0))
        adr = [s.model.joint(j).qposadr[0] for j in ("finger_left_joint", "finger_right_joint")]
        for half, held in ((0.0, False), (0.5 * MIN_HELD_OPENING - 1e-4, False), (0.012, True)):
            s.data.qpos[adr] = half
            assert c.opening(s.data) == pytest.approx(2 * half)
            assert c.holding(s.data)  # the pads press either way
            assert c.held_between(s.data) is held
        n = int(round(2 * HandConfig().confirm_s / s.sim.config.control_dt))
        for _ in range(n):  # twice confirm_s shut, pads on the carrot: the hand keeps it
            s.data.qpos[adr] = 0.0
            s.step()
            assert c.opening(s.data) < MIN_HELD_OPENING
        assert s.hand.phase.value != "released"
        for _ in range(n):  # the carrot between the fingers: it lets go
            s.data.qpos[adr] = 0.012
            s.step()
        assert s.hand.phase.value == "released"
    finally:
        s.close()
