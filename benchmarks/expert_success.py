"""Expert success rate per scene over N seeds, and scripted episodes per minute.

    python benchmarks/expert_success.py [--episodes 100] [--robot gripper|own] [--scenes a,b]
                                        [--json out.json]

``--robot own`` runs every scene on its own robot (go2_saber for carrot_handover and
tape_measure_hold, ur5e for the others) through the whole-body controller
(:class:`legs_f2f.wbc_driver.WbcDriver`); a robot name runs the scenes that support it.

Prints one JSON object: {scene: {robot, episodes, success_rate, failures, failed_seeds,
mean_execution_time_s, episodes_per_minute[, controller]}} (``controller``: the controller's
counters summed over the episodes); the issue's goals are success_rate >= 0.95 with the
floating gripper and >= 0.90 through the whole-body controller on the scene's own robot.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from tqdm import tqdm

    from legs_f2f.episode import EpisodeConfig, run_episode
    from legs_f2f.experts import make_expert
    from legs_f2f.scenes import SCENES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--robot", default="gripper", help="gripper, own, go2_saber or ur5e")
    ap.add_argument("--scenes", default=None, help="comma-separated (default: all that fit)")
    ap.add_argument("--json", type=Path, default=None, help="also write the report here")
    args = ap.parse_args(argv)
    if args.scenes is None:
        names = [n for n in SCENES if args.robot in ("own", *SCENES[n].robots)]
    else:
        names = args.scenes.split(",")
    bad = [n for n in names if n not in SCENES]
    if bad:
        print(f"error: unknown scenes {bad}; valid scenes: {', '.join(SCENES)}", file=sys.stderr)
        return 2
    unfit = [n for n in names if args.robot != "own" and args.robot not in SCENES[n].robots]
    if unfit:
        print(f"error: robot {args.robot!r} does not play {unfit}", file=sys.stderr)
        return 2
    cfg = EpisodeConfig(record_video=False, tail_s=0.0)
    report = {}
    for name in names:
        robot = SCENES[name].robots[0] if args.robot == "own" else args.robot
        scene = SCENES[name](robot=robot)
        expert = make_expert(name)
        results = []
        counters: Counter = Counter()
        t0 = time.perf_counter()
        for seed in tqdm(
            range(args.seed, args.seed + args.episodes), desc=name, unit="ep", file=sys.stderr
        ):
            r = run_episode(scene, expert, seed, cfg)
            results.append(r.to_dict())
            if r.controller_stats is not None:
                counters.update({k: v for k, v in r.controller_stats.items() if isinstance(v, int)})
        wall = time.perf_counter() - t0
        ok = [r for r in results if r["success"]]
        report[name] = {
            "robot": robot,
            "episodes": len(results),
            "success_rate": len(ok) / len(results),
            "failures": dict(Counter(r["failure"] for r in results if not r["success"])),
            "failed_seeds": [r["seed"] for r in results if not r["success"]],
            "mean_execution_time_s": round(sum(r["execution_time_s"] for r in ok) / len(ok), 3)
            if ok
            else None,
            "episodes_per_minute": round(60.0 * len(results) / wall, 1),
        }
        if counters:
            report[name]["controller"] = dict(counters)
        if args.json is not None:  # after every scene: a long run keeps what it has
            args.json.write_text(json.dumps(report, indent=2))
        scene.close()
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
