"""Train a Flow2Future model on demonstration stores.

    python -m policy.flow2future.train --data STORE [--data STORE ...] --config cpu --out DIR
        [--steps N --seed S --resume]

Every store is checked (scene version, flow horizon); the last 10% of the episodes of each
store are held out and validated on every ``--val-every`` steps (EPE of the learned flow and
of zero flow in pixels of the recorded image). Progress shows the loss terms. A training
state (weights, optimiser, generator, step, elapsed time) is saved every ``--ckpt-every``
steps as safetensors + JSON, so ``--resume`` continues a stopped run; with one thread the run
is deterministic for a seed, resumed or not. At the end DIR holds:

    model.safetensors   the weights (float16 with --half)
    config.json         architecture, H, K, image size, normaliser, data digest, command
    train_log.jsonl     one line per log interval: step, time, loss terms, validation
    train_state.*       the resumable state (not needed to use the model)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from policy.data.replay_buffer import ReplayBufferError
from policy.flow2future.checkpoint import CheckpointError, save_flow2future
from policy.flow2future.config import CONFIGS, Flow2FutureConfig
from policy.flow2future.dataset import StepArrays, TrainingSampler, flow_scale, load_steps
from policy.flow2future.metrics import FlowErrors
from policy.flow2future.model import Flow2Future

STATE = "train_state"
LOG = "train_log.jsonl"


class TrainError(RuntimeError):
    """A run that cannot start or resume."""


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Optimisation settings.

    Attributes:
        steps: optimiser steps in all.
        batch_size: windows per step.
        lr: peak learning rate (AdamW), after ``warmup`` steps, cosine to 5% at the end.
        weight_decay: AdamW weight decay.
        warmup: linear warm-up steps.
        grad_clip: gradient norm clip.
        seed: initialisation and sampling seed.
        overlay_prob: gripper-overlay probability per window.
        flip_prob: mirror probability per window.
        val_every: validation interval [steps].
        ckpt_every: training-state save interval [steps].
        log_every: log line interval [steps].
        val_samples: held-out windows validated (evenly spaced over the labelled ones).
    """

    steps: int = 12000
    batch_size: int = 16
    lr: float = 1e-3
    weight_decay: float = 0.05
    warmup: int = 300
    grad_clip: float = 1.0
    seed: int = 0
    overlay_prob: float = 0.5
    flip_prob: float = 0.5
    val_every: int = 1000
    ckpt_every: int = 250
    log_every: int = 100
    val_samples: int = 384

    def __post_init__(self) -> None:
        for n in ("steps", "batch_size", "val_every", "ckpt_every", "log_every", "val_samples"):
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise TrainError(f"{n} must be an integer >= 1, got {v!r}")
        if not self.lr > 0 or self.weight_decay < 0 or self.warmup < 0 or not self.grad_clip > 0:
            raise TrainError("lr and grad_clip must be > 0, weight_decay and warmup >= 0")

    def lr_at(self, step: int) -> float:
        warm = min(1.0, (step + 1) / self.warmup) if self.warmup else 1.0
        cos = 0.5 * (1 + math.cos(math.pi * min(step, self.steps) / self.steps))
        return self.lr * warm * (0.05 + 0.95 * cos)


def validation_steps(val: StepArrays, n: int) -> np.ndarray:
    """Up to ``n`` held-out steps with a valid label, evenly spaced (deterministic)."""
    lab = np.flatnonzero(val.valid.any(1))
    if lab.size <= n:
        return lab
    return lab[np.linspace(0, lab.size - 1, n).round().astype(np.int64)]


def validate(model: Flow2Future, val: StepArrays, steps: np.ndarray, batch: int = 64) -> dict:
    """EPE etc. of ``model`` on held-out windows ending at ``steps``, in recorded pixels."""
    model.eval()
    errs = FlowErrors()
    s = val.scale
    for i in range(0, len(steps), batch):
        idx = steps[i : i + batch]
        win = val.windows(idx, model.config.n_frames)
        frames = torch.from_numpy(val.rgb[win]).permute(0, 1, 4, 2, 3)
        raw = model.predict(frames)
        errs.add(
            pred_kp=(raw.keypoints.numpy() + 0.5) * s - 0.5,
            pred_flow=raw.flow.numpy() * s,
            pred_valid=raw.valid_prob.numpy() >= 0.5,
            gt_kp=(val.keypoints[idx] + 0.5) * s - 0.5,
            gt_flow=val.flow[idx] * s,
            gt_valid=val.valid[idx],
            gt_tracked=val.tracked[idx],
            cv_flow=val.cv_flow[idx] * s,
        )
    model.train()
    return errs.summary()


def _save_state(out: Path, model: Flow2Future, opt: torch.optim.Optimizer, gen, meta: dict):
    tensors = {f"model.{k}": v.detach().contiguous() for k, v in model.state_dict().items()}
    names = {id(p): n for n, p in model.named_parameters()}
    for group in opt.param_groups:
        for p in group["params"]:
            for k, v in opt.state.get(p, {}).items():
                tensors[f"opt.{names[id(p)]}.{k}"] = torch.as_tensor(v).detach().contiguous()
    tensors["generator"] = gen.get_state()
    tmp = out / f"{STATE}.safetensors.tmp"
    save_file(tensors, str(tmp))
    tmp.replace(out / f"{STATE}.safetensors")
    tmp = out / f"{STATE}.json.tmp"
    tmp.write_text(json.dumps(meta, indent=2) + "\n")
    tmp.replace(out / f"{STATE}.json")


def _load_state(out: Path, model: Flow2Future, opt: torch.optim.Optimizer, gen) -> dict:
    meta = json.loads((out / f"{STATE}.json").read_text())
    tensors = load_file(str(out / f"{STATE}.safetensors"))
    model.load_state_dict(
        {k[6:]: v for k, v in tensors.items() if k.startswith("model.")}, strict=True
    )
    params = dict(model.named_parameters())
    for name, p in params.items():
        st = {
            k.rsplit(".", 1)[1]: v
            for k, v in tensors.items()
            if k.rsplit(".", 1)[0] == f"opt.{name}"
        }
        if st:
            opt.state[p] = st
    gen.set_state(tensors["generator"])
    return meta


def train(
    data: list[str],
    out: str | Path,
    *,
    model_config: Flow2FutureConfig,
    config: TrainConfig,
    resume: bool = False,
    command: str = "",
    progress: bool = True,
    stop_after: int | None = None,
) -> Path:
    """Train and write the checkpoint (see the module docstring).

    Args:
        data: store paths.
        out: checkpoint directory.
        model_config: architecture.
        config: optimisation settings.
        resume: continue the run whose training state is in ``out``.
        command: the command line, recorded in config.json.
        progress: show a progress bar.
        stop_after: stop (saving the training state, writing no final checkpoint) once this
            step is done, as an interrupted run would; ``--resume`` continues it.

    Returns:
        ``out``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)  # initialisation (the sampler has its own generator)
    mc = model_config
    t_load = time.perf_counter()
    train_steps, train_info = load_steps(
        data,
        split="train",
        image_size=mc.image_size,
        horizon=mc.horizon,
        with_overlay=config.overlay_prob > 0,
    )
    val_steps, val_info = load_steps(
        data, split="val", image_size=mc.image_size, horizon=mc.horizon, with_overlay=False
    )
    load_s = time.perf_counter() - t_load
    if train_steps.keypoints.shape[1] != mc.num_keypoints:
        raise TrainError(
            f"labels have K = {train_steps.keypoints.shape[1]}, the model K = {mc.num_keypoints}"
        )
    scale = flow_scale(train_steps)
    model = Flow2Future(mc, flow_scale=scale)
    decay = [p for n, p in model.named_parameters() if p.ndim >= 2]
    no_decay = [p for n, p in model.named_parameters() if p.ndim < 2]
    opt = torch.optim.AdamW(
        [
            {"params": decay, "weight_decay": config.weight_decay},
            {"params": no_decay, "weight_decay": 0.0},
        ],
        lr=config.lr,
        betas=(0.9, 0.95),
    )
    gen = torch.Generator().manual_seed(config.seed)
    sampler = TrainingSampler(
        train_steps,
        n_frames=mc.n_frames,
        overlay_prob=config.overlay_prob,
        flip_prob=config.flip_prob,
    )
    val_idx = validation_steps(val_steps, config.val_samples)
    run = {
        "model": mc.to_dict(),
        "train": dataclasses.asdict(config),
        "data_digest": [s["digest"] for s in train_info["stores"]],
    }
    start, elapsed = 0, 0.0
    log_path = out / LOG
    if resume and (out / f"{STATE}.json").exists():
        meta = _load_state(out, model, opt, gen)
        if meta["run"] != run:
            raise TrainError(
                f"{out} holds a run with other settings or data; resume it with the same "
                "command, or train into a new --out"
            )
        start, elapsed = int(meta["step"]), float(meta["elapsed_s"])
        if log_path.exists():  # drop log lines written after the saved state
            keep = [
                ln for ln in log_path.read_text().splitlines() if json.loads(ln)["step"] <= start
            ]
            log_path.write_text("".join(ln + "\n" for ln in keep))
        print(f"resumed {out} at step {start} ({elapsed / 60:.1f} min trained)")
    elif resume:
        print(f"nothing to resume in {out}; starting afresh")
    if start == 0 and log_path.exists():
        log_path.unlink()
    n_tr = sum(b - a for a, b in (st["split_episodes"] for st in train_info["stores"]))
    n_va = sum(b - a for a, b in (st["split_episodes"] for st in val_info["stores"]))
    n_par = sum(p.numel() for p in model.parameters()) / 1e6
    print(
        f"train: {len(train_steps)} steps of {n_tr} episodes, val: {len(val_idx)} windows of "
        f"{n_va} held-out episodes; flow scale {scale:.2f} model px; data loaded in "
        f"{load_s:.0f} s; {n_par:.2f} M parameters"
    )
    try:
        from tqdm import tqdm

        bar = tqdm(total=config.steps, initial=start, disable=not progress, dynamic_ncols=True)
    except ImportError:  # pragma: no cover - tqdm is in the policy extra
        bar = None
    model.train()
    acc: dict[str, float] = {}
    n_acc = 0
    t0 = time.perf_counter() - elapsed
    for step in range(start, config.steps):
        for g in opt.param_groups:
            g["lr"] = config.lr_at(step)
        batch = sampler.sample(config.batch_size, gen)
        loss, terms = model.loss(batch, gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        opt.step()
        terms["loss"] = float(loss.detach())
        for k, v in terms.items():
            acc[k] = acc.get(k, 0.0) + v
        n_acc += 1
        done = step + 1
        if bar is not None:
            bar.update(1)
            if done % 10 == 0:
                bar.set_postfix({k: f"{v / n_acc:.3f}" for k, v in acc.items()}, refresh=False)
        last = done == config.steps
        if done % config.log_every == 0 or last or done % config.val_every == 0:
            line: dict[str, object] = {
                "step": done,
                "time_s": round(time.perf_counter() - t0, 1),
                "lr": config.lr_at(step),
                "train": {k: round(v / n_acc, 5) for k, v in acc.items()},
            }
            if done % config.val_every == 0 or last:
                line["val"] = validate(model, val_steps, val_idx)
                epe = line["val"]["epe_px"]
                msg = (
                    f"step {done}: val EPE learned {epe['learned']:.2f} px, zero flow "
                    f"{epe['zero_flow']:.2f} px, constant velocity "
                    f"{epe['constant_velocity']:.2f} px"
                )
                (bar.write if bar is not None else print)(msg)
            with log_path.open("a") as f:
                f.write(json.dumps(line) + "\n")
            acc, n_acc = {}, 0
        stop = stop_after is not None and done >= stop_after and not last
        if done % config.ckpt_every == 0 or last or stop:
            meta = {
                "step": done,
                "elapsed_s": time.perf_counter() - t0,
                "run": run,
                "record_size": train_info["record_size"],
                "data": {"train": train_info, "val": val_info},
                "command": command,
            }
            _save_state(out, model, opt, gen, meta)
        if stop:
            if bar is not None:
                bar.close()
            print(f"stopped after step {done}; continue with --resume")
            return out
    if bar is not None:
        bar.close()
    elapsed = time.perf_counter() - t0
    _write_checkpoint(
        out,
        model,
        config,
        train_info["record_size"],
        {"train": train_info, "val": val_info},
        command,
        elapsed,
        config.steps,
    )
    print(f"wrote {out} ({elapsed / 60:.1f} min of training)")
    return out


def _write_checkpoint(out, model, config, record_size, data, command, elapsed, step) -> None:
    save_flow2future(
        out,
        model,
        record_size=tuple(record_size),
        half=True,
        extra={
            "data": data,
            "training": {
                "command": command,
                **dataclasses.asdict(config),
                "steps_done": step,
                "train_time_s": round(elapsed, 1),
                "threads": torch.get_num_threads(),
                "torch": torch.__version__,
            },
        },
    )


def export_state(out: str | Path) -> Path:
    """Write the checkpoint of the training state saved in ``out`` (a run that was stopped
    before its last step); ``training.steps_done`` says where it stopped."""
    out = Path(out)
    if not (out / f"{STATE}.json").exists():
        raise TrainError(f"no training state in {out}")
    meta = json.loads((out / f"{STATE}.json").read_text())
    mc = Flow2FutureConfig.from_dict(meta["run"]["model"])
    config = TrainConfig(**meta["run"]["train"])
    tensors = load_file(str(out / f"{STATE}.safetensors"))
    sd = {k[6:]: v for k, v in tensors.items() if k.startswith("model.")}
    model = Flow2Future(mc, flow_scale=float(sd["flow_scale"]))
    model.load_state_dict(sd, strict=True)
    _write_checkpoint(
        out,
        model,
        config,
        meta["record_size"],
        meta["data"],
        meta["command"],
        meta["elapsed_s"],
        meta["step"],
    )
    print(f"wrote {out} from the state at step {meta['step']} of {config.steps}")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m policy.flow2future.train", description=__doc__.split("\n")[0]
    )
    p.add_argument("--data", action="append", help="a store (repeatable)")
    p.add_argument("--config", choices=sorted(CONFIGS), default="cpu")
    p.add_argument("--out", required=True, help="checkpoint directory")
    p.add_argument("--steps", type=int, default=TrainConfig.steps)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="continue the run saved in --out")
    p.add_argument("--batch-size", type=int, default=TrainConfig.batch_size)
    p.add_argument("--lr", type=float, default=TrainConfig.lr)
    p.add_argument("--val-every", type=int, default=TrainConfig.val_every)
    p.add_argument("--ckpt-every", type=int, default=TrainConfig.ckpt_every)
    p.add_argument("--no-heatmap", action="store_true", help="the w/o heatmap ablation")
    p.add_argument("--no-overlay", action="store_true", help="no gripper-overlay augmentation")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--stop-after", type=int, default=None, help="stop (resumably) at this step")
    p.add_argument(
        "--export-state", action="store_true", help="write the checkpoint of a stopped run"
    )
    a = p.parse_args(argv)
    if not a.export_state and not a.data:
        p.error("--data is required")
    torch.set_num_threads(a.threads)
    try:
        _run(a, argv)
    except (TrainError, CheckpointError, ReplayBufferError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


def _run(a: argparse.Namespace, argv: list[str] | None) -> None:
    if a.export_state:
        export_state(a.out)
        return
    mc = CONFIGS[a.config]
    if a.no_heatmap:
        mc = dataclasses.replace(mc, use_heatmap=False)
    tc = TrainConfig(
        steps=a.steps,
        batch_size=a.batch_size,
        lr=a.lr,
        seed=a.seed,
        val_every=a.val_every,
        ckpt_every=a.ckpt_every,
        overlay_prob=0.0 if a.no_overlay else TrainConfig.overlay_prob,
    )
    command = "python -m policy.flow2future.train " + shlex.join(
        sys.argv[1:] if argv is None else argv
    )
    train(
        a.data,
        a.out,
        model_config=mc,
        config=tc,
        resume=a.resume,
        command=command,
        progress=not a.no_progress,
        stop_after=a.stop_after,
    )


if __name__ == "__main__":
    sys.exit(main())


__all__ = [
    "TrainConfig",
    "TrainError",
    "export_state",
    "main",
    "train",
    "validate",
    "validation_steps",
]
