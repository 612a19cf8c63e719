"""The shipped learned policy with the controller in-process and out of process, seed by seed.

    python benchmarks/remote_learned.py [--scene carrot_handover] [--seed 10000]
        [--episodes 50] [--out runs/remote_learned]

Runs ``python -m legs_f2f.sim SCENE --no-video`` twice on the same seeds (defaults: the
scene's shipped bundle, ``f2f`` at the paper's latency; seeds from 10000, which no
demonstration or DAgger round used): once with the controller in the simulation process, once
with ``--controller`` against a ``python -m wbc.serve`` this script starts (lockstep bridge on
loopback DDS, domain 0; do not run it beside the test suite, which uses that domain too).
Prints both success rates with 95 % Wilson intervals, the mean execution times, and on how
many seeds the two runs agree. Both runs have the simulated VIO (in-process it reaches the
controller directly, out of process over the chunk link).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of k successes in n trials."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _done(out: Path, args) -> dict | None:
    """The summary of a finished run of these seeds in ``out``, or None."""
    try:
        s = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    seeds = [d["seed"] for d in s.get("episodes_detail", [])]
    return s if seeds == list(range(args.seed, args.seed + args.episodes)) else None


def _sim(args, out: Path, extra: list[str]) -> dict:
    done = _done(out, args)
    if done is not None:
        print(f"(reusing {out / 'summary.json'}: the same seeds)", flush=True)
        done.setdefault("wall_s", float("nan"))
        return done
    cmd = [sys.executable, "-m", "legs_f2f.sim", args.scene, "--no-video", "--out", str(out),
           "--episodes", str(args.episodes), "--seed", str(args.seed), *extra]  # fmt: skip
    t0 = time.monotonic()
    r = subprocess.run(cmd, cwd=ROOT, text=True, capture_output=True)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    summary = json.loads((out / "summary.json").read_text())
    summary["wall_s"] = time.monotonic() - t0
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="carrot_handover")
    ap.add_argument("--seed", type=int, default=10000)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--out", type=Path, default=Path("runs/remote_learned"))
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be >= 1")
    out = args.out.resolve()
    inproc = _sim(args, out / "in_process", [])
    port = _free_port()
    log = out / "serve.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    console = out / "serve.out"  # a file, not a pipe: serve prints a status line a second
    with console.open("w") as con:
        serve = subprocess.Popen(
            [sys.executable, "-m", "wbc.serve", "--robot", "go2_saber", "--robot-link", "dds:lo",
             "--chunk-link", f"tcp://127.0.0.1:{port}", "--log", str(log), "--robot-timeout", "2"],
            cwd=ROOT, stdout=con, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        try:
            remote = _sim(args, out / "remote", ["--controller", f"tcp://127.0.0.1:{port}"])
        finally:
            serve.send_signal(signal.SIGINT)
            try:
                serve.wait(timeout=20)
            except subprocess.TimeoutExpired:
                serve.kill()
                serve.wait()
    lines = [ln for ln in console.read_text().splitlines() if ln.startswith("rate")]
    a = {d["seed"]: d for d in inproc["episodes_detail"]}
    b = {d["seed"]: d for d in remote["episodes_detail"]}
    n = len(a)
    agree = sum(a[s]["success"] == b[s]["success"] for s in a)
    print(f"{args.scene}, seeds {args.seed}..{args.seed + n - 1}:")
    for name, sm in (("in-process", inproc), ("wbc.serve (remote)", remote)):
        k = sum(d["success"] for d in sm["episodes_detail"])
        lo, hi = wilson(k, n)
        fails: dict[str, int] = {}
        for d in sm["episodes_detail"]:
            if not d["success"]:
                fails[d["failure"]] = fails.get(d["failure"], 0) + 1
        print(f"  {name:20s} {k}/{n} = {k / n:.2f} [{lo:.2f}, {hi:.2f}]  mean execution "
              f"{sm['mean_execution_time_s']} s  failures {fails}  "
              f"({sm['wall_s']:.0f} s wall)")  # fmt: skip
    print(f"  the two runs agree on {agree}/{n} seeds")
    if lines:
        print(f"  serve's last status: {lines[-1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
