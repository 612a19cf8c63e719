"""``python -m legs_f2f.eval``: scenes × modes × latencies × seeds through the async runtime.

Example (the paper's latency, then a sweep of the total latency; ``--workers 4`` runs the
episodes on 4 local Ray actors, ``--ray-address ADDR`` on a running cluster, with results
identical to a serial run; without Ray installed, the run is serial)::

    python -m legs_f2f.eval --scene carrot_handover --modes sync,naive_async,vlash,f2f,oracle \\
        --policy expert --latency 0.125,0.2,0.05 --episodes 50 --seed 0 --out DIR
    python -m legs_f2f.eval ... --sweep-total 0.1,0.2,0.4,0.6,0.8 --out DIR

Episode i of every mode and latency uses seed S + i (a paired comparison). Every finished
episode is appended to ``DIR/episodes.jsonl`` at once, so a killed run resumes from what it
wrote; after each cell ``DIR/results.json`` (one entry per scene, robot, policy, mode and
latency), ``DIR/results.md`` and, for a sweep, ``DIR/success_vs_latency.png`` are rewritten;
cells the policy refuses (a learned checkpoint trained for another H) are listed with the
reason in ``DIR/unavailable.json``, and the run's speed in ``DIR/throughput.json``.

``--video VDIR`` also writes one MP4 per episode run, ``VDIR/SCENE_MODE_seedS.mp4`` (with
``_dMSms`` before ``_seed``, the total latency, when several latencies run): the third-person
view beside the wrist view (:mod:`legs_f2f.episode_video`, the frames of
``python -m legs_f2f.sim``). In ``f2f`` with a painted checkpoint the wrist view is ô(t+H),
the newest frame with the flow its Flow2Future checkpoint predicts painted on it, by default
(``--no-video-flow``: o(t)); in every other mode, and for the expert, it is o(t) at the
``--image-size`` the policy sees. The videos change no result (the policy is handed what it
is handed without them; the episode ends at the verdict, no tail); each Ray worker writes
its own episodes' files; episodes resumed from ``episodes.jsonl`` are not rerun for a video.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np


def _h(help_: str, **kw: object) -> dict:
    return {"help": help_, **kw}


PLAN_H = ("latency", "trained")
"""What ``plan_h`` may be: the H the future-state modes plan with."""
PLAN_H_MODES = ("vlash", "f2f")
"""The modes ``plan_h = "trained"`` plans with the checkpoint's H."""


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    """One evaluation run; every field is a flag of ``python -m legs_f2f.eval``
    (:mod:`legs_f2f.cli`).

    Attributes:
        scenes: scene names (``--scene a,b``).
        robot: embodiment, or None for each scene's own robot.
        modes: inference modes.
        policy: ``expert`` or a directory of learned checkpoints
            (:func:`legs_f2f.policy_registry.resolve_policy`).
        latency: ``OBS,INFERENCE,CONTROLLER`` [s] (jitter as ``0.2+-0.05`` or ``0.2~0.05``).
        sweep_total: total latencies [s] to sweep, split in the ``latency`` proportions, or
            None for ``latency`` alone.
        episodes: episodes per cell.
        seed: seed of episode 0 (episode i uses seed + i in every cell: paired).
        clock: ``sim`` or ``wall``.
        aggregation: chunk aggregation of the naive modes.
        dt: action interval [s].
        chunk_len: actions per chunk.
        replan_steps: async modes: least action steps between two observations used (1:
            an inference per action step; the low-frequency inference ablation uses more).
        timeout_s: episode time limit [s], or None for the scene's own.
        out: output directory.
        progress: show a progress bar.
        image_size: side of the rendered wrist frames a learned policy sees [px] (the
            side its stores were collected at; the model resizes to its own input).
        workers: episodes run in parallel on Ray actors (1: serial, no Ray).
        ray_address: an existing Ray cluster to run on, or None for a local instance.
        video: directory of one MP4 per episode (third person | wrist), or None for none.
        video_flow: in the videos of ``f2f`` with a painted checkpoint, the wrist view is
            ô(t+H) with the predicted flow painted (False: o(t)).
        latencies: the latency models run (derived from ``latency`` and ``sweep_total``).
    """

    scenes: tuple[str, ...] = field(
        default=("carrot_handover",), metadata=_h("scene name(s), comma-separated", flag="--scene")
    )
    robot: str | None = field(
        default=None, metadata=_h("embodiment (default: each scene's own robot)")
    )
    modes: tuple[str, ...] = field(
        default=("sync", "naive_async", "vlash", "f2f", "oracle"),
        metadata=_h("inference modes, comma-separated"),
    )
    policy: str = field(
        default="expert", metadata=_h("'expert' or a directory of learned checkpoints")
    )
    latency: str = field(
        default="0.125,0.2,0.05",
        metadata=_h("OBS,INFERENCE,CONTROLLER [s]; jitter as 0.2+-0.05 or 0.2~0.05"),
    )
    sweep_total: tuple[float, ...] | None = field(
        default=None,
        metadata=_h("total latencies [s] to sweep, split in the --latency proportions"),
    )
    episodes: int = field(default=50, metadata=_h("episodes per cell"))
    seed: int = field(default=0, metadata=_h("episode i uses seed S + i"))
    clock: str = field(default="sim", metadata=_h("time base", choices=("sim", "wall")))
    aggregation: str = field(
        default="latest",
        metadata=_h("chunk aggregation of the naive modes", choices=("latest", "weighted")),
    )
    dt: float = field(default=0.1, metadata=_h("action interval [s]"))
    chunk_len: int = field(default=16, metadata=_h("actions per chunk"))
    replan_steps: int = field(
        default=1,
        metadata=_h("async modes: least action steps between two inferences (more: lower rate)"),
    )
    plan_h: str = field(
        default="latency",
        metadata=_h(
            "the H vlash and f2f plan with: the latency's, or for a learned policy the H its "
            "checkpoint was trained for (a latency sweep of a policy trained at one latency)",
            choices=PLAN_H,
        ),
    )
    timeout_s: float | None = field(
        default=None, metadata=_h("episode time limit [s] (default: the scene's)")
    )
    out: Path = field(default=Path("out/eval"), metadata=_h("output directory"))
    progress: bool = field(default=True, metadata=_h("progress bar"))
    image_size: int = field(
        default=96,
        metadata=_h("side of the wrist frames rendered for a learned policy [px] (its stores')"),
    )
    workers: int = field(
        default=1, metadata=_h("episodes in parallel on Ray (local instance unless --ray-address)")
    )
    ray_address: str | None = field(
        default=None, metadata=_h("join this Ray cluster (e.g. ray://host:10001 or auto)")
    )
    video: Path | None = field(
        default=None,
        metadata=_h("write one MP4 per episode into this directory (third person | wrist view)"),
    )
    video_flow: bool = field(
        default=True,
        metadata=_h("--video: the wrist view of f2f with a painted checkpoint is ô(t+H), painted"),
    )
    latencies: tuple = field(init=False)  # tuple[LatencyModel, ...]

    def __post_init__(self) -> None:
        from legs_f2f.policy_registry import check_policy_spec
        from legs_f2f.ray_pool import check_workers
        from legs_f2f.runtime.latency import LatencyError, parse_latency
        from legs_f2f.runtime.modes import MODES
        from legs_f2f.scenes import SCENES

        for s in self.scenes:
            if s not in SCENES:
                raise ValueError(f"unknown scene {s!r}; valid scenes: {', '.join(SCENES)}")
        for m in self.modes:
            if m not in MODES:
                raise ValueError(f"unknown mode {m!r}; valid modes: {', '.join(MODES)}")
        if not self.modes or not self.scenes:
            raise ValueError("need at least one scene and mode")
        check_policy_spec(self.policy)
        if not (isinstance(self.episodes, int) and 1 <= self.episodes <= 100000):
            raise ValueError(f"episodes must be an int >= 1, got {self.episodes!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")
        if not (isinstance(self.dt, int | float) and 0.01 <= self.dt <= 1.0):
            raise ValueError(f"dt must be in [0.01, 1] s, got {self.dt!r}")
        if not (isinstance(self.chunk_len, int) and 2 <= self.chunk_len <= 64):
            raise ValueError(f"chunk_len must be an int in [2, 64], got {self.chunk_len!r}")
        if not (isinstance(self.replan_steps, int) and 1 <= self.replan_steps <= self.chunk_len):
            raise ValueError(
                f"replan_steps must be an int in [1, chunk_len], got {self.replan_steps!r}"
            )
        if self.plan_h not in PLAN_H:
            raise ValueError(f"plan_h must be 'latency' or 'trained', got {self.plan_h!r}")
        if self.timeout_s is not None and not 0.1 <= self.timeout_s <= 600.0:
            raise ValueError(f"timeout_s must be in [0.1, 600] s or None, got {self.timeout_s}")
        if not (isinstance(self.image_size, int) and 16 <= self.image_size <= 1024):
            raise ValueError(f"image_size must be an int in [16, 1024] px, got {self.image_size!r}")
        check_workers(self.workers, self.ray_address)
        base = parse_latency(self.latency)
        lats = (base,)
        if self.sweep_total is not None:
            if not self.sweep_total:
                raise LatencyError("sweep_total is empty: give seconds such as 0.1,0.2,0.4")
            lats = tuple(base.scaled_to_total(float(x)) for x in self.sweep_total)
        object.__setattr__(self, "latencies", lats)
        object.__setattr__(self, "out", Path(self.out))
        if self.video is not None:
            object.__setattr__(self, "video", Path(self.video))


def _policy_id(spec: str) -> str:
    """A policy spec as an episode key holds it: a path that exists by its real path, so the
    episodes of a run stay its own when the run is reached through another path (moved, or
    behind a symlink); anything else (a name, ``""``) as it is."""
    return os.path.realpath(spec) if spec and os.path.exists(spec) else spec


def _key(rec: dict) -> tuple:
    lat = rec["latency_s"]
    return (
        rec["scene"],
        rec["robot"],
        _policy_id(rec["policy"]),
        rec["mode"],
        lat["obs"],
        lat["inference"],
        lat["controller"],
        rec.get("latency_spec", ""),
        rec.get("plan_h", "latency"),
        # the controller's QP backend: a run resumed where another one serves "auto" runs its
        # episodes again instead of mixing them (records from before it was kept: PlaCo's)
        rec.get("qp_backend", "placo"),
    )


def _load(path: Path) -> dict[tuple, dict]:
    """Episode records already written, by cell key + seed. A torn last line (a run killed
    mid-write) is cut off the file, so appending goes on from a clean line."""
    done: dict[tuple, dict] = {}
    if not path.exists():
        return done
    good: list[str] = []
    text = path.read_text()
    for line in text.splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        good.append(line)
        done[(*_key(rec), rec["seed"])] = rec
    clean = "".join(x + "\n" for x in good)
    if clean != text:
        _write_atomic(path, clean)
    return done


def summarise(records: list[dict]) -> list[dict]:
    """One results.json entry per cell, in the order cells first appear."""
    cells: dict[tuple, list[dict]] = {}
    for r in records:
        cells.setdefault(_key(r), []).append(r)
    out = []
    for recs in cells.values():
        r0 = recs[0]
        ok = [r for r in recs if r["success"]]
        fails: dict[str, int] = {}
        for r in recs:
            if not r["success"]:
                fails[r["failure"] or "unknown"] = fails.get(r["failure"] or "unknown", 0) + 1
        exe = [r["execution_time_s"] for r in ok if r["execution_time_s"] is not None]
        out.append(
            {
                "scene": r0["scene"],
                "robot": r0["robot"],
                "policy": r0["policy"],
                "mode": r0["mode"],
                "latency_s": r0["latency_s"],
                "H": r0["H"],
                **{k: r0[k] for k in ("H_latency", "plan_h") if k in r0},
                "qp_backend": r0.get("qp_backend", "placo"),
                "episodes": len(recs),
                "success_rate": round(len(ok) / len(recs), 4),
                "mean_execution_time_s": round(float(np.mean(exe)), 3) if exe else None,
                "failures": fails,
                "stale_actions_per_chunk": round(
                    float(
                        np.mean(
                            [
                                r["runtime"]["actions_stale"] / max(1, r["runtime"]["chunks"])
                                for r in recs
                            ]
                        )
                    ),
                    2,
                ),
                "seeds": [min(r["seed"] for r in recs), max(r["seed"] for r in recs)],
            }
        )
    return out


def markdown(results: list[dict], unavailable: list[dict] | None = None) -> str:
    """A table: one row per scene / robot / latency / mode; then the cells the policy
    could not serve, with the reason."""
    lines = [
        "| scene | robot | Δ total [s] | H | mode | success | exec. time [s] | failures |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(results, key=lambda r: (r["scene"], r["robot"], sum(r["latency_s"].values()))):
        tot = sum(r["latency_s"].values())
        exe = "–" if r["mean_execution_time_s"] is None else f"{r['mean_execution_time_s']:.2f}"
        f = ", ".join(f"{k} {v}" for k, v in sorted(r["failures"].items())) or "–"
        lines.append(
            f"| {r['scene']} | {r['robot']} | {tot:.3f} | {r['H']} | {r['mode']} | "
            f"{r['success_rate']:.2f} ({r['episodes']}) | {exe} | {f} |"
        )
    for u in unavailable or []:
        tot = sum(u["latency_s"].values())
        lines.append(f"\nnot run: {u['scene']} {u['mode']} at Δ {tot:.3f} s: {u['reason']}")
    return "\n".join(lines) + "\n"


def plot(results: list[dict], path: Path) -> bool:
    """Success rate against total latency, one panel per scene; False without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    scenes = sorted({(r["scene"], r["robot"]) for r in results})
    fig, axes = plt.subplots(1, len(scenes), figsize=(5 * len(scenes), 3.8), squeeze=False)
    for ax, (sc, rb) in zip(axes[0], scenes, strict=True):
        rows = [r for r in results if r["scene"] == sc and r["robot"] == rb]
        for m in dict.fromkeys(r["mode"] for r in rows):
            pts = sorted(
                (sum(r["latency_s"].values()), r["success_rate"]) for r in rows if r["mode"] == m
            )
            ax.plot(*zip(*pts, strict=True), marker="o", label=m)
        ax.set(
            title=f"{sc} ({rb})",
            xlabel="total latency Δ [s]",
            ylabel="success rate",
            ylim=(-0.05, 1.05),
        )
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _make_scene(cfg: EvalConfig, name: str):
    """Scene ``name`` on ``cfg.robot``, with ``cfg.timeout_s`` when one is set."""
    from legs_f2f.scenes import SCENES, make_scene

    config = None
    if cfg.timeout_s is not None:
        config = replace(SCENES[name].config_cls(), timeout_s=cfg.timeout_s)
    return make_scene(name, robot=cfg.robot, config=config)


class EvalWorker:
    """Runs evaluation episodes: one in a serial run, one per Ray actor in a parallel one.

    It keeps the scene it is on and a runner per (mode, latency) of that scene, so a
    worker handed the tasks of one cell builds its policy once.

    Args:
        config: the :class:`EvalConfig`'s init fields as plain data (:func:`config_dict`).
    """

    def __init__(self, *, config: dict) -> None:
        self.cfg = EvalConfig(**config)
        self._scene_name: str | None = None
        self._scene = None
        self._runners: dict[tuple[str, int], object] = {}
        self._keeps: dict[tuple[str, int], object] = {}  # --video: each runner's ô(t+H) keeper
        # what a learned policy raises for an input it was not trained for (another H)
        self._refusals: tuple[type[Exception], ...] = ()
        if self.cfg.policy != "expert":
            from legs_f2f.runtime.learned_policy import LearnedPolicyError

            self._refusals = (LearnedPolicyError,)
            import torch

            # One small inference per chunk: more threads only contend, and beside another
            # job on the same cores (a training, a second worker) spinning OpenMP threads
            # slowed episodes by an order of magnitude. The Ray workers get OMP_NUM_THREADS=1.
            torch.set_num_threads(1)

    def _runner(self, scene_name: str, m: str, li: int):
        from legs_f2f.episode_video import KeepLast, flow_provider
        from legs_f2f.policy_registry import EXPERT, resolve_policy
        from legs_f2f.runtime.modes import Mode, ModeConfig
        from legs_f2f.runtime.planners import make_provider
        from legs_f2f.runtime.runner import AsyncRunner, RunnerConfig

        cfg = self.cfg
        if scene_name != self._scene_name:
            self.close()
            self._scene = _make_scene(cfg, scene_name)
            self._scene_name = scene_name
        if (m, li) not in self._runners:
            agg = cfg.aggregation if m in ("naive_async", "mf_umi") else "latest"
            pol = resolve_policy(
                cfg.policy, scene=scene_name, mode=m, dt=cfg.dt, chunk_len=cfg.chunk_len
            )
            provider = make_provider(m)
            shown = None  # --video: the Flow2Future ô(t+H) shown beside (not given to) the policy
            if cfg.video is not None and cfg.video_flow and provider is not None:
                shown = flow_provider(cfg.policy, m, pol, check_horizon=False)
            if shown is not None:
                provider = self._keeps[(m, li)] = KeepLast(provider, shown)
            # --plan-h trained: vlash and f2f keep the checkpoint's H (the oracle is defined by
            # the true o(t+H) of the real delay, so it keeps the latency's and is refused)
            plan = None
            if cfg.plan_h == "trained" and m in PLAN_H_MODES:
                plan = getattr(getattr(pol, "variant", None), "action_offset_steps", None)
            mode = Mode(
                ModeConfig(
                    name=m,
                    dt=cfg.dt,
                    chunk_len=cfg.chunk_len,
                    aggregation=agg,
                    replan_steps=cfg.replan_steps,
                    plan_horizon=plan,
                ),
                cfg.latencies[li],
                provider,
            )
            learned = cfg.policy != EXPERT  # learned policies see the rendered wrist camera
            rc = RunnerConfig(
                clock=cfg.clock,
                render=learned,
                image_size=(cfg.image_size, cfg.image_size) if learned else None,
            )
            self._runners[(m, li)] = AsyncRunner(self._scene, pol, mode, rc)
        return self._runners[(m, li)]

    def run(self, task: dict) -> dict:
        """One episode: ``task`` = {scene, mode, latency (index into ``latencies``), seed};
        returns its episodes.jsonl record, or the record's key fields and ``unavailable``
        (the reason) when the policy refuses the cell (e.g. trained for another H)."""
        runner = self._runner(task["scene"], task["mode"], task["latency"])
        rec = _record(self.cfg, task, self._scene.robot, runner.mode.H)
        if runner.mode.H != runner.mode.H_latency:  # planned with another H than the delay's
            rec["H_latency"] = runner.mode.H_latency
        video = self._video(task, runner)
        try:
            rec.update(runner.run(task["seed"], on_frame=video).to_dict())
        except self._refusals as e:
            rec["unavailable"] = str(e)
            if video is not None:
                video.discard()
        else:
            if video is not None:
                video.close()
        return rec

    def _video(self, task: dict, runner: object) -> object | None:
        """``--video``: the episode's :class:`~legs_f2f.episode_video.EpisodeVideo` (None
        without the flag); the wrist view is rendered at ``image_size``."""
        cfg = self.cfg
        if cfg.video is None:
            return None
        from legs_f2f.episode import EpisodeConfig
        from legs_f2f.episode_video import EpisodeVideo

        return EpisodeVideo(
            cfg.video / video_name(cfg, task),
            fps=round(1.0 / self._scene.config.sim.camera_dt),
            view=EpisodeConfig().view_size,
            camera=runner.config.camera,
            size=(cfg.image_size, cfg.image_size),
            keep=self._keeps.get((task["mode"], task["latency"])),
        )

    def close(self) -> None:
        self._runners.clear()
        self._keeps.clear()
        if self._scene is not None:
            self._scene.close()
        self._scene, self._scene_name = None, None


def config_dict(cfg: EvalConfig) -> dict:
    """``cfg``'s init fields as plain data (what a Ray actor is handed)."""
    d = {f.name: getattr(cfg, f.name) for f in fields(cfg) if f.init}
    d["out"] = str(d["out"])
    if d["video"] is not None:  # absolute: a Ray actor may run elsewhere than the driver
        d["video"] = str(Path(d["video"]).resolve())
    return d


def video_name(cfg: EvalConfig, task: dict) -> str:
    """The MP4 of ``task``: ``SCENE_MODE_seedS.mp4``, with ``_dMSms`` (the total latency
    [ms]) before ``_seed`` when ``cfg`` runs several latencies."""
    lat = ""
    if len(cfg.latencies) > 1:
        lat = f"_d{round(1000 * sum(cfg.latencies[task['latency']].as_dict().values()))}ms"
    return f"{task['scene']}_{task['mode']}{lat}_seed{task['seed']}.mp4"


def _robot(cfg: EvalConfig, scene_name: str) -> str:
    from legs_f2f.scenes import SCENES

    return cfg.robot if cfg.robot is not None else SCENES[scene_name].robots[0]


def _record(cfg: EvalConfig, task: dict, robot: str, H: int | None) -> dict:
    from wbc.controller import resolve_qp_backend

    lat = cfg.latencies[task["latency"]]
    rec = {
        "scene": task["scene"],
        "robot": robot,
        "policy": cfg.policy,
        "mode": task["mode"],
        "latency_s": lat.as_dict(),
        "latency_spec": str(lat),
        "H": H,
        "seed": task["seed"],
        "qp_backend": None if robot == "gripper" else resolve_qp_backend("auto"),
    }
    if cfg.replan_steps != 1:
        rec["replan_steps"] = cfg.replan_steps
    if cfg.plan_h != "latency":
        rec["plan_h"] = cfg.plan_h
    return rec


def tasks_of(cfg: EvalConfig) -> list[dict]:
    """Every episode of ``cfg`` in the serial order: scene, latency, mode, seed."""
    return [
        {"scene": s, "latency": li, "mode": m, "seed": cfg.seed + i}
        for s in cfg.scenes
        for li in range(len(cfg.latencies))
        for m in cfg.modes
        for i in range(cfg.episodes)
    ]


def run_eval(cfg: EvalConfig, out: Path, progress: bool = True) -> list[dict]:
    """Run (or resume) every cell of ``cfg``, serially or on Ray (``cfg.workers``,
    ``cfg.ray_address``); returns the results.json entries, in the serial order whichever
    path ran them (episodes.jsonl is in the order episodes finished)."""
    from tqdm import tqdm

    from legs_f2f.ray_pool import parallel_request, run_pool

    out.mkdir(parents=True, exist_ok=True)
    ep_path = out / "episodes.jsonl"
    done = _load(ep_path)
    if done:
        print(f"resuming: {len(done)} episodes already in {ep_path}")
    tasks = tasks_of(cfg)
    keys = [(*_key(_record(cfg, t, _robot(cfg, t["scene"]), None)), t["seed"]) for t in tasks]
    have = {k: done[k] for k in keys if k in done}
    todo = [t for t, k in zip(tasks, keys, strict=True) if k not in have]
    refused: dict[tuple, str] = {}  # cell -> why the policy cannot serve it
    cell_left: dict[tuple, int] = {}
    for k in keys:
        if k not in have:
            cell_left[k[:-1]] = cell_left.get(k[:-1], 0) + 1
    parallel = bool(todo) and parallel_request(cfg.workers, cfg.ray_address)
    if parallel:
        where = cfg.ray_address or "a local Ray instance"
        print(f"running {len(todo)} episodes on {cfg.workers} workers ({where})")
        recs = run_pool(
            EvalWorker,
            {"config": config_dict(cfg)},
            "run",
            todo,
            workers=cfg.workers,
            ray_address=cfg.ray_address,
        )
    else:
        recs = _serial(cfg, todo, refused)
    bar = tqdm(total=len(tasks), initial=len(have), desc="eval", unit="ep", disable=not progress)

    def ordered() -> list[dict]:
        return [have[k] for k in keys if k in have]

    t0 = time.perf_counter()
    with ep_path.open("a") as log:
        for rec in recs:
            k = (*_key(rec), rec["seed"])
            if rec.get("skipped") or "unavailable" in rec:
                if "unavailable" in rec and k[:-1] not in refused:
                    refused[k[:-1]] = rec["unavailable"]
                    tqdm.write(f"{rec['mode']} Δ={rec['latency_spec']}: {rec['unavailable']}")
                bar.update(1)
                cell_left[k[:-1]] -= 1
                continue
            log.write(json.dumps(rec) + "\n")
            log.flush()
            have[k] = rec
            bar.update(1)
            bar.set_postfix_str(
                f"{rec['scene']} {rec['mode']} Δ={sum(rec['latency_s'].values()):.3f}"
            )
            cell_left[k[:-1]] -= 1
            if cell_left[k[:-1]] == 0:  # a cell is complete: rewrite the tables
                results = summarise(ordered())
                _write_atomic(out / "results.json", json.dumps(results, indent=1) + "\n")
                _write_atomic(out / "results.md", markdown(results))
    bar.close()
    wall = time.perf_counter() - t0
    ran = len(have) - (len(tasks) - len(todo))  # refused cells ran no episode
    if ran > 0:
        rate = 60.0 * ran / wall
        n = cfg.workers if parallel else 1
        print(
            f"{ran} episodes in {wall:.1f} s: {rate:.1f} episodes/min "
            f"({rate / n:.1f} per worker, {n} worker{'s' if n > 1 else ''})"
        )
        tp = {
            "episodes": ran,
            "wall_s": round(wall, 2),
            "workers": n,
            "episodes_per_min": round(rate, 2),
            "episodes_per_min_per_worker": round(rate / n, 2),
        }
        _write_atomic(out / "throughput.json", json.dumps(tp, indent=1) + "\n")
    results = summarise(ordered())
    _write_atomic(out / "results.json", json.dumps(results, indent=1) + "\n")
    _write_atomic(out / "results.md", markdown(results, _unavailable(refused)))
    _write_atomic(out / "unavailable.json", json.dumps(_unavailable(refused), indent=1) + "\n")
    if len(cfg.latencies) > 1:
        plot(results, out / "success_vs_latency.png")
    return results


def _unavailable(refused: dict[tuple, str]) -> list[dict]:
    """The cells a policy refused, as results.json-like entries with the reason."""
    out = []
    for k, why in refused.items():
        scene, robot, policy, mode, lo, li, lc, spec, plan_h, _backend = k
        out.append(
            {
                "scene": scene,
                "robot": robot,
                "policy": policy,
                "mode": mode,
                "latency_s": {"obs": lo, "inference": li, "controller": lc},
                "latency_spec": spec,
                "plan_h": plan_h,
                "reason": why,
            }
        )
    return out


def _serial(cfg: EvalConfig, todo: list[dict], refused: dict[tuple, str]):
    """The tasks one after the other; the rest of a cell the policy refused is skipped."""
    worker = EvalWorker(config=config_dict(cfg))
    try:
        for t in todo:
            rec = _record(cfg, t, _robot(cfg, t["scene"]), None)
            if _key(rec) in refused:
                yield {**rec, "skipped": True}
                continue
            yield worker.run(t)
    finally:
        worker.close()


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from legs_f2f.cli import add_config_args, parse_config
    from legs_f2f.driver import DriverError
    from legs_f2f.policy_registry import PolicySpecError

    ap = argparse.ArgumentParser(
        prog="python -m legs_f2f.eval", description=__doc__.splitlines()[0], exit_on_error=False
    )
    add_config_args(ap, EvalConfig)
    try:
        cfg = parse_config(ap, EvalConfig, argv)
        from legs_f2f.experts import EXPERTS

        for s in cfg.scenes:  # fail on a robot / expert mismatch before running anything
            if cfg.policy == "expert" and s not in EXPERTS:
                raise ValueError(f"scene {s!r} has no expert yet; experts: {', '.join(EXPERTS)}")
            _make_scene(cfg, s).close()
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    n = len(cfg.scenes) * len(cfg.modes) * len(cfg.latencies) * cfg.episodes
    print(
        f"evaluating {n} episodes: scenes {','.join(cfg.scenes)}, modes {','.join(cfg.modes)}, "
        f"latencies {'; '.join(str(x) for x in cfg.latencies)} s, seeds {cfg.seed}.."
        f"{cfg.seed + cfg.episodes - 1}, clock {cfg.clock} -> {cfg.out}"
    )
    try:
        results = run_eval(cfg, cfg.out, progress=cfg.progress)
    except (DriverError, PolicySpecError) as e:  # an embodiment not driven, a bad bundle
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = cfg.out
    un = json.loads((out / "unavailable.json").read_text())
    print(markdown(results, un), end="")
    print(
        f"wrote {out / 'results.json'}, {out / 'results.md'}, {out / 'episodes.jsonl'}"
        + (f", {out / 'success_vs_latency.png'}" if len(cfg.latencies) > 1 else "")
    )
    if cfg.video is not None:
        print(f"videos in {cfg.video}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
