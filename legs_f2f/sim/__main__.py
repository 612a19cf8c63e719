"""``python -m legs_f2f.sim [SCENE]``: run a scene on built-in defaults.

With no scene (or ``stand``) it runs the built-in demo: the Go2 + Saber stands and the UR5e
holds its pose, writing ``out/stand/stand.mp4`` and ``out/stand/summary.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

SCENES = ("stand",)


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    ap = argparse.ArgumentParser(prog="python -m legs_f2f.sim", description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default="stand", help=f"one of: {', '.join(SCENES)}")
    ap.add_argument("--out", type=Path, default=None, help="output directory (default out/SCENE)")
    ap.add_argument("--duration", type=float, default=4.0, help="[s] simulated time (stand)")
    args = ap.parse_args(argv)
    if args.scene not in SCENES:
        print(f"error: unknown scene {args.scene!r}; valid scenes: {', '.join(SCENES)}",
              file=sys.stderr)
        return 2
    from tqdm import tqdm

    from legs_f2f.sim.demo import DemoConfig, run_demo

    try:
        cfg = DemoConfig(duration_s=args.duration)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = args.out or Path("out") / args.scene
    with tqdm(total=round(cfg.duration_s * cfg.fps), desc="stand demo", unit="frame") as bar:
        s = run_demo(out, cfg, progress=bar)
    h = s["go2_trunk_height_m"]
    print(f"go2_saber trunk height {h['start']:.3f} -> {h['final']:.3f} m "
          f"(min {h['min']:.3f}, max {h['max']:.3f}); ur5e TCP drift "
          f"{s['ur5e_tcp_drift_mm_max']:.2f} mm; {s['real_time_factor']:.1f}x real time")
    print(f"wrote {s['video']} and {out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
