"""``python -m legs_f2f.reproduce``: the paper's study in simulation, one resumable pipeline.

    python -m legs_f2f.reproduce --scene moving_banana --scene carrot_handover \\
        --stages collect,flow,train,eval,page --out runs/NAME [--tiny] [--workers N]

Each stage calls the project's own commands (as libraries, in this process)::

    collect  legs_f2f.collect            OUT/data/SCENE.zarr (expert demonstrations)
    flow     policy.flow2future.train    OUT/flow2future/full (and no_heatmap, for that row)
    train    policy.diffusion.train      OUT/policy/SCENE/VARIANT (the bundle: umi, mf_umi,
                                         vlash, f2f_ap) and OUT/ablation/SCENE/VARIANT,
                                         then each one's open-loop check on its held-out
                                         episodes (policy.diffusion.open_loop)
             legs_f2f.collect --learner  with ``dagger_rounds`` N > 0, round r = 1..N:
                                         OUT/dagger/rR/data/ (the round r - 1 checkpoints
                                         drive, the expert labels), then every checkpoint
                                         again in OUT/dagger/rR/{policy,ablation}/ on all
                                         the data so far; round N's are evaluated
    eval     legs_f2f.eval               OUT/eval/SCENE/{main,sweep,ablation_ROW}
    page     legs_f2f.results_page       docs/results.md + docs/figures/ (``--page-dir``)

A stage item (a scene's store, a checkpoint, an evaluation) is done when
``OUT/manifest.json`` records it finished with the same input digest: the sha256 of its
settings and of the digests of what it reads (the store's data, the Flow2Future weights,
the policy weights). A done item is skipped; an item whose inputs changed is redone from
scratch; an interrupted one is resumed (collection, both trainings and evaluation resume
on their own). ``OUT/study.json`` holds the settings. Every run ends with a summary of what
exists and what is missing. ``--workers N`` / ``--ray-address`` run collection and
evaluation episodes on Ray; ``--nproc N`` trains through ``torchrun`` (DDP).

Settings (:class:`StudySettings`): the defaults, or ``--tiny``; ``--settings FILE`` (a JSON
object) and ``--set KEY=VALUE`` override fields. ``OUT/study.json`` records them, and a
rerun without ``--tiny`` starts from the recorded ones, so resuming a study in a later sitting
never redoes its items under the defaults.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

STAGES = ("collect", "flow", "train", "eval", "page")
EVAL_GROUPS = ("main", "sweep", "ablation")
MAIN_VARIANTS = ("umi", "mf_umi", "vlash", "f2f_ap")
LOW_FREQUENCY = "low_frequency"
"""The ablation row that is no checkpoint: F2F-AP run with fewer inferences (``replan``)."""
NOT_BUILDABLE: dict[str, str] = {}
"""Ablation rows the current commands cannot build honestly, and why (skipped, listed). None
now: ``two_points`` paints the first 2 of Flow2Future's 4 keypoints in training and at
inference (:func:`policy.diffusion.flow_paint.select_keypoints`)."""


DAGGER_VARIANT = {"sync": "umi", "vlash": "vlash", "f2f": "f2f_ap"}
"""The bundle checkpoint each DAgger learner mode rolls out."""
OPEN_LOOP_SAMPLES = 400
"""Held-out samples of each checkpoint's open-loop check (evenly spaced over its split)."""


class StudyError(ValueError):
    """Study settings or a pipeline state the pipeline refuses."""


def _coerce(name: str, current: object, value: object) -> object:
    """``value`` as the type of the setting ``name`` (whose current value is ``current``)."""
    tuple_of_pairs = name == "ablations"
    if tuple_of_pairs:
        try:
            return tuple((str(sc), tuple(str(r) for r in rows)) for sc, rows in value)  # type: ignore[union-attr]
        except (TypeError, ValueError):
            raise StudyError(
                f"{name} must be a list of [scene, [rows]] pairs, got {value!r}"
            ) from None
    if isinstance(current, tuple):
        if isinstance(value, str):
            value = [x.strip() for x in value.split(",") if x.strip()]
        if not isinstance(value, list | tuple):
            raise StudyError(f"{name} must be a list, got {value!r}")
        kind = type(current[0]) if current else str
        try:
            return tuple(kind(x) for x in value)
        except (TypeError, ValueError):
            raise StudyError(f"{name} must be a list of {kind.__name__}, got {value!r}") from None
    if value is None:
        return None
    if isinstance(current, bool) or current is None:
        return value
    if isinstance(current, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise StudyError(f"{name} must be an int, got {value!r}")
        return value
    if isinstance(current, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise StudyError(f"{name} must be a number, got {value!r}")
        return float(value)
    if isinstance(current, str) and not isinstance(value, str):
        raise StudyError(f"{name} must be a string, got {value!r}")
    return value


def parse_set(items: list[str]) -> dict:
    """``--set KEY=VALUE`` items as overrides: VALUE is read as JSON where it parses
    (``6000``, ``null``, ``[0.1, 0.2]``), else as a string (``a,b`` for a list)."""
    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep or not k.strip():
            raise StudyError(f"--set wants KEY=VALUE, got {it!r}")
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


def strip_scene_of(
    sweep_scenes: tuple[str, ...] | list[str], scenes: tuple[str, ...] | list[str]
) -> str:
    """The video-strip scene of a study of ``scenes``: its first sweep scene, else its first
    scene. Each scene's strips lie in ``OUT/strips/SCENE/``; the page shows this one's."""
    return next((s for s in sweep_scenes if s in scenes), scenes[0])


def _digest(obj: object) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


@dataclass(frozen=True, kw_only=True)
class StudySettings:
    """Everything the study runs with (``OUT/study.json``).

    Attributes:
        collect_episodes: demonstrations per scene (the paper: 100–200).
        collect_size: recorded wrist image side [px].
        collect_seed: seed of demonstration 0 (episode i: seed + i).
        flow_config: Flow2Future architecture (``cpu`` / ``paper``).
        flow_steps: Flow2Future optimiser steps.
        flow_batch_size: Flow2Future windows per step.
        policy_config: diffusion policy architecture.
        train_steps: policy optimiser steps per variant.
        backbone_steps: stem pretraining steps (once per scene).
        train_batch_size: policy samples per step (per rank under DDP).
        per_episode: policy samples per episode in a batch.
        train_seed: seed of both trainings.
        val_episodes: held-out episodes per store, or None for the trainers' 10 %.
        variants: the bundle's variants (every learned mode's).
        ablations: (scene, ablation rows) pairs; a row is a variant of
            :data:`policy.diffusion.config.VARIANTS`, ``mf_umi`` (the bundle's) or
            ``low_frequency`` (F2F-AP with ``low_frequency_replan``).
        low_frequency_replan: action steps between two inferences in that row.
        eval_episodes: evaluation episodes per cell (seeds no training used).
        sweep_episodes: episodes per cell of the latency sweep, or None for
            ``eval_episodes`` (the sweep has ``len(sweep_total)`` times the cells).
        eval_seed: seed of evaluation episode 0.
        eval_robot: embodiment, or None for each scene's own robot.
        eval_timeout_s: episode time limit [s], or None for the scene's.
        modes: modes at the paper's latency.
        latency: the paper's ``OBS,INFERENCE,CONTROLLER`` latency [s].
        sweep_scenes: scenes of the latency sweep.
        sweep_total: total latencies of the sweep [s].
        sweep_modes: modes of the sweep.
        render_size: wrist frame side rendered for the learned policy [px] (= collect_size).
        threads: torch threads of the trainings.
        dagger_rounds: DAgger rounds after the first training (0: demonstrations alone).
            Round r rolls out the checkpoints of round r - 1 as learners
            (``legs_f2f.collect --learner``), the expert labelling every step, and trains
            every checkpoint of the scene again on the demonstrations and every round's
            relabelled episodes; the last round's checkpoints are the ones evaluated.
        dagger_episodes: relabelled episodes per learner and round.
        dagger_learners: how the learners drive (:data:`legs_f2f.data.dagger.LEARNER_MODES`:
            ``sync`` runs ``umi``, ``vlash`` / ``f2f`` run that mode's checkpoint at its H).
        dagger_beta: probability that the expert drives a segment of a relabelled episode.
        dagger_seed: seed of the first relabelled episode (learner l of round r starts at
            ``dagger_seed + ((r - 1) len(dagger_learners) + l) dagger_episodes``).
        dagger_label_tolerance, dagger_planned_close, dagger_adopt_grasp: the labeller's
            settings (``legs_f2f.collect --label-tolerance / --label-planned-close /
            --label-adopt-grasp``; the defaults are the shipped carrot bundle's last rounds').
    """

    collect_episodes: int = 200
    collect_size: int = 96
    collect_seed: int = 0
    flow_config: str = "cpu"
    flow_steps: int = 4000
    flow_batch_size: int = 16
    policy_config: str = "cpu"
    train_steps: int = 2500
    backbone_steps: int = 1500
    train_batch_size: int = 64
    per_episode: int = 8
    train_seed: int = 0
    val_episodes: int | None = None
    variants: tuple[str, ...] = MAIN_VARIANTS
    ablations: tuple[tuple[str, tuple[str, ...]], ...] = (
        ("hammer_handover", (LOW_FREQUENCY, "low_contrastive", "no_contrastive", "no_heatmap")),
        ("moving_banana", ("no_future_state", "mf_umi", "green_lines", "two_points")),
    )
    low_frequency_replan: int = 4
    eval_episodes: int = 50
    sweep_episodes: int | None = None
    eval_seed: int = 10000
    eval_robot: str | None = None
    eval_timeout_s: float | None = None
    modes: tuple[str, ...] = ("sync", "naive_async", "rtc", "mf_umi", "vlash", "f2f", "oracle")
    latency: str = "0.125,0.2,0.05"
    sweep_scenes: tuple[str, ...] = ("moving_banana", "carrot_handover")
    sweep_total: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
    sweep_modes: tuple[str, ...] = ("naive_async", "vlash", "f2f")
    render_size: int = 96
    threads: int = 1
    dagger_rounds: int = 0
    dagger_episodes: int = 100
    dagger_learners: tuple[str, ...] = ("sync", "vlash", "f2f")
    dagger_beta: float = 0.1
    dagger_seed: int = 20000
    dagger_label_tolerance: float = 2.0
    dagger_planned_close: bool = True
    dagger_adopt_grasp: bool = True

    def __post_init__(self) -> None:
        from legs_f2f.runtime.modes import MODES
        from legs_f2f.scenes import SCENES
        from policy.diffusion.config import VARIANTS

        for n in (
            "collect_episodes",
            "collect_size",
            "flow_steps",
            "flow_batch_size",
            "train_steps",
            "backbone_steps",
            "train_batch_size",
            "per_episode",
            "low_frequency_replan",
            "eval_episodes",
            "render_size",
            "threads",
        ):
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise StudyError(f"{n} must be an int >= 1, got {v!r}")
        for n in ("collect_seed", "train_seed", "eval_seed"):
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise StudyError(f"{n} must be an int >= 0, got {v!r}")
        if self.eval_seed < self.collect_seed + self.collect_episodes and (
            self.eval_seed + self.eval_episodes > self.collect_seed
        ):
            raise StudyError(
                f"evaluation seeds {self.eval_seed}.. overlap the demonstrations' "
                f"{self.collect_seed}..{self.collect_seed + self.collect_episodes - 1}"
            )
        for v in self.variants:
            if v not in MAIN_VARIANTS:
                raise StudyError(f"bundle variant {v!r} is not one of {MAIN_VARIANTS}")
        for scene, rows in self.ablations:
            if scene not in SCENES:
                raise StudyError(f"ablation scene {scene!r} unknown; valid: {', '.join(SCENES)}")
            for r in rows:
                if r != LOW_FREQUENCY and r not in VARIANTS:
                    raise StudyError(
                        f"ablation row {r!r} is neither {LOW_FREQUENCY!r} nor a variant: "
                        f"{', '.join(VARIANTS)}"
                    )
        for m in (*self.modes, *self.sweep_modes):
            if m not in MODES:
                raise StudyError(f"unknown mode {m!r}; valid: {', '.join(MODES)}")
        for s in self.sweep_scenes:
            if s not in SCENES:
                raise StudyError(f"sweep scene {s!r} unknown; valid: {', '.join(SCENES)}")
        if not self.sweep_total or any(not 0.0 < x <= 5.0 for x in self.sweep_total):
            raise StudyError(f"sweep_total must be latencies in (0, 5] s, got {self.sweep_total}")
        robots = sorted({r for sc in SCENES.values() for r in sc.robots})
        if self.eval_robot is not None and self.eval_robot not in robots:
            raise StudyError(
                f"eval_robot must be None (each scene's own) or one of {', '.join(robots)}, "
                f"got {self.eval_robot!r}"
            )
        t = self.eval_timeout_s
        if t is not None and (isinstance(t, bool) or not isinstance(t, int | float)
                              or not 0.1 <= t <= 600.0):  # fmt: skip
            raise StudyError(f"eval_timeout_s must be None or in [0.1, 600] s, got {t!r}")
        for n in ("val_episodes", "sweep_episodes"):
            v = getattr(self, n)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise StudyError(f"{n} must be an int >= 1 or None, got {v!r}")
        n_sweep = self.sweep_episodes or 0
        if self.eval_seed < self.collect_seed + self.collect_episodes and (
            self.eval_seed + n_sweep > self.collect_seed
        ):
            raise StudyError(
                f"sweep seeds {self.eval_seed}.. overlap the demonstrations' "
                f"{self.collect_seed}..{self.collect_seed + self.collect_episodes - 1}"
            )

        self._check_dagger()

    def _check_dagger(self) -> None:
        from legs_f2f.data.dagger import LEARNER_MODES

        r = self.dagger_rounds
        if isinstance(r, bool) or not isinstance(r, int) or r < 0:
            raise StudyError(f"dagger_rounds must be an int >= 0, got {r!r}")
        # a store holds out its last episodes: a relabelled one needs 2 at least
        for n, least in (("dagger_episodes", 2), ("dagger_seed", 0)):
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, int) or v < least:
                raise StudyError(f"{n} must be an int >= {least}, got {v!r}")
        if not self.dagger_learners or len(set(self.dagger_learners)) != len(self.dagger_learners):
            raise StudyError(f"dagger_learners must be distinct modes, got {self.dagger_learners}")
        for m in self.dagger_learners:
            if m not in LEARNER_MODES:
                raise StudyError(f"dagger learner {m!r} unknown; valid: {', '.join(LEARNER_MODES)}")
            if DAGGER_VARIANT[m] not in self.variants:
                raise StudyError(
                    f"dagger learner {m!r} drives the bundle's {DAGGER_VARIANT[m]!r}, "
                    "which the variants leave out"
                )
        for n in ("dagger_planned_close", "dagger_adopt_grasp"):
            if not isinstance(getattr(self, n), bool):
                raise StudyError(f"{n} must be true or false, got {getattr(self, n)!r}")
        if not 0.0 <= self.dagger_beta <= 1.0:
            raise StudyError(f"dagger_beta must be in [0, 1], got {self.dagger_beta!r}")
        if not 1.0 <= self.dagger_label_tolerance <= 5.0:
            raise StudyError(
                f"dagger_label_tolerance must be in [1, 5], got {self.dagger_label_tolerance!r}"
            )
        if r:
            lo = self.dagger_seed
            hi = lo + r * len(self.dagger_learners) * self.dagger_episodes
            n_eval = max(self.eval_episodes, self.sweep_episodes or 0)
            for what, a, b in (
                (
                    "the demonstrations'",
                    self.collect_seed,
                    self.collect_seed + self.collect_episodes,
                ),
                ("the evaluation's", self.eval_seed, self.eval_seed + n_eval),
            ):
                if lo < b and a < hi:
                    raise StudyError(
                        f"DAgger seeds {lo}..{hi - 1} overlap {what} {a}..{b - 1}: move dagger_seed"
                    )

    def dagger_seed_of(self, round_: int, learner: str) -> int:
        """The seed of the first relabelled episode of ``learner`` in round ``round_`` (>= 1)."""
        k = (round_ - 1) * len(self.dagger_learners) + self.dagger_learners.index(learner)
        return self.dagger_seed + k * self.dagger_episodes

    def episodes_of(self, group: str) -> int:
        """Evaluation episodes per cell of an evaluation group (``main``, ``sweep``, ...)."""
        if group == "sweep" and self.sweep_episodes is not None:
            return self.sweep_episodes
        return self.eval_episodes

    def ablation_rows(self, scene: str) -> tuple[str, ...]:
        """The ablation rows of ``scene`` (none for most scenes)."""
        return dict(self.ablations).get(scene, ())

    def to_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self)))

    def with_overrides(self, overrides: dict) -> StudySettings:
        """These settings with ``overrides`` (a JSON-like mapping of field names to values:
        lists for the tuple fields) applied; an unknown name or a value of the wrong type is
        a :class:`StudyError` that names it."""
        names = {f.name: f for f in fields(self)}
        unknown = sorted(set(overrides) - set(names))
        if unknown:
            raise StudyError(
                f"unknown study setting(s) {', '.join(unknown)}; valid: {', '.join(names)}"
            )
        new = {k: _coerce(k, getattr(self, k), v) for k, v in overrides.items()}
        return replace(self, **new)


TINY = StudySettings(
    collect_episodes=3,
    collect_size=32,
    flow_steps=2,
    flow_batch_size=2,
    train_steps=2,
    backbone_steps=2,
    train_batch_size=4,
    per_episode=2,
    val_episodes=1,
    ablations=(("moving_banana", ("no_future_state",)), ("hammer_handover", (LOW_FREQUENCY,))),
    eval_episodes=1,
    eval_robot="gripper",
    eval_timeout_s=0.5,
    sweep_total=(0.2, 0.375),
    render_size=32,
)
"""A study that runs end to end in seconds per stage (the test's): 3 demonstrations at 32²,
two optimiser steps, one evaluation episode of 0.5 s on the floating gripper, one ablation
row per ablation scene, a sweep over the trained H and another. Its numbers say that the
plumbing works, nothing about the method."""


# --- the manifest ----------------------------------------------------------------------------


class Manifest:
    """``OUT/manifest.json``: per stage and item, the input digest, the state and the outputs.

    Several invocations may work on one run at once (one training, another evaluating the
    scenes already trained): :meth:`set` takes a lock on ``manifest.json.lock``, merges its
    item into the file as it is on disk now, and writes the result atomically, so one
    invocation never drops another's items.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.data: dict = {"stages": {}}
        self.reload()

    def reload(self) -> None:
        """Read the file again (items other invocations recorded since)."""
        if self.path.exists():
            try:
                self.data = json.loads(self.path.read_text())
            except json.JSONDecodeError as e:
                raise StudyError(
                    f"{self.path} is not valid JSON ({e}); every item would be redone: "
                    "restore it or move the run away"
                ) from None

    def item(self, stage: str, name: str) -> dict | None:
        return self.data["stages"].get(stage, {}).get(name)

    def is_done(self, stage: str, name: str, digest: str) -> bool:
        self.reload()
        it = self.item(stage, name)
        return bool(it) and it.get("status") == "done" and it.get("inputs") == digest

    def busy(self, stage: str, name: str) -> int | None:
        """The pid of another live invocation working on this item now, else None."""
        self.reload()
        it = self.item(stage, name) or {}
        pid = it.get("pid")
        if it.get("status") != "running" or not isinstance(pid, int) or pid == os.getpid():
            return None
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None  # it died: the item is resumed here
        except PermissionError:
            pass
        return pid

    def set(self, stage: str, name: str, **rec: object) -> None:
        import fcntl

        entry = {**rec, "updated": time.strftime("%Y-%m-%dT%H:%M:%S")}
        with open(self.path.with_suffix(".json.lock"), "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                self.reload()
                self.data["stages"].setdefault(stage, {})[name] = entry
                tmp = self.path.with_suffix(f".json.{os.getpid()}.tmp")
                tmp.write_text(json.dumps(self.data, indent=1, sort_keys=True) + "\n")
                os.replace(tmp, self.path)
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)


@dataclass(kw_only=True)
class Pipeline:
    """One study at ``out``.

    Attributes:
        out: the run directory.
        scenes: the scenes studied.
        settings: the study settings.
        workers, ray_address: Ray for collection and evaluation.
        nproc: training processes (``torchrun`` when > 1).
        page_dir: where the results page is written.
        eval_groups: the evaluation groups this invocation runs, of :data:`EVAL_GROUPS`
            (``main``, ``sweep``, ``ablation``), e.g. every scene's main table before any sweep.
        progress: progress bars.
    """

    out: Path
    scenes: tuple[str, ...]
    settings: StudySettings
    workers: int = 1
    ray_address: str | None = None
    nproc: int = 1
    page_dir: Path = Path("docs")
    progress: bool = True
    eval_groups: tuple[str, ...] = ("main", "sweep", "ablation")
    manifest: Manifest = field(init=False)

    def __post_init__(self) -> None:
        self.out = Path(self.out).resolve()
        self.out.mkdir(parents=True, exist_ok=True)
        self.manifest = Manifest(self.out / "manifest.json")
        (self.out / "study.json").write_text(
            json.dumps({"scenes": list(self.scenes), **self.settings.to_dict()}, indent=1) + "\n"
        )

    # --- paths --------------------------------------------------------------------------------

    def store(self, scene: str) -> Path:
        return self.out / "data" / f"{scene}.zarr"

    def flow_dir(self, kind: str) -> Path:
        return self.out / "flow2future" / kind

    def _round(self, round_: int | None) -> int:
        return self.settings.dagger_rounds if round_ is None else round_

    def _round_root(self, round_: int | None) -> Path:
        r = self._round(round_)
        return self.out if r == 0 else self.out / "dagger" / f"r{r}"

    def bundle(self, scene: str, round_: int | None = None) -> Path:
        """The bundle of ``scene`` trained in DAgger round ``round_`` (None: the last, the one
        evaluated; round 0 trains on the demonstrations alone)."""
        return self._round_root(round_) / "policy" / scene

    def ckpt(self, scene: str, variant: str, round_: int | None = None) -> Path:
        if variant in MAIN_VARIANTS:
            return self.bundle(scene, round_) / variant
        return self._round_root(round_) / "ablation" / scene / variant

    def train_name(self, scene: str, variant: str, round_: int | None = None) -> str:
        """The manifest name of a checkpoint (``SCENE/VARIANT``, ``@rN`` after DAgger round N)."""
        r = self._round(round_)
        return f"{scene}/{variant}" + (f"@r{r}" if r else "")

    def dagger_store(self, scene: str, round_: int, learner: str) -> Path:
        return self.out / "dagger" / f"r{round_}" / "data" / f"{scene}_{learner}.zarr"

    def dagger_digests(self, scene: str, round_: int) -> list[str] | None:
        """The data digests of the relabelled stores of rounds 1 .. ``round_`` (None: one is
        not recorded yet)."""
        out = []
        for r in range(1, round_ + 1):
            for m in self.settings.dagger_learners:
                it = self.manifest.item("dagger", f"{scene}/r{r}/{m}")
                if not it or it.get("status") != "done":
                    return None
                out.append(it["data_digest"])
        return out

    def eval_dir(self, scene: str, group: str) -> Path:
        return self.out / "eval" / scene / group

    # --- what each item reads -----------------------------------------------------------------

    def data_digest(self, scene: str) -> str | None:
        it = self.manifest.item("collect", scene)
        return it.get("data_digest") if it and it.get("status") == "done" else None

    def flow_kinds(self) -> tuple[str, ...]:
        need_nh = any("no_heatmap" in self.settings.ablation_rows(s) for s in self.scenes)
        return ("full", "no_heatmap") if need_nh else ("full",)

    def flow_digest(self, kind: str) -> str | None:
        it = self.manifest.item("flow", kind)
        return it.get("weights") if it and it.get("status") == "done" else None

    def train_items(self) -> list[tuple[str, str]]:
        """(scene, variant) of every checkpoint: the bundle's, then the ablations'."""
        items = []
        for s in self.scenes:
            vs = list(self.settings.variants)
            vs += [
                r
                for r in self.settings.ablation_rows(s)
                if r not in (LOW_FREQUENCY, *vs) and r not in NOT_BUILDABLE
            ]
            items += [(s, v) for v in vs]
        return items

    def ckpt_digest(self, scene: str, variant: str, round_: int | None = None) -> str | None:
        it = self.manifest.item("train", self.train_name(scene, variant, round_))
        return it.get("weights") if it and it.get("status") == "done" else None

    # --- stages -------------------------------------------------------------------------------

    def _say(self, stage: str, name: str, msg: str) -> None:
        print(f"[{stage}] {name}: {msg}", flush=True)

    def _taken(self, stage: str, name: str) -> bool:
        """Whether another live invocation is working on the item (then said, and skipped)."""
        pid = self.manifest.busy(stage, name)
        if pid is not None:
            self._say(stage, name, f"being worked on by pid {pid}: skipped")
        return pid is not None

    def collect(self) -> None:
        from legs_f2f.collect import CollectConfig, collect
        from legs_f2f.data import ReplayBuffer
        from legs_f2f.scenes import SCENES
        from policy.flow2future.dataset import store_digest

        st = self.settings
        for scene in self.scenes:
            want = {
                "scene": scene,
                "scene_version": SCENES[scene].version,
                "episodes": st.collect_episodes,
                "size": st.collect_size,
                "seed": st.collect_seed,
                "fps": 10.0,
            }
            dg = _digest(want)
            if self.manifest.is_done("collect", scene, dg) and self.store(scene).exists():
                self._say("collect", scene, "done, skipped (same settings)")
                continue
            if self._taken("collect", scene):
                continue
            path = self.store(scene)
            resume = overwrite = False
            if path.exists():
                buf = ReplayBuffer.open(path)
                c = buf.attrs.get("collect", {})
                same = (
                    c.get("size") == st.collect_size
                    and c.get("seed") == st.collect_seed
                    and buf.attrs.get("scene_version") == SCENES[scene].version
                    and buf.n_episodes <= st.collect_episodes
                )
                resume, overwrite = same, not same
            self._say(
                "collect",
                scene,
                f"{'resuming' if resume else 'collecting'} {st.collect_episodes} episodes"
                + (" (settings changed: replacing the store)" if overwrite else ""),
            )
            self.manifest.set("collect", scene, status="running", pid=os.getpid(), inputs=dg)
            t0 = time.perf_counter()
            cfg = CollectConfig(
                scene=scene,
                episodes=st.collect_episodes,
                out=path,
                size=st.collect_size,
                seed=st.collect_seed,
                resume=resume,
                overwrite=overwrite,
                workers=self.workers,
                ray_address=self.ray_address,
            )
            summary = collect(cfg, progress=self.progress)
            data = store_digest(ReplayBuffer.open(path))
            self.manifest.set(
                "collect",
                scene,
                status="done",
                inputs=dg,
                data_digest=data,
                outputs=[str(path)],
                episodes=summary["episodes"],
                expert_success=summary["success_rate"],
                wall_s=round(time.perf_counter() - t0, 1),
            )
            self._say("collect", scene, f"done: {summary['episodes']} episodes, data {data[:12]}")

    def _stores(self) -> list[tuple[str, str]]:
        """(scene, data digest) of every store, in the scene registry's order: Flow2Future
        trains on all of them, and neither its data order nor its digest depends on the
        order of ``--scene``."""
        from legs_f2f.scenes import SCENES

        order = list(SCENES)
        got = [(s, self.data_digest(s)) for s in sorted(self.scenes, key=order.index)]
        miss = [s for s, d in got if d is None]
        if miss:
            raise StudyError(f"no collected store for {', '.join(miss)}: run the collect stage")
        return got  # type: ignore[return-value]

    def flow(self) -> None:
        from policy.diffusion.train import dir_digest
        from policy.flow2future.train import main as flow_main

        st = self.settings
        stores = self._stores()
        for kind in self.flow_kinds():
            inputs = {
                "data": [d for _, d in stores],
                "config": st.flow_config,
                "steps": st.flow_steps,
                "batch_size": st.flow_batch_size,
                "seed": st.train_seed,
                "no_heatmap": kind == "no_heatmap",
            }
            dg = _digest(inputs)
            out = self.flow_dir(kind)
            if self.manifest.is_done("flow", kind, dg) and (out / "model.safetensors").exists():
                self._say("flow", kind, "done, skipped (same data and settings)")
                continue
            if self._taken("flow", kind):
                continue
            prev = self.manifest.item("flow", kind)
            resume = bool(prev) and prev.get("inputs") == dg
            if not resume and out.exists():
                shutil.rmtree(out)
            self._say("flow", kind, f"{'resuming' if resume else 'training'} {st.flow_steps} steps")
            self.manifest.set("flow", kind, status="running", pid=os.getpid(), inputs=dg)
            argv = [x for s, _ in stores for x in ("--data", str(self.store(s)))]
            argv += ["--config", st.flow_config, "--out", str(out), "--steps", str(st.flow_steps)]
            argv += ["--batch-size", str(st.flow_batch_size), "--seed", str(st.train_seed)]
            argv += ["--threads", str(st.threads)]
            argv += ["--val-every", str(max(1, st.flow_steps // 4))]
            argv += ["--ckpt-every", str(max(1, min(250, st.flow_steps)))]
            argv += ["--no-heatmap"] * (kind == "no_heatmap") + ["--resume"] * resume
            argv += ["--no-progress"] * (not self.progress)
            t0 = time.perf_counter()
            if flow_main(argv) != 0:
                self.manifest.set("flow", kind, status="failed", inputs=dg)
                raise StudyError(f"flow2future training {kind} failed (its error is above)")
            w = dir_digest(out)
            self.manifest.set(
                "flow",
                kind,
                status="done",
                inputs=dg,
                weights=w,
                outputs=[str(out)],
                wall_s=round(time.perf_counter() - t0, 1),
            )
            self._say("flow", kind, f"done: weights {w[:12]}")

    def _flow_for(self, variant: str) -> str | None:
        """The Flow2Future kind a variant paints with (None: real images)."""
        from policy.diffusion.config import variant as get_variant

        if not get_variant(variant).uses_flow:
            return None
        return "no_heatmap" if variant == "no_heatmap" else "full"

    def train(self) -> None:
        """Round 0 on the demonstrations, then each DAgger round: its relabelled episodes
        (:meth:`dagger`) and every checkpoint trained again on all the data so far; then the
        open-loop check of the last round's checkpoints."""
        for r in range(self.settings.dagger_rounds + 1):
            if r:
                self.dagger(r)
            self._train_round(r)
        self.open_loop()

    def dagger(self, round_: int) -> None:
        """DAgger round ``round_``'s relabelled episodes: per scene and learner mode, the
        checkpoint of round ``round_ - 1`` drives the floating gripper and the expert labels
        every step (``legs_f2f.collect --learner``), into ``OUT/dagger/rN/data/``."""
        from legs_f2f.collect import CollectConfig, collect
        from legs_f2f.data import ReplayBuffer
        from legs_f2f.scenes import SCENES
        from policy.flow2future.dataset import store_digest

        st = self.settings
        for scene in self.scenes:
            for m in st.dagger_learners:
                name = f"{scene}/r{round_}/{m}"
                v = DAGGER_VARIANT[m]
                w = self.ckpt_digest(scene, v, round_ - 1)
                if w is None:
                    raise StudyError(
                        f"DAgger {name} rolls out {self.train_name(scene, v, round_ - 1)}, "
                        "which is not trained"
                    )
                seed = st.dagger_seed_of(round_, m)
                want = {
                    "scene": scene,
                    "scene_version": SCENES[scene].version,
                    "learner": w,
                    "mode": m,
                    "episodes": st.dagger_episodes,
                    "seed": seed,
                    "beta": st.dagger_beta,
                    "label_tolerance": st.dagger_label_tolerance,
                    "planned_close": st.dagger_planned_close,
                    "adopt_grasp": st.dagger_adopt_grasp,
                    "size": st.collect_size,
                }
                dg = _digest(want)
                path = self.dagger_store(scene, round_, m)
                if self.manifest.is_done("dagger", name, dg) and path.exists():
                    self._say("dagger", name, "done, skipped (same learner and settings)")
                    continue
                if self._taken("dagger", name):
                    continue
                prev = self.manifest.item("dagger", name) or {}
                resume = prev.get("inputs") == dg and path.exists()
                self._say(
                    "dagger",
                    name,
                    f"{'resuming' if resume else 'recording'} {st.dagger_episodes} episodes, "
                    f"{self.train_name(scene, v, round_ - 1)} driving ({m})",
                )
                self.manifest.set("dagger", name, status="running", pid=os.getpid(), inputs=dg)
                t0 = time.perf_counter()
                cfg = CollectConfig(
                    scene=scene,
                    episodes=st.dagger_episodes,
                    out=path,
                    size=st.collect_size,
                    seed=seed,
                    resume=resume,
                    overwrite=not resume and path.exists(),
                    learner=self.bundle(scene, round_ - 1),
                    beta=st.dagger_beta,
                    learner_mode=m,
                    label_tolerance=st.dagger_label_tolerance,
                    label_planned_close=st.dagger_planned_close,
                    label_adopt_grasp=st.dagger_adopt_grasp,
                    workers=self.workers,
                    ray_address=self.ray_address,
                )
                summary = collect(cfg, progress=self.progress)
                data = store_digest(ReplayBuffer.open(path))
                self.manifest.set(
                    "dagger",
                    name,
                    status="done",
                    inputs=dg,
                    data_digest=data,
                    outputs=[str(path)],
                    episodes=summary["episodes"],
                    learner_success=summary["success_rate"],
                    wall_s=round(time.perf_counter() - t0, 1),
                )
                self._say(
                    "dagger",
                    name,
                    f"done: {summary['episodes']} episodes, success with the expert's help "
                    f"{summary['success_rate']:.0%}, data {data[:12]}",
                )

    def _train_round(self, round_: int) -> None:
        st = self.settings
        for scene, v in self.train_items():
            name = self.train_name(scene, v, round_)
            data = self.data_digest(scene)
            if data is None:
                raise StudyError(f"no collected store for {scene}: run the collect stage")
            kind = self._flow_for(v)
            flow = self.flow_digest(kind) if kind else None
            if kind and flow is None:
                raise StudyError(f"{name} paints with Flow2Future {kind}: run the flow stage")
            inputs = {
                "data": data,
                "flow2future": flow,
                "variant": v,
                "config": st.policy_config,
                "steps": st.train_steps,
                "backbone_steps": st.backbone_steps,
                "batch_size": st.train_batch_size,
                "per_episode": st.per_episode,
                "seed": st.train_seed,
                "val_episodes": st.val_episodes,
                "nproc": self.nproc,
            }
            stores = [str(self.store(scene))]
            if round_:
                relabelled = self.dagger_digests(scene, round_)
                if relabelled is None:
                    raise StudyError(f"{name} trains on DAgger round {round_}: not recorded yet")
                inputs["dagger"] = relabelled
                stores += [
                    str(self.dagger_store(scene, r, m))
                    for r in range(1, round_ + 1)
                    for m in st.dagger_learners
                ]
            dg = _digest(inputs)
            out = self.ckpt(scene, v, round_)
            if self.manifest.is_done("train", name, dg) and (out / "model.safetensors").exists():
                self._say("train", name, "done, skipped (same data, flow and settings)")
                continue
            if self._taken("train", name):
                continue
            prev = self.manifest.item("train", name)
            resume = bool(prev) and prev.get("inputs") == dg
            if not resume and out.exists():
                shutil.rmtree(out)
            work = self.out / "work" / scene / data[:16]  # the stem and cache of this data
            argv = [a for p in stores for a in ("--data", p)]
            argv += ["--variant", v, "--config", st.policy_config]
            argv += [
                "--out",
                str(out),
                "--steps",
                str(st.train_steps),
                "--seed",
                str(st.train_seed),
            ]
            argv += ["--backbone", str(work / "backbone"), "--cache", str(work / "cache")]
            argv += ["--backbone-steps", str(st.backbone_steps)]
            argv += ["--batch-size", str(st.train_batch_size), "--per-episode", str(st.per_episode)]
            argv += ["--val-every", str(max(1, st.train_steps // 4)), "--threads", str(st.threads)]
            if st.val_episodes is not None:
                argv += ["--val-episodes", str(st.val_episodes)]
            if kind:
                argv += ["--flow2future", str(self.flow_dir(kind))]
            argv += ["--resume"] * resume + ["--no-progress"] * (not self.progress)
            self._say(
                "train",
                name,
                f"{'resuming' if resume else 'training'} {st.train_steps} steps"
                + (f" on {self.nproc} processes (torchrun)" if self.nproc > 1 else ""),
            )
            self.manifest.set("train", name, status="running", pid=os.getpid(), inputs=dg)
            t0 = time.perf_counter()
            if self._run_train(argv) != 0:
                self.manifest.set("train", name, status="failed", inputs=dg)
                raise StudyError(f"training {name} failed (its error is above)")
            w = json.loads((out / "config.json").read_text())["sha256"]
            self.manifest.set(
                "train",
                name,
                status="done",
                inputs=dg,
                weights=w,
                outputs=[str(out)],
                wall_s=round(time.perf_counter() - t0, 1),
            )
            self._say("train", name, f"done: weights {w[:12]}")

    def open_loop(self) -> None:
        """The open-loop check of every trained checkpoint (after the trainings): sampled
        chunks against the demonstrated ones on the episodes its training held out
        (:func:`policy.diffusion.open_loop.checkpoint_open_loop`; after DAgger rounds, the
        demonstrations' held-out episodes), recorded in the manifest
        (stage ``open_loop``) and shown on the page beside the closed-loop rates; redone when
        the weights change."""
        import torch

        from policy.diffusion.checkpoint import read_config
        from policy.diffusion.open_loop import checkpoint_episodes, checkpoint_open_loop

        st = self.settings
        by_scene: dict[str, list[str]] = {}
        for scene, v in self.train_items():
            by_scene.setdefault(scene, []).append(v)
        threads = torch.get_num_threads()
        torch.set_num_threads(st.threads)
        try:
            for scene, variants in by_scene.items():
                ep = None  # the scene's frames, read once for all its checkpoints
                for v in variants:
                    name = self.train_name(scene, v)
                    w = self.ckpt_digest(scene, v)
                    if w is None:
                        self._say("open_loop", name, "not trained yet: no open-loop check")
                        continue
                    dg = _digest({"weights": w, "samples": OPEN_LOOP_SAMPLES})
                    if self.manifest.is_done("open_loop", name, dg):
                        continue
                    out = self.ckpt(scene, v)
                    if ep is None:  # the demonstrations, held out as the training held out
                        ep = checkpoint_episodes(read_config(out), [str(self.store(scene))])
                    data = self.manifest.item("collect", scene)["data_digest"]
                    kind = self._flow_for(v)
                    t0 = time.perf_counter()
                    m = checkpoint_open_loop(
                        out,
                        episodes=ep,
                        flow2future=self.flow_dir(kind) if kind else None,
                        cache=self.out / "work" / scene / data[:16] / "cache",
                        max_samples=OPEN_LOOP_SAMPLES,
                        # after DAgger the training read more stores: its held-out episodes
                        # of the demonstrations are these, the others are not checked
                        own_data=st.dagger_rounds == 0,
                    )
                    self.manifest.set(
                        "open_loop",
                        name,
                        status="done",
                        inputs=dg,
                        metrics=m,
                        wall_s=round(time.perf_counter() - t0, 1),
                    )
                    self._say(
                        "open_loop",
                        name,
                        f"chunk error {m['chunk_err_cm']:.2f} cm, first action "
                        f"{m['first_action_err_cm']:.2f} cm, gripper {m['gripper_err_mm']:.1f} mm "
                        f"({m['samples']} held-out samples)",
                    )
        finally:
            torch.set_num_threads(threads)

    def _run_train(self, argv: list[str]) -> int:
        if self.nproc == 1:
            from policy.diffusion.train import main as train_main

            return train_main(argv)
        torchrun = shutil.which("torchrun") or str(Path(sys.executable).parent / "torchrun")
        cmd = [torchrun, "--nproc-per-node", str(self.nproc), "-m", "policy.diffusion.train"]
        return subprocess.run([*cmd, *argv], check=False).returncode

    def eval_items(self) -> list[tuple[str, str, dict]]:
        """(scene, group, {policy, modes, sweep, replan, needs}) of every evaluation."""
        st, items = self.settings, []
        for s in self.scenes:
            b = str(self.bundle(s))
            main = [f"{s}/{v}" for v in st.variants]
            items.append(
                (s, "main", dict(policy=b, modes=st.modes, sweep=None, replan=1, needs=main))
            )
            if s in st.sweep_scenes:
                items.append(
                    (
                        s,
                        "sweep",
                        dict(
                            policy=b,
                            modes=st.sweep_modes,
                            sweep=st.sweep_total,
                            replan=1,
                            needs=main,
                            # the bundle is trained for the paper's H: at every other latency
                            # vlash and f2f still plan with it (what a deployed policy does)
                            plan_h="trained",
                        ),
                    )
                )
            for r in st.ablation_rows(s):
                if r in NOT_BUILDABLE:
                    spec = dict(policy="", modes=("f2f",), sweep=None, replan=1, needs=[])
                    spec["not_buildable"] = NOT_BUILDABLE[r]
                elif r == LOW_FREQUENCY:
                    spec = dict(
                        policy=b, modes=("f2f",), sweep=None, replan=st.low_frequency_replan
                    )
                    spec["needs"] = [f"{s}/f2f_ap"]
                elif r == "mf_umi":
                    continue  # the bundle's mf_umi row of the main table
                else:
                    spec = dict(policy=str(self.ckpt(s, r)), modes=("f2f",), sweep=None, replan=1)
                    spec["needs"] = [f"{s}/{r}"]
                items.append((s, f"ablation_{r}", spec))
        return items

    def _servable(self, scene: str, spec: dict) -> tuple[list[str], dict[str, str]]:
        """The modes the policy can serve, and why each other one cannot."""
        from legs_f2f.policy_registry import PolicySpecError, resolve_policy

        ok, why = [], {}
        for m in spec["modes"]:
            try:
                resolve_policy(spec["policy"], scene=scene, mode=m)
            except PolicySpecError as e:
                why[m] = str(e)
                continue
            ok.append(m)
        return ok, why

    def evaluate(self) -> None:
        from legs_f2f.eval import EvalConfig, run_eval
        from legs_f2f.scenes import SCENES

        st = self.settings
        for scene, group, spec in self.eval_items():
            if group.split("_")[0] not in self.eval_groups:
                continue
            name = f"{scene}/{group}"
            if spec.get("not_buildable"):
                self._say("eval", name, f"not built: {spec['not_buildable']}")
                self.manifest.set("eval", name, status="missing", reason=spec["not_buildable"])
                continue
            weights = {n: self.ckpt_digest(*n.split("/")) for n in spec["needs"]}
            if any(w is None for w in weights.values()):
                miss = [n for n, w in weights.items() if w is None]
                self._say("eval", name, f"missing checkpoints {', '.join(miss)}: run train")
                self.manifest.set("eval", name, status="missing", reason=f"no {', '.join(miss)}")
                continue
            modes, why = self._servable(scene, spec)
            n_eps = st.episodes_of(group)
            inputs = {
                "weights": weights,
                "modes": modes,
                "sweep": spec["sweep"],
                "replan": spec["replan"],
                "episodes": n_eps,
                "seed": st.eval_seed,
                "robot": st.eval_robot,
                "timeout_s": st.eval_timeout_s,
                "latency": st.latency,
                "scene_version": SCENES[scene].version,
                "render_size": st.render_size,
            }
            if spec.get("plan_h", "latency") != "latency":
                inputs["plan_h"] = spec["plan_h"]
            dg = _digest(inputs)
            # everything but the episode count: its episodes stay valid when only that changes
            # (an episode is its cell and seed; a larger count runs the seeds beyond)
            cell_dg = _digest({k: v for k, v in inputs.items() if k != "episodes"})
            out = self.eval_dir(scene, group)
            for m, w in why.items():
                self._say("eval", name, f"mode {m} unavailable: {w}")
            if not modes:
                self.manifest.set("eval", name, status="missing", inputs=dg, unavailable=why)
                continue
            if self.manifest.is_done("eval", name, dg) and (out / "results.json").exists():
                self._say("eval", name, "done, skipped (same policies and settings)")
                continue
            if self._taken("eval", name):
                continue
            prev = self.manifest.item("eval", name) or {}
            same_cells = prev.get("inputs") == dg or prev.get("cell_inputs") == cell_dg
            if out.exists() and not same_cells:
                shutil.rmtree(out)  # other policies or settings: the old episodes do not count
            cfg = EvalConfig(
                scenes=(scene,),
                robot=st.eval_robot,
                modes=tuple(modes),
                policy=spec["policy"],
                latency=st.latency,
                sweep_total=spec["sweep"],
                episodes=n_eps,
                seed=st.eval_seed,
                timeout_s=st.eval_timeout_s,
                replan_steps=spec["replan"],
                plan_h=spec.get("plan_h", "latency"),
                image_size=st.render_size,
                out=out,
                progress=self.progress,
                workers=self.workers,
                ray_address=self.ray_address,
            )
            n = n_eps * len(modes) * len(cfg.latencies)
            self._say("eval", name, f"{n} episodes, modes {','.join(modes)}")
            self.manifest.set(
                "eval",
                name,
                status="running",
                pid=os.getpid(),
                inputs=dg,
                cell_inputs=cell_dg,
                unavailable=why,
            )
            t0 = time.perf_counter()
            res = run_eval(cfg, out, progress=self.progress)
            for u in json.loads((out / "unavailable.json").read_text()):
                tot = sum(u["latency_s"].values())
                why[f"{u['mode']} at Δ {tot:.3f} s"] = u["reason"]
            self.manifest.set(
                "eval",
                name,
                status="done",
                inputs=dg,
                cell_inputs=cell_dg,
                unavailable=why,
                outputs=[str(out)],
                cells=len(res),
                wall_s=round(time.perf_counter() - t0, 1),
            )
            self._say("eval", name, f"done: {len(res)} cells")
        self.strips()

    def strip_scene(self) -> str:
        """The scene whose episodes make the video strips (the first sweep scene studied)."""
        return strip_scene_of(self.settings.sweep_scenes, self.scenes)

    def strips(self) -> None:
        """One video strip per mode of the main evaluation of :meth:`strip_scene` (episode
        ``eval_seed``), in ``OUT/strips/MODE.png``; redone when that evaluation's inputs
        change."""
        from legs_f2f.eval import EvalConfig
        from legs_f2f.strips import record_strip

        st, scene = self.settings, self.strip_scene()
        main = self.manifest.item("eval", f"{scene}/main")
        if not main or main.get("status") != "done":
            self._say("eval", f"{scene}/strips", "no main evaluation yet: no strips")
            return
        modes = [m for m in st.modes if m not in (main.get("unavailable") or {})]
        cfg = EvalConfig(
            scenes=(scene,),
            robot=st.eval_robot,
            modes=tuple(modes),
            policy=str(self.bundle(scene)),
            latency=st.latency,
            episodes=1,
            seed=st.eval_seed,
            timeout_s=st.eval_timeout_s,
            image_size=st.render_size,
            out=self.out / "strips",
            progress=False,
        )
        for m in modes:
            name = f"{scene}/{m}"
            path = self.out / "strips" / scene / f"{m}.png"
            if self.manifest.is_done("strips", name, main["inputs"]) and path.exists():
                self._say("strips", name, "done, skipped (same policies and settings)")
                continue
            info = record_strip(cfg, scene, m, path)
            self.manifest.set("strips", name, status="done", inputs=main["inputs"], **info)
            self._say("strips", name, f"wrote {path} ({info['frames']} frames, {info['wrist']})")

    def page(self) -> None:
        from legs_f2f.results_page import write_page

        paths = write_page(self.out, self.page_dir)
        self._say("page", str(self.page_dir), "wrote " + ", ".join(str(p) for p in paths))

    # --- the summary --------------------------------------------------------------------------

    def expected(self) -> dict[str, list[str]]:
        """Every item of every stage, by stage."""
        return {
            "collect": list(self.scenes),
            "flow": list(self.flow_kinds()),
            "dagger": [
                f"{s}/r{r}/{m}"
                for r in range(1, self.settings.dagger_rounds + 1)
                for s in self.scenes
                for m in self.settings.dagger_learners
            ],
            "train": [
                self.train_name(s, v, r)
                for r in range(self.settings.dagger_rounds + 1)
                for s, v in self.train_items()
            ],
            "open_loop": [self.train_name(s, v) for s, v in self.train_items()],
            "eval": [f"{s}/{g}" for s, g, _ in self.eval_items()],
            "strips": [f"{self.strip_scene()}/{m}" for m in self.settings.modes],
        }

    def summary(self) -> str:
        self.manifest.reload()
        lines = [f"study {self.out}:"]
        for stage, names in self.expected().items():
            if not names:  # e.g. no DAgger rounds
                continue
            done = [
                n for n in names if (self.manifest.item(stage, n) or {}).get("status") == "done"
            ]
            lines.append(f"  {stage:8s} {len(done)}/{len(names)} done")
            if not any(self.manifest.item(stage, n) for n in names):
                lines.append(f"    missing  all: {', '.join(names)}")
                continue
            for n in names:
                it = self.manifest.item(stage, n) or {}
                status = it.get("status", "missing")
                if status == "done" and not it.get("unavailable"):
                    continue
                extra = it.get("reason", "")
                if status == "running" and self.manifest.busy(stage, n) is None:
                    status, extra = "stopped", "interrupted: the next run resumes it"
                if it.get("unavailable"):
                    extra = "modes unavailable: " + ", ".join(it["unavailable"])
                lines.append(f"    {status:8s} {n}" + (f" ({extra})" if extra else ""))
        return "\n".join(lines)

    def run(self, stages: tuple[str, ...]) -> None:
        steps = {
            "collect": self.collect,
            "flow": self.flow,
            "train": self.train,
            "eval": self.evaluate,
            "page": self.page,
        }
        for i, s in enumerate(stages):
            print(f"== stage {i + 1}/{len(stages)}: {s}", flush=True)
            t0 = time.perf_counter()
            steps[s]()
            print(f"== {s} finished in {time.perf_counter() - t0:.1f} s", flush=True)


def _base_settings(out: Path, tiny: bool) -> tuple[StudySettings, str]:
    """The settings a run starts from: the tiny ones with ``--tiny``; else those recorded in
    ``OUT/study.json`` (a run keeps its settings from one sitting to the next, so a rerun
    without flags never redoes its work under other settings); else the defaults."""
    if tiny:
        return TINY, "tiny settings"
    rec = Path(out) / "study.json"
    if rec.exists():
        try:
            d = json.loads(rec.read_text())
        except json.JSONDecodeError as e:
            raise StudyError(f"{rec} is not valid JSON ({e}): move it away to start anew") from None
        d.pop("scenes", None)
        known = {f.name for f in fields(StudySettings)}
        return StudySettings().with_overrides({k: v for k, v in d.items() if k in known}), (
            f"settings of {rec}"
        )
    return StudySettings(), "full settings"


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    ap = argparse.ArgumentParser(
        prog="python -m legs_f2f.reproduce", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--scene", action="append", required=True, help="scene (repeatable, or a,b)")
    ap.add_argument("--stages", default=",".join(STAGES), help=f"comma-separated of {STAGES}")
    ap.add_argument("--out", type=Path, required=True, help="the run directory (runs/NAME)")
    ap.add_argument("--tiny", action="store_true", help="the tiny settings (plumbing check)")
    ap.add_argument("--workers", type=int, default=1, help="Ray workers of collect and eval")
    ap.add_argument("--ray-address", default=None, help="join this Ray cluster")
    ap.add_argument("--nproc", type=int, default=1, help="training processes (torchrun, DDP)")
    ap.add_argument("--page-dir", type=Path, default=Path("docs"), help="results page dir")
    ap.add_argument(
        "--eval-groups",
        default=",".join(EVAL_GROUPS),
        help=f"the eval stage's groups, comma-separated of {EVAL_GROUPS} (e.g. main first)",
    )
    ap.add_argument(
        "--settings",
        type=Path,
        default=None,
        help="JSON object of study settings to override (StudySettings' fields)",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one study setting (repeatable; after --settings), e.g. train_steps=6000",
    )
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    from legs_f2f.scenes import SCENES

    scenes = tuple(x.strip() for s in a.scene for x in s.split(",") if x.strip())
    stages = tuple(x.strip() for x in a.stages.split(",") if x.strip())
    try:
        for s in scenes:
            if s not in SCENES:
                raise StudyError(f"unknown scene {s!r}; valid: {', '.join(SCENES)}")
        for s in stages:
            if s not in STAGES:
                raise StudyError(f"unknown stage {s!r}; valid: {', '.join(STAGES)}")
        if not scenes or not stages:
            raise StudyError("need at least one scene and one stage")
        if a.nproc < 1:
            raise StudyError(f"--nproc must be >= 1, got {a.nproc}")
        groups = tuple(x.strip() for x in a.eval_groups.split(",") if x.strip())
        bad = [g for g in groups if g not in EVAL_GROUPS]
        if bad or not groups:
            raise StudyError(f"--eval-groups {a.eval_groups!r}: valid groups are {EVAL_GROUPS}")
        settings, source = _base_settings(a.out, a.tiny)
        overrides: dict = {}
        if a.settings is not None:
            try:
                given = json.loads(a.settings.read_text())
            except (OSError, json.JSONDecodeError) as e:
                raise StudyError(f"--settings {a.settings}: {e}") from None
            if not isinstance(given, dict):
                raise StudyError(f"--settings {a.settings} must hold a JSON object")
            overrides.update(given)
        overrides.update(parse_set(a.set))
        if overrides:
            settings = settings.with_overrides(overrides)
            source += " with " + ", ".join(f"{k}={v!r}" for k, v in overrides.items())
        if a.tiny and a.out.resolve() == Path("docs").resolve():
            raise StudyError("--out must not be docs/")
        pipe = Pipeline(
            out=a.out,
            scenes=scenes,
            settings=settings,
            workers=a.workers,
            ray_address=a.ray_address,
            nproc=a.nproc,
            page_dir=a.page_dir,
            progress=not a.no_progress,
            eval_groups=groups,
        )
    except StudyError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"study of {', '.join(scenes)} ({source}), stages {','.join(stages)} -> {pipe.out}")
    rc = 0
    try:
        pipe.run(stages)
    except (StudyError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        rc = 2
    print(pipe.summary())
    return rc


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["STAGES", "TINY", "Manifest", "Pipeline", "StudyError", "StudySettings", "main"]
