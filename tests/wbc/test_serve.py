"""python -m wbc.serve as a process: a standing Go2 + Saber played on loopback DDS by the test
(a DdsRobotSide publishing LowState at 500 Hz; no physics), a policy client on the chunk link.

Asserted: commands answer the states; RobotState comes up; a chunk is accepted (sync);
an e-stop gives joint damping; a robot-link loss is reported and commanding stops; SIGTERM
ends the process cleanly with damping commands. Needs the robot extra (skipped without it).
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip(
    "unitree_sdk2py", reason="the robot extra (unitree-sdk2py-dimos) is not installed"
)

from wbc.chunk_link import ChunkLinkClient  # noqa: E402
from wbc.messages import EEChunk  # noqa: E402
from wbc.robot_link_dds import DdsRobotSide  # noqa: E402
from wbc.robots import robot_spec  # noqa: E402

DOMAIN = 41  # a DDS domain of this test's own


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Robot:
    """Publishes the standing pose at 500 Hz and keeps the newest command."""

    def __init__(self) -> None:
        self.spec = robot_spec("go2_saber")
        self.side = DdsRobotSide(self.spec.joint_names, iface="lo", domain_id=DOMAIN)
        self.tick = 0
        self.answers: list[int] = []

    def run(self, seconds: float, publish: bool = True) -> None:
        t_end = time.monotonic() + seconds
        q = self.spec.nominal_q
        z = np.zeros_like(q)
        while time.monotonic() < t_end:
            if publish:
                self.tick += 2
                self.side.publish(
                    self.tick,
                    q,
                    z,
                    z,
                    np.array([1.0, 0, 0, 0]),
                    np.zeros(3),
                    np.array([0, 0, 9.81]),
                )
            time.sleep(0.002)
            if self.side.take():
                self.answers.append(self.side.answered[0])


@pytest.mark.parametrize("spin", [False, True], ids=["sleeping", "spinning"])
def test_serve_process_end_to_end(tmp_path, spin) -> None:
    port = _free_port()
    log = tmp_path / "serve.log"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "wbc.serve",
            "--robot",
            "go2_saber",
            "--robot-link",
            "dds:lo",
            "--dds-domain",
            str(DOMAIN),
            "--chunk-link",
            f"tcp://127.0.0.1:{port}",
            "--rate",
            "500",
            "--log",
            str(log),
            "--robot-timeout",
            "0.1",
            *(["--spin"] if spin else []),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    robot = _Robot()
    cli = None
    try:
        t_end = time.monotonic() + 30.0
        while not robot.answers and time.monotonic() < t_end and proc.poll() is None:
            robot.run(0.2)
        assert robot.answers, "the server never answered a LowState"
        robot.run(1.2)  # steady: answers follow the states
        assert robot.answers[-1] >= robot.tick - 20, "commands lag the states"
        assert np.any(robot.side.kd > 0) and np.any(robot.side.tau_ff != 0)  # the QP commands

        cli = ChunkLinkClient(f"tcp://127.0.0.1:{port}")
        state = None
        for _ in range(20):
            robot.run(0.05)
            state = cli.poll(0.0) or state
        assert state is not None and len(state.q) == 20
        T = np.repeat(state.T_odom_tcp[None], 3, axis=0)
        ts = state.t + np.array([0.05, 0.3, 0.6])
        cli.send_chunk(EEChunk(seq=1, timestamps=ts, T_odom_tcp=T, gripper_width=np.full(3, 0.05)))
        # The server serves the chunk link while it waits for states too: sync answers.
        ok = cli.sync(1.0)
        assert ok, "no answer to sync"

        cli.estop("test")
        robot.run(0.3)
        s = robot.side
        assert np.all(s.kp == 0) and np.all(s.tau_ff == 0) and np.all(s.kd > 0), "no damping"

        n_before = len(robot.answers)
        robot.run(0.6, publish=False)  # the robot goes silent
        assert len(robot.answers) <= n_before + 2, "still commanding without state"
    finally:
        if cli is not None:
            cli.close()
        proc.send_signal(signal.SIGTERM)
        try:
            out = proc.communicate(timeout=10)[0]
        except subprocess.TimeoutExpired:
            proc.kill()
            out = proc.communicate()[0]
    assert proc.returncode == 0, out
    assert "robot link lost" in out, out
    assert "E-STOP" in out and "rate" in out and "tick p50" in out, out
    assert "(controller p50" in out, out
    assert "stopped after" in out, out
    text = log.read_text()
    assert "E-STOP requested" in text and "robot link lost" in text


def test_serve_refuses_a_public_bind_without_keys(tmp_path) -> None:
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "wbc.serve",
            "--chunk-link",
            "tcp://0.0.0.0:5599",
            "--log",
            str(tmp_path / "x.log"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "needs CurveZMQ keys" in r.stderr


def test_serve_pins_and_asks_for_fifo_where_permitted(tmp_path) -> None:
    log = tmp_path / "rt.log"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "wbc.serve",
            "--chunk-link",
            f"tcp://127.0.0.1:{_free_port()}",
            "--dds-domain",
            str(DOMAIN + 1),
            "--cpu",
            "0",
            "--fifo",
            "1",
            "--duration",
            "1.2",
            "--log",
            str(log),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    text = log.read_text()
    assert "pinned to CPU 0" in text
    assert "SCHED_FIFO priority 1" in text or "SCHED_FIFO not permitted" in r.stdout
    assert "waiting for LowState" in r.stdout  # the status line comes without a robot too


def test_serve_config_selects_the_qp_backend() -> None:
    from wbc.serve import ServeConfig

    assert ServeConfig(qp_backend="osqp").controller_config().qp_backend == "osqp"
    assert ServeConfig().controller_config().qp_backend == "auto"  # the core where built
    assert ServeConfig(qp_backend="core").controller_config().qp_backend == "core"
    with pytest.raises(ValueError, match="qp_backend"):
        ServeConfig(qp_backend="qpoases")
    assert ServeConfig().gc_freeze and not ServeConfig(gc_freeze=False).gc_freeze


def test_serve_runs_the_robots_controller_settings() -> None:
    """The served controller starts from the robot's settings, as the simulation's in-process
    driver does (wbc.controller.robot_defaults), so a policy meets the same controller."""
    from wbc.controller import GO2_EE_KP, UR5E_MAX_ANG_SPEED, robot_defaults
    from wbc.serve import ServeConfig

    c = ServeConfig(robot="go2_saber").controller_config()
    assert (c.qp.ee_kp, c.qp.ee_rot_kp) == (GO2_EE_KP, robot_defaults("go2_saber").qp.ee_rot_kp)
    assert ServeConfig(robot="go2_saber", ee_kp=900.0).controller_config().qp.ee_kp == 900.0
    u = ServeConfig(robot="ur5e").controller_config()
    assert u.trajectory.max_ang_speed == UR5E_MAX_ANG_SPEED
    assert ServeConfig(rate_hz=1000.0).controller_config().control_dt == pytest.approx(0.001)
