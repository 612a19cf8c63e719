"""Stance-keeping settings swept on the hostile segments of the WBC benchmark; prints one line
per run (the figures behind notebooks/wbc_stance.ipynb and the defaults in wbc.trajectory
SHAPING, wbc.qp_tasks.QPConfig and wbc.slip.SlipConfig).

    python benchmarks/wbc_stance_sweep.py [--robot go2_saber] [--scale 1.0] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import logging
import math

from legs_f2f.wbc_stance_tuning import stance_sweep

GRIDS = {
    "shaping": [(7.0, 120.0), (10.0, 350.0), (14.0, 250.0), (30.0, 1000.0), (math.inf, math.inf)],
    "vertical_acc_scale": [1.0, 3.0, 5.0, 7.0],
    "friction_margin": [0.0, 1.0 / 3.0, 0.5],
    "yield_speed": [0.01, 0.02, 0.05, math.inf],
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robot", default="go2_saber", choices=("go2_saber", "ur5e"))
    p.add_argument("--scale", type=float, default=1.0, help="segment duration scale")
    p.add_argument("--json", default=None, help="write all rows here")
    a = p.parse_args(argv)
    logging.getLogger("wbc.slip").setLevel(logging.ERROR)
    out = {}
    for name, values in GRIDS.items():
        print(f"{name}: {len(values)} runs", flush=True)
        rows = stance_sweep(name, values, scale=a.scale, robot=a.robot)
        for r in rows:
            print(
                f"  {r['value']!s:>14}  slip max {r['slip_mm_max']:6.2f} mm  "
                f"per segment {r['slip_mm']}  err {r['pos_err_mm']}  "
                f"contact loss {r['contact_loss_ticks']}  torque sat "
                f"{r['torque_saturation_ticks']}  yield {r['ee_yield_ticks']}  fell {r['fell']}",
                flush=True,
            )
        out[name] = rows
    if a.json:
        with open(a.json, "w") as f:
            f.write(json.dumps(out, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
