"""Gain and weight sweeps of the controller on the benchmark suite (used by the notebook).

The suite is :mod:`legs_f2f.wbc_bench` (closed loop on the MuJoCo model).
"""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np

from legs_f2f.wbc_bench import run_bench
from wbc.controller import ControllerConfig
from wbc.qp_tasks import QPConfig


def _with(base: ControllerConfig, kw: dict) -> ControllerConfig:
    """``base`` with fields replaced: QPConfig fields in ``base.qp``, the others in ``base``."""
    qp_names = {f.name for f in fields(QPConfig)}
    qp_kw = {k: v for k, v in kw.items() if k in qp_names}
    top = {k: v for k, v in kw.items() if k not in qp_names}
    return replace(base, qp=replace(base.qp, **qp_kw), **top)


def sweep(
    field: str,
    values,
    *,
    robot: str = "go2_saber",
    base: ControllerConfig | None = None,
    scale: float = 1.0,
    **fixed,
) -> list[dict]:
    """Run the suite once per value of ``field``; one row of figures per run.

    Args:
        field: a field of the dynamic mode's :class:`~wbc.qp_tasks.QPConfig` (``ee_kp``,
            ``ee_pos_weight``, ``trunk_pos_weight``...; ``trunk_weight`` sets both trunk
            weights) or of :class:`~wbc.controller.ControllerConfig` (``watchdog_s``...).
        values: the values to try.
        robot: the robot.
        base: the configuration the others are kept at (defaults when None).
        scale: segment duration scale of the suite.
        fixed: other fields set for every run.

    Returns:
        Rows ``{value, fig8_mm, fig8_deg, approach_mm, fell, recovered_s, torque_frac_p99,
        trunk_motion_mm, tick_p50_us, qp_failures}``.
    """
    base = base or ControllerConfig()
    rows = []
    for v in values:
        kw = dict(fixed)
        if field == "trunk_weight":
            kw.update(trunk_pos_weight=v, trunk_rot_weight=v)
        else:
            kw[field] = v
        res = run_bench(robot, _with(base, kw), scale=scale)
        log = res.pop("log")
        res.pop("details")
        tr = res["tracking"]
        seg = np.asarray(log["seg"])
        fig = seg == "figure8"
        rows.append(
            {
                "value": v,
                "fig8_mm": tr.get("figure8", {}).get("pos_err_mm_mean", np.nan),
                "fig8_deg": tr.get("figure8", {}).get("rot_err_deg_mean", np.nan),
                "approach_mm": tr.get("approach", {}).get("pos_err_mm_mean", np.nan),
                "fell": res.get("push", {}).get("fell", False),
                "recovered_s": res.get("push", {}).get("recovered_s"),
                "torque_frac_p99": float(np.percentile(log["tau_frac"], 99)),
                "trunk_motion_mm": float(np.max(log["trunk_dev"][fig]) * 1e3) if fig.any() else 0.0,
                "tick_p50_us": res["tick_us"]["p50"],
                "qp_failures": res["qp_failures"],
            }
        )
    return rows
