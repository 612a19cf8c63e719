"""``python -m legs_f2f.sim [SCENE]``: run a scene's episodes and write their summary.

``python -m legs_f2f.sim carrot_handover`` runs the shipped carrot-handover F2F-AP bundle
(``checkpoints/policy/carrot_handover/``) on the scene's own robot (the Go2 + Saber) through
the whole-body controller and the asynchronous runtime at the paper's latency (Δo 0.125 +
Δi 0.2 + Δc 0.05 s, mode ``f2f``), writes ``DIR/summary.json`` and ``DIR/episode_<seed>.mp4``
(the third-person view beside the wrist view; in ``f2f`` the wrist view is ô(t+H), the
newest frame the policy saw with the Flow2Future flow painted on it), and prints the result.

The default policy is the scene's shipped F2F-AP bundle (``checkpoints/policy/SCENE/``) where
one ships, else the scene's scripted expert (the command says which). ``--policy expert``
runs the expert live at zero latency; ``--policy DIR`` runs any bundle, in ``--mode`` (default
``f2f``) at ``--latency`` (default the paper's). ``python -m legs_f2f.sim stand`` runs the
standing demo (Go2 + Saber stands, UR5e holds). The flags are the fields of
:class:`SimCommandConfig`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
SHIPPED_BUNDLES = REPO_ROOT / "checkpoints" / "policy"
"""``SHIPPED_BUNDLES/SCENE/`` holds a scene's shipped bundle (one checkpoint per variant)."""
LEARNED_MODE = "f2f"
LEARNED_LATENCY = "0.125,0.2,0.05"  # the paper's Δo, Δi, Δc [s]


def _h(help_: str, **kw: object) -> dict:
    return {"help": help_, **kw}


def shipped_bundle(scene: str) -> Path | None:
    """The scene's shipped bundle directory, or None where none ships (no F2F-AP in it)."""
    d = SHIPPED_BUNDLES / scene
    ok = (d / "f2f_ap" / "config.json").exists() and (d / "f2f_ap" / "model.safetensors").exists()
    return d if ok else None


@dataclass(frozen=True, kw_only=True)
class SimCommandConfig:
    """The flags of ``python -m legs_f2f.sim`` (checked per scene in :func:`main`).

    Attributes:
        scene: ``stand`` or a scene name.
        robot: embodiment, or None for the scene's own robot.
        policy: ``expert``, a directory of learned checkpoints, or None for the default: the
            scene's shipped F2F-AP bundle where one ships, else the expert.
        mode: the inference mode of a learned policy, None for ``f2f``.
        latency: ``OBS,INFERENCE,CONTROLLER`` [s] of a learned policy, None for the paper's.
        episodes: number of episodes.
        seed: episode i uses seed + i.
        out: output directory (default ``out/SCENE``).
        video: write the MP4s.
        timeout_s: episode time limit [s], None for the scene's own (short test runs).
        duration: simulated time of the standing demo [s].
        controller: chunk-link endpoint of an out-of-process controller, or None (in process).
    """

    scene: str = field(default="stand", metadata=_h("stand or a scene name", positional=True))
    robot: str | None = field(
        default=None,
        metadata=_h("embodiment (the scene's own robot; 'gripper' for the floating UMI gripper)"),
    )
    policy: str | None = field(
        default=None,
        metadata=_h(
            "'expert' or a directory of learned checkpoints (a bundle); default: the scene's "
            "shipped F2F-AP bundle, checkpoints/policy/SCENE, where one ships, else 'expert'"
        ),
    )
    mode: str | None = field(
        default=None,
        metadata=_h(f"inference mode of a learned policy (default: {LEARNED_MODE})"),
    )
    latency: str | None = field(
        default=None,
        metadata=_h(
            "OBS,INFERENCE,CONTROLLER [s] of a learned policy (default: the paper's, "
            f"{LEARNED_LATENCY}); jitter as 0.2+-0.05 or 0.2~0.05"
        ),
    )
    episodes: int = field(default=1, metadata=_h("number of episodes"))
    seed: int = field(default=0, metadata=_h("episode i uses seed SEED + i"))
    out: Path | None = field(default=None, metadata=_h("output directory (default: out/SCENE)"))
    video: bool = field(default=True, metadata=_h("write the MP4s"))
    timeout_s: float | None = field(
        default=None,
        metadata=_h("[s] episode time limit (default: the scene's); for short trial runs"),
    )
    duration: float = field(default=4.0, metadata=_h("[s] simulated time (stand)"))
    controller: str | None = field(
        default=None,
        metadata=_h(
            "tcp://HOST:PORT: the controller out of process (python -m wbc.serve); this "
            "process bridges the robot on DDS lo (lockstep) and runs the policy, the expert's "
            "or a learned one through the runtime"
        ),
    )

    def __post_init__(self) -> None:
        from legs_f2f.policy_registry import check_policy_spec
        from legs_f2f.runtime.latency import parse_latency
        from legs_f2f.runtime.modes import MODES

        if self.policy is not None:
            check_policy_spec(self.policy)
        if self.mode is not None and self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; valid modes: {', '.join(MODES)}")
        if self.latency is not None:
            parse_latency(self.latency)
        if not (isinstance(self.episodes, int) and self.episodes >= 1):
            raise ValueError(f"--episodes must be >= 1, got {self.episodes!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"--seed must be >= 0, got {self.seed!r}")
        if self.timeout_s is not None and not 0.5 <= self.timeout_s <= 600.0:
            raise ValueError(f"--timeout-s must be in [0.5, 600] s, got {self.timeout_s!r}")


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
    spec = args.policy
    if spec is None:  # the default: the scene's shipped F2F-AP bundle, else the expert
        bundle = shipped_bundle(args.scene)
        if bundle is None:
            print(
                f"{args.scene}: no shipped policy bundle ({_shown(SHIPPED_BUNDLES / args.scene)}"
                "): running the scripted expert (--policy DIR runs a learned bundle)"
            )
            spec = "expert"
        else:
            spec = str(bundle)
            print(
                f"{args.scene}: running the shipped F2F-AP bundle {_shown(bundle)} "
                "(--policy expert runs the scripted expert)"
            )
    scene_config = None
    if args.timeout_s is not None:
        scene_config = replace(cls.config_cls(), timeout_s=args.timeout_s)
    if spec != "expert":
        return _learned(args, robot, spec, scene_config)
    if args.mode is not None or args.latency is not None:
        print(
            "error: --mode and --latency are for a learned policy (--policy DIR); the expert "
            "runs live at zero latency (python -m legs_f2f.eval runs it through the modes)",
            file=sys.stderr,
        )
        return 2

    from tqdm import tqdm

    from legs_f2f.episode import EpisodeConfig, EpisodeError, run_episode
    from legs_f2f.experts import make_expert
    from legs_f2f.sim.video import VideoWriter

    out = args.out or Path("out") / args.scene
    out.mkdir(parents=True, exist_ok=True)
    scene = cls(robot=robot, config=scene_config)
    policy = make_expert(args.scene)
    ep_cfg = EpisodeConfig(record_video=args.video)
    made = _remote_driver(scene, args.controller)
    if made is None:
        return 2
    remote, remote_errors = made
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
        except remote_errors as e:  # the controller stopped answering
            remote.close()
            scene.close()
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
    _summarise(args.scene, robot, "expert", {}, out, details, videos)
    return 0


def _remote_driver(scene: object, endpoint: str | None):
    """``--controller``'s driver: ``(RemoteDriver, (RemoteDriverError,))`` (the lockstep bridge
    and the chunk link in place of the in-process driver, and the error it raises when the
    controller does not answer), ``(None, ())`` without an endpoint, or None when it cannot be
    made (the error printed, the scene closed). Imported only when asked for: the bridge needs
    the robot extra."""
    if not endpoint:
        return None, ()
    from legs_f2f.remote_driver import RemoteDriver, RemoteDriverError

    try:
        return RemoteDriver(scene, endpoint), (RemoteDriverError,)
    except (RemoteDriverError, ValueError) as e:
        scene.close()
        print(f"error: {e}", file=sys.stderr)
        return None


def _shown(p: Path) -> str:
    """``p`` relative to the working directory where it lies below it."""
    try:
        return str(p.relative_to(Path.cwd()))
    except ValueError:
        return str(p)


def _learned(args: SimCommandConfig, robot: str, spec: str, scene_config: object) -> int:
    """A learned bundle through the runtime in ``args.mode`` at ``args.latency`` (defaults:
    ``f2f`` at the paper's latency); the video's wrist view is ô(t+H) where the mode paints it."""
    from tqdm import tqdm

    from legs_f2f.driver import DriverError
    from legs_f2f.episode import EpisodeConfig
    from legs_f2f.episode_video import EpisodeVideo, KeepLast, flow_provider
    from legs_f2f.policy_registry import PolicySpecError, resolve_policy
    from legs_f2f.runtime.flow2future_provider import Flow2FutureProviderError
    from legs_f2f.runtime.latency import parse_latency
    from legs_f2f.runtime.learned_policy import BundleError, LearnedPolicy, LearnedPolicyError
    from legs_f2f.runtime.modes import Mode, ModeConfig, ModeError
    from legs_f2f.runtime.planners import make_provider
    from legs_f2f.runtime.runner import AsyncRunner, RunnerConfig
    from legs_f2f.scenes import make_scene

    mode_name = args.mode or LEARNED_MODE
    latency_text = args.latency or LEARNED_LATENCY
    latency = parse_latency(latency_text)
    try:
        policy = resolve_policy(spec, scene=args.scene, mode=mode_name)
        # a painted f2f checkpoint: its Flow2Future provider (kept for the video's wrist view)
        f2f = flow_provider(spec, mode_name, policy)
        provider = KeepLast(f2f) if f2f is not None else None
        mode = Mode(ModeConfig(name=mode_name), latency, provider or make_provider(mode_name))
    except (PolicySpecError, BundleError, ModeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    name = policy.variant.name if isinstance(policy, LearnedPolicy) else "learned"
    if isinstance(policy, LearnedPolicy) and policy.variant.action_offset_steps != mode.offset:
        print(
            f"error: the {name!r} checkpoint predicts actions from t+"
            f"{policy.variant.action_offset_steps} steps, but mode {mode_name!r} at latency "
            f"{latency_text} s starts them at t+{mode.offset} (H = {mode.H}); use a latency "
            f"with H = {policy.variant.action_offset_steps} (e.g. {LEARNED_LATENCY})",
            file=sys.stderr,
        )
        return 2
    out = args.out or Path("out") / args.scene
    out.mkdir(parents=True, exist_ok=True)
    scene = make_scene(args.scene, robot=robot, config=scene_config)
    made = _remote_driver(scene, args.controller)
    if made is None:
        return 2
    remote, remote_errors = made
    view = EpisodeConfig().view_size  # (height, width) of the third-person view, as the expert's
    tail_s = EpisodeConfig().tail_s if args.video else 0.0
    runner = AsyncRunner(
        scene, policy, mode, RunnerConfig(render=True, tail_s=tail_s), driver=remote
    )
    fps = round(1.0 / scene.config.sim.camera_dt)
    details, videos = [], []
    bar = tqdm(
        range(args.seed, args.seed + args.episodes),
        desc=f"{args.scene}/{robot}/{name}",
        unit="episode",
    )
    try:
        for seed in bar:
            video = None
            if args.video:
                video = EpisodeVideo(
                    out / f"episode_{seed}.mp4",
                    fps=fps,
                    view=view,
                    camera=runner.config.camera,
                    size=runner.config.image_size,
                    keep=provider,
                )

            won = f"success={sum(d['success'] for d in details)}/{len(details)}, "

            def frame(s: object, video: EpisodeVideo | None = video, won: str = won) -> None:
                bar.set_postfix_str(f"{won}t={s.time:.1f} s")  # simulated time, at 10 Hz
                if video is not None:
                    video(s)

            r = runner.run(seed, on_frame=frame)  # a crash leaves only the .part video
            if video is not None:
                video.close()
                videos.append(str(video.path))
            d = r.to_dict()
            d.pop("runtime", None)
            details.append(d)
            bar.set_postfix(success=f"{sum(d['success'] for d in details)}/{len(details)}")
    except (DriverError, LearnedPolicyError, Flow2FutureProviderError, *remote_errors) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        if remote is not None:
            remote.close()
        scene.close()
    extra = {"bundle": _shown(Path(spec)), "mode": mode_name, "latency_s": latency.as_dict()}
    if args.controller:
        extra["controller"] = args.controller
    _summarise(args.scene, robot, name, extra, out, details, videos)
    return 0


def _summarise(
    scene: str,
    robot: str,
    policy: str,
    extra: dict,
    out: Path,
    details: list[dict],
    videos: list[str],
) -> None:
    """Write ``out/summary.json`` (scene, robot, policy, ``extra`` (a learned policy's bundle,
    mode and latency), episodes, success rate, mean execution time, the episodes) and print
    the verdict."""
    times = [d["execution_time_s"] for d in details if d["success"]]
    summary = {
        "scene": scene,
        "robot": robot,
        "policy": policy,
        **extra,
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
    how = ""
    if extra:
        lat = extra["latency_s"]
        how = f" ({extra['mode']}, latency {lat['obs']}+{lat['inference']}+{lat['controller']} s)"
    print(
        f"{scene} / {robot} / {policy}{how}: success rate "
        f"{summary['success_rate']:.2f} over {len(details)} episode(s); wrote "
        f"{out / 'summary.json'}" + (f" and {len(videos)} video(s)" if videos else "")
    )


if __name__ == "__main__":
    sys.exit(main())
