"""Episodes on the scenes' own robots through the whole-body controller (legs_f2f.wbc_driver)."""

from __future__ import annotations

import contextlib
import json

import numpy as np
import pytest

from legs_f2f.episode import EpisodeConfig, make_driver, run_episode
from legs_f2f.experts import make_expert
from legs_f2f.floating_gripper import FloatingGripperDriver
from legs_f2f.scenes import make_scene
from legs_f2f.sim.__main__ import main
from legs_f2f.wbc_driver import WbcDriver, WbcDriverError
from wbc.controller import ChunkDeferred
from wbc.se3 import rotation_angle

NO_VIDEO = EpisodeConfig(record_video=False, tail_s=0.0)


def _clean(stats: dict, duration_s: float) -> None:
    """The controller really ran every tick, and never fell back."""
    assert stats["ticks"] == pytest.approx(duration_s / 0.002, abs=2)
    assert stats["qp_failures"] == 0 and stats["errors"] == 0
    assert stats["refused_chunks"] == 0 and stats["watchdog_timeouts"] == 0


def test_main_command_expert_runs_the_go2(tmp_path, capsys):
    """`python -m legs_f2f.sim carrot_handover --policy expert --episodes 1 --no-video`: the
    scene's own robot (the default policy, the shipped F2F-AP bundle, is tested in
    test_main_command.py)."""
    out = tmp_path / "carrot"
    argv = ["carrot_handover", "--policy", "expert", "--episodes", "1", "--no-video"]
    assert main([*argv, "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert (s["robot"], s["episodes"], s["success_rate"]) == ("go2_saber", 1, 1.0)
    assert s["episodes_detail"][0]["failure"] is None
    assert "success rate 1.00" in capsys.readouterr().out


def test_ur5e_catches_the_car():
    scene = make_scene("pullback_car")
    assert scene.robot == "ur5e"
    r = run_episode(scene, make_expert("pullback_car"), 0, NO_VIDEO)
    assert r.evaluation.success, r.evaluation
    _clean(r.controller_stats, r.duration_s)
    scene.close()


def test_go2_holds_the_tape_still_through_the_pull():
    """Seed 12 slipped (turned 3.0° under the pull) with the controller's default EE gains."""
    scene = make_scene("tape_measure_hold")
    r = run_episode(scene, make_expert("tape_measure_hold"), 12, NO_VIDEO)
    assert r.evaluation.success, r.evaluation
    assert r.evaluation.info["pull_rotation_deg"] < 2.0
    _clean(r.controller_stats, r.duration_s)
    scene.close()


def test_go2_estimate_and_drifting_odom():
    """On the Go2 odom drifts; the expert maps its world plan through the true drift at each
    chunk, and the driver's estimate tracks the truth mapped into odom."""
    scene = make_scene("carrot_handover")
    drv = make_driver(scene)
    assert isinstance(drv, WbcDriver) and drv.drifts
    with pytest.raises(WbcDriverError, match="reset"):
        drv.tick(0.0)
    scene.reset(5)
    drv.reset()
    expert = make_expert("carrot_handover")
    expert.reset(scene, T_odom_world=drv.T_odom_world_at)
    err = []
    for k in range(1500):  # 3 s
        t = scene.time
        if k % 50 == 0:
            chunk = expert.act(t)
            np.testing.assert_allclose(expert.T_odom_world, drv.T_odom_world_at(t))
            # The fast first reach can lift feet > 0.1 s: a safe reaction then defers chunks.
            with contextlib.suppress(ChunkDeferred):
                drv.add(chunk, t)
        drv.tick(t)
        scene.step()
        if k % 100 == 99:
            st = drv.robot_state()
            truth = drv.T_odom_world_at(scene.time) @ scene.tcp_pose()
            err.append(np.linalg.norm(st.T_odom_tcp[:3, 3] - truth[:3, 3]))
            assert rotation_angle(st.T_odom_tcp[:3, :3], truth[:3, :3]) < np.radians(3.0)
    assert max(err) < 0.03, err  # estimator error (slip, sensor latency), not drift
    assert np.linalg.norm(drv.T_world_odom_at(3.0)[:2, 3] - drv.T_world_odom_at(0.0)[:2, 3]) > 0
    assert 0.0 <= drv.width() <= 0.081
    _clean(
        {k: getattr(drv.stats, k) for k in ("qp_failures", "errors", "refused_chunks")}
        | {"ticks": 1500, "watchdog_timeouts": drv.stats.watchdog_timeouts},
        3.0,
    )
    scene.close()


def test_drivers_by_embodiment():
    g = make_scene("moving_banana", robot="gripper")
    assert isinstance(make_driver(g), FloatingGripperDriver)
    with pytest.raises(WbcDriverError, match="FloatingGripperDriver"):
        WbcDriver(g)
    g.close()
    u = make_scene("moving_banana")
    d = make_driver(u)
    u.reset(0)
    d.reset()
    assert not d.drifts
    np.testing.assert_array_equal(d.T_world_odom, np.eye(4))
    u.close()


def _flip_and_move_lag(controller=None) -> float:
    """Largest distance [m] of the UR5e's real TCP from the commanded chunk while the chunk
    turns the grasp by π about the tool axis and moves 0.4 m at 0.8 m/s (moving_banana seed
    0's first chunk: the expert's grasp yaw is 3.04 rad from the start pose),
    sent after the robot held its start pose, as in the runtime (the rate limiter is running)."""
    from legs_f2f.wbc_driver import WbcDriverConfig
    from wbc.messages import EEChunk
    from wbc.se3 import rot_z

    scene = make_scene("moving_banana")
    scene.reset(0)
    driver = WbcDriver(scene, WbcDriverConfig(controller=controller))
    driver.reset()
    for _ in range(10):  # holding the start pose (the runtime's first chunk comes later)
        driver.tick(scene.time)
        scene.step()
    T0 = scene.sim.truth().T_world_tcp
    ts = scene.time + 0.1 * np.arange(16)
    T = np.repeat(T0[None], 16, axis=0)
    T[:, :3, :3] = T0[:3, :3] @ rot_z(np.pi - 0.1)
    T[:, :3, 3] += np.minimum(0.08 * np.arange(16), 0.4)[:, None] * np.array([0.6, 0.8, 0.0])
    driver.add(EEChunk(seq=0, timestamps=ts, T_odom_tcp=T, gripper_width=np.zeros(16)), ts[0])
    lag = 0.0
    buf = driver.controller.trajectory
    for _ in range(750):
        t = scene.time
        driver.tick(t)
        scene.step()
        p = scene.sim.truth().T_world_tcp[:3, 3]
        lag = max(lag, float(np.linalg.norm(buf.evaluate(t).T[:3, 3] - p)))
    scene.close()
    return lag


def test_ur5e_follows_a_chunk_through_a_grasp_flip():
    """Regression: the trajectory buffer's default 6 rad/s rotation limit is twice the UR5e
    wrist's 3.14 rad/s; the QP swung the shoulder pan to turn the tool and left the TCP ~0.5 m
    behind the chunk (oracle on moving_banana acted on empty air). The UR5e's own limit
    (default_controller) keeps it within 0.2 m (0.17 m from the scene's start pose, the
    arm solved to put its tcp where the floating gripper starts)."""
    from legs_f2f.wbc_driver import UR5E_MAX_ANG_SPEED, default_controller
    from wbc.robots import robot_spec

    spec = robot_spec("ur5e")
    wrist = spec.velocity_limits[spec.index(spec.arm_joints)].min()
    assert default_controller("ur5e").trajectory.max_ang_speed == UR5E_MAX_ANG_SPEED < wrist
    assert _flip_and_move_lag() < 0.2
