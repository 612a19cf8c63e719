"""Flow2Future checkpoints: ``model.safetensors`` + ``config.json``, no pickle.

``config.json`` holds what the weights cannot be used without::

    {"format": "flow2future", "format_version": 1,
     "model": {...Flow2FutureConfig...},            architecture, H, K, image size, T
     "record_size": [H, W],                         the recorded frames' size [px]
     "normaliser": {"flow_scale_px": s, "pixel_mean": m, "pixel_std": d},
     "weights": {"file": "model.safetensors", "sha256": "...", "dtype": "float16"},
     ...}                                           what trained it (data digest, command)

Loading refuses, with :class:`CheckpointError`, a checkpoint whose files are missing, whose
JSON is broken or of another format, whose weights do not hash to what the config says
(corrupt), or whose tensors do not match the architecture the config describes (mismatched).
Weights may be saved in float16 (half the size) and are loaded as float32.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from safetensors.torch import load_file, save_file

from policy.flow2future.config import ConfigError, Flow2FutureConfig
from policy.flow2future.model import PIXEL_MEAN, PIXEL_STD, Flow2Future
from policy.flow2future.predictor import Flow2FuturePredictor

FORMAT = "flow2future"
FORMAT_VERSION = 1
WEIGHTS = "model.safetensors"
CONFIG = "config.json"


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, corrupt, or does not match its own config."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save_flow2future(
    out: str | Path,
    model: Flow2Future,
    *,
    record_size: tuple[int, int],
    extra: dict[str, object] | None = None,
    half: bool = False,
) -> Path:
    """Write ``out/model.safetensors`` and ``out/config.json``.

    Args:
        out: directory (created if missing).
        model: the network.
        record_size: (H, W) of the recorded frames [px].
        extra: more JSON fields (e.g. ``data``, ``training``); may not shadow the format's.
        half: store float weights as float16 (the normaliser stays float32).

    Returns:
        The directory.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tensors = {}
    for k, v in model.state_dict().items():
        v = v.detach().cpu().contiguous()
        if half and v.is_floating_point() and k != "flow_scale":
            v = v.half()
        tensors[k] = v
    tmp = out / (WEIGHTS + ".tmp")
    save_file(tensors, str(tmp), metadata={"format": FORMAT})
    tmp.replace(out / WEIGHTS)
    cfg = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model": model.config.to_dict(),
        "record_size": [int(record_size[0]), int(record_size[1])],
        "normaliser": {
            "flow_scale_px": float(model.flow_scale),
            "pixel_mean": PIXEL_MEAN,
            "pixel_std": PIXEL_STD,
        },
        "weights": {
            "file": WEIGHTS,
            "sha256": _sha256(out / WEIGHTS),
            "dtype": "float16" if half else "float32",
        },
    }
    for k, v in (extra or {}).items():
        if k in cfg:
            raise CheckpointError(f"extra field {k!r} would overwrite the checkpoint's own")
        cfg[k] = v
    tmp = out / (CONFIG + ".tmp")
    tmp.write_text(json.dumps(cfg, indent=2) + "\n")
    tmp.replace(out / CONFIG)
    return out


def read_config(path: str | Path) -> dict:
    """The checkpoint's ``config.json``, checked for format and version."""
    path = Path(path)
    if not (path / CONFIG).is_file():
        raise CheckpointError(f"{path} is not a Flow2Future checkpoint: no {CONFIG}")
    try:
        cfg = json.loads((path / CONFIG).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path / CONFIG} is not valid JSON: {e}") from e
    if not isinstance(cfg, dict) or cfg.get("format") != FORMAT:
        raise CheckpointError(f"{path / CONFIG} is not a {FORMAT} checkpoint config")
    if cfg.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has format version {cfg.get('format_version')!r}; this code reads "
            f"{FORMAT_VERSION}"
        )
    return cfg


def load_model(path: str | Path) -> tuple[Flow2Future, dict]:
    """The network (float32, eval mode) and its config dict, verified (see the module doc)."""
    path = Path(path)
    cfg = read_config(path)
    try:
        config = Flow2FutureConfig.from_dict(dict(cfg["model"]))
        scale = float(cfg["normaliser"]["flow_scale_px"])
        weights = path / cfg["weights"]["file"]
        want = cfg["weights"]["sha256"]
        record = cfg["record_size"]
    except (KeyError, TypeError, ValueError, ConfigError) as e:
        raise CheckpointError(f"{path / CONFIG} is incomplete or invalid: {e}") from e
    if not weights.is_file():
        raise CheckpointError(f"{path}: weights file {weights.name} is missing")
    got = _sha256(weights)
    if got != want:
        raise CheckpointError(
            f"{weights} is corrupt: its sha256 {got[:12]}… is not the {want[:12]}… its config "
            "records"
        )
    try:
        tensors = load_file(str(weights))
    except Exception as e:  # safetensors raises its own error types for a malformed file
        raise CheckpointError(f"{weights} cannot be read as safetensors: {e}") from e
    model = Flow2Future(config, flow_scale=scale)
    expect = model.state_dict()
    missing = sorted(set(expect) - set(tensors))
    unexpected = sorted(set(tensors) - set(expect))
    wrong = sorted(
        k for k in set(expect) & set(tensors) if tuple(expect[k].shape) != tuple(tensors[k].shape)
    )
    if missing or unexpected or wrong:
        raise CheckpointError(
            f"{path}: weights do not match the architecture in {CONFIG} "
            f"(missing {missing[:5]}, unexpected {unexpected[:5]}, wrong shape {wrong[:5]})"
        )
    model.load_state_dict({k: v.float() for k, v in tensors.items()}, strict=True)
    if abs(float(model.flow_scale) - scale) > 1e-6 * max(1.0, scale):
        raise CheckpointError(
            f"{path}: normaliser in the weights ({float(model.flow_scale)}) differs from "
            f"{CONFIG} ({scale})"
        )
    if not (isinstance(record, list) and len(record) == 2):
        raise CheckpointError(f"{path / CONFIG}: record_size must be [H, W], got {record!r}")
    return model.eval(), cfg


def load_flow2future(path: str | Path) -> Flow2FuturePredictor:
    """Load a checkpoint directory as a predictor.

    Args:
        path: directory with ``model.safetensors`` and ``config.json``.

    Returns:
        The predictor (``.config`` has image_size, horizon, num_keypoints, n_frames).

    Raises:
        CheckpointError: missing, corrupt or mismatched checkpoint.
    """
    model, cfg = load_model(path)
    return Flow2FuturePredictor(model, record_size=tuple(cfg["record_size"]))


__all__ = [
    "CONFIG",
    "FORMAT",
    "FORMAT_VERSION",
    "WEIGHTS",
    "CheckpointError",
    "load_flow2future",
    "load_model",
    "read_config",
    "save_flow2future",
]
