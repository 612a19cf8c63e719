"""Issue 11's figures: Flow2Future on the held-out episodes of each scene, training time, and
prediction latency of the ``cpu`` and ``paper`` configurations.

    python benchmarks/flow2future_figures.py --checkpoint checkpoints/flow2future/cpu \\
        --data /work/data/v1/carrot_handover.zarr --data /work/data/v1/moving_banana.zarr \\
        --data /work/data/v1/pullback_car.zarr [--wo-heatmap DIR] --json out/f2f_figures.json

For every store: EPE [px of the recorded image] of the learned flow, zero flow, constant
velocity (the labels' own keypoints extrapolated, privileged) and, with ``--wo-heatmap``, of
the ``w/o heatmap`` ablation, on the last 10% of the store's episodes (the split the training
command holds out). Latency: ``predict`` on one 6-frame window at the recorded size, one
thread, p50/p99 over ``--latency-runs`` calls after a warm-up; ``paper`` is instantiated with
random weights and timed, not trained. Prints a markdown table and writes the JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from policy.flow2future.checkpoint import load_flow2future, read_config
from policy.flow2future.config import PAPER
from policy.flow2future.eval import evaluate
from policy.flow2future.model import Flow2Future
from policy.flow2future.predictor import Flow2FuturePredictor


def latency(predictor: Flow2FuturePredictor, runs: int, size: int = 96) -> dict[str, float]:
    """p50/p99 [ms] of ``predict`` on one window of random (size × size) frames."""
    frames = np.random.default_rng(0).integers(0, 256, (6, size, size, 3), dtype=np.uint8)
    for _ in range(3):
        predictor.predict(frames)
    t = []
    for _ in range(runs):
        t0 = time.perf_counter()
        predictor.predict(frames)
        t.append((time.perf_counter() - t0) * 1e3)
    return {"p50": float(np.percentile(t, 50)), "p99": float(np.percentile(t, 99)), "runs": runs}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--data", action="append", required=True)
    ap.add_argument("--wo-heatmap", default=None, help="checkpoint of the w/o heatmap ablation")
    ap.add_argument("--json", default="out/f2f_figures.json")
    ap.add_argument("--latency-runs", type=int, default=100)
    ap.add_argument("--paper-runs", type=int, default=10)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    pred = load_flow2future(a.checkpoint)
    wo = load_flow2future(a.wo_heatmap) if a.wo_heatmap else None
    res: dict[str, object] = {"checkpoint": a.checkpoint, "scenes": {}}
    for store in a.data:
        r = evaluate(pred, store, timing_samples=0)
        row = {
            "episodes": r["episodes"],
            "samples": r["samples"],
            "labels": r["labels"],
            **r["epe_px"],
            "start_err_px": r["start_err_px"],
            "valid_precision": r["valid_precision"],
        }
        if wo is not None:
            row["wo_heatmap"] = evaluate(wo, store, timing_samples=0)["epe_px"]["learned"]
        res["scenes"][r["scene"]] = row
    cfgs = {"cpu": read_config(a.checkpoint)}
    if a.wo_heatmap:
        cfgs["wo_heatmap"] = read_config(a.wo_heatmap)
    res["train_time_min"] = {
        k: round(c.get("training", {}).get("train_time_s", float("nan")) / 60, 1)
        for k, c in cfgs.items()
    }
    res["train_steps"] = {k: c.get("training", {}).get("steps") for k, c in cfgs.items()}
    torch.manual_seed(0)
    paper = Flow2FuturePredictor(Flow2Future(PAPER))
    res["latency_ms"] = {
        "cpu": latency(pred, a.latency_runs),
        "paper": latency(paper, a.paper_runs),
    }
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=2) + "\n")

    print(
        "| scene | episodes | samples | learned | zero flow | const. vel. | w/o heatmap |"
        " learned / zero | start err | valid prec. |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for scene, r in res["scenes"].items():
        wo_s = f"{r['wo_heatmap']:.2f}" if "wo_heatmap" in r else "-"
        print(
            f"| {scene} | {r['episodes']} | {r['samples']} | {r['learned']:.2f} | "
            f"{r['zero_flow']:.2f} | {r['constant_velocity']:.2f} | {wo_s} | "
            f"{r['learned'] / r['zero_flow']:.2f} | {r['start_err_px']:.2f} | "
            f"{r['valid_precision']:.2f} |"
        )
    print("\nEPE in pixels of the recorded 96² image, held-out episodes (last 10% of each store).")
    for k in res["train_time_min"]:
        print(f"training time ({k}): {res['train_time_min'][k]} min, {res['train_steps'][k]} steps")
    for k, v in res["latency_ms"].items():
        p50, p99, n = v["p50"], v["p99"], v["runs"]
        print(f"latency {k}: p50 {p50:.1f} ms, p99 {p99:.1f} ms (1 thread, {n} runs)")
    print(f"-> {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
