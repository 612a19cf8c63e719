"""``python -m legs_f2f.sim [SCENE]``: run a scene's episodes and write their summary.

``python -m legs_f2f.sim carrot_handover [--robot R --policy expert --episodes N --seed S
--out DIR]`` runs N episodes (episode i uses seed S + i), writes ``DIR/summary.json`` and
``DIR/episode_<seed>.mp4`` (third-person view beside the wrist view), and prints the result.
``python -m legs_f2f.sim stand`` runs the standing demo (Go2 + Saber stands, UR5e holds).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

POLICIES = ("expert",)


def _stand(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from legs_f2f.sim.demo import DemoConfig, run_demo

    try:
        cfg = DemoConfig(duration_s=args.duration)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = args.out or Path("out") / "stand"
    with tqdm(total=round(cfg.duration_s * cfg.fps), desc="stand demo", unit="frame") as bar:
        s = run_demo(out, cfg, progress=bar)
    h = s["go2_trunk_height_m"]
    print(
        f"go2_saber trunk height {h['start']:.3f} -> {h['final']:.3f} m "
        f"(min {h['min']:.3f}, max {h['max']:.3f}); ur5e TCP drift "
        f"{s['ur5e_tcp_drift_mm_max']:.2f} mm; {s['real_time_factor']:.1f}x real time"
    )
    print(f"wrote {s['video']} and {out / 'summary.json'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from legs_f2f.scenes import SCENES

    names = ("stand", *SCENES)
    ap = argparse.ArgumentParser(prog="python -m legs_f2f.sim", description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default="stand", help=f"one of: {', '.join(names)}")
    ap.add_argument(
        "--robot",
        default=None,
        help="embodiment (default: the scene's own robot; 'gripper' for the floating UMI gripper)",
    )
    ap.add_argument("--policy", default="expert", help=f"one of: {', '.join(POLICIES)}")
    ap.add_argument("--episodes", type=int, default=1, help="number of episodes")
    ap.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED + i")
    ap.add_argument("--out", type=Path, default=None, help="output directory (default out/SCENE)")
    ap.add_argument("--no-video", action="store_true", help="do not write the MP4s")
    ap.add_argument("--duration", type=float, default=4.0, help="[s] simulated time (stand)")
    ap.add_argument(
        "--controller",
        default=None,
        metavar="tcp://HOST:PORT",
        help="controller "
        "out of process (python -m wbc.serve); this process bridges the robot on DDS lo",
    )
    args = ap.parse_args(argv)
    if args.scene not in names:
        print(
            f"error: unknown scene {args.scene!r}; valid scenes: {', '.join(names)}",
            file=sys.stderr,
        )
        return 2
    if args.scene == "stand":
        return _stand(args)
    cls = SCENES[args.scene]
    robot = args.robot or cls.robots[0]
    if robot not in cls.robots:
        print(
            f"error: scene {args.scene!r} does not support robot {robot!r}; valid robots: "
            f"{', '.join(cls.robots)}",
            file=sys.stderr,
        )
        return 2
    if args.policy not in POLICIES:
        print(
            f"error: unknown policy {args.policy!r}; valid policies: {', '.join(POLICIES)}",
            file=sys.stderr,
        )
        return 2
    if args.episodes < 1 or args.seed < 0:
        print("error: --episodes must be >= 1 and --seed >= 0", file=sys.stderr)
        return 2

    from tqdm import tqdm

    from legs_f2f.episode import EpisodeConfig, EpisodeError, run_episode
    from legs_f2f.experts import make_expert
    from legs_f2f.sim.video import VideoWriter

    out = args.out or Path("out") / args.scene
    out.mkdir(parents=True, exist_ok=True)
    scene = cls(robot=robot)
    policy = make_expert(args.scene)
    ep_cfg = EpisodeConfig(record_video=not args.no_video)
    if args.controller:  # lockstep bridge + chunk link in place of the in-process driver
        from legs_f2f.remote_driver import RemoteDriver, run_remote_episode

        remote = RemoteDriver(scene, args.controller)
    fps = round(1.0 / scene.config.sim.camera_dt)
    details, videos = [], []
    bar = tqdm(
        range(args.seed, args.seed + args.episodes), desc=f"{args.scene}/{robot}", unit="episode"
    )
    for seed in bar:
        try:
            if args.controller:
                r = run_remote_episode(scene, policy, seed, remote, ep_cfg)
            else:
                r = run_episode(scene, policy, seed, ep_cfg)
        except EpisodeError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        details.append(r.to_dict())
        if r.frames:
            path = out / f"episode_{seed}.mp4"
            with VideoWriter(path, fps=fps) as w:
                for f in r.frames:
                    w.add(f)
            videos.append(str(path))
        bar.set_postfix(success=f"{sum(d['success'] for d in details)}/{len(details)}")
    scene.close()
    times = [d["execution_time_s"] for d in details if d["success"]]
    summary = {
        "scene": args.scene,
        "robot": robot,
        "policy": args.policy,
        "episodes": len(details),
        "success_rate": sum(d["success"] for d in details) / len(details),
        "mean_execution_time_s": round(sum(times) / len(times), 3) if times else None,
        "episodes_detail": details,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    for d in details:
        res = "success" if d["success"] else f"failure ({d['failure']})"
        exe = f" in {d['execution_time_s']:.2f} s" if d["success"] else ""
        print(f"seed {d['seed']}: {res}{exe}")
    print(
        f"{args.scene} / {robot} / {args.policy}: success rate "
        f"{summary['success_rate']:.2f} over {len(details)} episode(s); wrote "
        f"{out / 'summary.json'}" + (f" and {len(videos)} video(s)" if videos else "")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
