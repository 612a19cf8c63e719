"""``python -m legs_f2f.collect SCENE --episodes N --out PATH``: record expert demonstrations.

The floating UMI gripper, driven by the scene's privileged expert, is recorded at ``--fps``
(10 Hz) from its wrist camera at ``--size``² (224²) into a zarr replay buffer in UMI's layout
(:mod:`legs_f2f.data.recorder` lists the arrays), with ground-truth flow labels computed per
episode before it is committed. Episode i uses seed S + i; every episode is kept, and
``meta/episode_seed``, ``meta/episode_success`` and ``meta/episode_execution_time_s`` (NaN
unless successful) say how it went. ``--resume`` continues after the last complete episode
of an existing buffer (its collection settings and scene version must match); a crash
loses at most the episodes that were being recorded. ``--workers N`` records N episodes at
a time on local Ray actors (``--ray-address ADDR``: on a cluster); the buffer is appended in
seed order, the same buffer as a serial run's; without Ray installed the run is serial.
The store's root attributes hold ``scene=<name>`` and ``scene_version=<N>`` (N from
:data:`policy.data.store_version.SCENE_VERSIONS`, which training checks) and the settings
under ``collect``. A summary is written to ``PATH/collect_summary.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

# the settings stored in the buffer's attributes; --resume refuses a mismatch
_SETTINGS = (
    "scene",
    "robot",
    "fps",
    "size",
    "seed",
    "camera",
    "flow_horizon",
    "learner",
    "beta",
    "learner_mode",
    "label_tolerance",
    "label_planned_close",
    "label_adopt_grasp",
    "label_regrasp",
)


class CollectError(ValueError):
    """Bad collection settings or a buffer they do not match."""


@dataclass(frozen=True, kw_only=True)
class CollectConfig:
    """What to collect.

    Attributes:
        scene: registered scene name.
        episodes: total episodes the buffer should hold when done.
        out: the buffer's directory.
        fps: camera / recording rate [Hz]; its period must be a whole number of control ticks.
        size: square image side [px].
        seed: S; episode i uses seed S + i.
        camera: the recorded camera (UMI's camera0 is the wrist camera).
        flow_horizon: H of the flow labels [frames].
        resume: append to an existing buffer.
        overwrite: replace an existing buffer.
        learner: a policy bundle directory: record relabelled (DAgger) episodes, its ``umi``
            checkpoint driving the gripper and the expert labelling every step
            (:mod:`legs_f2f.data.dagger`); None records the expert's demonstrations.
        beta: with a learner, the probability that the expert drives a segment.
        learner_mode: how the learner drives (:data:`legs_f2f.data.dagger.LEARNER_MODES`):
            ``sync`` runs its ``umi``; ``vlash`` / ``f2f`` run that mode's checkpoint as the
            asynchronous runtime would at its trained latency H, and every step also gets the
            label from the runtime's s(t+H) (``expert_future``).
        label_tolerance: with a learner, the labeller's
            :attr:`~legs_f2f.experts.ExpertConfig.phase_tolerance`.
        label_planned_close: with a learner, the labeller's
            :attr:`~legs_f2f.experts.ExpertConfig.planned_close`.
        label_adopt_grasp: with a learner, the labeller's
            :attr:`~legs_f2f.experts.ExpertConfig.adopt_grasp`.
        label_regrasp: with a learner, the labeller's
            :attr:`~legs_f2f.experts.ExpertConfig.regrasp`.
        workers: episodes recorded in parallel on Ray actors (1: serial, no Ray); the buffer
            is written in seed order by this process, so it is the serial run's.
        ray_address: an existing Ray cluster, or None for a local instance.
    """

    scene: str
    episodes: int
    out: Path
    fps: float = 10.0
    size: int = 224
    seed: int = 0
    camera: str = "wrist_cam"
    flow_horizon: int = 4
    resume: bool = False
    overwrite: bool = False
    learner: Path | None = None
    beta: float = 0.3
    learner_mode: str = "sync"
    label_tolerance: float = 1.0
    label_planned_close: bool = False
    label_adopt_grasp: bool = False
    label_regrasp: bool = False
    workers: int = 1
    ray_address: str | None = None

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise CollectError(f"--episodes must be >= 1, got {self.episodes}")
        if not 0.5 <= self.fps <= 100.0:
            raise CollectError(f"--fps must be in [0.5, 100] Hz, got {self.fps}")
        if not 16 <= self.size <= 1024:
            raise CollectError(f"--size must be in [16, 1024] px, got {self.size}")
        if self.seed < 0:
            raise CollectError(f"--seed must be >= 0, got {self.seed}")
        if self.flow_horizon < 1:
            raise CollectError(f"--horizon must be >= 1, got {self.flow_horizon}")
        if self.resume and self.overwrite:
            raise CollectError("--resume and --overwrite exclude each other")
        if not 0.0 <= self.beta <= 1.0:
            raise CollectError(f"--beta must be in [0, 1], got {self.beta}")
        if self.learner is not None and not Path(self.learner).is_dir():
            raise CollectError(f"--learner {self.learner} is not a policy bundle directory")
        if not 1.0 <= self.label_tolerance <= 5.0:
            raise CollectError(f"--label-tolerance must be in [1, 5], got {self.label_tolerance}")
        for flag, on in (
            ("--label-planned-close", self.label_planned_close),
            ("--label-adopt-grasp", self.label_adopt_grasp),
            ("--label-regrasp", self.label_regrasp),
        ):
            if on and self.learner is None:
                raise CollectError(f"{flag} labels a learner's states: give --learner")
        from legs_f2f.data.dagger import LEARNER_MODES

        if self.learner_mode not in LEARNER_MODES:
            raise CollectError(
                f"--learner-mode must be one of {', '.join(LEARNER_MODES)}, "
                f"got {self.learner_mode!r}"
            )
        from legs_f2f.ray_pool import RayPoolError, check_workers

        try:
            check_workers(self.workers, self.ray_address)
        except RayPoolError as e:
            raise CollectError(str(e)) from None

    def settings(self) -> dict:
        """The settings a resumed collection must share (JSON)."""
        d = asdict(self) | {"robot": "gripper"}
        d["learner"] = None if self.learner is None else str(self.learner)
        d["beta"] = None if self.learner is None else self.beta
        d["learner_mode"] = None if self.learner is None else self.learner_mode
        d["label_tolerance"] = None if self.learner is None else self.label_tolerance
        out = {k: d[k] for k in _SETTINGS}
        # the stores collected before these settings existed hold neither
        if out["learner_mode"] in (None, "sync"):
            del out["learner_mode"]
        if out["label_tolerance"] in (None, 1.0):
            del out["label_tolerance"]
        for k in ("label_planned_close", "label_adopt_grasp", "label_regrasp"):
            if not out[k]:
                del out[k]
        return out


def _open_buffer(cfg: CollectConfig, version: int):  # noqa: ANN202
    from legs_f2f.data import ReplayBuffer

    if cfg.resume:
        if not cfg.out.exists():
            raise CollectError(f"--resume: no buffer at {cfg.out}")
        buf = ReplayBuffer.open(cfg.out, mode="a")
        stored = {k: buf.attrs.get("collect", {}).get(k) for k in _SETTINGS}
        want = cfg.settings()
        diff = {k: (stored[k], want.get(k)) for k in _SETTINGS if stored[k] != want.get(k)}
        if diff:
            raise CollectError(
                f"--resume: {cfg.out} was collected with other settings "
                + ", ".join(f"{k}: stored {a!r} vs asked {b!r}" for k, (a, b) in diff.items())
            )
        stored_version = buf.attrs.get("scene_version")
        if stored_version != version:
            raise CollectError(
                f"--resume: {cfg.out} holds {cfg.scene} version {stored_version}, the current "
                f"version is {version}; collect a new store (or --overwrite this one)"
            )
        if buf.n_episodes:
            last = int(buf.get_meta("episode_seed")[-1])
            if last != cfg.seed + buf.n_episodes - 1:
                raise CollectError(
                    f"--resume: last stored seed {last} does not follow "
                    f"seed {cfg.seed} + episode index"
                )
        return buf
    if cfg.out.exists() and not cfg.overwrite:
        raise CollectError(f"{cfg.out} exists; pass --resume to continue it or --overwrite")
    buf = ReplayBuffer.create(cfg.out, overwrite=cfg.overwrite)
    buf.set_attrs(collect=cfg.settings(), scene=cfg.scene, scene_version=version)
    return buf


class CollectWorker:
    """Records episodes of one scene: one in a serial run, one per Ray actor in a parallel one.

    Args:
        scene, fps, size, camera, flow_horizon, learner, beta, seed: as :class:`CollectConfig`.
    """

    def __init__(
        self,
        *,
        scene: str,
        fps: float,
        size: int,
        camera: str,
        flow_horizon: int,
        learner: str | None = None,
        beta: float = 0.3,
        learner_mode: str = "sync",
        label_tolerance: float = 1.0,
        label_planned_close: bool = False,
        label_adopt_grasp: bool = False,
        label_regrasp: bool = False,
        seed: int = 0,
    ):
        from legs_f2f.data.episode_runner import EpisodeRunner

        kw = dict(fps=fps, size=size, camera=camera, flow_horizon=flow_horizon)
        if learner is None:
            self.runner = EpisodeRunner(scene, **kw)
            return
        import torch

        from legs_f2f.data.dagger import DaggerRunner
        from legs_f2f.runtime.learned_policy import BundleError, load_bundle

        torch.set_num_threads(1)  # one small inference per chunk: threads only contend
        try:
            policy = load_bundle(learner).policy_for_mode(learner_mode)
        except BundleError as e:
            raise CollectError(f"--learner: {e}") from None
        horizon = policy.variant.horizon if learner_mode != "sync" else 0
        self.runner = DaggerRunner(
            scene,
            policy,
            beta=beta,
            mode=learner_mode,
            horizon=horizon,
            phase_tolerance=label_tolerance,
            planned_close=label_planned_close,
            adopt_grasp=label_adopt_grasp,
            regrasp=label_regrasp,
            seed=seed,
            **kw,
        )

    def run(self, task: dict) -> dict:
        """``task`` = {seed}; returns {episode: arrays by key, meta: the episode's meta}."""
        seed = int(task["seed"])
        episode, ev = self.runner.run(seed)
        meta = {
            "episode_seed": np.int64(seed),
            "episode_success": np.bool_(ev.success),
            "episode_execution_time_s": np.float64(
                np.nan if ev.execution_time_s is None else ev.execution_time_s
            ),
        }
        return {"episode": episode, "meta": meta}

    def close(self) -> None:
        self.runner.close()


def _episodes(cfg: CollectConfig, seeds: list[int]):
    """{episode, meta} of each seed, in seed order, serially or on Ray."""
    from legs_f2f.ray_pool import parallel_request, run_pool

    init = dict(
        scene=cfg.scene,
        fps=cfg.fps,
        size=cfg.size,
        camera=cfg.camera,
        flow_horizon=cfg.flow_horizon,
        learner=None if cfg.learner is None else str(cfg.learner),
        beta=cfg.beta,
        learner_mode=cfg.learner_mode,
        label_tolerance=cfg.label_tolerance,
        label_planned_close=cfg.label_planned_close,
        label_adopt_grasp=cfg.label_adopt_grasp,
        label_regrasp=cfg.label_regrasp,
        seed=cfg.seed,
    )
    if seeds and parallel_request(cfg.workers, cfg.ray_address):
        print(f"recording on {cfg.workers} workers ({cfg.ray_address or 'a local Ray instance'})")
        yield from run_pool(
            CollectWorker,
            init,
            "run",
            [{"seed": s} for s in seeds],
            workers=cfg.workers,
            ray_address=cfg.ray_address,
            ordered=True,
        )
        return
    worker = CollectWorker(**init)
    try:
        for s in seeds:
            yield worker.run({"seed": s})
    finally:
        worker.close()


def collect(cfg: CollectConfig, *, progress: bool = True) -> dict:
    """Record episodes into the buffer until it holds ``cfg.episodes``.

    Returns:
        The summary (also written to ``out/collect_summary.json``).
    """
    from tqdm import tqdm

    from legs_f2f.scenes import SCENES

    if cfg.scene not in SCENES:
        raise CollectError(f"unknown scene {cfg.scene!r}; valid scenes: {', '.join(SCENES)}")
    if "gripper" not in SCENES[cfg.scene].robots:
        raise CollectError(f"scene {cfg.scene!r} has no floating-gripper version")
    version = SCENES[cfg.scene].version
    buf = _open_buffer(cfg, version)
    if buf.repaired["steps"] or buf.repaired["episode_ends"]:
        print(f"removed {buf.repaired['steps']} uncommitted steps left by an interrupted run")
    start = buf.n_episodes
    results, t0 = [], time.perf_counter()
    bar = tqdm(
        desc=f"collect {cfg.scene}",
        unit="ep",
        disable=not progress,
        initial=start,
        total=cfg.episodes,
    )
    for r in _episodes(cfg, [cfg.seed + i for i in range(start, cfg.episodes)]):
        buf.add_episode(r["episode"], r["meta"])
        results.append(bool(r["meta"]["episode_success"]))
        bar.update(1)
        bar.set_postfix(success=f"{np.mean(results):.0%}", frames=len(r["episode"]["timestamp"]))
    bar.close()
    wall = time.perf_counter() - t0
    success = buf.get_meta("episode_success") if buf.n_episodes else np.zeros(0, bool)
    valid = buf.get("flow_valid") if buf.n_episodes else np.zeros((0, 4), bool)
    summary = {
        **cfg.settings(),
        "scene_version": version,
        "out": str(cfg.out),
        "episodes": buf.n_episodes,
        "recorded_now": len(results),
        "steps": buf.n_steps,
        "success_rate": float(success.mean()) if success.size else None,
        "flow_valid_fraction": float(valid.mean()) if valid.size else None,
        "wall_s": round(wall, 2),
        "episodes_per_minute": round(60.0 * len(results) / wall, 2) if results else None,
    }
    (cfg.out / "collect_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    ap = argparse.ArgumentParser(
        prog="python -m legs_f2f.collect", description=__doc__.splitlines()[0]
    )
    ap.add_argument("scene", help="registered scene name")
    ap.add_argument("--episodes", type=int, required=True, help="episodes the buffer should hold")
    ap.add_argument("--out", type=Path, required=True, help="buffer directory (.zarr)")
    ap.add_argument("--fps", type=float, default=10.0, help="recording rate [Hz]")
    ap.add_argument("--size", type=int, default=224, help="image side [px]")
    ap.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED + i")
    ap.add_argument("--camera", default="wrist_cam", help="recorded camera")
    ap.add_argument("--horizon", type=int, default=4, help="flow label horizon H [frames]")
    ap.add_argument("--resume", action="store_true", help="continue an existing buffer")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing buffer")
    ap.add_argument(
        "--learner",
        type=Path,
        default=None,
        help="policy bundle: record DAgger episodes (its umi drives, the expert labels)",
    )
    ap.add_argument("--beta", type=float, default=0.3, help="DAgger: expert-driven fraction")
    ap.add_argument(
        "--learner-mode",
        default="sync",
        help="DAgger: sync (its umi drives), or vlash / f2f (that checkpoint drives at its "
        "latency H, labelled also from the runtime's s(t+H))",
    )
    ap.add_argument(
        "--label-tolerance",
        type=float,
        default=1.0,
        help="DAgger: the labeller's phase tolerance (x the demonstrations' reach distances)",
    )
    ap.add_argument(
        "--label-planned-close",
        action="store_true",
        help="DAgger: the labeller's plans close the fingers where they reach the grasp",
    )
    ap.add_argument(
        "--label-adopt-grasp",
        action="store_true",
        help="DAgger: the labeller keeps a grasp the learner holds instead of opening it",
    )
    ap.add_argument(
        "--label-regrasp",
        action="store_true",
        help="DAgger: the labeller gives up a close of the learner's that holds nothing and "
        "approaches again",
    )
    ap.add_argument(
        "--workers", type=int, default=1, help="episodes in parallel on Ray (default 1: serial)"
    )
    ap.add_argument("--ray-address", default=None, help="join this Ray cluster (default: local)")
    args = ap.parse_args(argv)
    from legs_f2f.data import ReplayBufferError
    from legs_f2f.scenes import SceneConfigError

    try:
        cfg = CollectConfig(
            scene=args.scene,
            episodes=args.episodes,
            out=args.out,
            fps=args.fps,
            size=args.size,
            seed=args.seed,
            camera=args.camera,
            flow_horizon=args.horizon,
            resume=args.resume,
            overwrite=args.overwrite,
            learner=args.learner,
            beta=args.beta,
            learner_mode=args.learner_mode,
            label_tolerance=args.label_tolerance,
            label_planned_close=args.label_planned_close,
            label_adopt_grasp=args.label_adopt_grasp,
            label_regrasp=args.label_regrasp,
            workers=args.workers,
            ray_address=args.ray_address,
        )
        s = collect(cfg)
    except (CollectError, ReplayBufferError, SceneConfigError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rate = "n/a" if s["success_rate"] is None else f"{s['success_rate']:.0%}"
    print(
        f"{s['scene']}: {s['recorded_now']} episodes recorded now, {s['episodes']} in "
        f"{s['out']} (version {s['scene_version']}; {s['steps']} frames at {s['fps']:g} Hz, "
        f"{s['size']}²); {'expert' if cfg.learner is None else 'episode'} success "
        f"{rate}; flow labels valid {s['flow_valid_fraction'] or 0:.0%}; "
        f"{s['episodes_per_minute'] or 0} episodes/min"
    )
    print(f"wrote {cfg.out / 'collect_summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
