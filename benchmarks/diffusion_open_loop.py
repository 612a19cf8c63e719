"""Open-loop check of trained checkpoints on the held-out episodes; prints one row per variant.

    python benchmarks/diffusion_open_loop.py checkpoints/policy/carrot_handover/{umi,vlash} \\
        [--data STORE] [--json OUT]

The held-out episodes are the ones the checkpoint's training held out (the last 10 % of each
store it names, or of ``--data``). Painted variants are fed their training flow (ground-truth
labels, or Flow2Future predictions from the cache). Columns: first-action error, mean chunk
error, step and jerk (jitter) of sampled vs demonstrated chunks (see
:mod:`policy.diffusion.open_loop`), and the training time the checkpoint records.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch


def main(argv: list[str] | None = None) -> int:
    from policy.diffusion import flow_paint
    from policy.diffusion.checkpoint import load_policy
    from policy.diffusion.dataset import (
        DataConfig,
        SampleSet,
        load_episodes,
        paint_frames,
        stem_features,
    )
    from policy.diffusion.open_loop import open_loop_metrics
    from policy.diffusion.train import labels_flow, predicted_flow

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", nargs="+")
    ap.add_argument("--data", action="append", default=None)
    ap.add_argument("--max-samples", type=int, default=400)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--cache",
        type=Path,
        default=Path("/tmp/diffusion_cache"),
        help="Flow2Future prediction cache (train's --cache)",
    )
    ap.add_argument("--split", default="val", choices=("val", "train"), help="held-out or not")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    cache: dict = {}
    for d in a.ckpt:
        model, cfg = load_policy(Path(d))
        v, arch = model.variant, model.arch
        stores = a.data or cfg["data"]["stores"]
        key = tuple(stores)
        if key not in cache:
            cache[key] = load_episodes(
                stores, DataConfig(gripper_key=cfg["data"]["gripper_key"]), masks=True
            )
        ep = cache[key]
        real = stem_features(model.stem, ep.images, arch.image_size)
        feats = real
        if v.uses_flow:
            fl = cfg["flow"]
            if fl["source"] == "flow2future":
                kp, f, va, _ = predicted_flow(ep, Path(fl["flow2future"]), a.cache, False)
            else:
                kp, f, va = labels_flow(ep, v.num_keypoints)
            painted = paint_frames(ep, kp, f, va, v.paint_style, flow_paint.paint)
            feats = stem_features(model.stem, painted, arch.image_size)
        ss = SampleSet(ep, v, arch, feats, real)
        pool = ss.val_ids if a.split == "val" else ss.train_ids
        ids = pool[:: max(1, len(pool) // a.max_samples)]
        m = open_loop_metrics(model, ss, ids)
        m.update(
            variant=v.name,
            ckpt=str(d),
            train_time_s=cfg["train"]["train_time_s"],
            steps=cfg["train"]["steps"],
            val=cfg["train"]["val"],
        )
        rows.append(m)
    print(
        "| variant | steps | train [s] | first-action err [cm] | chunk err [cm] | step [cm] "
        "(demo) | jerk [cm] (demo) | gripper err [mm] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for m in rows:
        print(
            f"| {m['variant']} | {m['steps']} | {m['train_time_s']:.0f} | "
            f"{m['first_action_err_cm']:.2f} | {m['chunk_err_cm']:.2f} | {m['step_cm']:.2f} "
            f"({m['demo_step_cm']:.2f}) | {m['jerk_cm']:.2f} ({m['demo_jerk_cm']:.2f}) | "
            f"{m['gripper_err_mm']:.1f} |"
        )
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
