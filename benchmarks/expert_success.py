"""Expert success rate per scene over N seeds, and scripted episodes per minute.

    python benchmarks/expert_success.py [--episodes 100] [--robot gripper] [--scenes a,b]

Prints one JSON object: {scene: {robot, episodes, success_rate, failures, mean_execution_time_s,
episodes_per_minute}}; the issue's goal is success_rate >= 0.95 with the floating gripper.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from tqdm import tqdm

    from legs_f2f.episode import EpisodeConfig, run_episode
    from legs_f2f.experts import make_expert
    from legs_f2f.scenes import SCENES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--robot", default="gripper")
    ap.add_argument("--scenes", default=",".join(SCENES))
    args = ap.parse_args(argv)
    names = args.scenes.split(",")
    bad = [n for n in names if n not in SCENES]
    if bad:
        print(f"error: unknown scenes {bad}; valid scenes: {', '.join(SCENES)}", file=sys.stderr)
        return 2
    cfg = EpisodeConfig(record_video=False, tail_s=0.0)
    report = {}
    for name in names:
        scene = SCENES[name](robot=args.robot)
        expert = make_expert(name)
        results = []
        t0 = time.perf_counter()
        for seed in tqdm(
            range(args.seed, args.seed + args.episodes), desc=name, unit="ep", file=sys.stderr
        ):
            results.append(run_episode(scene, expert, seed, cfg).to_dict())
        wall = time.perf_counter() - t0
        ok = [r for r in results if r["success"]]
        report[name] = {
            "robot": args.robot,
            "episodes": len(results),
            "success_rate": len(ok) / len(results),
            "failures": dict(Counter(r["failure"] for r in results if not r["success"])),
            "failed_seeds": [r["seed"] for r in results if not r["success"]],
            "mean_execution_time_s": round(sum(r["execution_time_s"] for r in ok) / len(ok), 3)
            if ok
            else None,
            "episodes_per_minute": round(60.0 * len(results) / wall, 1),
        }
        scene.close()
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
