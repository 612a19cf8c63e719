"""Per scene: can its expert demonstrations be learned from the wrist camera?

    python benchmarks/scene_checks.py [--robot gripper|own|both] [--scenes a,b] [--seeds 20]
                                      [--unstable-seeds 10] [--seed 0] [--json out.json]

For every scene (floating gripper, and/or the scene's own robot through the whole-body
controller) it prints (:mod:`legs_f2f.data.scene_checks` defines them):

- ``visible_before_move``: fraction of ``--seeds`` expert episodes in which the target shows
  in the wrist view (>= 5 px at 96²) before the expert's first motion that depends on it
  (the issue's goal: >= 0.95), and the seeds that fail;
- ``in_view``: mean fraction of an episode's frames showing the target;
- ``expert_success``: the same episodes' success rate;
- ``unstable``: the rate of ``unstable`` endings of the expert through the runtime at the
  paper's latency (0.125, 0.2, 0.05 s) in sync, naive_async and vlash over
  ``--unstable-seeds`` seeds from 5000 (the issue's goal: 0), with the failing seeds.

Prints one JSON object {scene: {robot: {...}}} at the end (and writes it with ``--json``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import numpy as np

    from legs_f2f.data.scene_checks import judge_views, record_view, unstable_rate
    from legs_f2f.experts import make_expert
    from legs_f2f.scenes import SCENES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="both", choices=("gripper", "own", "both"))
    ap.add_argument("--scenes", default=None, help="comma-separated (default: all six)")
    ap.add_argument("--seeds", type=int, default=20, help="episodes of the view checks")
    ap.add_argument("--seed", type=int, default=0, help="first seed of the view checks")
    ap.add_argument("--unstable-seeds", type=int, default=10, help="seeds per mode from 5000")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    names = list(SCENES) if args.scenes is None else args.scenes.split(",")
    bad = [n for n in names if n not in SCENES]
    if bad:
        print(f"error: unknown scenes {bad}; valid scenes: {', '.join(SCENES)}", file=sys.stderr)
        return 2
    if args.seeds < 2 or args.unstable_seeds < 0:
        print("error: --seeds must be >= 2 and --unstable-seeds >= 0", file=sys.stderr)
        return 2
    report: dict = {}
    for name in names:
        robots = {"gripper": ["gripper"], "own": [SCENES[name].robots[0]]}.get(
            args.robot, ["gripper", SCENES[name].robots[0]]
        )
        for robot in robots:
            t0 = time.perf_counter()
            scene = SCENES[name](robot=robot)
            try:
                expert = make_expert(name)
                seeds = range(args.seed, args.seed + args.seeds)
                eps = [record_view(scene, expert, s) for s in seeds]
                verdicts = judge_views(eps)
                row = {
                    "visible_before_move": round(float(np.mean([v.ok for v in verdicts])), 3),
                    "failing_seeds": [v.seed for v in verdicts if not v.ok],
                    "first_seen_s": {
                        "median": float(np.median([0.1 * (v.seen_frame or 0) for v in verdicts])),
                        "max": max(0.1 * (v.seen_frame or 0) for v in verdicts),
                        "never": sum(v.seen_frame is None for v in verdicts),
                    },
                    "in_view": round(float(np.mean([v.in_view for v in verdicts])), 3),
                    "expert_success": round(float(np.mean([e.success for e in eps])), 3),
                    "episodes": len(eps),
                }
                if args.unstable_seeds:
                    try:
                        u = unstable_rate(scene, range(5000, 5000 + args.unstable_seeds))
                    except AttributeError as e:  # an expert reading what the view lacks
                        row["unstable"] = {"error": str(e)}
                    else:
                        row["unstable"] = {
                            "rate": round(u["rate"], 3),
                            "episodes": u["episodes"],
                            "seeds": u["unstable_seeds"],
                            "success_rate": u["success_rate"],
                        }
            finally:
                scene.close()
            row["wall_s"] = round(time.perf_counter() - t0, 1)
            report.setdefault(name, {})[robot] = row
            uns = row.get("unstable", {})
            print(
                f"{name:18s} {robot:9s} visible-before-move {row['visible_before_move']:.2f} "
                f"in-view {row['in_view']:.2f} success {row['expert_success']:.2f} "
                f"unstable {uns.get('rate', float('nan')):.2f} ({uns.get('episodes', 0)} ep) "
                f"[{row['wall_s']} s]",
                flush=True,
            )
    text = json.dumps(report, indent=1)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
