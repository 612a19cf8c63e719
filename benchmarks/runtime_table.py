"""Issue 5's two tables: the privileged planners at the paper's latency and across the sweep.

Runs (or resumes) through ``legs_f2f.eval`` on each scene's own robot (go2_saber for
carrot_handover, ur5e for moving_banana) and prints the markdown tables::

    python benchmarks/runtime_table.py --paper-episodes 50 --sweep-episodes 20

Outputs go to out/eval_paper_<scene> and out/eval_sweep_<scene> (the scene's short name).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

SCENES = {"carrot_handover": "carrot", "moving_banana": "banana"}
PAPER_MODES = "sync,naive_async,mf_umi,rtc,vlash,f2f,oracle"
SWEEP_MODES = "sync,naive_async,vlash,f2f,oracle"
SWEEP_TOTALS = "0.1,0.2,0.4,0.6,0.8"
LATENCY = "0.125,0.2,0.05"


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from legs_f2f.eval import main as eval_main

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paper-episodes", type=int, default=50)
    ap.add_argument("--sweep-episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--out", type=Path, default=Path("out"))
    a = ap.parse_args(argv)
    dirs = []
    for scene in a.scenes.split(","):
        short = SCENES.get(scene, scene)
        common = ["--scene", scene, "--policy", "expert", "--latency", LATENCY]
        common += ["--seed", str(a.seed), "--no-progress"]
        paper = a.out / f"eval_paper_{short}"
        sweep = a.out / f"eval_sweep_{short}"
        rc = eval_main(
            [*common, "--modes", PAPER_MODES, "--episodes", str(a.paper_episodes)]
            + ["--out", str(paper)]
        )
        rc = rc or eval_main(
            [*common, "--modes", SWEEP_MODES, "--sweep-total", SWEEP_TOTALS]
            + ["--episodes", str(a.sweep_episodes), "--out", str(sweep)]
        )
        if rc:
            return rc
        dirs += [paper, sweep]
    for d in dirs:
        print(f"\n## {d}\n")
        print((d / "results.md").read_text(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
