"""Regenerate the committed robot models: ``python -m legs_f2f.models.build [--check]``.

Writes ``robots/go2_saber/go2_saber.{urdf,xml}`` (+ the Go2 meshes) and
``robots/ur5e/ur5e.{urdf,xml}`` from the descriptions in this package. ``--check`` writes
nothing and exits 1 if a committed file differs from what the descriptions give (numbers
compared to 1e-12 relative: their last digits may differ from machine to machine).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from legs_f2f.models import go2_saber, ur5e
from legs_f2f.models.mjcf_writer import to_mjcf
from legs_f2f.models.urdf_writer import to_urdf

REPO = Path(__file__).resolve().parents[2]
ROBOTS_DIR = REPO / "robots"


def generated() -> dict[Path, str]:
    """Relative path -> text of every generated model file."""
    go2, _ = go2_saber.build()
    arm = ur5e.build()
    return {
        Path("go2_saber/go2_saber.urdf"): to_urdf(go2),
        Path("go2_saber/go2_saber.xml"): to_mjcf(go2),
        Path("ur5e/ur5e.urdf"): to_urdf(arm),
        Path("ur5e/ur5e.xml"): to_mjcf(arm),
    }


_NUMBER = re.compile(r"-?\d+\.\d*(?:e[-+]?\d+)?|-?\d+e[-+]?\d+")


def same_model_text(a: str, b: str, rel: float = 1e-12) -> bool:
    """Whether two generated files say the same thing: identical text apart from numbers that
    differ in their last digits (a vendor number or a float product rounded otherwise on
    another CPU or numpy build), relative ``rel``."""
    if a == b:
        return True
    na, nb = _NUMBER.findall(a), _NUMBER.findall(b)
    if len(na) != len(nb) or _NUMBER.sub("#", a) != _NUMBER.sub("#", b):
        return False
    for x, y in zip(na, nb, strict=True):
        fx, fy = float(x), float(y)
        if abs(fx - fy) > rel * max(abs(fx), abs(fy)):
            return False
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only compare with the committed files")
    ap.add_argument("--out", type=Path, default=ROBOTS_DIR, help="robots directory")
    args = ap.parse_args(argv)
    files = generated()
    if args.check:
        stale = [
            p
            for p, text in files.items()
            if not (args.out / p).is_file() or not same_model_text((args.out / p).read_text(), text)
        ]
        for p in stale:
            print(f"out of date: {args.out / p}")
        print("models up to date" if not stale else "run: python -m legs_f2f.models.build")
        return 1 if stale else 0
    for p, text in files.items():
        (args.out / p).parent.mkdir(parents=True, exist_ok=True)
        (args.out / p).write_text(text)
        print(f"wrote {args.out / p}")
    _, meshes = go2_saber.build()
    go2_saber.copy_meshes(meshes, args.out / "go2_saber" / "meshes")
    print(f"copied {len(meshes)} meshes to {args.out / 'go2_saber' / 'meshes'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
