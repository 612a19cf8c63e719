"""Policy checkpoints: ``DIR/model.safetensors`` (EMA weights) + ``DIR/config.json``. No pickle.

``config.json`` holds everything needed to rebuild and feed the model, so a checkpoint cannot
be given the wrong inputs::

    format      "legs_f2f.diffusion.policy/1"
    arch        ArchConfig (sizes)             variant   VariantConfig (what it observes)
    normalizer  offsets and scales             flow      where ô came from: the painter and
    backbone    the frozen stem's digest                 style, the Flow2Future dir + digest
    data        stores, scenes, digest, split  command   the training command line
    sha256      of model.safetensors           train     steps, seed, time, losses

Loading checks the format, the weights' digest, that the weights fit the architecture
exactly, and (when asked) the variant, the Flow2Future digest and the painter.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

from safetensors.torch import load_file, save_file

from policy.diffusion.config import ArchConfig, VariantConfig
from policy.diffusion.normalizer import Normalizer
from policy.diffusion.policy import DiffusionPolicy

FORMAT = "legs_f2f.diffusion.policy/1"
WEIGHTS, CONFIG = "model.safetensors", "config.json"


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupted, or made for other inputs."""


def file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def save_policy(
    d: Path, model: DiffusionPolicy, meta: dict, *, state: dict | None = None, fp16: bool = False
) -> str:
    """Write the checkpoint; ``state`` (name -> tensor) replaces the model's own weights (EMA).

    Returns:
        The weights' sha256.
    """
    d = Path(d)
    d.mkdir(parents=True, exist_ok=True)
    sd = model.state_dict() if state is None else state
    sd = {
        k: (v.half() if fp16 and v.is_floating_point() else v).contiguous() for k, v in sd.items()
    }
    tmp = d / (WEIGHTS + ".tmp")
    save_file(sd, str(tmp))
    tmp.replace(d / WEIGHTS)
    digest = file_digest(d / WEIGHTS)
    cfg = {
        "format": FORMAT,
        "arch": model.arch.to_dict(),
        "variant": dataclasses.asdict(model.variant),
        "normalizer": model.normalizer.to_dict(),
        "sha256": digest,
        "fp16": fp16,
        **meta,
    }
    (d / (CONFIG + ".tmp")).write_text(json.dumps(cfg, indent=1) + "\n")
    (d / (CONFIG + ".tmp")).replace(d / CONFIG)
    return digest


def read_config(d: Path) -> dict:
    """``DIR/config.json`` after the format check."""
    d = Path(d)
    cp = d / CONFIG
    if not cp.exists() or not (d / WEIGHTS).exists():
        raise CheckpointError(f"{d} holds no policy checkpoint ({WEIGHTS} + {CONFIG})")
    try:
        cfg = json.loads(cp.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{cp} is not valid JSON: {e}") from None
    if cfg.get("format") != FORMAT:
        raise CheckpointError(f"{cp} is format {cfg.get('format')!r}, expected {FORMAT!r}")
    return cfg


def load_policy(
    d: Path,
    *,
    variant: str | None = None,
    flow2future_digest: str | None = None,
    painter: str | None = None,
) -> tuple[DiffusionPolicy, dict]:
    """Rebuild the policy of ``d`` in eval mode (float32).

    Args:
        d: the checkpoint directory.
        variant: refuse a checkpoint of another variant.
        flow2future_digest: refuse one trained with another Flow2Future checkpoint.
        painter: refuse one trained with another painter.

    Raises:
        CheckpointError: with what is wrong.
    """
    d = Path(d)
    cfg = read_config(d)
    digest = file_digest(d / WEIGHTS)
    if digest != cfg.get("sha256"):
        raise CheckpointError(f"{d / WEIGHTS} does not match the sha256 in its {CONFIG}")
    try:
        a = dict(cfg["arch"])
        a["unet_channels"] = tuple(a["unet_channels"])
        arch = ArchConfig(**a)
        v = VariantConfig(**cfg["variant"])
        norm = Normalizer.from_dict(cfg["normalizer"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{d / CONFIG}: bad architecture or variant: {e}") from None
    if variant is not None and v.name != variant:
        raise CheckpointError(f"{d} is variant {v.name!r}, expected {variant!r}")
    flow = cfg.get("flow") or {}
    if flow2future_digest is not None and flow.get("flow2future_sha256") != flow2future_digest:
        raise CheckpointError(
            f"{d} was trained with Flow2Future {flow.get('flow2future_sha256')!r}, "
            f"given {flow2future_digest!r}"
        )
    if painter is not None and flow.get("painter") not in (None, painter):
        raise CheckpointError(
            f"{d} was trained with painter {flow.get('painter')!r}, not {painter!r}"
        )
    model = DiffusionPolicy(arch, v, norm)
    sd = load_file(str(d / WEIGHTS))
    want = model.state_dict()
    missing = sorted(set(want) - set(sd))
    extra = sorted(set(sd) - set(want))
    bad = sorted(k for k in set(want) & set(sd) if want[k].shape != sd[k].shape)
    if missing or extra or bad:
        raise CheckpointError(
            f"{d / WEIGHTS} does not fit its architecture: missing {missing[:3]}, "
            f"unexpected {extra[:3]}, wrong shape {bad[:3]}"
        )
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in sd.items()})
    return model.eval(), cfg


__all__ = [
    "CONFIG",
    "CheckpointError",
    "FORMAT",
    "WEIGHTS",
    "load_policy",
    "read_config",
    "save_policy",
]
