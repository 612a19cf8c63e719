"""wbc.chunk_link: loopback round trip, CurveZMQ refusal, and a hostile flood at 500 Hz.

The flood here sends 2000 hostile messages (every kind of wbc.wire_fuzz); the 10^4 count
of the issue is ``python benchmarks/onboard_link.py --fuzz 10000``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from wbc.chunk_link import (
    ChunkLinkClient,
    ChunkLinkConfig,
    ChunkLinkError,
    ChunkLinkServer,
    is_loopback,
)
from wbc.keys import KeyFileError, make_client, make_keys
from wbc.keys import main as keys_main
from wbc.messages import Control, EEChunk, RobotState


def _chunk(seq: int = 1) -> EEChunk:
    return EEChunk.from_pos_quat(
        seq, np.array([0.0, 0.1]), np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)), np.zeros(2)
    )


def _state(t: float = 0.0) -> RobotState:
    return RobotState(
        t=t,
        T_odom_tcp=np.eye(4),
        gripper_width=0.0,
        T_odom_base=np.eye(4),
        joint_names=("a", "b"),
        q=np.zeros(2),
    )


def _poll_for(srv: ChunkLinkServer, seconds: float) -> list:
    got, t_end = [], time.monotonic() + seconds
    while time.monotonic() < t_end:
        got += srv.poll()
        time.sleep(0.002)
    return got


def test_is_loopback() -> None:
    assert is_loopback("tcp://127.0.0.1:5555") and is_loopback("tcp://[::1]:5")
    assert is_loopback("tcp://localhost:1") and is_loopback("ipc:///tmp/x")
    assert not is_loopback("tcp://0.0.0.0:5555") and not is_loopback("tcp://*:5555")
    assert not is_loopback("tcp://192.168.123.18:5555")
    for bad in ("udp://1.2.3.4:5", "tcp://host", "5555"):
        with pytest.raises(ChunkLinkError):
            is_loopback(bad)


def test_round_trip_on_loopback() -> None:
    with ChunkLinkServer(ChunkLinkConfig(endpoint="tcp://127.0.0.1:0")) as srv:
        with ChunkLinkClient(srv.endpoint) as cli:
            cli.send_chunk(_chunk(7))
            cli.estop("test")
            got = _poll_for(srv, 0.5)
            kinds = [type(m).__name__ for m in got]
            assert kinds == ["Control", "EEChunk", "Control"]  # hello, chunk, estop
            assert got[1].seq == 7 and got[2] == Control(command="estop", reason="test")
            assert srv.publish(_state(1.5), force=True)
            s = cli.wait_state(1.0)
            assert s is not None and s.t == 1.5
            assert srv.stats.malformed == 0 and srv.stats.chunks == 1


def test_non_loopback_bind_needs_keys(tmp_path) -> None:
    for ep in ("tcp://0.0.0.0:0", "tcp://*:0"):
        with pytest.raises(ChunkLinkError, match="needs CurveZMQ keys"):
            ChunkLinkServer(ChunkLinkConfig(endpoint=ep))
    with pytest.raises(ChunkLinkError, match="server.key_secret"):
        ChunkLinkServer(ChunkLinkConfig(endpoint="tcp://0.0.0.0:0", keys_dir=tmp_path))
    make_keys(tmp_path)
    with pytest.raises(KeyFileError, match="already exists"):
        make_keys(tmp_path)
    srv = ChunkLinkServer(ChunkLinkConfig(endpoint="tcp://0.0.0.0:0", keys_dir=tmp_path))
    srv.close()


def test_keys_command_line(tmp_path, capsys) -> None:
    d = tmp_path / "k"
    assert keys_main([str(d)]) == 0
    for f in ("server.key", "server.key_secret", "client.key", "client.key_secret"):
        assert (d / f).is_file()
    assert (d / "authorized_clients" / "client.key").is_file()
    assert oct((d / "server.key_secret").stat().st_mode & 0o777) == "0o600"
    assert keys_main([str(d)]) == 2 and "refusing to overwrite" in capsys.readouterr().err
    assert keys_main([str(d), "--client", "laptop"]) == 0
    assert (d / "authorized_clients" / "laptop.key").is_file()


def test_wrong_curve_key_gets_nothing_through(tmp_path) -> None:
    good_dir, bad_dir = tmp_path / "k", tmp_path / "intruder"
    make_keys(good_dir)
    make_client(bad_dir, "client")  # a pair the server has never authorised
    shutil.copy(good_dir / "server.key", bad_dir / "server.key")  # it even knows the server
    with ChunkLinkServer(ChunkLinkConfig(endpoint="tcp://127.0.0.1:0", keys_dir=good_dir)) as srv:
        bad = ChunkLinkClient(srv.endpoint, keys_dir=bad_dir)
        plain = ChunkLinkClient(srv.endpoint)  # no encryption at all
        for c in (bad, plain):
            for i in range(5):
                c.send_chunk(_chunk(100 + i))
        got = _poll_for(srv, 1.0)
        assert got == []
        assert srv.stats.received == 0 and srv.stats.auth_failures >= 2
        good = ChunkLinkClient(srv.endpoint, keys_dir=good_dir)
        good.send_chunk(_chunk(5))
        got = _poll_for(srv, 1.0)
        assert [m.seq for m in got if isinstance(m, EEChunk)] == [5]
        srv.publish(_state(2.0), force=True)
        assert good.wait_state(1.0) is not None
        assert bad.wait_state(0.2) is None and plain.wait_state(0.2) is None
        for c in (bad, plain, good):
            c.close()


def test_hostile_flood_keeps_the_loop_rate() -> None:
    """Under a flood of hostile messages the link's share of a 500 Hz tick stays small.

    Measured in CPU time of the loop's thread (what the link costs the controller), not in
    wall-clock time: on a shared machine the loop's lateness is other processes'.
    """
    rate_hz, n_msgs = 500.0, 2000
    with ChunkLinkServer(ChunkLinkConfig(endpoint="tcp://127.0.0.1:0")) as srv:
        attacker = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "wbc.wire_fuzz",
                srv.endpoint,
                str(n_msgs),
                "--seed",
                "3",
                "--duration",
                "30",
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        legit = ChunkLinkClient(srv.endpoint)
        try:
            period, ticks, poll_s, tick_s = 1.0 / rate_hz, 0, [], []
            legit_seen = []
            t0 = time.perf_counter()
            next_t = t0
            while attacker.poll() is None or ticks < 500:
                next_t += period
                t_poll = time.thread_time()
                got = srv.poll()  # must not raise
                poll_s.append(time.thread_time() - t_poll)
                legit_seen += [m.seq for m in got if isinstance(m, EEChunk) and m.seq >= 1000]
                srv.publish(_state(ticks * period))
                if ticks % 50 == 0:
                    legit.send_chunk(_chunk(1000 + ticks))
                tick_s.append(time.thread_time() - t_poll)
                ticks += 1
                d = next_t - time.perf_counter()
                if d > 0:
                    time.sleep(d)
                assert time.perf_counter() - t0 < 90.0, "the attacker did not finish"
            out = attacker.communicate(timeout=30)[0]
            st = srv.stats
            state_flowed = legit.poll(0.1) is not None or legit.latest is not None
        finally:
            legit.close()
            if attacker.poll() is None:
                attacker.kill()
                attacker.communicate()
        assert f"sent {n_msgs} of {n_msgs}" in out, out
        # The link's share of a tick: its budget (0.3 ms) plus one decode (0.35-0.4 ms p99 on
        # a quiet core here, 0.61 ms seen on a loaded one), bounded at half the tick; an
        # unbounded decode (a hostile array took 350-470 ms) is far over it.
        p99 = float(np.percentile(poll_s, 99))
        assert p99 < 0.5 * period, f"poll p99 {p99 * 1e3:.2f} ms of CPU"
        # The link's whole work in a tick (poll, publish, a chunk now and then) fits the
        # tick with room for the controller, so the loop can hold its rate.
        mean_tick = float(np.mean(tick_s))
        assert mean_tick < 0.5 * period, f"link work {mean_tick * 1e3:.2f} ms of CPU a tick"
        assert st.received > 0 and st.malformed + st.rate_limited > 0.5 * st.received
        assert st.chunks + st.controls + st.poses + st.malformed + st.rate_limited == st.received
        assert legit_seen, "no legitimate chunk got through during the flood"
        assert state_flowed, "no RobotState reached the legitimate client during the flood"


_DROPPED_IN_A_CYCLE = """
import gc
from wbc.chunk_link import ChunkLinkClient, ChunkLinkConfig, ChunkLinkServer

srv = ChunkLinkServer(ChunkLinkConfig(endpoint="tcp://127.0.0.1:0"))
cli = ChunkLinkClient(srv.endpoint)
srv.me, cli.me = srv, cli  # what a failed test's traceback does: a cycle through the ends
del srv, cli
gc.collect()
print("collected")
"""


def test_ends_dropped_without_close_are_collected_without_hanging() -> None:
    """A server and client left in a reference cycle, unclosed, are freed by the collector.

    Before the ends released their sockets through a finalizer, the collector cleared the
    context's weak set of sockets and then ``term()`` waited on them forever (a failed test's
    client hung the next test for its whole timeout).
    """
    out = subprocess.run(
        [sys.executable, "-c", _DROPPED_IN_A_CYCLE],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0 and "collected" in out.stdout, out.stderr
