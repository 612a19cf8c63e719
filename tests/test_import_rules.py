"""The one-way import rule: wbc runs without torch or mujoco, policy without mujoco; and no
import cycle inside wbc or policy."""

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


def _module_imports(pkg: str) -> dict[str, set[str]]:
    """Module -> the package's modules it imports at module level (``if TYPE_CHECKING``
    blocks included: a cycle hidden from the interpreter is still a cycle)."""
    import ast

    out: dict[str, set[str]] = {}
    for path in sorted((REPO / pkg).rglob("*.py")):
        rel = path.relative_to(REPO).with_suffix("")
        mod = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        tree = ast.parse(path.read_text())
        deps: set[str] = set()
        nodes = list(tree.body)
        while nodes:
            n = nodes.pop()
            if isinstance(n, ast.If | ast.Try):  # module-level guards, TYPE_CHECKING
                nodes.extend(n.body + n.orelse + getattr(n, "finalbody", []))
                for h in getattr(n, "handlers", []):
                    nodes.extend(h.body)
            elif isinstance(n, ast.Import):
                deps.update(a.name for a in n.names)
            elif isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
                deps.add(n.module)
                deps.update(f"{n.module}.{a.name}" for a in n.names)
        out[mod] = {d for d in deps if d.split(".")[0] == pkg}
    return {m: {d for d in ds if d in out and d != m} for m, ds in out.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                return stack[stack.index(d) :] + [d]
            if d not in state and (c := visit(d)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (c := visit(m)):
            return c
    return None


@pytest.mark.parametrize("pkg", ["wbc", "policy"])
def test_no_import_cycle_inside_a_package(pkg):
    """One-way inside a package too: e.g. wbc.controller imports wbc.qp_tasks, never back."""
    graph = _module_imports(pkg)
    assert graph, f"no modules found in {pkg}"
    cycle = _cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_check_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
