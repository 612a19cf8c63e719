"""The study's results page and its figures (docs/results.md, docs/figures/*.png); prints it.

    python benchmarks/results_page.py --run runs/NAME --out docs

The same as ``python -m legs_f2f.results_page`` (the pipeline's ``page`` stage calls it).
"""

from __future__ import annotations

import sys

from legs_f2f.results_page import main

if __name__ == "__main__":
    sys.exit(main())
