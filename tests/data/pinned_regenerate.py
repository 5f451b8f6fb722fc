"""Rewrites tests/data/pinned_evaluations.csv from the cases of tests/test_pinned_numbers.py.

Run from the repository root (`python tests/data/pinned_regenerate.py`), only for a change
that is meant to change the published numbers, and say which in the commit.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from test_pinned_numbers import CASES, PINNED

from berry_edge.experiments.evaluate import evaluate


def main() -> None:
    rows = []
    for name, case in CASES.items():
        found, _ = evaluate(case, maps=2, workers=1)
        rows += [{"case": name, **row} for row in found]
    with PINNED.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {len(rows)} rows to {PINNED}")


if __name__ == "__main__":
    main()
