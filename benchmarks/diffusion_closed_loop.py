"""Closed loop of a learned policy bundle through the async runtime; prints success per mode.

    python benchmarks/diffusion_closed_loop.py --bundle checkpoints/policy/carrot_handover \\
        --scene carrot_handover --robot gripper --modes sync,naive_async,vlash \\
        --latency 0.125,0.2,0.05 --episodes 10 --seed 10000 --out /tmp/cl.json

Episodes use seeds S, S+1, … (collection used 0..199, so evaluate on seeds >= 10000).
Frames are rendered at the size the bundle was trained on (96², resized to the model's
input). Each episode's record (success, execution time, failure, runtime stats) is appended
to ``--out``'s ``.jsonl`` at once; the summary JSON is rewritten after each mode.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch
    from _learned_runner import learned_runner

    from legs_f2f.runtime.latency import parse_latency
    from legs_f2f.runtime.learned_policy import (
        CANDIDATES,
        RELEASE_CONFIRM,
        SELECTION,
        SELECTIONS,
        load_bundle,
    )
    from legs_f2f.scenes import make_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", required=True)
    ap.add_argument("--scene", default="carrot_handover")
    ap.add_argument("--robot", default=None)
    ap.add_argument("--modes", default="sync")
    ap.add_argument("--latency", default="0.125,0.2,0.05")
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--seed", type=int, default=10000)
    ap.add_argument("--size", type=int, default=96, help="rendered frame side [px]")
    ap.add_argument("--out", type=Path, default=Path("/tmp/diffusion_closed_loop.json"))
    ap.add_argument(
        "--release-confirm",
        type=int,
        default=RELEASE_CONFIRM,
        help="future-anchored modes: calls in a row that must ask to open a held close "
        f"(LearnedPolicy release_confirm, default {RELEASE_CONFIRM}; 1: every chunk as sampled)",
    )
    ap.add_argument(
        "--candidates",
        type=int,
        default=CANDIDATES,
        help="chunks sampled per call, one kept by --selection (LearnedPolicy candidates, "
        f"default {CANDIDATES}; 1: one sample)",
    )
    ap.add_argument(
        "--selection",
        choices=SELECTIONS,
        default=SELECTION,
        help=f"how one of the candidates is kept (LearnedPolicy selection, default {SELECTION})",
    )
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    bundle = load_bundle(a.bundle)
    lat = parse_latency(a.latency)
    scene = make_scene(a.scene, robot=a.robot)
    summary = []
    a.out.parent.mkdir(parents=True, exist_ok=True)
    log = a.out.with_suffix(".jsonl").open("a")
    try:
        for m in a.modes.split(","):
            runner = learned_runner(
                scene,
                bundle.policy_for_mode(
                    m,
                    release_confirm=a.release_confirm,
                    candidates=a.candidates,
                    selection=a.selection,
                ),
                m,
                lat,
                a.size,
            )
            recs = []
            for i in range(a.episodes):
                t0 = time.perf_counter()
                r = runner.run(a.seed + i).to_dict()
                r.update(mode=m, scene=a.scene, robot=scene.robot, wall_s=time.perf_counter() - t0)
                recs.append(r)
                log.write(json.dumps(r) + "\n")
                log.flush()
                print(
                    f"{m} seed {r['seed']}: success {r['success']} exec {r['execution_time_s']} "
                    f"failure {r['failure']} ({r['wall_s']:.0f} s)",
                    flush=True,
                )
            ok = [r for r in recs if r["success"]]
            exe = [r["execution_time_s"] for r in ok if r["execution_time_s"] is not None]
            summary.append(
                {
                    "mode": m,
                    "scene": a.scene,
                    "robot": scene.robot,
                    "latency_s": lat.as_dict(),
                    "release_confirm": a.release_confirm,
                    "candidates": a.candidates,
                    "selection": a.selection,
                    "episodes": len(recs),
                    "seeds": [a.seed, a.seed + a.episodes - 1],
                    "success_rate": len(ok) / len(recs),
                    "mean_execution_time_s": float(np.mean(exe)) if exe else None,
                    "failures": sorted({str(r["failure"]) for r in recs if not r["success"]}),
                    "episodes_per_min": 60 * len(recs) / sum(r["wall_s"] for r in recs),
                }
            )
            a.out.write_text(json.dumps(summary, indent=1) + "\n")
    finally:
        scene.close()
        log.close()
    for s in summary:
        exe = s["mean_execution_time_s"]
        print(
            f"| {s['scene']} | {s['robot']} | {s['mode']} | {s['success_rate']:.2f} "
            f"({s['episodes']}) | {'–' if exe is None else f'{exe:.2f}'} | {s['failures']} | "
            f"{s['episodes_per_min']:.1f} ep/min |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
