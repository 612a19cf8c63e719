"""The controller in another process: ``python -m wbc.serve`` drives the simulated Go2 + Saber
through the DDS bridge (lockstep) while this process is the robot and the policy side.

- the carrot handover with the expert succeeds with the controller out of process;
- the chunk link dies mid-episode: the controller's watchdog holds, the robot keeps standing;
- the controller dies mid-episode: the bridge's lockstep wait runs out, damping hold, no crash;
- the bridge (a ``python -m legs_f2f.sim.bridge`` process) dies: the controller says the robot
  link is lost, stops commanding, and exits cleanly on SIGTERM.

Needs the robot extra (skipped without it; ``make venv`` installs it).
"""

from __future__ import annotations

import json
import re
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

from legs_f2f.episode import EpisodeConfig  # noqa: E402
from legs_f2f.experts import make_expert  # noqa: E402
from legs_f2f.remote_driver import RemoteDriver, run_remote_episode  # noqa: E402
from legs_f2f.scenes import SCENES  # noqa: E402
from legs_f2f.sim.bridge import BridgeConfig  # noqa: E402
from legs_f2f.wbc_driver import GO2_EE_KP, GO2_EE_ROT_KP  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(domain: int, port: int, log, robot_timeout: float = 2.0) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "wbc.serve",
            "--robot",
            "go2_saber",
            "--robot-link",
            "dds:lo",
            "--dds-domain",
            str(domain),
            "--chunk-link",
            f"tcp://127.0.0.1:{port}",
            "--ee-kp",
            str(GO2_EE_KP),
            "--ee-rot-kp",
            str(GO2_EE_ROT_KP),
            "--log",
            str(log),
            "--robot-timeout",
            str(robot_timeout),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _finish(proc: subprocess.Popen) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out = proc.communicate(timeout=15)[0]
    except subprocess.TimeoutExpired:
        proc.kill()
        out = proc.communicate()[0]
    return proc.returncode, out


def _sim_cli_served(tmp_path, *args: str) -> tuple[int, subprocess.CompletedProcess, int, str]:
    """``python -m legs_f2f.sim carrot_handover ARGS --controller`` against a wbc.serve of its
    own: (port, the CLI's result, serve's exit code, serve's output)."""
    port = _free_port()
    proc = _serve(0, port, tmp_path / "serve.log")  # the CLI's bridge uses DDS domain 0 on lo
    try:
        r = subprocess.run(
            [sys.executable, "-m", "legs_f2f.sim", "carrot_handover", *args,
             "--out", str(tmp_path / "out"), "--controller", f"tcp://127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=300,
        )  # fmt: skip
    finally:
        rc, out = _finish(proc)
    return port, r, rc, out


def test_carrot_handover_with_the_controller_in_another_process(tmp_path) -> None:
    port, domain = _free_port(), 51
    proc = _serve(domain, port, tmp_path / "serve.log")
    scene = SCENES["carrot_handover"](robot="go2_saber")
    drv = RemoteDriver(
        scene,
        f"tcp://127.0.0.1:{port}",
        BridgeConfig(clock="lockstep", timeout_s=30.0, domain_id=domain),
    )
    try:
        r = run_remote_episode(
            scene, make_expert("carrot_handover"), 0, drv, EpisodeConfig(record_video=False)
        )
        # The served controller's odom is the simulated VIO's (its readings came over the
        # chunk link), as in-process: the policy's frame is the sensor's drifting odom.
        state = drv.robot_state()
        T_true = drv.T_odom_world_at(scene.time) @ scene.sim.truth().T_world_base
        err = float(np.linalg.norm(state.T_odom_base[:3, 3] - T_true[:3, 3]))
        drift = float(np.linalg.norm(drv.T_world_odom_at(scene.time)[:3, 3]))
    finally:
        drv.close()
        scene.close()
        rc, out = _finish(proc)
    st = r.controller_stats
    assert r.evaluation.success, (r.to_dict(), st, out[-2000:])
    assert drv.drifts and drift > 0.0 and st["poses_sent"] > 100, (drift, st)
    assert err < 0.03, f"the served estimate is {err * 100:.1f} cm from the base in the VIO's odom"
    assert st["timeouts"] == 0 and st["holds"] == 0 and st["bad_commands"] == 0, st
    assert st["state_timeouts"] == 0, st
    assert st["sync_timeouts"] == 0 and st["chunks_sent"] == r.chunks
    assert rc == 0 and "stopped after" in out, out[-2000:]
    assert re.search(r"VIO [1-9]\d* used, 0 dropped", out), out[-2000:]
    # The served controller gets the feet's contact forces as in-process, so its stance monitor
    # may defer chunks as the in-process one does (a foot unloaded while the trunk leans);
    # every refusal is such a deferral, none a bad chunk.
    m = re.search(r"(\d+) chunks, (\d+) refused", out)
    assert m and int(m.group(1)) + int(m.group(2)) == r.chunks, out[-2000:]
    refusals = [ln for ln in (tmp_path / "serve.log").read_text().splitlines() if "refused:" in ln]
    assert len(refusals) == int(m.group(2))
    assert all("chunk deferred" in ln for ln in refusals), refusals


def test_chunk_link_then_controller_die_mid_episode(tmp_path) -> None:
    port, domain = _free_port(), 52
    proc = _serve(domain, port, tmp_path / "serve.log")
    scene = SCENES["carrot_handover"](robot="go2_saber")
    drv = RemoteDriver(
        scene,
        f"tcp://127.0.0.1:{port}",
        BridgeConfig(clock="lockstep", timeout_s=30.0, domain_id=domain),
    )
    expert = make_expert("carrot_handover")
    try:
        scene.reset(0)
        drv.reset()
        expert.reset(scene, T_odom_world=drv.T_odom_world_at)
        dt = scene.config.sim.control_dt
        for k in range(round(1.6 / dt)):  # chunks for 0.4 s, then the chunk link is gone
            t = scene.time
            if k % 50 == 0 and t < 0.4:
                drv.add(expert.act(t), t)
            if k == round(0.45 / dt):
                drv.drop_chunk_link()
            drv.tick(t)
            scene.step()
        st = drv.stats
        assert st.timeouts == 0 and not drv.bridge.holding, "the controller stopped answering"
        assert scene.sim.truth().T_world_base[2, 3] > 0.2, "the robot did not keep standing"
        # serve's status line comes once a wall-clock second: wait for the one after the
        # watchdog fired (the lockstep episode can take less than a second of wall time)
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and not _watchdog_logged(tmp_path / "serve.log"):
            time.sleep(0.05)
        proc.kill()  # the controller dies
        proc.wait(10)
        drv.bridge.config = BridgeConfig(clock="lockstep", timeout_s=0.05, domain_id=domain)
        for _ in range(20):
            drv.tick(scene.time)
            scene.step()
        assert drv.bridge.holding and drv.stats.holds == 1 and drv.stats.timeouts >= 20
    finally:
        drv.close()
        scene.close()
        _finish(proc)
    text = (tmp_path / "serve.log").read_text()
    assert _watchdog_logged(tmp_path / "serve.log"), text[-1500:]


def _watchdog_logged(log) -> bool:
    text = log.read_text() if log.exists() else ""
    return "watchdog 1" in text or "watchdog: 1" in text or "'watchdog': 1" in text


def test_bridge_dies_and_the_controller_stops_commanding(tmp_path) -> None:
    port, domain = _free_port(), 53
    proc = _serve(domain, port, tmp_path / "serve.log", robot_timeout=0.2)
    bridge = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "legs_f2f.sim.bridge",
            "--robot",
            "go2_saber",
            "--scene",
            "carrot_handover",
            "--dds-iface",
            "lo",
            "--dds-domain",
            str(domain),
            "--clock",
            "lockstep",
            "--timeout",
            "5",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        t_end = time.monotonic() + 60.0
        log = tmp_path / "serve.log"
        while time.monotonic() < t_end:  # until the controller has ticked for a second
            if log.exists() and "robot ok" in log.read_text():
                break
            assert bridge.poll() is None and proc.poll() is None
            time.sleep(0.2)
        assert "robot ok" in log.read_text()
        bridge.kill()
        bridge.wait(10)
        time.sleep(1.5)
        assert proc.poll() is None, "the controller exited when the robot went away"
    finally:
        if bridge.poll() is None:
            bridge.kill()
        rc, out = _finish(proc)
    assert rc == 0, out[-2000:]
    assert "robot link lost" in out and "not commanding" in out, out[-2000:]
    assert "robot link lost 1 time(s)" in out, out[-2000:]


def test_sim_cli_runs_the_episode_with_the_controller_out_of_process(tmp_path) -> None:
    _, r, rc, out = _sim_cli_served(tmp_path, "--policy", "expert", "--no-video")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "success rate 1.00" in r.stdout, r.stdout[-2000:]
    assert rc == 0 and "stopped after" in out, out[-2000:]
    # as in-process, the stance monitor may defer chunks (a foot unloaded while the trunk
    # leans); every refusal must be such a deferral, none a bad chunk
    m = re.search(r"(\d+) chunks, (\d+) refused", out)
    assert m, out[-2000:]
    refusals = [ln for ln in (tmp_path / "serve.log").read_text().splitlines() if "refused:" in ln]
    assert len(refusals) == int(m.group(2))
    assert all("chunk deferred" in ln for ln in refusals), refusals


def test_sim_cli_runs_the_learned_policy_with_the_controller_out_of_process(tmp_path) -> None:
    """The shipped F2F-AP bundle hands the carrot over with the controller in wbc.serve.

    Seed 10019 (no training used it) succeeds in-process in 3.48 s and served in 3.48 s
    (``python benchmarks/remote_learned.py``: over seeds 10000-10049, 23/50 in-process and
    24/50 served). The served controller runs the robot's settings and gets the simulated
    VIO's readings, as in-process."""
    port, r, rc, out = _sim_cli_served(tmp_path, "--no-video", "--seed", "10019")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "running the shipped F2F-AP bundle" in r.stdout, r.stdout[-2000:]
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["policy"] == "f2f_ap" and s["controller"] == f"tcp://127.0.0.1:{port}"
    d = s["episodes_detail"][0]
    assert d["seed"] == 10019 and d["success"], d
    assert rc == 0 and "stopped after" in out, out[-2000:]
    m = re.search(r"(\d+) chunks, (\d+) refused", out)
    assert m and int(m.group(1)) >= 5, out[-2000:]
    assert re.search(r"VIO [1-9]\d* used, 0 dropped", out), out[-2000:]


def test_no_controller_answering_is_a_named_error() -> None:
    from legs_f2f.remote_driver import RemoteDriverError

    scene = SCENES["carrot_handover"](robot="go2_saber")
    port = _free_port()  # nothing listens there
    drv = RemoteDriver(
        scene,
        f"tcp://127.0.0.1:{port}",
        BridgeConfig(clock="lockstep", timeout_s=1.0, domain_id=53),
        connect_timeout_s=0.5,
    )
    try:
        scene.reset(0)
        with pytest.raises(RemoteDriverError, match="no controller answers"):
            drv.reset()
    finally:
        drv.close()
        scene.close()
