"""Inference latency of the whole F2F-AP step (cpu) and of the paper-sized policy; prints p50/p99.

    python benchmarks/diffusion_latency.py --bundle checkpoints/policy/carrot_handover \\
        [--mode f2f] [--calls 50]

``cpu``: the bundle's policy for ``--mode`` called through the runtime interface on a window
of rendered-size frames (96²): Flow2Future on the newest 6 frames (the previous frame's
prediction reused, as in a run that replans every frame), painting, the frozen stem, the top
and 16 DDIM steps, then the chunk in odom. ``paper``: the ViT-B/16 224² policy with the same
head (random weights; the Flow2Future part is timed by its own benchmark), encode + 16 DDIM
steps for one observation. One thread, as the runtime runs here.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch


def _window(n: int, t0: float, rng: np.random.Generator):
    """``n`` frames every 0.1 s from ``t0``, the tcp still, random 96² images; delivered 0.1 s
    after the newest capture."""
    from legs_f2f.runtime.obs_buffer import ObservationWindow

    T = np.eye(4)
    T[:3, 3] = [0.35, 0.0, 0.45]
    ts = np.array([t0 + 0.1 * i for i in range(n)])
    images = np.stack([rng.integers(0, 255, (96, 96, 3), dtype=np.uint8) for _ in range(n)])
    return ObservationWindow.from_arrays(
        float(ts[-1]),
        ts,
        np.stack([T] * n),
        np.full(n, 0.08),
        images,
        t_delivered=t0 + 0.1 * n,
    )


def _pct(x: list[float]) -> dict:
    a = np.array(x) * 1000
    return {
        "p50_ms": round(float(np.percentile(a, 50)), 1),
        "p99_ms": round(float(np.percentile(a, 99)), 1),
    }


def main(argv: list[str] | None = None) -> int:
    from legs_f2f.runtime.learned_policy import CANDIDATES, SELECTION, SELECTIONS, load_bundle
    from legs_f2f.runtime.policy_interface import PolicyInput
    from policy.diffusion.config import arch, variant
    from policy.diffusion.normalizer import Normalizer
    from policy.diffusion.policy import DiffusionPolicy

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", default=None)
    ap.add_argument("--mode", default="f2f")
    ap.add_argument("--calls", type=int, default=50)
    ap.add_argument("--paper-calls", type=int, default=5)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--candidates",
        default=str(CANDIDATES),
        help="comma-separated chunks sampled per call to time, in turns on the same windows "
        f"(default {CANDIDATES})",
    )
    ap.add_argument("--selection", choices=SELECTIONS, default=SELECTION)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    out = {}
    if a.bundle:
        ks = [int(k) for k in a.candidates.split(",")]
        bundle = load_bundle(a.bundle)
        pols = {k: bundle.policy_for_mode(a.mode, candidates=k, selection=a.selection) for k in ks}
        times = {k: [] for k in ks}
        for pol in pols.values():
            pol.reset(0)
        off = pols[ks[0]].variant.action_offset_steps
        for i in range(a.calls + 2):
            w = _window(6, 0.1 * i, rng)
            inp = PolicyInput(
                mode=a.mode,
                obs=w,
                dt=0.1,
                horizon=4,
                chunk_len=16,
                t_anchor=w.t + 0.1 * off,
                anchor_T_odom_tcp=w.T_odom_tcp[-1],
                anchor_gripper_width=0.08,
            )
            # consecutive windows overlap by 5 frames: the adapter reuses the prediction
            # of every frame it has seen (keyed by capture time); the candidate counts take
            # turns on the same window, so their ratio is measured under the same load
            for k, pol in pols.items():
                t0 = time.perf_counter()
                pol(inp)
                if i >= 2:
                    times[k].append(time.perf_counter() - t0)
        for k in ks:
            key = "cpu" if k == CANDIDATES else f"cpu_candidates_{k}"
            name = pols[k].variant.name
            out[key] = {
                "mode": a.mode,
                "variant": name,
                "candidates": k,
                "selection": a.selection,
                "calls": a.calls,
                **_pct(times[k]),
            }
    pa = arch("paper")
    v = variant("f2f_ap")
    z = np.zeros((4, 10))
    z[:, 3:9] = [1, 0, 0, 0, 1, 0]
    model = DiffusionPolicy(pa, v, Normalizer.fit(z, np.concatenate([z, z, z], 1))).eval()
    n_par = sum(p.numel() for p in model.parameters())
    x = torch.rand(1, 2, 3, 224, 224)
    prop = torch.zeros(1, 30)
    times = []
    for i in range(a.paper_calls + 1):
        t0 = time.perf_counter()
        with torch.no_grad():
            feats = model.stem(x.reshape(2, 3, 224, 224))[None]
            model.sample(feats, prop, torch.Generator().manual_seed(i))
        if i >= 1:
            times.append(time.perf_counter() - t0)
    out["paper"] = {"params_M": round(n_par / 1e6, 1), "calls": a.paper_calls, **_pct(times)}
    for k, r in out.items():
        print(f"{k}: p50 {r['p50_ms']} ms, p99 {r['p99_ms']} ms ({json.dumps(r)})")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
