"""Per-term breakdown of the whole-body controller's tick (Go2 + Saber by default).

    python benchmarks/wbc_tick_profile.py [--robot go2_saber] [--scale 1.0] [--repeats 3]
        [--qp-backend placo|osqp|core|both|all]

Runs the closed-loop benchmark (:func:`legs_f2f.wbc_bench.run_bench`) ``--repeats`` times and
prints, per run and as the median over runs, the tick p50 / p99 and the p50 / p99 of each term the
controller times (``estimator``, ``state``, ``trajectory``, ``qp``, ``command``; ``qp_solve``
is the part of ``qp`` spent inside the backend's compiled solver, PlaCo's ``solve`` or OSQP's
``update`` + ``solve``, at the closed loop's changing states) plus
``state_copy`` (reading the simulator's state), per QP backend (``both``: PlaCo and OSQP
alternating, run by run, in the same invocation; ``all``: the compiled core too). Then, at a
standing state, each backend's solve alone, repeated ``--solve-reps`` times (its warm-cache
floor), and for OSQP its parts: the problem's values written in Python (``fill``, ``cost``),
OSQP's ``update`` (the KKT refactorisation) and its ``solve`` (ADMM iterations); for the core,
its dynamics (``compute``), and the library's own clock of its assembly and its solve.

Then the first run's controller inputs are replayed by :mod:`wbc.bench` (the tick with nothing
else on the core between ticks, as in the served process) and the closed-loop / replayed
ratio is printed.

The machine is shared: compare figures only from the same invocation, and prefer medians.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from legs_f2f.wbc_bench import run_bench
from wbc.controller import ControllerConfig, WholeBodyController
from wbc.robots import robot_spec

TERMS = ("estimator", "state", "trajectory", "qp", "qp_solve", "command", "state_copy")


def _solve_alone(robot: str, reps: int, backend: str) -> dict | None:
    """Median times [us] of the QP solve repeated at one standing state (None: no QP)."""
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
    qp = ctrl.qp
    if qp is None:
        return None

    def med(fn) -> float:
        fn()
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return round(float(np.median(ts) * 1e6), 1)

    out = {"solve (balance + backend)": med(qp.solve)}
    if backend == "placo":
        out["PlaCo DynamicsSolver.solve"] = med(lambda: qp.solver.solve(False))
    elif backend == "core":
        out["core compute (Pinocchio dynamics)"] = med(lambda: qp._compute(qp._h))
        asm, sol = [], []
        for _ in range(reps):
            qp._solve(qp._h)
            asm.append(qp._o_info[4])
            sol.append(qp._o_info[5])
        out["core assembly (library clock)"] = round(float(np.median(asm) * 1e6), 1)
        out["core QP solve (library clock)"] = round(float(np.median(sol) * 1e6), 1)
    else:
        Px, q = qp._cost()
        Ax = qp._A[qp._Ar, qp._Ac]
        out["fill (values in Python)"] = med(qp._fill)
        out["cost (P, q)"] = med(qp._cost)
        out["OSQP update (refactorisation)"] = med(
            lambda: qp._prob.update(Px=Px, Ax=Ax, q=q, l=qp._l, u=qp._u)
        )
        out["OSQP solve (warm)"] = med(lambda: qp._prob.solve(raise_error=False))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robot", default="go2_saber", choices=("go2_saber", "ur5e"))
    p.add_argument("--scale", type=float, default=1.0, help="segment duration scale")
    p.add_argument("--repeats", type=int, default=3, help="closed-loop runs")
    p.add_argument("--solve-reps", type=int, default=2000, help="repeats of the solve alone")
    p.add_argument(
        "--qp-backend", default="placo", choices=("placo", "osqp", "core", "both", "all")
    )
    a = p.parse_args(argv)
    backends = {"both": ("placo", "osqp"), "all": ("placo", "osqp", "core")}.get(
        a.qp_backend, (a.qp_backend,)
    )
    for be in backends:
        print(f"-- QP backend {be}")
        _profile(a, be)
    for be in backends:
        alone = _solve_alone(a.robot, a.solve_reps, be)
        for k, v in (alone or {}).items():
            print(f"  {be} at one standing state, warm: {k} {v:.1f} us")
    return 0


def _profile(a, backend: str) -> None:
    import tempfile
    from pathlib import Path

    from wbc.bench import bench, load_recording

    runs = []
    tmp = Path(tempfile.mkdtemp(prefix="wbc_ticks_"))
    for i in range(a.repeats):
        res = run_bench(
            a.robot,
            ControllerConfig(qp_backend=backend),
            scale=a.scale,
            record=tmp / "ticks.npz" if i == 0 else None,
        )
        terms = res["details"]["tick_terms_us"]
        row = {"tick": res["tick_us"], **{k: terms[k] for k in TERMS if k in terms}}
        runs.append(row)
        fig8 = res["tracking"].get("figure8", {})
        print(
            f"run {i}: tick p50 {row['tick']['p50']:7.1f} p99 {row['tick']['p99']:7.1f} us | "
            + " ".join(f"{k} {row[k]['p50']:.1f}" for k in TERMS if k in row)
            + f" | figure8 {fig8.get('pos_err_mm_mean')} mm, qp_failures {res['qp_failures']}"
        )
    print(f"median of {len(runs)} runs [us]:      p50      p99")
    for k in ("tick", *TERMS):
        if all(k in r for r in runs):
            p50 = statistics.median(r[k]["p50"] for r in runs)
            p99 = statistics.median(r[k]["p99"] for r in runs)
            print(f"  {k:12s}             {p50:8.1f} {p99:8.1f}")
    # The same controller inputs replayed with nothing else on the core (python -m wbc.bench):
    # the tick as the served process on the robot runs it, without MuJoCo between ticks.
    rep = bench(load_recording(tmp / "ticks.npz"), ControllerConfig(qp_backend=backend),
                repeats=a.repeats)  # fmt: skip
    t = rep["tick_us"]
    print(
        f"  replayed (wbc.bench, {rep['ticks']} ticks x {a.repeats}, commands "
        f"{'identical' if rep['commands_match'] else 'differ'}): tick p50 {t['p50']:.1f} "
        f"p99 {t['p99']:.1f} us | "
        + " ".join(f"{k} {v:.1f}" for k, v in rep["terms_p50_us"].items())
    )
    med = statistics.median(r["tick"]["p50"] for r in runs)
    print(f"  closed-loop / replayed tick p50: {med / t['p50']:.2f}")


if __name__ == "__main__":
    raise SystemExit(main())
