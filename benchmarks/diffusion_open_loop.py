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
    from policy.diffusion.checkpoint import read_config
    from policy.diffusion.open_loop import (
        checkpoint_episodes,
        checkpoint_open_loop,
        held_out_arg,
    )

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
    loaded: dict = {}  # the frames, read once per store list and split
    for d in a.ckpt:
        cfg = read_config(Path(d))
        key = (tuple(a.data or cfg["data"]["stores"]), held_out_arg(cfg))
        if key not in loaded:
            loaded = {key: checkpoint_episodes(cfg, a.data)}
        m = checkpoint_open_loop(
            d,
            episodes=loaded[key],
            cache=a.cache,
            max_samples=a.max_samples,
            split=a.split,
            own_data=a.data is None,
        )
        m["ckpt"] = str(d)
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
