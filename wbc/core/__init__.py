"""Builds the compiled QP core (``wbc_core.cpp`` -> ``wbc/core/libwbc_core.<machine>.so``).

``python -m wbc.core`` compiles it where it is installed (the onboard computer builds its own
with its own compiler and CPU); ``make venv`` and the tests' fixture call :func:`ensure`. The
library is header-only against Pinocchio and Eigen (the ``pin`` and ``cmeel-eigen`` wheels of
the ``wbc`` extra ship the headers), so it links nothing but the C++ runtime. A build records
the source's digest beside the library; :func:`ensure` rebuilds when the source changed.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["BuildError", "SOURCE", "SOURCES", "build", "ensure", "library_path", "is_current"]

SOURCE = Path(__file__).resolve().parent / "wbc_core.cpp"
#: every translation unit of the library: the QP core and the estimator (wbc_core.cpp), the
#: trajectory sample and the slip monitor (wbc_tick.cpp)
SOURCES = (SOURCE, SOURCE.parent / "wbc_tick.cpp")
FLAGS = ["-O3", "-std=c++17", "-fPIC", "-shared", "-DNDEBUG", "-fvisibility=hidden"]


class BuildError(RuntimeError):
    """The core could not be compiled (no compiler, no headers, or the compiler failed)."""


def library_path() -> Path:
    """Where the library goes: beside its source, named for this machine's architecture (a
    plain C library loaded by ctypes, not a Python extension module: no Python ABI in it)."""
    return SOURCE.parent / f"libwbc_core.{platform.machine() or 'unknown'}.so"


def _digest() -> str:
    h = hashlib.sha256()
    for src in SOURCES:
        h.update(src.read_bytes())
    return hashlib.sha256(h.digest() + " ".join(FLAGS).encode()).hexdigest()


def _stamp(lib: Path) -> Path:
    return lib.with_name(lib.name + ".sha256")


def is_current(lib: Path | None = None) -> bool:
    """Whether the library exists and was built from this source with these flags."""
    lib = lib or library_path()
    st = _stamp(lib)
    return lib.is_file() and st.is_file() and st.read_text().strip() == _digest()


def _include_dirs() -> list[Path]:
    """The cmeel prefix's include dirs holding Pinocchio, Eigen and Boost."""
    for entry in map(Path, sys.path):
        inc = entry / "cmeel.prefix" / "include"
        if (inc / "pinocchio").is_dir():
            dirs = [inc]
            if (inc / "eigen3" / "Eigen").is_dir():
                dirs.append(inc / "eigen3")
            elif not (inc / "Eigen").is_dir():
                raise BuildError(
                    f"no Eigen headers under {inc} (the cmeel-eigen wheel of the wbc extra)"
                )
            return dirs
    raise BuildError("no Pinocchio headers on sys.path (install the wbc extra: pin==3.8.0)")


def build(out: Path | None = None, compiler: str | None = None, verbose: bool = False) -> Path:
    """Compile the core; write it atomically (a running process keeps its old copy).

    Args:
        out: the library's path (None: :func:`library_path`).
        compiler: the C++ compiler (None: ``$CXX``, else ``c++``, ``g++``, ``clang++``).

    Raises:
        BuildError: no compiler, no headers, or a compile error (its output in the message).
    """
    out = out or library_path()
    cxx = compiler or os.environ.get("CXX")
    if cxx:
        cmd0 = shlex.split(cxx)
    else:
        found = next((c for c in ("c++", "g++", "clang++") if shutil.which(c)), None)
        if found is None:
            raise BuildError("no C++ compiler (c++, g++ or clang++; or set CXX)")
        cmd0 = [found]
    incs = [f"-I{d}" for d in _include_dirs()]
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".wbc_core.", suffix=".so", dir=out.parent)
    os.close(fd)
    cmd = [*cmd0, *FLAGS, *incs, *map(str, SOURCES), "-o", tmp]
    if verbose:
        print(" ".join(cmd), flush=True)
    t0 = time.monotonic()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            names = ", ".join(src.name for src in SOURCES)
            raise BuildError(f"compiling {names} failed:\n{r.stderr[-4000:]}")
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    _stamp(out).write_text(_digest() + "\n")
    if verbose:
        print(f"built {out} in {time.monotonic() - t0:.0f} s", flush=True)
    return out


def ensure(verbose: bool = False) -> Path:
    """The library, built first if missing or stale."""
    lib = library_path()
    if not is_current(lib):
        build(lib, verbose=verbose)
    return lib
