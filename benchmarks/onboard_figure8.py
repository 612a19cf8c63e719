"""Tracking of the controller in another process against in-process, on ``wbc.bench``'s figure-8:
``python benchmarks/onboard_figure8.py [--robot go2_saber] [--scale 0.5]``.

Both runs use the same simulation (``wbc.bench``'s robot alone, no push), the same reference
(hold, step, figure-8 of ``wbc.bench.ReferenceGenerator`` at ``--scale``), the robot's
controller settings (``wbc.controller.robot_defaults``, which ``wbc.serve`` runs), no pose
sensor (``wbc.serve`` has none: odom is where the base stood, gravity aligned), and chunks
merged at the robot time of the last state, as ``wbc.serve`` does. The only differences are
the process boundary and float32 on the wire:

- ``inproc``: ``WholeBodyController.step`` on ``MujocoRobot.read()`` (float64);
- ``remote``: ``python -m wbc.serve`` through the lockstep DDS bridge and the chunk link.

Prints JSON: per run the tcp position error against the reference over the figure-8's
scored window (RMS and max [mm]), and the largest distance between the two runs' tcp
positions over that window [mm] (the issue's goal: within 1 mm).
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time

import numpy as np

from legs_f2f.wbc_bench import CHUNK_DT, ReferenceGenerator
from wbc.controller import WholeBodyController, robot_defaults
from wbc.robots import robot_spec
from wbc.se3 import inv_T, rot_z

DOMAIN = 63


def _odom(T_world_base: np.ndarray, floating: bool) -> np.ndarray:
    """(4, 4) the controller's odom in world: gravity aligned at the base (floating)."""
    if not floating:
        return T_world_base.copy()
    T = np.eye(4)
    T[:3, :3] = rot_z(float(np.arctan2(T_world_base[1, 0], T_world_base[0, 0])))
    T[:3, 3] = T_world_base[:3, 3]
    return T


def run(mode: str, robot: str, scale: float, endpoint: str | None = None) -> dict:
    from legs_f2f.sim.backend import Simulation
    from legs_f2f.sim.composer import compose

    scene = compose(robot)
    sim = Simulation(scene)
    spec = robot_spec(robot)
    sim.reset(spec.nominal_q)
    truth0 = sim.truth()
    T_world_odom = _odom(truth0.T_world_base, spec.floating)
    ref = ReferenceGenerator(inv_T(T_world_odom) @ truth0.T_world_tcp, scale=scale, push=False)
    fig = ref.segments[2]
    t0_score = ref.starts["figure8"] + fig.score_from
    t_end = ref.starts["approach"]
    dt = sim.config.control_dt
    ctrl = bridge = client = None
    if mode == "inproc":
        T0 = np.eye(4) if spec.floating else truth0.T_world_base
        ctrl = WholeBodyController(spec, robot_defaults(spec.name), T_odom_base0=T0)
    else:
        from legs_f2f.sim.bridge import BridgeConfig, MujocoBridge
        from wbc.chunk_link import ChunkLinkClient

        bridge = MujocoBridge(sim, BridgeConfig(clock="lockstep", timeout_s=30.0, domain_id=DOMAIN))
        client = ChunkLinkClient(endpoint)
        client.reset()
        if not client.sync(60.0):
            raise RuntimeError("the served controller did not answer")
    t_last: float | None = None
    next_chunk, seq = 0.0, 0
    ts, pos, err = [], [], []
    wall = time.perf_counter()
    while sim.time < t_end - 1e-9:
        t = sim.time
        if t >= next_chunk - 1e-9:
            c = ref.chunk(seq, t)
            if ctrl is not None:
                ctrl.add_chunk(c, c.t_start if t_last is None else t_last)
            else:
                client.send_chunk(c)
                client.sync(5.0)
            seq += 1
            next_chunk += CHUNK_DT
        if ctrl is not None:
            sim.robot.write(ctrl.step(sim.robot.read()))
        else:
            bridge.exchange()
        t_last = t
        sim.step()
        if sim.time >= t0_score - 1e-9:
            p = sim.truth().T_world_tcp[:3, 3]
            target = (T_world_odom @ ref.pose(sim.time))[:3, 3]
            ts.append(sim.time)
            pos.append(p.copy())
            err.append(float(np.linalg.norm(p - target)))
    wall = time.perf_counter() - wall
    if client is not None:
        client.close()
        bridge.close()
    sim.close()
    e = np.asarray(err) * 1e3
    return {
        "t": ts,
        "pos": np.asarray(pos),
        "summary": {
            "rms_mm": round(float(np.sqrt(np.mean(e**2))), 2),
            "max_mm": round(float(e.max()), 2),
            "ticks": int(round(t_end / dt)),
            "wall_s": round(wall, 1),
        },
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="go2_saber")
    ap.add_argument("--scale", type=float, default=0.5, help="wbc.bench duration scale")
    a = ap.parse_args()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "wbc.serve",
            "--robot",
            a.robot,
            "--dds-domain",
            str(DOMAIN),
            "--chunk-link",
            f"tcp://127.0.0.1:{port}",
            "--log",
            "/dev/null",
            "--robot-timeout",
            "5",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    try:
        remote = run("remote", a.robot, a.scale, f"tcp://127.0.0.1:{port}")
    finally:
        proc.terminate()
        proc.wait(20)
    inproc = run("inproc", a.robot, a.scale)
    n = min(len(remote["pos"]), len(inproc["pos"]))
    d = np.linalg.norm(remote["pos"][:n] - inproc["pos"][:n], axis=1) * 1e3
    out = {
        "robot": a.robot,
        "scale": a.scale,
        "inproc": inproc["summary"],
        "remote": remote["summary"],
        "remote_vs_inproc_max_mm": round(float(d.max()), 3),
        "remote_vs_inproc_rms_mm": round(float(np.sqrt(np.mean(d**2))), 3),
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
