"""``python -m legs_f2f.sim [SCENE]``: run a scene's episodes and write their summary.

``python -m legs_f2f.sim carrot_handover [--robot R --policy expert --episodes N --seed S
--out DIR]`` runs N episodes (episode i uses seed S + i), writes ``DIR/summary.json`` and
``DIR/episode_<seed>.mp4`` (third-person view beside the wrist view), and prints the result.
``--policy DIR`` runs a learned bundle instead of the scene's expert, through the runtime with
zero latency in ``--mode`` (no video). ``python -m legs_f2f.sim stand`` runs the standing demo
(Go2 + Saber stands, UR5e holds). The flags are the fields of :class:`SimCommandConfig`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path


def _h(help_: str, **kw: object) -> dict:
    return {"help": help_, **kw}


@dataclass(frozen=True, kw_only=True)
class SimCommandConfig:
    """The flags of ``python -m legs_f2f.sim`` (checked per scene in :func:`main`).

    Attributes:
        scene: ``stand`` or a scene name.
        robot: embodiment, or None for the scene's own robot.
        policy: ``expert`` or a directory of learned checkpoints.
        mode: the inference mode a learned policy runs in (zero latency).
        episodes: number of episodes.
        seed: episode i uses seed + i.
        out: output directory (default ``out/SCENE``).
        video: write the MP4s (expert only).
        duration: simulated time of the standing demo [s].
        controller: chunk-link endpoint of an out-of-process controller, or None (in process).
    """

    scene: str = field(default="stand", metadata=_h("stand or a scene name", positional=True))
    robot: str | None = field(
        default=None,
        metadata=_h("embodiment (the scene's own robot; 'gripper' for the floating UMI gripper)"),
    )
    policy: str = field(
        default="expert", metadata=_h("'expert' or a directory of learned checkpoints")
    )
    mode: str = field(default="sync", metadata=_h("inference mode of a learned policy"))
    episodes: int = field(default=1, metadata=_h("number of episodes"))
    seed: int = field(default=0, metadata=_h("episode i uses seed SEED + i"))
    out: Path | None = field(default=None, metadata=_h("output directory (out/SCENE)"))
    video: bool = field(default=True, metadata=_h("write the MP4s"))
    duration: float = field(default=4.0, metadata=_h("[s] simulated time (stand)"))
    controller: str | None = field(
        default=None,
        metadata=_h(
            "tcp://HOST:PORT: the controller out of process (python -m wbc.serve); this "
            "process bridges the robot on DDS lo (expert only)"
        ),
    )

    def __post_init__(self) -> None:
        from legs_f2f.policy_registry import check_policy_spec
        from legs_f2f.runtime.modes import MODES

        check_policy_spec(self.policy)
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; valid modes: {', '.join(MODES)}")
        if not (isinstance(self.episodes, int) and self.episodes >= 1):
            raise ValueError(f"--episodes must be >= 1, got {self.episodes!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"--seed must be >= 0, got {self.seed!r}")


def _stand(args: SimCommandConfig) -> int:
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
    from legs_f2f.cli import add_config_args, parse_config
    from legs_f2f.scenes import SCENES

    names = ("stand", *SCENES)
    ap = argparse.ArgumentParser(
        prog="python -m legs_f2f.sim", description=__doc__.splitlines()[0], exit_on_error=False
    )
    add_config_args(ap, SimCommandConfig)
    try:
        args = parse_config(ap, SimCommandConfig, argv)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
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
    if args.policy != "expert":
        return _learned(args, robot)

    from tqdm import tqdm

    from legs_f2f.episode import EpisodeConfig, EpisodeError, run_episode
    from legs_f2f.experts import make_expert
    from legs_f2f.sim.video import VideoWriter

    out = args.out or Path("out") / args.scene
    out.mkdir(parents=True, exist_ok=True)
    scene = cls(robot=robot)
    policy = make_expert(args.scene)
    ep_cfg = EpisodeConfig(record_video=args.video)
    remote = None
    if args.controller:  # lockstep bridge + chunk link in place of the in-process driver
        from legs_f2f.remote_driver import RemoteDriver

        remote = RemoteDriver(scene, args.controller)
    fps = round(1.0 / scene.config.sim.camera_dt)
    details, videos = [], []
    bar = tqdm(
        range(args.seed, args.seed + args.episodes), desc=f"{args.scene}/{robot}", unit="episode"
    )
    for seed in bar:
        try:
            r = run_episode(scene, policy, seed, ep_cfg, driver=remote)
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
    _summarise(args, robot, out, details, videos)
    return 0


def _learned(args: SimCommandConfig, robot: str) -> int:
    """A learned bundle through the runtime with zero latency in ``args.mode`` (no video)."""
    from legs_f2f.driver import DriverError
    from legs_f2f.episode import ZERO_LATENCY
    from legs_f2f.policy_registry import PolicySpecError, resolve_policy
    from legs_f2f.runtime.modes import Mode, ModeConfig
    from legs_f2f.runtime.planners import make_provider
    from legs_f2f.runtime.runner import AsyncRunner, RunnerConfig
    from legs_f2f.scenes import make_scene

    try:
        policy = resolve_policy(args.policy, scene=args.scene, mode=args.mode)
    except PolicySpecError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = args.out or Path("out") / args.scene
    out.mkdir(parents=True, exist_ok=True)
    scene = make_scene(args.scene, robot=robot)
    mode = Mode(ModeConfig(name=args.mode), ZERO_LATENCY, make_provider(args.mode))
    runner = AsyncRunner(scene, policy, mode, RunnerConfig(render=True))
    try:
        details = [runner.run(s).to_dict() for s in range(args.seed, args.seed + args.episodes)]
    except DriverError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        scene.close()
    for d in details:
        d.pop("runtime", None)
    _summarise(args, robot, out, details, [])
    return 0


def _summarise(
    args: SimCommandConfig, robot: str, out: Path, details: list[dict], videos: list[str]
) -> None:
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


if __name__ == "__main__":
    sys.exit(main())
