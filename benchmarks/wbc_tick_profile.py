"""Per-term breakdown of the whole-body controller's tick (Go2 + Saber by default).

    python benchmarks/wbc_tick_profile.py [--robot go2_saber] [--scale 1.0] [--repeats 3]
        [--qp-backend placo|dense|both]

Runs the closed-loop benchmark (:func:`wbc.bench.run_bench`) ``--repeats`` times and prints,
per run and as the median over runs, the tick p50 / p99 and the p50 / p99 of each term the
controller times (``estimator``, ``state``, ``trajectory``, ``qp``, ``command``) plus
``state_copy`` (reading the simulator's state). Then, at a standing state, the backend's QP
solve alone, repeated ``--solve-reps`` times (its warm-cache floor). ``--qp-backend both``
interleaves the runs of the two backends (same load on a shared machine).

The machine is shared: compare figures only from the same invocation, and prefer medians.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from wbc.bench import run_bench
from wbc.controller import ControllerConfig, WholeBodyController
from wbc.robots import robot_spec

TERMS = ("estimator", "state", "trajectory", "qp", "command", "state_copy")


def _solve_alone(robot: str, reps: int, backend: str = "placo") -> float | None:
    """Median time [us] of the QP solve repeated at one standing state (None: no QP)."""
    from legs_f2f.sim.backend import Simulation
    from legs_f2f.sim.composer import compose

    spec = robot_spec(robot)
    sim = Simulation(compose(robot))
    sim.reset(spec.nominal_q)
    cfg = ControllerConfig(qp_backend=backend)
    ctrl = WholeBodyController(spec, cfg, T_odom_base0=sim.truth().T_world_base)
    for _ in range(200):  # settle (empty trajectory: the controller holds the start pose)
        sim.robot.write(ctrl.step(sim.robot.read(), ()))
        sim.step()
    sim.close()
    if ctrl.qp is None:
        return None
    solve = ctrl.qp.solve if backend == "dense" else lambda: ctrl.qp.solver.solve(False)
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        solve()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1e6)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robot", default="go2_saber", choices=("go2_saber", "ur5e"))
    p.add_argument("--scale", type=float, default=1.0, help="segment duration scale")
    p.add_argument("--repeats", type=int, default=3, help="closed-loop runs")
    p.add_argument("--solve-reps", type=int, default=2000, help="repeats of the solve alone")
    p.add_argument("--qp-backend", default="placo", choices=("placo", "dense", "both"))
    a = p.parse_args(argv)
    backends = ("placo", "dense") if a.qp_backend == "both" else (a.qp_backend,)
    runs: dict[str, list] = {b: [] for b in backends}
    for i in range(a.repeats):
        for b in backends:
            res = run_bench(a.robot, ControllerConfig(qp_backend=b), scale=a.scale)
            terms = res["details"]["tick_terms_us"]
            row = {"tick": res["tick_us"], **{k: terms[k] for k in TERMS if k in terms}}
            runs[b].append(row)
            fig8 = res["tracking"].get("figure8", {})
            print(
                f"run {i} {b:5s}: tick p50 {row['tick']['p50']:7.1f} p99 "
                f"{row['tick']['p99']:7.1f} us | "
                + " ".join(f"{k} {row[k]['p50']:.1f}" for k in TERMS if k in row)
                + f" | figure8 {fig8.get('pos_err_mm_mean')} mm, qp_failures {res['qp_failures']}"
            )
    for b in backends:
        rs = runs[b]
        print(f"{b}: median of {len(rs)} runs [us]:      p50      p99")
        for k in ("tick", *TERMS):
            if all(k in r for r in rs):
                p50 = statistics.median(r[k]["p50"] for r in rs)
                p99 = statistics.median(r[k]["p99"] for r in rs)
                print(f"  {k:12s}             {p50:8.1f} {p99:8.1f}")
    for b in backends:
        alone = _solve_alone(a.robot, a.solve_reps, b)
        if alone is not None:
            print(f"  {b} solve alone (one state, warm): {alone:.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
