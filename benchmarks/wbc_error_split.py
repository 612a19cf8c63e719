"""Where the bench's tracking error comes from: control or estimation (Go2 + Saber).

    python benchmarks/wbc_error_split.py [--no-pose-sensor] [--set pose_pos_gain=0.1 ...]

Runs the classic segments of :mod:`legs_f2f.wbc_bench` (hold, step, figure-8, approach; no
push) with the bench's chunks and pose sensor, and splits the tcp error of each tick, in mm:

- ``ctrl``: the target against the controller's own tcp (its model at the estimated base, in
  odom): what the QP leaves;
- ``est``: the controller's tcp mapped to world through the sensor's true odom -> world,
  against the true tcp: what the state estimate gets wrong;
- ``total``: the bench's figure (target mapped to world against the true tcp).

For hold and figure-8 (the bench's scoring windows; hold after its first second) it prints the
mean norm of each and the mean vector (a static offset shows there, noise does not). ``--set``
overrides EstimatorConfig fields (``name=value``) to compare estimator settings.
"""

from __future__ import annotations

import argparse

import numpy as np

from legs_f2f.wbc_bench import CHUNK_DT, ReferenceGenerator
from wbc.controller import ControllerConfig, WholeBodyController
from wbc.estimator import EstimatorConfig
from wbc.robots import robot_spec
from wbc.se3 import inv_T


def split(pose_sensor: bool, estimator: EstimatorConfig, seed: int = 0) -> dict:
    """Per-segment error split; see the module docstring."""
    from legs_f2f.sim.backend import Simulation
    from legs_f2f.sim.composer import compose
    from legs_f2f.sim.pose_sensor import PoseSensor, PoseSensorConfig

    spec = robot_spec("go2_saber")
    sim = Simulation(compose("go2_saber"))
    sim.reset(spec.nominal_q)
    sensor = PoseSensor(PoseSensorConfig(enabled=pose_sensor), np.random.default_rng(seed))
    T_odom_world0 = inv_T(sensor.T_world_odom(0.0))
    ctrl = WholeBodyController(
        spec,
        ControllerConfig(estimator=estimator),
        T_odom_base0=T_odom_world0 @ sim.truth().T_world_base,
    )
    ref = ReferenceGenerator(T_odom_world0 @ sim.truth().T_world_tcp, push=False)
    dt = sim.config.control_dt
    rows, names, times = [], [], []
    seq, next_chunk = 0, 0.0
    for _ in range(int(round(ref.duration / dt))):
        t = sim.time
        if t >= next_chunk - 1e-9:
            ctrl.add_chunk(ref.chunk(seq, t), t)
            seq += 1
            next_chunk += CHUNK_DT
        truth = sim.truth()
        cmd = ctrl.step(sim.robot.read(), sensor.poll(t, truth.T_world_base))
        sim.robot.write(cmd)
        T_wo = sensor.T_world_odom(t)
        target = ref.pose(t)[:3, 3]
        tcp = ctrl.model.frame("tcp")
        true_tcp = truth.T_world_tcp[:3, 3]
        rows.append(
            np.concatenate(
                [
                    target - tcp[:3, 3],
                    (T_wo @ tcp)[:3, 3] - true_tcp,
                    (T_wo[:3, :3] @ target + T_wo[:3, 3]) - true_tcp,
                ]
            )
        )
        names.append(ref.segment_at(t).name)
        times.append(t)
        sim.step()
    sim.close()
    a = np.array(rows) * 1e3
    seg, tt = np.array(names), np.array(times)
    out = {}
    for name in ("hold", "figure8"):
        start = ref.starts[name] + ref.segment_at(ref.starts[name]).score_from
        m = (seg == name) & (tt >= max(start, 1.0 if name == "hold" else 0.0))
        out[name] = {
            part: {
                "mean_mm": round(float(np.linalg.norm(a[m, 3 * k : 3 * k + 3], axis=1).mean()), 3),
                "mean_vec_mm": np.round(a[m, 3 * k : 3 * k + 3].mean(axis=0), 3).tolist(),
            }
            for k, part in enumerate(("ctrl", "est", "total"))
        }
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--no-pose-sensor", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", nargs="*", default=[], help="EstimatorConfig overrides name=value")
    a = p.parse_args(argv)
    kw = {}
    for item in a.set:
        k, _, v = item.partition("=")
        kw[k] = None if v == "None" else float(v)
    est = EstimatorConfig(**kw)
    res = split(not a.no_pose_sensor, est, a.seed)
    print(f"pose sensor {'off' if a.no_pose_sensor else 'on'}, estimator overrides {kw or '-'}")
    for name, parts in res.items():
        print(
            f"  {name:8s} "
            + " | ".join(
                f"{part} {v['mean_mm']:.2f} mm (mean vector {v['mean_vec_mm']})"
                for part, v in parts.items()
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
