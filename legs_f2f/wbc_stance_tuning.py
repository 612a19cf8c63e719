"""Sweeps of the stance-keeping settings on the hostile benchmark segments (the notebook's
logic: ``notebooks/wbc_stance.ipynb``).

The settings swept: the trajectory buffer's acceleration and jerk limits (command shaping),
the QP's friction margin, and the foot speed at which the EE task yields to the stance. Like
:mod:`legs_f2f.wbc_bench`, the simulator is only imported when a sweep runs.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from legs_f2f.wbc_bench import HOSTILE, run_bench
from wbc.controller import ControllerConfig

__all__ = ["PARAMETERS", "apply", "stance_sweep", "summarize"]

PARAMETERS = {
    "max_lin_acc": "trajectory",  # [m/s²]
    "max_lin_jerk": "trajectory",  # [m/s³]
    "shaping": "trajectory",  # (max_lin_acc, max_lin_jerk) together
    "vertical_acc_scale": "trajectory",  # [-]
    "friction_margin": "qp",  # [-]
    "yield_speed": "slip",  # [m/s]
}
"""Swept setting -> the sub-config of ControllerConfig that holds it."""


def apply(base: ControllerConfig, name: str, value) -> ControllerConfig:
    """``base`` with setting ``name`` (one of :data:`PARAMETERS`) set to ``value``."""
    if name not in PARAMETERS:
        raise ValueError(f"unknown setting {name!r}; one of {', '.join(PARAMETERS)}")
    if name == "shaping":
        acc, jerk = value
        return replace(
            base, trajectory=replace(base.trajectory, max_lin_acc=acc, max_lin_jerk=jerk)
        )
    sub = PARAMETERS[name]
    return replace(base, **{sub: replace(getattr(base, sub), **{name: value})})


def summarize(res: dict) -> dict:
    """The figures of one bench result that the sweeps plot (one row)."""
    tr, segs = res["tracking"], res["segments"]
    host = [s for s in HOSTILE if s in segs]
    row = {
        "slip_mm_max": max((segs[s]["max_foot_slip_mm"] for s in host), default=np.nan),
        "slip_mm": {s: segs[s]["max_foot_slip_mm"] for s in host},
        "pos_err_mm": {s: tr[s]["pos_err_mm_mean"] for s in host if s in tr},
        "contact_loss_ticks": sum(segs[s]["contact_loss_ticks"] for s in host),
        "torque_saturation_ticks": sum(segs[s]["torque_saturation_ticks"] for s in host),
        "fell": any(segs[s]["fell"] for s in segs),
        "ee_yield_ticks": sum(segs[s]["counters"]["ee_yield_ticks"] for s in host),
    }
    for s in ("step", "figure8", "approach"):
        if s in tr:
            row[f"{s}_mm"] = tr[s]["pos_err_mm_mean"]
    return row


def stance_sweep(
    name: str,
    values,
    *,
    base: ControllerConfig | None = None,
    scale: float = 1.0,
    suite: str = "hostile",
    robot: str = "go2_saber",
    segments: tuple[str, ...] = HOSTILE,
) -> list[dict]:
    """Run the bench once per value of setting ``name``; one row of figures per run.

    Args:
        name: one of :data:`PARAMETERS`.
        values: the values to try (for ``shaping``: (max_lin_acc, max_lin_jerk) pairs).
        base: the configuration the others are kept at (defaults when None).
        scale: segment duration scale.
        suite: the bench suite (``hostile``, or ``all`` to see the classic figures too).
        robot: the robot.
        segments: the hostile segments to run.

    Returns:
        Rows ``{value, slip_mm_max, slip_mm and pos_err_mm (per hostile segment),
        contact_loss_ticks,
        torque_saturation_ticks, fell, ee_yield_ticks[, step_mm, figure8_mm, approach_mm]}``.
    """
    base = base or ControllerConfig()
    rows = []
    for v in values:
        res = run_bench(
            robot, apply(base, name, v), scale=scale, suite=suite, hostile_segments=segments
        )
        res.pop("log")
        res.pop("details")
        rows.append({"value": v, **summarize(res)})
    return rows
