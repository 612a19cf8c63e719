"""Smoke run of the controller's closed-loop benchmark (legs_f2f.wbc_bench)."""

from __future__ import annotations

import json
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_bench_smoke(tmp_path):
    out = tmp_path / "out.json"
    from legs_f2f.wbc_bench import main

    assert main(["--robot", "ur5e", "--scale", "0.1", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert set(res) == {"robot", "control_hz", "tick_us", "tracking", "qp_failures", "segments"}
    assert res["robot"] == "ur5e" and res["control_hz"] == 500
    for seg in res["tracking"].values():
        assert set(seg) == {"pos_err_mm_mean", "rot_err_deg_mean"}
    assert set(res["tick_us"]) == {"p50", "p99"}
    assert {"hold", "step", "figure8", "approach"} <= set(res["tracking"])
    assert res["qp_failures"] == 0


def test_bench_go2_push_smoke():
    from legs_f2f.wbc_bench import run_bench

    res = run_bench("go2_saber", scale=0.1)
    res.pop("log")
    res.pop("details")
    assert set(res) == {
        "robot",
        "control_hz",
        "tick_us",
        "tracking",
        "push",
        "qp_failures",
        "segments",
    }
    assert set(res["push"]) == {"impulse_Ns", "fell", "recovered_s"}
    assert res["push"]["impulse_Ns"] == 10.0
    assert res["push"]["fell"] is False
    assert res["tracking"]["figure8"]["pos_err_mm_mean"] < 10.0


def test_bench_compares_the_qp_backends(tmp_path):
    """``--qp-compare``: the three backends' tick and tracking from the same invocation, and
    every tick solved by PlaCo too: OSQP's torques within 2 % of each joint's effort limit,
    the compiled core's to 1e-6 (both solve the same QP, the core exactly)."""
    import wbc.core

    wbc.core.ensure()
    out = tmp_path / "out.json"
    from legs_f2f.wbc_bench import main

    args = ["--robot", "ur5e", "--scale", "0.1", "--suite", "classic", "--qp-compare"]
    assert main([*args, "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    cmp = res["qp_backends"]
    assert set(cmp) == {"placo", "osqp", "core", "tick_ratio_over_placo", "torque_agreement"}
    assert set(cmp["tick_ratio_over_placo"]) == {"osqp", "core"}
    for be in ("placo", "osqp", "core"):
        assert cmp[be]["qp_failures"] == 0 and set(cmp[be]["tick_us"]) == {"p50", "p99"}
        assert cmp[be]["tracking"].keys() == res["tracking"].keys()
    for be in ("osqp", "core"):  # tracking unchanged (same QP)
        for seg, v in cmp[be]["tracking"].items():
            ref = cmp["placo"]["tracking"][seg]["pos_err_mm_mean"]
            assert abs(v["pos_err_mm_mean"] - ref) < 0.1
    for be, tol in (("osqp", 0.02), ("core", 1e-6)):
        ta = cmp["torque_agreement"][be]
        assert ta["against"] == "placo"
        assert ta["ticks"] > 100 and ta["both_failed_or_one_failed"] == 0
        assert ta["tau_diff_frac_max"] <= tol
