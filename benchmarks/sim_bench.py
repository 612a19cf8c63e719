"""Simulation figures: mj_step time per robot, render time per camera, real-time factor.

    python benchmarks/sim_bench.py [--json out/sim_bench.json] [--repeats 5]

Prints JSON. The real-time factor is the standing simulation (joint PD computed by the
backend at every 1 kHz physics step, control at 500 Hz) with the wrist and scene cameras
rendered at 10 Hz; timings are medians over repeats.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from legs_f2f.sim.backend import Simulation  # noqa: E402
from legs_f2f.sim.composer import compose  # noqa: E402
from legs_f2f.sim.config import SimConfig  # noqa: E402
from legs_f2f.sim.demo import arm_gravity, pd_hold  # noqa: E402
from wbc.robots import robot_spec  # noqa: E402


def _sim(name: str) -> Simulation:
    cfg = SimConfig()
    sim = Simulation(compose(name, config=cfg), cfg)
    spec = robot_spec(name)
    sim.reset(spec.nominal_q)
    sim.robot.write(pd_hold(spec, tau_ff=arm_gravity(sim, spec)))
    sim.step(200)
    return sim


def bench_robot(name: str, repeats: int) -> dict:
    sim = _sim(name)
    step_us = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(1000):
            mujoco.mj_step(sim.model, sim.data)
        step_us.append((time.perf_counter() - t0) * 1e3)  # 1000 steps -> µs per step
    render_ms = {}
    for cam in ("wrist_cam", "scene_cam"):
        sim.render(cam)  # warm up the context
        ts = []
        for _ in range(repeats * 10):
            t0 = time.perf_counter()
            sim.render(cam)
            ts.append((time.perf_counter() - t0) * 1e3)
        render_ms[cam] = float(np.median(ts))
    rtf = []
    for _ in range(repeats):
        sim = _sim(name)
        t0 = time.perf_counter()
        for _ in range(20):  # 2 s of simulated time, cameras at 10 Hz
            sim.step(sim.config.steps_per_frame)
            sim.render("wrist_cam")
            sim.render("scene_cam")
        rtf.append(2.0 / (time.perf_counter() - t0))
        sim.close()
    return {
        "mj_step_us": float(np.median(step_us)),
        "render_ms_224": render_ms,
        "real_time_factor_stand_2cams_10hz": float(np.median(rtf)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    out = {name: bench_robot(name, args.repeats) for name in ("go2_saber", "ur5e")}
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
