"""A learned policy in closed loop against the expert's plan from the same inputs; prints errors.

    python benchmarks/diffusion_vs_expert.py --bundle checkpoints/policy/carrot_handover \\
        --scene carrot_handover --mode sync --latency 0,0,0 --seeds 10000,10001 [--verbose]

At every inference of the learned policy, the mode's privileged planner (the scene's expert,
reading the privileged state of the same window) plans from the same input. Per call: the
distance between the two chunks' first poses (``d0``), their poses 4 steps on (``d4``) and
the mean over the first 8 (what ``sync`` executes), both gripper commands, and how far the
measured tcp has turned from its first orientation of the episode (``rot``: the
demonstrations hold it within 0.5°, so any turn is the learner's own). This is the
on-policy error of behaviour cloning (the states are the learner's own), which the open-loop
check on demonstrations does not see; the expert's plan is what a DAgger label would be.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch
    from _learned_runner import learned_runner

    from legs_f2f.runtime.latency import parse_latency
    from legs_f2f.runtime.learned_policy import load_bundle
    from legs_f2f.runtime.planners import make_planner
    from legs_f2f.scenes import make_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", required=True)
    ap.add_argument("--scene", default="carrot_handover")
    ap.add_argument("--robot", default="gripper")
    ap.add_argument("--mode", default="sync")
    ap.add_argument("--latency", default="0.125,0.2,0.05")
    ap.add_argument("--seeds", default="10000,10001")
    ap.add_argument("--size", type=int, default=96, help="rendered frame side [px]")
    ap.add_argument("--verbose", action="store_true", help="print every call")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    scene = make_scene(a.scene, robot=a.robot)
    learned = load_bundle(a.bundle).policy_for_mode(a.mode)
    expert = make_planner(a.scene, a.mode)
    calls: list[dict] = []
    first_R: list[np.ndarray] = []

    def turned(R: np.ndarray) -> float:
        """Angle [deg] from the episode's first measured orientation."""
        if not first_R:
            first_R.append(R)
        c = (np.trace(first_R[0].T @ R) - 1.0) / 2.0
        return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))

    class Both:
        """The learned policy acts; the expert plans from the same input alongside."""

        def reset(self, seed: int) -> None:
            learned.reset(seed)
            expert.reset(seed)

        def __call__(self, inp):  # noqa: ANN001, ANN204
            x, e = learned(inp), expert(inp)
            p, q = x.T_odom_tcp[:, :3, 3], e.T_odom_tcp[:, :3, 3]
            n = min(len(p), len(q), 8)
            calls.append(
                {
                    "t": inp.obs.t,
                    "d0": float(np.linalg.norm(p[0] - q[0])),
                    "d4": float(np.linalg.norm(p[min(4, n - 1)] - q[min(4, n - 1)])),
                    "d8": float(np.linalg.norm(p[:n] - q[:n], axis=1).mean()),
                    "w_learned": float(x.gripper_width[0]),
                    "w_expert": float(e.gripper_width[0]),
                    "rot": turned(np.asarray(inp.obs.T_odom_tcp[-1])[:3, :3]),
                }
            )
            return x

    runner = learned_runner(scene, Both(), a.mode, parse_latency(a.latency), a.size)
    rows = []
    try:
        for seed in (int(s) for s in a.seeds.split(",")):
            calls.clear()
            first_R.clear()
            r = runner.run(seed)
            d = {k: np.array([c[k] for c in calls]) for k in ("d0", "d4", "d8", "rot")}
            rows.append((seed, r.evaluation.success, r.evaluation.failure, d))
            print(
                f"seed {seed}: success {r.evaluation.success} ({r.evaluation.failure}); "
                f"{len(calls)} calls; median d0 {np.median(d['d0']) * 100:.1f} cm, "
                f"d4 {np.median(d['d4']) * 100:.1f} cm, "
                f"mean over 8 {np.median(d['d8']) * 100:.1f} cm; turned at most "
                f"{d['rot'].max():.1f}°"
            )
            if a.verbose:
                for c in calls:
                    print(
                        f"  t {c['t']:.2f}: d0 {c['d0'] * 100:.1f} d4 {c['d4'] * 100:.1f} "
                        f"d8 {c['d8'] * 100:.1f} cm; width learned {c['w_learned']:.3f} "
                        f"expert {c['w_expert']:.3f} m; turned {c['rot']:.1f}°"
                    )
    finally:
        scene.close()
    all_ = {k: np.concatenate([r[3][k] for r in rows]) for k in ("d0", "d4", "d8")}
    turn = [float(r[3]["rot"].max()) for r in rows]
    print(
        f"all: median d0 {np.median(all_['d0']) * 100:.1f} cm, d4 "
        f"{np.median(all_['d4']) * 100:.1f} cm, mean over 8 {np.median(all_['d8']) * 100:.1f} cm "
        f"({sum(len(r[3]['d0']) for r in rows)} calls, {len(rows)} episodes); median of the "
        f"episodes' largest turn {np.median(turn):.1f}°"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
