"""Pretraining the ``cpu`` stem once per dataset, on dense targets the demonstrations provide.

The paper's policy starts from a pretrained ViT; here nothing can be downloaded, so the stem
(:class:`~policy.diffusion.encoder.ConvStem`) is trained once, shared by every variant and then
frozen. A 1×1 head on its (C, 16, 16) map predicts, per cell::

    object mask of the world the image depicts   o(j): the mask at j; ô(j+H): the mask at j+H
    gripper mask                                  at j
    colour                                        the image itself, area-averaged to 16²

so its features say where the object is (now, or where the painted flow says it will be),
where the fingers are, and what the scene looks like. Real and painted frames are mixed half
and half. The stem is saved as ``DIR/model.safetensors`` + ``DIR/config.json``.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from torch import nn

from policy.diffusion.config import ArchConfig
from policy.diffusion.dataset import Episodes
from policy.diffusion.encoder import PRETRAIN_TARGETS, make_stem, preprocess_images

FORMAT = "legs_f2f.diffusion.backbone/1"


class BackboneError(ValueError):
    """A backbone directory that is missing, corrupted or made for other settings."""


def _pool(masks: np.ndarray, s: int) -> np.ndarray:
    """(N, H, W) bool -> (N, s, s) float32 coverage."""
    return np.stack(
        [cv2.resize(m.astype(np.float32), (s, s), interpolation=cv2.INTER_AREA) for m in masks]
    )


def pretrain_stem(
    ep: Episodes,
    painted: np.ndarray | None,
    arch: ArchConfig,
    *,
    steps: int,
    seed: int,
    batch_size: int = 64,
    progress: bool = True,
) -> tuple[nn.Module, dict]:
    """Train the stem on the training episodes of ``ep``.

    Args:
        ep: frames with ``object_mask`` and ``gripper_mask``.
        painted: (N, H, W, 3) the painted ô(j+H) of every frame, or None.
        arch: the ``cpu`` sizes.
        steps: optimiser steps.
        seed: initialisation and batches.
        batch_size: frames per batch.
        progress: show a tqdm bar.

    Returns:
        The trained stem (eval mode) and a report (losses, time).
    """
    from tqdm import tqdm

    if ep.object_mask is None or ep.gripper_mask is None:
        raise BackboneError("backbone pretraining needs the object and gripper masks")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    s = arch.image_size // 4
    stem = make_stem(arch)
    head = nn.Conv2d(arch.backbone_channels, PRETRAIN_TARGETS, 1)
    obj = torch.from_numpy(_pool(ep.object_mask, s))
    grip = torch.from_numpy(_pool(ep.gripper_mask, s))
    fut = np.minimum(np.arange(len(ep)) + 4, ep.end - 1)
    has_flow = ep.flow_valid.any(axis=1) if ep.flow_valid is not None else np.zeros(len(ep), bool)
    obj_fut = torch.where(torch.from_numpy(has_flow)[:, None, None], obj[fut], obj)
    train = np.flatnonzero(~ep.split)
    val = np.flatnonzero(ep.split)
    opt = torch.optim.AdamW([*stem.parameters(), *head.parameters()], lr=2e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=2e-3, total_steps=steps)

    def batch(ids: np.ndarray, use_painted: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        imgs = (
            np.where(use_painted[:, None, None, None], painted[ids], ep.images[ids])
            if (painted is not None)
            else ep.images[ids]
        )
        x = preprocess_images(imgs, arch.image_size)
        o = torch.where(torch.from_numpy(use_painted)[:, None, None], obj_fut[ids], obj[ids])
        rgb = F.adaptive_avg_pool2d(x, s)
        return x, torch.cat([o[:, None], grip[ids][:, None], rgb], dim=1)

    def loss_of(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        p = head(stem(x))
        return F.binary_cross_entropy_with_logits(p[:, :2], y[:, :2]) + 5.0 * F.mse_loss(
            torch.sigmoid(p[:, 2:]), y[:, 2:]
        )

    t0 = time.perf_counter()
    hist = []
    bar = tqdm(range(steps), desc="backbone", disable=not progress, mininterval=5)
    for _ in bar:
        ids = rng.choice(train, size=batch_size)
        use_p = rng.random(batch_size) < 0.5 if painted is not None else np.zeros(batch_size, bool)
        loss = loss_of(*batch(ids, use_p))
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        hist.append(float(loss.detach()))
        bar.set_postfix(loss=f"{np.mean(hist[-50:]):.4f}")
    stem.eval()
    with torch.no_grad():
        vid = val[:: max(1, len(val) // 256)]
        vl = float(
            loss_of(
                *batch(
                    vid,
                    np.arange(len(vid)) % 2 == 1
                    if painted is not None
                    else np.zeros(len(vid), bool),
                )
            )
        )
    report = {
        "steps": steps,
        "seed": seed,
        "train_loss": round(float(np.mean(hist[-100:])), 5),
        "val_loss": round(vl, 5),
        "time_s": round(time.perf_counter() - t0, 1),
    }
    return stem.requires_grad_(False), report


def save_backbone(d: Path, stem: nn.Module, arch: ArchConfig, meta: dict) -> str:
    """Write ``d/model.safetensors`` + ``d/config.json``; returns the weights' sha256."""
    d.mkdir(parents=True, exist_ok=True)
    save_file(
        {k: v.contiguous() for k, v in stem.state_dict().items()}, str(d / "model.safetensors")
    )
    digest = hashlib.sha256((d / "model.safetensors").read_bytes()).hexdigest()
    cfg = {"format": FORMAT, "arch": arch.to_dict(), "sha256": digest, **meta}
    (d / "config.json").write_text(json.dumps(cfg, indent=1) + "\n")
    return digest


def load_backbone(d: Path, arch: ArchConfig) -> tuple[nn.Module, dict]:
    """The frozen stem of ``d`` and its config.

    Raises:
        BackboneError: missing files, a wrong format, a digest or architecture mismatch.
    """
    d = Path(d)
    cp, wp = d / "config.json", d / "model.safetensors"
    if not cp.exists() or not wp.exists():
        raise BackboneError(f"{d} holds no backbone (model.safetensors + config.json)")
    cfg = json.loads(cp.read_text())
    if cfg.get("format") != FORMAT:
        raise BackboneError(f"{cp} is format {cfg.get('format')!r}, expected {FORMAT!r}")
    digest = hashlib.sha256(wp.read_bytes()).hexdigest()
    if digest != cfg.get("sha256"):
        raise BackboneError(f"{wp} does not match the digest in {cp} (a corrupted copy?)")
    for k in ("name", "image_size", "backbone_channels"):
        if cfg["arch"].get(k) != getattr(arch, k):
            raise BackboneError(
                f"backbone {d} was trained with {k}={cfg['arch'].get(k)!r}, "
                f"the policy wants {getattr(arch, k)!r}"
            )
    stem = make_stem(arch)
    stem.load_state_dict({k: v.float() for k, v in load_file(str(wp)).items()})
    return stem.eval().requires_grad_(False), cfg


__all__ = ["BackboneError", "load_backbone", "pretrain_stem", "save_backbone"]
