"""Figures of the learned diffusion policies, from the shipped bundles; prints every table.

    python benchmarks/diffusion_figures.py [--scenes carrot_handover,moving_banana]
        [--episodes 10] [--modes sync,naive_async,vlash,mf_umi,f2f] [--skip-closed-loop]

1. open loop on each bundle's held-out episodes: first-action error and jitter per variant,
   with the training time each checkpoint records (benchmarks/diffusion_open_loop.py);
2. inference latency p50/p99 of the whole F2F-AP step (cpu) and of the paper config
   (benchmarks/diffusion_latency.py);
3. closed loop at the paper's latency on each scene's own robot, seeds 10000.. (never used
   by collection): success and execution time per mode (benchmarks/diffusion_closed_loop.py).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))


def main(argv: list[str] | None = None) -> int:
    import diffusion_closed_loop
    import diffusion_latency
    import diffusion_open_loop

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="carrot_handover,moving_banana")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--modes", default="sync,naive_async,vlash,mf_umi,f2f")
    ap.add_argument("--latency", default="0.125,0.2,0.05")
    ap.add_argument("--skip-closed-loop", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("/tmp/diffusion_figures"))
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    for scene in a.scenes.split(","):
        b = REPO / "checkpoints" / "policy" / scene
        ckpts = sorted(str(d) for d in b.iterdir() if (d / "config.json").exists())
        print(f"\n## open loop, {scene} (held-out episodes)")
        diffusion_open_loop.main([*ckpts, "--json", str(a.out / f"open_loop_{scene}.json")])
    first = REPO / "checkpoints" / "policy" / a.scenes.split(",")[0]
    print("\n## inference latency")
    diffusion_latency.main(["--bundle", str(first), "--json", str(a.out / "latency.json")])
    if not a.skip_closed_loop:
        for scene in a.scenes.split(","):
            print(f"\n## closed loop, {scene}, latency {a.latency}, {a.episodes} seeds from 10000")
            diffusion_closed_loop.main(
                [
                    "--bundle", str(REPO / "checkpoints" / "policy" / scene),
                    "--scene", scene,
                    "--modes", a.modes,
                    "--latency", a.latency,
                    "--episodes", str(a.episodes),
                    "--out", str(a.out / f"closed_loop_{scene}.json"),
                ]
            )  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
