"""DESIGN.md's one-way import rule: wbc runs without torch or mujoco, policy without mujoco."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "wbc": ("torch", "mujoco", "policy", "legs_f2f"),
    "policy": ("mujoco", "wbc", "legs_f2f"),
}


def _modules(pkg: str) -> list[str]:
    return [
        f"{pkg}.{m.name}" for m in pkgutil.iter_modules([str(REPO / pkg)]) if m.name != "__main__"
    ]


@pytest.mark.parametrize("pkg", sorted(FORBIDDEN))
def test_package_imports_only_what_it_may(pkg):
    mods = [pkg] + _modules(pkg)
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        f"bad = sorted(b for b in {FORBIDDEN[pkg]!r} if b in sys.modules)\n"
        "print(','.join(bad))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "", f"{pkg} pulls in {r.stdout.strip()}"
