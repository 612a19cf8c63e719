"""wbc.bench: a tick recording replays the controller's closed loop bit for bit without a
simulator, a changed input changes the commands, and bad recordings are named errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wbc.bench import (
    Recording,
    RecordingError,
    TickRecorder,
    bench,
    default_recording,
    load_recording,
    main,
    replay,
)
from wbc.controller import ControllerConfig, WholeBodyController
from wbc.messages import EEChunk
from wbc.mock_robot import MockRobot
from wbc.robots import robot_spec


def _record(path, ticks: int = 300):
    """The UR5e controller driving the protocol's double, a chunk moving 2 cm at tick 20."""
    spec = robot_spec("ur5e")
    cfg = ControllerConfig()
    robot = MockRobot(spec.joint_names, spec.effort_limits, spec.nominal_q)
    ctrl = WholeBodyController(spec, cfg, T_odom_base0=np.eye(4))
    rec = TickRecorder("ur5e", cfg, np.eye(4))
    for i in range(ticks):
        ls = robot.read()
        if i == 20:
            T = ctrl.model.frame("tcp").copy()
            Ts = np.stack([T] * 16)
            Ts[:, 0, 3] += np.linspace(0.0, 0.02, 16)
            ch = EEChunk(
                seq=0,
                timestamps=ls.t + 0.02 * np.arange(1, 17),
                T_odom_tcp=Ts,
                gripper_width=np.full(16, 0.04),
            )
            rec.chunk(ch, ls.t)
            ctrl.add_chunk(ch, ls.t)
        cmd = ctrl.step(ls, ())
        rec.tick(ls, (), cmd)
        robot.write(cmd)
        robot.step(cfg.control_dt)
    return rec.save(path, source="test")


def test_replay_reproduces_the_recorded_commands_and_a_changed_state_does_not(tmp_path):
    rec = load_recording(_record(tmp_path / "ticks.npz"))
    assert rec.robot == "ur5e" and len(rec.states) == 300
    assert sum(map(len, rec.chunks.values())) == 1
    import gc

    r = replay(rec)  # the collector frozen while ticking, as wbc.serve runs, then live again
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert r["commands_match"] is True and r["refused"] == 0 and r["qp_failures"] == 0
    assert replay(rec, gc_frozen=False)["commands_match"] is True
    assert r["tick_us"].shape == (300,) and (r["tick_us"] > 0).all()
    qp = r["terms_us"]["qp"][50:]
    assert (r["terms_us"]["qp_solve"][50:] <= qp).all() and (qp < r["tick_us"][50:]).all()
    # one joint reading moved by 1 µrad at tick 150: the commands differ from there on
    states = list(rec.states)
    ls = states[150]
    states[150] = dataclasses.replace(ls, q=ls.q + np.r_[1e-6, np.zeros(ls.q.size - 1)])
    assert replay(dataclasses.replace(rec, states=states))["commands_match"] is False
    # another configuration is timed, not compared
    other = dataclasses.replace(ControllerConfig(), damping_kd=0.02)
    assert replay(rec, other)["commands_match"] is None
    out = bench(rec, repeats=2, warmup=10)
    assert out["ticks"] == 300 and len(out["repeats"]) == 2 and out["commands_match"] is True
    assert 0 < out["tick_us"]["p50"] <= out["tick_us"]["p99"]


@pytest.mark.parametrize("robot", ["go2_saber", "ur5e"])
def test_the_shipped_recordings_replay_without_a_qp_failure(robot):
    rec = load_recording(default_recording(robot))
    assert rec.robot == robot and rec.meta["default_config"]
    assert len(rec.states) > 2000 and rec.chunks
    if robot == "go2_saber":
        assert sum(map(len, rec.poses)) > 100  # the pose sensor's readings are replayed too
    r = replay(rec)
    assert r["qp_failures"] == 0 and r["commands_match"] in (True, False)


def test_bad_recordings_are_named_errors(tmp_path, capsys):
    with pytest.raises(RecordingError, match="no tick recording.*--record"):
        load_recording(tmp_path / "none.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(RecordingError, match="not a readable tick recording"):
        load_recording(tmp_path / "other.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(RecordingError, match="not a readable tick recording"):
        load_recording(tmp_path / "junk.npz")
    with pytest.raises(RecordingError, match="nothing recorded"):
        TickRecorder("ur5e", ControllerConfig(), np.eye(4)).save(tmp_path / "empty.npz")
    path = _record(tmp_path / "ur5e.npz", ticks=60)
    assert main(["--robot", "go2_saber", "--recording", str(path)]) == 2
    assert "a recording of ur5e, not go2_saber" in capsys.readouterr().err
    rec = load_recording(path)
    bad = Recording(meta={**rec.meta, "control_dt": 0.001}, states=rec.states,
                    poses=rec.poses, chunks=rec.chunks)  # fmt: skip
    with pytest.raises(RecordingError, match="control_dt"):
        replay(bad)
    assert main(["--robot", "ur5e", "--recording", str(path), "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert "tick p50" in out and "identical to the recorded run's" in out and "goal" in out


def test_a_paced_replay_runs_in_real_time_and_gives_the_same_commands(tmp_path):
    """--pace sleep / spin: each tick at its slot of the controller's rate (wbc.serve's way
    of ticking), the commands unchanged; an unknown pace is refused."""
    import time

    rec = load_recording(_record(tmp_path / "r.npz", ticks=150))
    fast = replay(rec)
    for pace in ("sleep", "spin"):
        t0 = time.monotonic()
        r = replay(rec, pace=pace)
        assert time.monotonic() - t0 >= 0.95 * 150 * 0.002
        assert r["commands_match"] is True and fast["commands_match"] is True
    with pytest.raises(ValueError, match="pace"):
        bench(rec, repeats=1, pace="nap")
