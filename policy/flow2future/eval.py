"""Evaluate a Flow2Future checkpoint on the held-out episodes of a store.

    python -m policy.flow2future.eval --checkpoint DIR --data STORE --json FILE [--video DIR]

writes::

    {"episodes", "samples", "labels",
     "epe_px": {"learned", "zero_flow", "constant_velocity"},
     "start_err_px", "valid_precision", "ms_per_prediction": {"p50", "p99"}, ...}

``epe_px`` is the mean endpoint error of the flow in pixels of the recorded image over valid
labels (predicted keypoints matched to the labels' first, see :mod:`.metrics`); ``zero_flow``
predicts no motion; ``constant_velocity`` extrapolates the labels' own keypoints of the last
two frames (H × (p_t − p_{t−1}), privileged: it knows the true keypoints). ``samples`` are the
windows with at least one valid label. The split is the training command's: the last 10% of
the store's episodes (``--split all`` for every episode). Latency is of ``predict`` on one
window at the recorded size (resize included), one thread unless ``--threads``. ``--video``
writes one MP4 per episode (the first ``--video-episodes``): heatmap | predicted flow | true
flow, side by side.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from policy.data.replay_buffer import ReplayBufferError
from policy.flow2future.checkpoint import CheckpointError, load_flow2future, read_config
from policy.flow2future.dataset import constant_velocity_flow, open_store, split_episodes
from policy.flow2future.metrics import FlowErrors
from policy.flow2future.paint import paint
from policy.flow2future.predictor import Flow2FuturePredictor, FlowPrediction


def _heatmap_view(frame: np.ndarray, heat: np.ndarray | None) -> np.ndarray:
    if heat is None:
        return frame.copy()
    h, w = frame.shape[:2]
    m = cv2.resize(heat / max(float(heat.max()), 1e-12), (w, h), interpolation=cv2.INTER_NEAREST)
    colour = cv2.applyColorMap((m * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)[..., ::-1]
    return (0.5 * frame + 0.5 * colour).astype(np.uint8)


def write_video(
    path: Path, frames: np.ndarray, pred: FlowPrediction, labels: dict, *, upscale: int = 3
) -> None:
    """MP4 of an episode: heatmap | predicted flow | true flow (valid labels), 10 fps."""
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames.shape[1:3]
    size = (3 * w * upscale, h * upscale)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, size)
    if not vw.isOpened():
        raise RuntimeError(f"OpenCV cannot write {path}")
    try:
        for i, f in enumerate(frames):
            heat = None if pred.heatmap is None else pred.heatmap[i]
            a = _heatmap_view(f, heat)
            b = paint(f, pred.keypoints[i], pred.flow[i], valid=pred.valid[i])
            c = paint(
                f, labels["flow_keypoints"][i], labels["flow"][i], valid=labels["flow_valid"][i]
            )
            row = np.concatenate([a, b, c], 1)
            row = cv2.resize(row, size, interpolation=cv2.INTER_NEAREST)
            vw.write(row[..., ::-1].copy())
    finally:
        vw.release()


def evaluate(
    predictor: Flow2FuturePredictor,
    store: str | Path,
    *,
    split: str = "val",
    video: str | Path | None = None,
    video_episodes: int = 3,
    timing_samples: int = 100,
    batch: int = 32,
) -> dict[str, object]:
    """Errors and latency of ``predictor`` on ``store`` (see the module docstring)."""
    cfg = predictor.config
    buf, scene = open_store(store, horizon=cfg.horizon)
    train, val = split_episodes(buf.n_episodes)
    eps = {"val": val, "all": range(buf.n_episodes)}[split]
    errs = FlowErrors()
    times: list[float] = []
    t = cfg.n_frames
    keys = ("camera0_rgb", "flow_keypoints", "flow", "flow_valid", "flow_tracked")
    for n_ep, e in enumerate(eps):
        ep = buf.get_episode(e, keys)
        frames = ep["camera0_rgb"]
        n = len(frames)
        idx = np.maximum(np.arange(n)[:, None] + np.arange(-(t - 1), 1)[None], 0)
        windows = frames[idx]  # (n, T, H, W, 3)
        parts = [predictor.predict(windows[i : i + batch]) for i in range(0, n, batch)]
        pred = FlowPrediction(
            **{
                k: None
                if getattr(parts[0], k) is None
                else np.concatenate([getattr(p, k) for p in parts])
                for k in ("keypoints", "flow", "valid", "valid_prob", "heatmap")
            }
        )
        cv = constant_velocity_flow(
            ep["flow_keypoints"], ep["flow_tracked"], np.zeros(n, np.int64), cfg.horizon
        )
        errs.add(
            pred_kp=pred.keypoints,
            pred_flow=pred.flow,
            pred_valid=pred.valid,
            gt_kp=ep["flow_keypoints"],
            gt_flow=ep["flow"],
            gt_valid=ep["flow_valid"],
            gt_tracked=ep["flow_tracked"],
            cv_flow=cv,
        )
        for i in range(n):
            if len(times) >= timing_samples:
                break
            t0 = time.perf_counter()
            predictor.predict(windows[i])
            times.append((time.perf_counter() - t0) * 1e3)
        if video is not None and n_ep < video_episodes:
            write_video(Path(video) / f"{scene}_episode{e:03d}.mp4", frames, pred, ep)
    out = {
        "store": str(Path(store).resolve()),
        "scene": scene,
        "split": split,
        "episodes": len(eps),
        **errs.summary(),
        "ms_per_prediction": {
            "p50": float(np.percentile(times, 50)) if times else None,
            "p99": float(np.percentile(times, 99)) if times else None,
            "threads": torch.get_num_threads(),
        },
    }
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m policy.flow2future.eval", description=__doc__.split("\n")[0]
    )
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--data", required=True, help="the store")
    p.add_argument("--json", required=True, help="where the results go")
    p.add_argument("--video", default=None, help="directory for MP4s")
    p.add_argument("--video-episodes", type=int, default=3)
    p.add_argument("--split", choices=("val", "all"), default="val")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    try:
        predictor = load_flow2future(a.checkpoint)
        res = evaluate(
            predictor, a.data, split=a.split, video=a.video, video_episodes=a.video_episodes
        )
    except (CheckpointError, ReplayBufferError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    res["checkpoint"] = str(Path(a.checkpoint).resolve())
    res["train_time_s"] = read_config(a.checkpoint).get("training", {}).get("train_time_s")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    e = res["epe_px"]
    print(
        f"{res['scene']}: {res['episodes']} episodes, {res['samples']} samples, EPE learned "
        f"{e['learned']:.2f} px, zero flow {e['zero_flow']:.2f} px, constant velocity "
        f"{e['constant_velocity']:.2f} px; {res['ms_per_prediction']['p50']:.1f} ms p50 -> {a.json}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["evaluate", "main", "write_video"]
