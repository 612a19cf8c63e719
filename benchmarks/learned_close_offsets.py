"""Where a policy closes the fingers, against the privileged planner: the failure geometry.

    python benchmarks/learned_close_offsets.py --bundle checkpoints/policy/moving_banana \\
        --scene moving_banana --robot gripper --modes f2f --episodes 20 [--seed 10000] \\
        [--json out.json]

Each mode's episodes run twice on the same seeds through the same runtime at the same
latency: once with the bundle's learned policy, once with the privileged planner of that
mode (the expert's plan from the true object state, :func:`legs_f2f.runtime.planners.
make_planner`). At every camera frame the fingers' opening and the tcp relative to the target
object (ground truth, world frame) are recorded; the *close* is the first frame whose opening
is under ``--close-opening`` (the fingers on their way shut). Printed per mode and per outcome
(success / each failure): the median close offset tcp - target [cm] (x, y, z, and its norm),
the median closest approach over the episode, and how many episodes closed at all. A learned
policy that fails ``missed`` with a close offset far from the planner's closed somewhere
else than the grasp; one that never closed hovered.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np


def _episode(runner, scene, seed: int, close_opening: float) -> dict:
    """One episode: its verdict, the close offset [m] (or None), the closest approach [m]."""
    rec: dict = {"close": None, "closest": np.inf}

    def frame(s) -> None:  # noqa: ANN001
        d = s.tcp_pose()[:3, 3] - s.target_pose()[:3, 3]
        rec["closest"] = min(rec["closest"], float(np.linalg.norm(d)))
        if rec["close"] is None and s.contacts.opening(s.data) < close_opening:
            rec["close"] = d.tolist()

    r = runner.run(seed, on_frame=frame).to_dict()
    return {
        "seed": seed,
        "outcome": "success" if r["success"] else str(r["failure"]),
        "close_offset_m": rec["close"],
        "closest_m": rec["closest"],
    }


def _summary(recs: list[dict]) -> dict[str, dict]:
    by = defaultdict(list)
    for r in recs:
        by[r["outcome"]].append(r)
    out = {}
    for k, rs in sorted(by.items()):
        c = np.array([r["close_offset_m"] for r in rs if r["close_offset_m"] is not None])
        out[k] = {
            "episodes": len(rs),
            "closed": len(c),
            "close_offset_cm": np.round(np.median(c, 0) * 100, 1).tolist() if len(c) else None,
            "close_dist_cm": round(float(np.median(np.linalg.norm(c, axis=1))) * 100, 1)
            if len(c)
            else None,
            "closest_cm": round(float(np.median([r["closest_m"] for r in rs])) * 100, 1),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch
    from _learned_runner import learned_runner

    from legs_f2f.runtime.latency import parse_latency
    from legs_f2f.runtime.learned_policy import BundleError, load_bundle
    from legs_f2f.runtime.planners import make_planner
    from legs_f2f.scenes import make_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", type=Path, required=True)
    ap.add_argument("--scene", default="carrot_handover")
    ap.add_argument("--robot", default="gripper")
    ap.add_argument("--modes", default="f2f")
    ap.add_argument("--latency", default="0.125,0.2,0.05")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=10000)
    ap.add_argument("--size", type=int, default=96, help="rendered frame side [px]")
    ap.add_argument(
        "--close-opening", type=float, default=0.06, help="opening under which a close began [m]"
    )
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    if a.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {a.episodes}")
    torch.set_num_threads(1)
    try:
        bundle = load_bundle(a.bundle)
    except BundleError as e:
        ap.error(str(e))
    lat = parse_latency(a.latency)
    scene = make_scene(a.scene, robot=a.robot)
    out: dict = {"scene": a.scene, "robot": scene.robot, "seeds": [a.seed, a.seed + a.episodes - 1]}
    try:
        for m in a.modes.split(","):
            for who, pol in (
                ("learned", bundle.policy_for_mode(m)),
                ("planner", make_planner(scene, m)),
            ):
                runner = learned_runner(scene, pol, m, lat, a.size)
                recs = [
                    _episode(runner, scene, a.seed + i, a.close_opening) for i in range(a.episodes)
                ]
                out[f"{m}/{who}"] = {"summary": _summary(recs), "episodes": recs}
                for k, s in out[f"{m}/{who}"]["summary"].items():
                    print(
                        f"{m:>11} {who:>7} {k:>8}: {s['episodes']:3d} eps, "
                        f"closed {s['closed']:3d}, "
                        f"close offset {s['close_offset_cm']} cm (|d| {s['close_dist_cm']}), "
                        f"closest {s['closest_cm']} cm",
                        flush=True,
                    )
    finally:
        scene.close()
    if a.json:
        a.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
