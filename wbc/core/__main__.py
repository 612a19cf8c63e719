"""``python -m wbc.core [--force]``: build the compiled QP core where this is installed."""

from __future__ import annotations

import argparse
import sys

from wbc.core import BuildError, build, ensure, is_current, library_path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m wbc.core", description=__doc__)
    p.add_argument("--force", action="store_true", help="rebuild even if up to date")
    p.add_argument("--cxx", default=None, help="C++ compiler (default: $CXX, c++, g++)")
    a = p.parse_args(argv)
    try:
        if a.force or a.cxx:
            build(compiler=a.cxx, verbose=True)
        elif is_current():
            print(f"{library_path()} is up to date")
        else:
            ensure(verbose=True)
    except BuildError as e:
        print(f"wbc.core: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
