"""Open-loop check of a trained policy: sampled chunks against the demonstrated ones.

On held-out samples (the model sees the demonstration's observation, nothing is executed)::

    first_action_err_cm   |p̂_0 − p_0|, the chunk's first position against the demonstration's
                          (p_0 is ~0: the anchor itself, up to the demonstrator's own motion)
    chunk_err_cm          mean over the chunk of |p̂_k − p_k|
    step_cm, demo_step_cm mean |p̂_{k+1} − p̂_k| of the samples and of the demonstrations
    jerk_cm, demo_jerk_cm mean |p̂_{k+1} − 2 p̂_k + p̂_{k−1}| (jitter; smooth chunks are ~0)
    gripper_err_mm        mean |ŵ_k − w_k| of the commanded width
"""

from __future__ import annotations

import shlex
from pathlib import Path

import numpy as np
import torch

from policy.diffusion.dataset import DataConfig, Episodes, SampleSet
from policy.diffusion.policy import DiffusionPolicy


@torch.no_grad()
def open_loop_metrics(
    model: DiffusionPolicy, ss: SampleSet, ids: np.ndarray, *, seed: int = 0, batch: int = 128
) -> dict[str, float]:
    """The metrics above over samples ``ids`` (one sampled chunk each)."""
    g = torch.Generator().manual_seed(seed)
    pred, demo = [], []
    for a in range(0, len(ids), batch):
        b = ss.batch(ids[a : a + batch])
        pred.append(model.sample(b["feats"], b["proprio"], g))
        demo.append(b["actions"])
    p, d = torch.cat(pred).numpy(), torch.cat(demo).numpy()

    def step(x: np.ndarray) -> float:
        return float(np.linalg.norm(np.diff(x[..., :3], axis=1), axis=-1).mean() * 100)

    def jerk(x: np.ndarray) -> float:
        return float(np.linalg.norm(np.diff(x[..., :3], 2, axis=1), axis=-1).mean() * 100)

    return {
        "samples": len(ids),
        "first_action_err_cm": float(
            np.linalg.norm(p[:, 0, :3] - d[:, 0, :3], axis=-1).mean() * 100
        ),
        "chunk_err_cm": float(np.linalg.norm(p[..., :3] - d[..., :3], axis=-1).mean() * 100),
        "step_cm": step(p),
        "demo_step_cm": step(d),
        "jerk_cm": jerk(p),
        "demo_jerk_cm": jerk(d),
        "gripper_err_mm": float(np.abs(p[..., 9] - d[..., 9]).mean() * 1000),
    }


class OpenLoopError(ValueError):
    """A checkpoint that cannot be checked on the data and flow given."""


def held_out_arg(cfg: dict) -> int | None:
    """The trainer's ``--val-episodes`` of a checkpoint (its ``config.json`` as ``cfg``; None:
    the default, 10 % of each store)."""
    argv = shlex.split(cfg.get("command", ""))
    return int(argv[argv.index("--val-episodes") + 1]) if "--val-episodes" in argv else None


def checkpoint_episodes(cfg: dict, stores: list[str] | None = None) -> Episodes:
    """The frames a checkpoint (its ``config.json`` as ``cfg``) trained on, with its split:
    ``stores`` (None: the stores it names), holding out what its training held out."""
    from policy.diffusion.dataset import load_episodes

    data = cfg["data"]
    n_val = held_out_arg(cfg)
    return load_episodes(
        stores or data["stores"],
        DataConfig(
            val_episodes=n_val, gripper_key=data.get("gripper_key", DataConfig().gripper_key)
        ),
        flow=True,
    )


def checkpoint_open_loop(
    ckpt: Path | str,
    *,
    episodes: Episodes | None = None,
    stores: list[str] | None = None,
    flow2future: Path | str | None = None,
    cache: Path | str,
    max_samples: int = 400,
    split: str = "val",
    seed: int = 0,
    own_data: bool = True,
) -> dict:
    """The open-loop metrics of the checkpoint ``ckpt`` on its held-out episodes.

    The model sees what it saw in training: the frames painted as its training painted them
    (Flow2Future's predictions from ``cache``, or the store's labels) through its own stem.

    Args:
        ckpt: the checkpoint directory.
        episodes: the frames, loaded once for several checkpoints of one store (None: read
            ``stores``, or the stores the checkpoint names, with its split).
        stores: the stores to read when ``episodes`` is None.
        flow2future: the Flow2Future checkpoint a painted variant was trained with (None: the
            directory its config names); its digest must be the recorded one.
        cache: Flow2Future's prediction cache (the trainer's ``--cache``).
        max_samples: at most this many samples, evenly spaced over the split.
        split: ``val`` (held out) or ``train``.
        seed: the sampling seed.
        own_data: the frames are the training's stores, so their held-out episodes must be
            as many as the training held out (False: other stores, e.g. a store the
            checkpoint never saw, held out as the trainer would).

    Returns:
        :func:`open_loop_metrics`' figures, plus ``variant``, ``split``, ``weights`` (the
        checkpoint's sha256), ``steps`` and ``train_time_s``.

    Raises:
        OpenLoopError: a bad split, or a Flow2Future checkpoint other than the training's.
        CheckpointError / DatasetError: an unreadable checkpoint or store.
    """
    from policy.diffusion.checkpoint import load_policy
    from policy.diffusion.dataset import stem_features
    from policy.diffusion.train import dir_digest, painted_frames

    if split not in ("val", "train"):
        raise OpenLoopError(f"split must be 'val' or 'train', got {split!r}")
    if max_samples < 1:
        raise OpenLoopError(f"max_samples must be >= 1, got {max_samples}")
    model, cfg = load_policy(Path(ckpt))
    v, arch = model.variant, model.arch
    data = cfg["data"]
    ep = episodes if episodes is not None else checkpoint_episodes(cfg, stores)
    n_held = len(np.unique(ep.episode[ep.split]))
    if own_data and "val_episodes" in data and n_held != data["val_episodes"]:
        raise OpenLoopError(
            f"these episodes hold out {n_held}, the training of {ckpt} held out "
            f"{data['val_episodes']}: the split is not the training's"
        )
    with torch.no_grad():
        real = stem_features(model.stem, ep.images, arch.image_size)
        feats = real
        if v.uses_flow:
            fl = cfg["flow"]
            f2f = None
            if fl.get("source") == "flow2future":
                f2f = Path(flow2future or fl["flow2future"])
                if dir_digest(f2f) != fl["flow2future_sha256"]:
                    raise OpenLoopError(
                        f"{ckpt} was trained on the flow of Flow2Future "
                        f"{fl['flow2future_sha256'][:12]}; {f2f} is another checkpoint"
                    )
            painted, _ = painted_frames(ep, v, f2f, Path(cache), fl["painter"])
            feats = stem_features(model.stem, painted, arch.image_size)
    ss = SampleSet(ep, v, arch, feats, real)
    pool = ss.val_ids if split == "val" else ss.train_ids
    ids = pool[:: max(1, len(pool) // max_samples)][:max_samples]
    m = open_loop_metrics(model, ss, ids, seed=seed)
    m.update(
        variant=v.name,
        split=split,
        weights=cfg["sha256"],
        steps=cfg["train"]["steps"],
        train_time_s=cfg["train"]["train_time_s"],
    )
    return m


__all__ = [
    "OpenLoopError",
    "checkpoint_episodes",
    "checkpoint_open_loop",
    "held_out_arg",
    "open_loop_metrics",
]
