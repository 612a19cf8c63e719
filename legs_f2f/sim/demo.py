"""The built-in demo: the Go2 + Saber stands and the UR5e holds its pose under joint PD.

Writes ``DIR/stand.mp4`` (third-person view beside the wrist view of each robot, stacked),
its last frame ``DIR/stand.png`` and ``DIR/summary.json`` (trunk height, UR5e TCP drift,
real-time factor).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import imageio.v2 as imageio
import mujoco
import numpy as np

from legs_f2f.sim.backend import Simulation
from legs_f2f.sim.composer import ObjectSpec, compose
from legs_f2f.sim.config import SimConfig
from legs_f2f.sim.video import VideoWriter, side_by_side
from wbc.protocol import LowCmd
from wbc.robots import LEGS, RobotSpec, robot_spec

# Joint PD gains of the demo and the standing tests (Unitree's stand uses kp ≈ 100, kd ≈ 2).
LEG_KP, LEG_KD = 160.0, 4.0  # [N·m/rad], [N·m·s/rad]
ARM_KP, ARM_KD = 60.0, 2.0
UR5E_KP, UR5E_KD = 400.0, 20.0
FINGER_KP, FINGER_KD = 300.0, 10.0  # [N/m], [N·s/m]


def pd_hold(
    spec: RobotSpec, q_des: np.ndarray | None = None, tau_ff: np.ndarray | None = None
) -> LowCmd:
    """A joint PD command that holds ``q_des`` (default: the nominal posture) with an optional
    feed-forward torque (nj,)."""
    kp, kd = [], []
    for n in spec.joint_names:
        if n in spec.gripper_joints:
            kp.append(FINGER_KP), kd.append(FINGER_KD)
        elif n.startswith(LEGS):
            kp.append(LEG_KP), kd.append(LEG_KD)
        elif spec.name == "ur5e":
            kp.append(UR5E_KP), kd.append(UR5E_KD)
        else:
            kp.append(ARM_KP), kd.append(ARM_KD)
    q = spec.nominal_q if q_des is None else q_des
    z = np.zeros(len(q))
    return LowCmd(
        joint_names=spec.joint_names,
        q_des=q,
        dq_des=z,
        kp=np.array(kp),
        kd=np.array(kd),
        tau_ff=z if tau_ff is None else tau_ff,
    )


def arm_gravity(sim: Simulation, spec: RobotSpec) -> np.ndarray:
    """(nj,) static gravity torques of the arm joints at the current state (legs and
    fingers 0): what the arm's drives add so that a PD hold does not sag."""
    m, d = sim.model, sim.data
    saved = d.qvel.copy()
    d.qvel[:] = 0.0
    mujoco.mj_forward(m, d)
    tau = np.zeros(len(spec.joint_names))
    for k in spec.index(spec.arm_joints):
        tau[k] = d.qfrc_bias[m.joint(spec.joint_names[k]).dofadr[0]]
    d.qvel[:] = saved
    mujoco.mj_forward(m, d)
    return tau


@dataclass(frozen=True, kw_only=True)
class DemoConfig:
    duration_s: float = 4.0
    fps: int = 10
    view_size: tuple[int, int] = (240, 320)  # (height, width) [px] of each view

    def __post_init__(self) -> None:
        if not 0.0 < self.duration_s <= 600.0:
            raise ValueError(f"duration_s must be in (0, 600], got {self.duration_s}")
        if not 1 <= self.fps <= 60:
            raise ValueError(f"fps must be in [1, 60], got {self.fps}")


def _marker() -> ObjectSpec:
    return ObjectSpec(
        name="marker",
        shape="box",
        size=(0.03, 0.03, 0.03),
        pos=(0.1, 0.0, 0.78),
        rgba=(0.95, 0.45, 0.1, 1.0),
        mass=0.2,
    )


def run_demo(out: Path, config: DemoConfig | None = None, progress=None) -> dict:
    """Run the demo and write its video and summary into ``out``; returns the summary."""
    config = config or DemoConfig()
    out.mkdir(parents=True, exist_ok=True)
    sims = {}
    for name in ("go2_saber", "ur5e"):
        spec = robot_spec(name)
        objects = (_marker(),) if name == "ur5e" else ()
        cfg = SimConfig(camera_dt=1.0 / config.fps)
        sim = Simulation(compose(name, objects, config=cfg), cfg)
        sim.reset(spec.nominal_q)
        sim.robot.write(pd_hold(spec, tau_ff=arm_gravity(sim, spec)))
        sims[name] = (spec, sim)
    n_frames = int(round(config.duration_s * config.fps))
    start = {n: s.truth() for n, (_, s) in sims.items()}
    heights, tcp_drift = [], []
    video = VideoWriter(out / "stand.mp4", fps=config.fps)
    t0 = time.perf_counter()
    for _ in range(n_frames):
        rows = []
        for name, (_, sim) in sims.items():
            sim.step(sim.config.steps_per_frame)
            truth = sim.truth()
            if name == "go2_saber":
                heights.append(truth.T_world_base[2, 3])
            else:
                d = truth.T_world_tcp[:3, 3] - start[name].T_world_tcp[:3, 3]
                tcp_drift.append(float(np.linalg.norm(d)))
            rows.append(
                side_by_side(
                    sim.render("scene_cam", config.view_size),
                    sim.render("wrist_cam", config.view_size),
                )
            )
        frame = np.concatenate(rows, axis=0)
        video.add(frame)
        if progress is not None:
            progress.update(1)
    wall = time.perf_counter() - t0
    video.close()
    imageio.imwrite(out / "stand.png", frame)  # the last frame, for the README
    for _, sim in sims.values():
        sim.close()
    summary = {
        "scene": "stand",
        "robots": list(sims),
        "duration_s": config.duration_s,
        "go2_trunk_height_m": {
            "start": float(start["go2_saber"].T_world_base[2, 3]),
            "min": float(min(heights)),
            "max": float(max(heights)),
            "final": float(heights[-1]),
        },
        "ur5e_tcp_drift_mm_max": 1e3 * max(tcp_drift),
        "real_time_factor": 2 * config.duration_s / wall,
        "video": str(out / "stand.mp4"),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
