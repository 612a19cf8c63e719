"""How closely the compiled core reproduces the Python controller, on a shipped tick recording.

    python benchmarks/core_agreement.py [--robot go2_saber]

Replays ``robots/ROBOT/ticks.npz`` through a controller on PlaCo's backend and the Python
estimator. At every tick the compiled core (:mod:`wbc.qp_core`) solves the same QP, at the
same state, targets and weights, and prints:

- the largest differences of its mass matrix and nonlinear effects from PlaCo's;
- tau and qdd against PlaCo's (p50, p99, max);
- its active-set iterations;
- its solve time on the library's clock (assembly, QP).

A compiled estimator (:mod:`wbc.estimator_core`, floating base) takes the same readings as the
Python one, and the largest difference of their estimates is printed with both update times.

Needs the core built (``python -m wbc.core``); no simulator.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import wbc.qp_tasks as qp_tasks
from wbc.bench import default_recording, load_recording
from wbc.controller import ControllerConfig, WholeBodyController
from wbc.estimator import StateEstimator
from wbc.robots import robot_spec


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robot", default="go2_saber", choices=("go2_saber", "ur5e"))
    a = p.parse_args(argv)
    from wbc.estimator_core import CompiledStateEstimator
    from wbc.qp_core import CoreDynamicsQP

    rec = load_recording(default_recording(a.robot))
    spec = robot_spec(a.robot)
    cfg = ControllerConfig(mode=rec.meta["mode"], qp_backend="placo")
    T0 = np.array(rec.meta["T_odom_base0"])
    est = StateEstimator(spec, cfg.estimator)
    ctrl = WholeBodyController(spec, cfg, estimator=est, T_odom_base0=T0)
    log = {k: [] for k in ("dM", "dh", "dtau", "dqdd", "its", "asm", "qp")}
    core: list[CoreDynamicsQP] = []
    solve = qp_tasks.DynamicsQP._solve_backend

    def both(qp):
        r = solve(qp)
        if not core:
            core.append(CoreDynamicsQP(qp.model, qp.config, qp.control_dt, qp.torque_limits))
        c = core[0]
        if qp.floating:
            c.R_trunk, c.trunk_ref = qp.R_trunk, qp.trunk_ref
            c._apply_stance()
            c._apply_weights(*qp.last_weights)
        c.set_ee_target(*qp.last_ee_target)
        M, h, _ = c.dynamics()
        hh = qp.model.robot.non_linear_effects() + qp.model.damping * qp.model.qd
        log["dM"].append(np.abs(M - qp.model.robot.mass_matrix()).max())
        log["dh"].append(np.abs(h - hh).max())
        rc = c._solve_backend()
        log["its"].append(c.iterations)
        log["asm"].append(c._o_info[4])
        log["qp"].append(c._o_info[5])
        if r.success and rc.success:
            log["dtau"].append(np.abs(rc.tau - r.tau).max())
            log["dqdd"].append(np.abs(rc.qdd - r.qdd).max())
        return r

    qp_tasks.DynamicsQP._solve_backend = both
    try:
        for i, (ls, poses) in enumerate(zip(rec.states, rec.poses, strict=True)):
            for now, ch in rec.chunks.get(i, ()):
                try:
                    ctrl.add_chunk(ch, now)
                except ValueError:
                    pass
            ctrl.step(ls, poses)
    finally:
        qp_tasks.DynamicsQP._solve_backend = solve

    def pct(k, scale=1.0):
        v = np.asarray(log[k]) * scale
        return f"p50 {np.percentile(v, 50):.3g} p99 {np.percentile(v, 99):.3g} max {v.max():.3g}"

    print(f"{a.robot}: {len(rec.states)} ticks, {len(log['dtau'])} solved by both")
    print(f"  |M - M_placo| max {max(log['dM']):.2e}, |h - h_placo| max {max(log['dh']):.2e}")
    print(f"  |tau - tau_placo| [N m]: {pct('dtau')}")
    print(f"  |qdd - qdd_placo|: {pct('dqdd')}")
    print(f"  active-set iterations: {pct('its')}")
    print(f"  library clock [us]: assembly {pct('asm', 1e6)}; QP {pct('qp', 1e6)}")
    if spec.floating:
        py, cc = StateEstimator(spec), CompiledStateEstimator(spec)
        py.reset(T0)
        cc.reset(T0)
        worst, tp, tc = 0.0, [], []
        for ls, poses in zip(rec.states, rec.poses, strict=True):
            t0 = time.perf_counter()
            ea = py.update(ls, tuple(poses))
            t1 = time.perf_counter()
            eb = cc.update(ls, tuple(poses))
            tc.append(time.perf_counter() - t1)
            tp.append(t1 - t0)
            worst = max(
                worst,
                float(np.abs(ea.T_odom_base - eb.T_odom_base).max()),
                float(np.abs(ea.v_base - eb.v_base).max()),
                float(np.abs(ea.w_base - eb.w_base).max()),
            )
        print(
            f"  estimator: max |estimate difference| {worst:.2e} over "
            f"{py.n_measurements_used} pose readings; update p50 Python "
            f"{np.median(tp) * 1e6:.1f} us, compiled {np.median(tc) * 1e6:.1f} us"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
