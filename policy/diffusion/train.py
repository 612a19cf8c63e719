"""``python -m policy.diffusion.train``: train one variant of the diffusion policy.

Example (the shipped carrot-handover F2F-AP; ``--flow2future`` omitted paints the
ground-truth flow labels, the ``oracle``'s input)::

    python -m policy.diffusion.train --data /work/data/v1/carrot_handover.zarr \\
        --variant f2f_ap --flow2future checkpoints/flow2future/cpu --config cpu \\
        --out checkpoints/policy/carrot_handover/f2f_ap --steps 12000 --seed 0

What runs, once per dataset and then cached (``--backbone``, ``--cache``; neither in git
unless shipped):

1. the frozen ``cpu`` stem is pretrained on the stores (:mod:`policy.diffusion.backbone`)
   unless ``--backbone DIR`` already holds one (every variant of a bundle shares it);
2. for the painted variants, Flow2Future's keypoints and flow for every frame (predicted
   from its 6-frame window) are computed and cached in ``--cache``;
3. every real and painted frame goes through the stem once; the features stay in memory.

Then only the top, the projectors and the diffusion head train, from batches of cached
features (``--batch-size`` samples: ``--per-episode`` steps of each episode). The validation
loss on the held-out episodes (the last 10 % of each store) is printed every ``--val-every``
steps; ``--resume`` continues from ``OUT/train_state.*``; the same seed gives the same
weights. Writes ``OUT/model.safetensors`` + ``OUT/config.json`` (EMA weights) and
``OUT/train_log.json``. ``torchrun --nproc-per-node N -m policy.diffusion.train ...`` trains
the same command data-parallel (:mod:`policy.diffusion.distributed`).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import json
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from policy.diffusion import distributed, flow_paint
from policy.diffusion.backbone import load_backbone, pretrain_stem, save_backbone
from policy.diffusion.checkpoint import save_policy
from policy.diffusion.config import ArchConfig, VariantConfig, arch, variant
from policy.diffusion.dataset import (
    DataConfig,
    Episodes,
    SampleSet,
    load_episodes,
    paint_frames,
    stem_features,
)
from policy.diffusion.normalizer import Normalizer
from policy.diffusion.policy import DiffusionPolicy

FLOW_LABELS = "labels"


class TrainError(ValueError):
    """Settings the trainer refuses."""


# --- the flow that paints ô ----------------------------------------------------------------


def dir_digest(d: Path) -> str:
    """sha256 of a Flow2Future checkpoint's weights (``DIR/model.safetensors``), so a copy of
    the same checkpoint elsewhere (with a README beside it) has the same digest."""
    w = Path(d) / "model.safetensors"
    if not w.exists():
        raise TrainError(f"{d} holds no Flow2Future checkpoint (model.safetensors)")
    return hashlib.sha256(w.read_bytes()).hexdigest()


def labels_flow(ep: Episodes, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground-truth (keypoints, flow, valid) of every frame with K = ``k`` keypoints."""
    if k == ep.flow_keypoints.shape[1]:
        return ep.flow_keypoints, ep.flow, ep.flow_valid
    from policy.flow_labels import FlowLabelConfig, label_episode

    if ep.object_mask is None:
        raise TrainError(f"K = {k} labels are recomputed from the object masks; none loaded")
    kp = np.zeros((len(ep), k, 2), np.float32)
    fl = np.zeros_like(kp)
    va = np.zeros((len(ep), k), bool)
    for e in np.unique(ep.episode):
        sl = np.flatnonzero(ep.episode == e)
        lab = label_episode(ep.object_mask[sl], 4, config=FlowLabelConfig(num_keypoints=k))
        kp[sl], fl[sl], va[sl] = lab.keypoints, lab.flow, lab.valid
    return kp, fl, va


def predicted_flow(
    ep: Episodes, f2f_dir: Path, cache: Path, progress: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Flow2Future's (keypoints, flow, valid) for every frame from its 6-frame window, cached
    in ``cache`` under the Flow2Future and data digests."""
    digest = dir_digest(f2f_dir)
    path = cache / f"flow2future_{digest[:16]}_{ep.digest[:16]}.npz"
    if path.exists():
        z = np.load(path, allow_pickle=False)
        return z["keypoints"], z["flow"], z["valid"], digest
    from tqdm import tqdm

    from policy.flow2future.checkpoint import load_flow2future

    pred = load_flow2future(f2f_dir)
    n_frames = 6
    idx = np.clip(
        np.arange(len(ep))[:, None] + np.arange(-n_frames + 1, 1), ep.start[:, None], None
    )
    kp, fl, va = [], [], []
    for a in tqdm(range(0, len(ep), 64), desc="flow2future", disable=not progress):
        out = pred.predict(ep.images[idx[a : a + 64]])
        kp.append(np.asarray(out.keypoints))
        fl.append(np.asarray(out.flow))
        va.append(np.asarray(out.valid))
    kp, fl, va = np.concatenate(kp), np.concatenate(fl), np.concatenate(va)
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, keypoints=kp, flow=fl, valid=va)
    return kp, fl, va, digest


# --- training state (resume) -----------------------------------------------------------------


def _save_state(out: Path, model, ema, opt, step: int, gen: torch.Generator, rng) -> None:
    t = {f"model.{k}": v for k, v in model.state_dict().items()}
    t.update({f"ema.{k}": v for k, v in ema.state_dict().items()})
    osd = opt.state_dict()
    for i, st in osd["state"].items():
        for k, v in st.items():
            t[f"opt.{i}.{k}"] = v if torch.is_tensor(v) else torch.tensor(v)
    t["generator"] = gen.get_state()
    save_file({k: v.contiguous() for k, v in t.items()}, str(out / "train_state.safetensors"))
    meta = {"step": step, "rng": rng.bit_generator.state, "param_groups": osd["param_groups"]}
    (out / "train_state.json").write_text(json.dumps(meta))


def _load_state(out: Path, model, ema, opt, gen: torch.Generator, rng) -> int:
    t = load_file(str(out / "train_state.safetensors"))
    meta = json.loads((out / "train_state.json").read_text())
    model.load_state_dict({k[6:]: v for k, v in t.items() if k.startswith("model.")})
    ema.load_state_dict({k[4:]: v for k, v in t.items() if k.startswith("ema.")})
    state: dict[int, dict] = {}
    for k, v in t.items():
        if k.startswith("opt."):
            _, i, name = k.split(".", 2)
            state.setdefault(int(i), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    gen.set_state(t["generator"])
    rng.bit_generator.state = meta["rng"]
    return int(meta["step"])


# --- the loop ----------------------------------------------------------------------------------


def painted_frames(
    ep: Episodes,
    v: VariantConfig,
    flow2future: Path | None,
    cache: Path,
    painter: str,
    progress: bool = False,
) -> tuple[np.ndarray, dict]:
    """The frames of ``ep`` with ``v``'s flow painted on, and the flow record of a checkpoint.

    The flow is Flow2Future's predictions (``flow2future``, cached in ``cache``) or, with
    ``flow2future`` None, the store's ground-truth labels; ``v`` paints the first
    ``v.num_keypoints`` of them (:func:`policy.diffusion.flow_paint.select_keypoints`) in its
    style, with ``painter``.
    """
    if flow2future is not None:
        kp, fl, va, dg = predicted_flow(ep, flow2future, cache, progress)
        flow_rec = {
            "source": "flow2future",
            "flow2future": str(flow2future),
            "flow2future_sha256": dg,
        }
    else:
        kp, fl, va = labels_flow(ep, ep.flow_keypoints.shape[1])  # the store's labels
        flow_rec = {"source": FLOW_LABELS}
    # the variant's K: the first K of the source's keypoints (flow_paint.select_keypoints)
    k_paint = v.num_keypoints if v.uses_flow else None
    painted = paint_frames(ep, kp, fl, va, v.paint_style, flow_paint.painter(painter), k_paint)
    flow_rec.update(
        painter=painter,
        style=v.paint_style,
        num_keypoints=k_paint or int(kp.shape[1]),
        keypoint_selection=flow_paint.KEYPOINT_SELECTION,
    )
    return painted, flow_rec


def build_samples(
    paths: list[str],
    v: VariantConfig,
    a: ArchConfig,
    *,
    data_cfg: DataConfig,
    backbone_dir: Path,
    backbone_steps: int,
    flow2future: Path | None,
    cache: Path,
    seed: int,
    painter: str | None = None,
    progress: bool = True,
) -> tuple[SampleSet, torch.nn.Module, dict, dict]:
    """Everything before the loop: episodes, ô, the stem (pretrained once) and its features.

    Returns:
        The samples, the frozen stem, the flow record for the checkpoint, the backbone record.
    """
    if painter is None:
        painter = flow_paint.FLOW2FUTURE_PAINTER if flow2future else flow_paint.PAINTER
    paint_fn = flow_paint.painter(painter)
    need_bb = not (backbone_dir / "model.safetensors").exists()
    ep = load_episodes(paths, data_cfg, flow=True, masks=need_bb)
    flow_rec: dict = {"source": None}
    painted = None
    if v.uses_flow or need_bb:
        painted, flow_rec = painted_frames(
            ep, v, flow2future if v.uses_flow else None, cache, painter, progress
        )
    if need_bb:
        if a.name != "cpu":
            raise TrainError("only the cpu config has a pretrained stem; give --backbone DIR")
        same = flow_rec["source"] == FLOW_LABELS and v.paint_style == "pink"
        bb_painted = painted if same and v.num_keypoints == 4 else None  # K = 4 paints all
        if bb_painted is None:  # the backbone always sees the ground-truth flow, painted pink
            kp, fl, va = labels_flow(ep, 4)
            bb_painted = paint_frames(ep, kp, fl, va, "pink", paint_fn)
        stem, rep = pretrain_stem(
            ep, bb_painted, a, steps=backbone_steps, seed=seed, progress=progress
        )
        save_backbone(
            backbone_dir,
            stem,
            a,
            {"data": {"stores": paths, "digest": ep.digest}, "painter": painter, "train": rep},
        )
        print(
            f"backbone pretrained in {rep['time_s']} s (val loss {rep['val_loss']}) -> "
            f"{backbone_dir}"
        )
    stem, bb_cfg = load_backbone(backbone_dir, a)
    t0 = time.perf_counter()
    real = stem_features(stem, ep.images, a.image_size)
    feats = stem_features(stem, painted, a.image_size) if v.uses_flow else real
    print(f"stem features of {len(ep)} frames cached in {time.perf_counter() - t0:.1f} s")
    ss = SampleSet(ep, v, a, feats, real)
    return ss, stem, flow_rec, {"dir": str(backbone_dir), "sha256": bb_cfg["sha256"]}


@torch.no_grad()
def _ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    for pe, pm in zip(ema.parameters(), model.parameters(), strict=True):
        if pm.requires_grad:
            pe.mul_(decay).add_(pm.detach(), alpha=1 - decay)


@torch.no_grad()
def val_loss(model: DiffusionPolicy, ss: SampleSet, n: int = 512) -> dict:
    """Denoising (and contrastive) loss on held-out samples, fixed noise."""
    ids = ss.val_ids[:: max(1, len(ss.val_ids) // n)]
    g = torch.Generator().manual_seed(12345)
    out = {"denoise": 0.0, "contrastive": 0.0}
    for a in range(0, len(ids), 128):
        b = ids[a : a + 128]
        ls = model.loss(ss.batch(b), g)
        for k in out:
            out[k] += float(ls[k]) * len(b) / len(ids)
    return {k: round(v, 5) for k, v in out.items()}


def train(args: argparse.Namespace) -> dict:
    torch.set_num_threads(args.threads)
    v, a = variant(args.variant), arch(args.config)
    if args.anchor_width:
        if v.anchor != "future":
            raise TrainError(f"--anchor-width needs a future-anchored variant; {v.name!r} is not")
        v = dataclasses.replace(v, anchor_width=True)
    if args.channels:
        a = dataclasses.replace(a, unet_channels=tuple(int(c) for c in args.channels.split(",")))
    if args.top_channels:
        a = dataclasses.replace(a, top_channels=args.top_channels)
    if args.frame_dim:
        a = dataclasses.replace(a, frame_dim=args.frame_dim)
    if a.name != "cpu":
        raise TrainError(
            "the paper config is instantiated and timed here (benchmarks/diffusion_latency.py); "
            "training it needs a GPU and image batches, which this command does not build"
        )
    if not 0.0 <= args.rot_half_range <= 1.0:  # before minutes of data loading
        raise TrainError(f"--rot-half-range must be in [0, 1] (0: off), got {args.rot_half_range}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    backbone_dir = Path(args.backbone) if args.backbone else out.parent / "backbone"
    cache = Path(args.cache) if args.cache else out.parent / "cache"
    data_cfg = DataConfig(
        val_episodes=args.val_episodes, gripper_key=args.gripper_key, max_episodes=args.max_episodes
    )
    dist_ctx = distributed.setup()  # DDP under torchrun (policy.diffusion.distributed)
    torch.manual_seed(args.seed)
    t_prep = time.perf_counter()
    distributed.wait_for_main(dist_ctx)  # DDP: rank 0 writes the caches first
    ss, stem, flow_rec, bb_rec = build_samples(
        args.data,
        v,
        a,
        data_cfg=data_cfg,
        backbone_dir=backbone_dir,
        backbone_steps=args.backbone_steps,
        flow2future=Path(args.flow2future) if args.flow2future else None,
        cache=cache,
        seed=args.seed,
        painter=args.painter,
        progress=not args.no_progress,
    )
    distributed.release(dist_ctx)  # DDP
    t_prep = time.perf_counter() - t_prep
    if dist_ctx.is_main:
        n_fut = int(ss.ep.future_labelled(v.horizon).sum()) if v.anchor == "future" else 0
        print(
            f"{len(ss.ep)} frames: {int(ss.ep.labelled.sum())} relabelled by the expert's plan, "
            f"{n_fut} by the plan from a future-anchored learner's own s(t+H)"
        )
    tr = torch.from_numpy(ss.train_ids)
    acts = ss.actions[tr].numpy()
    norm = Normalizer.fit(
        acts if args.action_norm == "step" else acts.reshape(-1, 10),
        ss.proprio[tr].numpy(),
        rot_half_range=args.rot_half_range or None,
    )
    torch.manual_seed(args.seed)
    model = DiffusionPolicy(a, v, norm)
    model.stem.load_state_dict(stem.state_dict())
    ema = copy.deepcopy(model).requires_grad_(False)
    opt = torch.optim.AdamW(model.trainable(), lr=args.lr, weight_decay=1e-6)
    warm = min(500, args.steps // 10)

    def lr_at(s: int) -> float:
        if s < warm:
            return (s + 1) / warm
        return 0.5 * (1 + math.cos(math.pi * (s - warm) / max(1, args.steps - warm)))

    gen = torch.Generator().manual_seed(dist_ctx.seed(args.seed))  # DDP: a stream per rank
    rng = np.random.default_rng(dist_ctx.seed(args.seed))
    step = 0
    if args.resume and (out / "train_state.json").exists():
        step = _load_state(out, model, ema, opt, gen, rng)
        distributed.reseed_after_resume(dist_ctx, args.seed, step, gen, rng)  # DDP
        print(f"resumed at step {step}")
    log_path = out / "train_log.json"
    log = json.loads(log_path.read_text()) if args.resume and log_path.exists() else {"val": []}
    from tqdm import tqdm

    t0 = time.perf_counter()
    t_before = float(log.get("train_time_s", 0.0))
    bar = tqdm(
        total=args.steps,
        initial=step,
        desc=f"train {v.name}",
        disable=args.no_progress or not dist_ctx.is_main,
        mininterval=10,
    )
    hist: list[float] = []
    loss_fn = distributed.loss_fn(model, dist_ctx)  # model.loss, or through DDP
    model.train()
    while step < args.steps:
        for gr in opt.param_groups:
            gr["lr"] = args.lr * lr_at(step)
        ids = ss.draw(rng, args.batch_size, args.per_episode)
        shift = rng.integers(-1, 2, size=(len(ids), 2)) if args.shift else None
        ls = loss_fn(ss.batch(ids, shift), gen)
        opt.zero_grad()
        ls["loss"].backward()
        opt.step()
        step += 1
        _ema_update(ema, model, min(args.ema, (1 + step) / (10 + step)))
        hist.append(float(ls["denoise"].detach()))
        bar.update(1)
        if step % 100 == 0:
            bar.set_postfix(
                loss=f"{np.mean(hist[-100:]):.4f}", con=f"{float(ls['contrastive'].detach()):.3f}"
            )
        if step % args.val_every == 0 or step == args.steps:
            vl = val_loss(ema, ss)
            log["val"].append(
                {"step": step, "train_denoise": round(float(np.mean(hist[-100:])), 5), **vl}
            )
            log["train_time_s"] = round(t_before + time.perf_counter() - t0, 1)
            if dist_ctx.is_main:  # DDP: rank 0 writes
                tqdm.write(f"step {step}: train {np.mean(hist[-100:]):.4f} val {vl}")
                _save_state(out, model, ema, opt, step, gen, rng)
                log_path.write_text(json.dumps(log, indent=1) + "\n")
    bar.close()
    distributed.check_replicas(dist_ctx, model, ema)  # DDP: every rank holds rank 0's weights
    if not dist_ctx.is_main:  # DDP: rank 0 writes
        distributed.teardown(dist_ctx)
        return {}
    log["train_time_s"] = round(t_before + time.perf_counter() - t0, 1)
    log["prep_time_s"] = round(t_prep, 1)
    meta = {
        "flow": flow_rec,
        "backbone": bb_rec,
        "data": {
            "stores": [str(p) for p in args.data],
            "scenes": ss.ep.scenes,
            "digest": ss.ep.digest,
            "train_episodes": int(len(np.unique(ss.ep.episode[~ss.ep.split]))),
            "val_episodes": int(len(np.unique(ss.ep.episode[ss.ep.split]))),
            "gripper_key": args.gripper_key,
        },
        "command": "python -m policy.diffusion.train " + shlex.join(args.argv),
        "train": {
            "steps": step,
            "seed": args.seed,
            "batch_size": args.batch_size,
            "per_episode": args.per_episode,
            "world_size": dist_ctx.world_size,  # DDP: batch_size is per rank
            "lr": args.lr,
            "train_time_s": log["train_time_s"],
            "val": log["val"][-1] if log["val"] else None,
        },
    }
    digest = save_policy(out, ema, meta, fp16=args.fp16)
    log_path.write_text(json.dumps(log, indent=1) + "\n")
    print(
        f"wrote {out / 'model.safetensors'} (sha256 {digest[:12]}…), {out / 'config.json'}; "
        f"trained {log['train_time_s']} s"
    )
    distributed.teardown(dist_ctx)  # DDP
    return meta


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m policy.diffusion.train", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--data", action="append", required=True, help="store path (repeatable)")
    ap.add_argument("--variant", default="umi", help="umi, mf_umi, vlash, f2f_ap, or an ablation")
    ap.add_argument(
        "--flow2future",
        default=None,
        help="Flow2Future checkpoint dir (default: paint the ground-truth labels)",
    )
    ap.add_argument("--config", default="cpu", help="cpu or paper")
    ap.add_argument("--out", required=True)
    ap.add_argument("--steps", type=int, default=12000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--backbone", default=None, help="stem dir (default OUT/../backbone)")
    ap.add_argument("--backbone-steps", type=int, default=1500)
    ap.add_argument(
        "--painter",
        default=None,
        help="painter of ô (default: Flow2Future's with --flow2future, else this package's)",
    )
    ap.add_argument("--cache", default=None, help="Flow2Future cache (default OUT/../cache)")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--per-episode", type=int, default=8)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--ema", type=float, default=0.999)
    ap.add_argument(
        "--action-norm",
        choices=("step", "dim"),
        default="step",
        help="normalise actions per chunk step (default) or per dimension",
    )
    ap.add_argument(
        "--rot-half-range",
        type=float,
        default=0.0,
        help="floor of the rot6d half-range when normalising (0: rot6d as is)",
    )
    ap.add_argument(
        "--anchor-width",
        action="store_true",
        help="future-anchored variants: the anchor's gripper width in the proprio "
        "(VariantConfig.anchor_width)",
    )
    ap.add_argument("--channels", default=None, help="U-Net channels, e.g. 32,64,128")
    ap.add_argument("--top-channels", type=int, default=None, help="keypoints of the top")
    ap.add_argument("--frame-dim", type=int, default=None, help="embedding of one frame")
    ap.add_argument(
        "--no-shift",
        dest="shift",
        action="store_false",
        help="no ±1-cell feature shift augmentation",
    )
    ap.add_argument("--val-every", type=int, default=1000)
    ap.add_argument("--val-episodes", type=int, default=None)
    ap.add_argument("--max-episodes", type=int, default=None)
    ap.add_argument("--gripper-key", default="action_gripper_width", help=argparse.SUPPRESS)
    ap.add_argument("--fp16", action="store_true", help="store the weights as fp16")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--no-progress", action="store_true")
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser().parse_args(argv)
    args.argv = argv
    try:
        train(args)
    except (TrainError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
