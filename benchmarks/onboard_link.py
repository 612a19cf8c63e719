"""Figures of the onboard controller's links: ``python benchmarks/onboard_link.py``.

Prints (and with ``--json FILE`` writes):

1. the robot link's codec: LowCmd_ encode + CRC and LowState_ decode, this module's
   fixed-size codec against the SDK's IDL serialiser and CRC [µs];
2. the robot link's cost per tick in the controller process: ``DdsRobotLink.read`` (a sample
   waiting) + ``write`` [µs], wall clock and the thread's CPU time (the goal: <= 150 µs);
3. for each ``--rates``: ``python -m wbc.serve`` driven by a robot played here on loopback
   DDS (a standing Go2 + Saber, LowState at that rate, no physics): loop rate achieved,
   controller tick p50/p99 (serve's own status line), DDS state -> command latency p50/p99
   (publish of a state to the arrival of the command answering it, controller included),
   and the chunk-link round trip p50/p99 (EEChunk + sync -> the sync's answer);
4. ``--fuzz N`` hostile messages (wbc.wire_fuzz) at serve's chunk link at the first rate:
   the loop rate during the flood, the link's counters, and whether serve survived;
5. ``--hygiene``: the first rate again with the garbage collector left running
   (``--gc-live``), pinned to one CPU (``--cpu 1``), and pinned and polling between ticks
   instead of sleeping (``--spin --cpu 1``), against 3. (GC frozen, unpinned, sleeping).
   SCHED_FIFO (``--fifo``) is not measured here: on a shared machine it would take the
   CPU from everyone else's processes.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from wbc.chunk_link import ChunkLinkClient
from wbc.lowlevel_codec import low_cmd_codec, low_state_codec
from wbc.messages import EEChunk
from wbc.protocol import LowCmd
from wbc.robot_link_dds import DdsRobotLink, DdsRobotSide
from wbc.robots import robot_spec

DOMAIN = 61
STATUS = re.compile(
    r"rate\s+([\d.]+) Hz \| tick p50\s+(\d+) us p99\s+(\d+) us"
    r" \(controller p50\s+(\d+) p99\s+(\d+)\)"
)


def _pct(x, q=(50, 99)) -> list[float]:
    return [round(float(v), 1) for v in np.percentile(np.asarray(x) * 1e6, q)]


def _time(fn, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def codec_figures(n: int) -> dict:
    from unitree_sdk2py.idl.default import unitree_go_msg_dds__LowCmd_
    from unitree_sdk2py.idl.unitree_go.msg.dds_ import LowState_
    from unitree_sdk2py.utils.crc import CRC

    cmd, st = low_cmd_codec(), low_state_codec()
    q = np.float32(np.linspace(-1, 1, 20))
    state_bytes = st.encode()

    def ours_cmd():
        cmd["motor_cmd.q"][:] = q
        cmd["motor_cmd.tau"][:] = q
        cmd.encode()

    def ours_state():
        st.decode(state_bytes, check_crc=True)
        st["motor_state.q"].astype(np.float64)

    m = unitree_go_msg_dds__LowCmd_()
    crc = CRC()

    def sdk_cmd():
        for i in range(20):
            m.motor_cmd[i].q = float(q[i])
        m.crc = crc.Crc(m)
        m.serialize()

    def sdk_state():
        LowState_.deserialize(state_bytes)

    return {
        "lowcmd_encode_crc_us": {
            "ours": _pct(_time(ours_cmd, n)),
            "sdk": _pct(_time(sdk_cmd, n // 5)),
        },
        "lowstate_decode_us": {
            "ours": _pct(_time(ours_state, n)),
            "sdk": _pct(_time(sdk_state, n // 5)),
        },
    }


def link_cost(n: int) -> dict:
    names = robot_spec("go2_saber").joint_names
    ctl = DdsRobotLink(names, iface="lo", domain_id=DOMAIN + 1)
    rob = DdsRobotSide(names, iface="lo", domain_id=DOMAIN + 1)
    q = robot_spec("go2_saber").nominal_q
    z = np.zeros(20)
    cmd = LowCmd(joint_names=names, q_des=q, dq_des=z, kp=z, kd=np.ones(20), tau_ff=z)
    reads, writes, cpu = [], [], []
    for k in range(n + 50):
        rob.publish(k, q, z, z, np.array([1.0, 0, 0, 0]), np.zeros(3), np.array([0, 0, 9.81]))
        ls = None
        t_end = time.monotonic() + 1.0
        while ls is None and time.monotonic() < t_end:
            ctl.wait(0.01)
            time.sleep(0.0002)  # both samples of the tick are in: time the read alone
            c0, t0 = time.thread_time(), time.perf_counter()
            ls = ctl.read()
            t1 = time.perf_counter()
        ctl.write(cmd)
        c2, t2 = time.thread_time(), time.perf_counter()
        rob.take()
        if k >= 50 and ls is not None:
            reads.append(t1 - t0)
            writes.append(t2 - t1)
            cpu.append(c2 - c0)
    total = np.asarray(reads) + np.asarray(writes)
    return {
        "read_us": _pct(reads),
        "write_us": _pct(writes),
        "read_plus_write_us": _pct(total),
        "read_plus_write_cpu_us": _pct(cpu),
    }


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Robot:
    def __init__(self, rate: float) -> None:
        self.spec = robot_spec("go2_saber")
        self.side = DdsRobotSide(self.spec.joint_names, iface="lo", domain_id=DOMAIN)
        self.period = 1.0 / rate
        self.tick = 0
        self.latency: list[float] = []
        self.answers = 0

    def run(self, seconds: float) -> None:
        q, z = self.spec.nominal_q, np.zeros(20)
        imu, acc = np.array([1.0, 0, 0, 0]), np.array([0, 0, 9.81])
        t_next = time.perf_counter()
        t_end = t_next + seconds
        while time.perf_counter() < t_end:
            self.tick += max(1, round(self.period * 1000))
            t0 = time.perf_counter()
            self.side.publish(self.tick, q, z, z, imu, np.zeros(3), acc)
            deadline = t0 + self.period
            while time.perf_counter() < deadline:
                self.side.take()
                if self.side.answered[0] == self.tick and self.side.answered[1] == self.tick:
                    self.latency.append(time.perf_counter() - t0)
                    self.answers += 1
                    break
                self.side.wait(max(0.0, min(deadline - time.perf_counter(), 0.0005)))
            t_next += self.period
            d = t_next - time.perf_counter()
            if d > 0:
                time.sleep(d)
            else:
                t_next = time.perf_counter()


def rtt_client(endpoint: str, n: int) -> int:
    """Send ``n`` chunk + sync pairs at 20 Hz; print their round trips [s] as JSON."""
    cli = ChunkLinkClient(endpoint)
    st = cli.wait_state(30.0)
    out = []
    for k in range(n):
        ts = st.t + np.array([0.05, 0.3])
        T = np.repeat(st.T_odom_tcp[None], 2, axis=0)
        c = EEChunk(seq=k, timestamps=ts, T_odom_tcp=T, gripper_width=np.full(2, 0.05))
        t0 = time.perf_counter()
        cli.send_chunk(c)
        if cli.sync(1.0):
            out.append(time.perf_counter() - t0)
        st = cli.latest or st
        time.sleep(0.05)
    cli.close()
    ru = resource.getrusage(resource.RUSAGE_SELF)
    # The client's own context switches: involuntary ones are the scheduler taking the CPU
    # away (a loaded machine), voluntary ones its waits on the socket.
    print(json.dumps({"rtt": out, "nivcsw": ru.ru_nivcsw, "nvcsw": ru.ru_nvcsw}))
    return 0


def _status(log: Path) -> list[tuple[float, ...]]:
    return [tuple(map(float, m.groups())) for m in STATUS.finditer(log.read_text())]


def _median_status(lines) -> dict:
    if not lines:
        return {}
    a = np.array(lines, dtype=float)
    return {
        "serve_rate_hz": round(float(np.median(a[:, 0])), 1),
        "tick_p50_us": round(float(np.median(a[:, 1])), 1),
        "tick_p99_us": round(float(np.median(a[:, 2])), 1),
        "controller_p50_us": round(float(np.median(a[:, 3])), 1),
        "controller_p99_us": round(float(np.median(a[:, 4])), 1),
    }


def serve_figures(
    rate: float, seconds: float, fuzz: int, out_dir: Path, serve_args: tuple[str, ...] = ()
) -> dict:
    port = _free_port()
    log = out_dir / f"serve_{int(rate)}.log"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "wbc.serve",
            "--robot-link",
            "dds:lo",
            "--dds-domain",
            str(DOMAIN),
            "--chunk-link",
            f"tcp://127.0.0.1:{port}",
            "--rate",
            str(rate),
            "--log",
            str(log),
            "--robot-timeout",
            "0.5",
            *serve_args,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    robot = _Robot(rate)
    res: dict = {"rate_hz": rate}
    ep = f"tcp://127.0.0.1:{port}"
    try:
        t_end = time.monotonic() + 60
        while robot.answers < 20 and time.monotonic() < t_end:  # start-up (model, first QP)
            robot.run(0.2)
        robot.run(1.5)  # warm
        n0 = len(_status(log))
        robot.latency.clear()
        robot.run(seconds)
        res.update(_median_status(_status(log)[n0:]))
        res["state_to_command_us"] = _pct(robot.latency)
        res["answered_per_s"] = round(len(robot.latency) / seconds, 1)
        # The chunk link's round trip, from another process, while the loop runs.
        n_rtt = len(_status(log))
        load0 = os.getloadavg()[0]
        rtt = subprocess.Popen(
            [sys.executable, __file__, "--rtt-client", ep, "--rtt-n", "60"],
            stdout=subprocess.PIPE,
            text=True,
        )
        t0 = time.monotonic()
        while rtt.poll() is None and time.monotonic() - t0 < 60:
            robot.run(0.5)
        got = json.loads(rtt.communicate()[0] or "{}")
        rt = got.get("rtt", [])
        res["chunk_rtt_us"] = _pct(rt) if rt else None
        res["chunk_rtt_n"] = len(rt)
        if rt:
            # What the tail is made of: how many round trips are slow, the machine's load
            # (runnable processes per core), the client's involuntary context switches, and
            # serve's own loop over the same seconds (a loop that stalls too: the scheduler).
            a = np.asarray(rt)
            res["chunk_rtt_diag"] = {
                "max_us": round(float(a.max()) * 1e6, 1),
                "over_10ms": int((a > 0.010).sum()),
                "loadavg_1min_per_core": round(max(load0, os.getloadavg()[0]) / os.cpu_count(), 2),
                "client_involuntary_switches": got.get("nivcsw"),
                "serve_during": _median_status(_status(log)[n_rtt:]),
                "serve_worst_tick_p99_us": max((x[2] for x in _status(log)[n_rtt:]), default=None),
            }
        if fuzz:
            n1 = len(_status(log))
            flood = subprocess.Popen(
                [sys.executable, "-m", "wbc.wire_fuzz", ep, str(fuzz), "--duration", "60"],
                stdout=subprocess.PIPE,
                text=True,
            )
            n_lat = len(robot.latency)
            t0 = time.perf_counter()
            while flood.poll() is None and time.perf_counter() - t0 < 70:
                robot.run(0.5)
            dt = time.perf_counter() - t0
            res["fuzz"] = {
                "sent": flood.communicate()[0].strip(),
                "seconds": round(dt, 1),
                "answered_per_s_during": round((len(robot.latency) - n_lat) / dt, 1),
                "during": _median_status(_status(log)[n1:]),
                "serve_alive": proc.poll() is None,
            }
            robot.run(1.2)
    finally:
        if proc.poll() is None:
            proc.terminate()
        try:
            out = proc.communicate(timeout=20)[0]
        except subprocess.TimeoutExpired:  # reported, not hidden: serve did not exit
            proc.kill()
            out = proc.communicate()[0]
            res["serve_hung_at_exit"] = True
    counters = re.findall(r"\((\d+) malformed, (\d+) over rate, (\d+) auth\)", out)
    if counters:
        res["link_dropped"] = dict(
            zip(("malformed", "over_rate", "auth"), map(int, counters[-1]), strict=True)
        )
    res["serve_exit"] = proc.returncode
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[500.0, 1000.0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--fuzz", type=int, default=10_000)
    ap.add_argument("--n", type=int, default=2000, help="samples of the micro-benchmarks")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("out/onboard_link"))
    ap.add_argument(
        "--hygiene",
        action="store_true",
        help="also serve at the first rate with the garbage collector live (--gc-live) and "
        "pinned to one CPU (--cpu 1): what the served process's realtime settings change",
    )
    ap.add_argument("--rtt-client", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--rtt-n", type=int, default=60, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.rtt_client:
        return rtt_client(a.rtt_client, a.rtt_n)
    a.out.mkdir(parents=True, exist_ok=True)
    res = {"codec": codec_figures(a.n)}
    print("codec:", json.dumps(res["codec"]), flush=True)
    res["robot_link_per_tick"] = link_cost(a.n // 4)
    print("robot link per tick:", json.dumps(res["robot_link_per_tick"]), flush=True)
    res["serve"] = []
    for i, rate in enumerate(a.rates):
        r = serve_figures(rate, a.seconds, a.fuzz if i == 0 else 0, a.out)
        res["serve"].append(r)
        print(f"serve at {rate:g} Hz:", json.dumps(r), flush=True)
    if a.hygiene:
        res["hygiene"] = {}
        for name, extra in (
            ("gc_live", ("--gc-live",)),
            ("cpu_pinned", ("--cpu", "1")),
            ("spin_pinned", ("--spin", "--cpu", "1")),
        ):
            r = serve_figures(a.rates[0], a.seconds, 0, a.out, extra)
            res["hygiene"][name] = r
            print(f"serve at {a.rates[0]:g} Hz, {name}:", json.dumps(r), flush=True)
    if a.json:
        a.json.write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
