"""Mean and peak RSS (MB) of each sixth of a soak, per role, after the warm-up, and the range of
every sample after it (BENCHMARKS.md):

    python results/soak-sixths.py results/soak-70min-nokill.json

A role's sixths that keep rising are growth; sixths that move up and down are a plateau.
Reads the soak JSON's ``rss_series`` ((t s, pid, MB) samples) and ``warmup_s``.
"""

from __future__ import annotations

import json
import sys


def main(path: str) -> None:
    doc = json.load(open(path))
    for role, rows in sorted(doc["rss_series"].items()):
        rows = [r for r in rows if r[0] >= doc["warmup_s"]]
        n = len(rows)
        parts = [rows[i * n // 6 : (i + 1) * n // 6] for i in range(6)]
        cells = [f"{sum(r[2] for r in p) / len(p):.2f}/{max(r[2] for r in p):.2f}" for p in parts if p]
        span = [r[2] for r in rows]
        print(f"{role:<10} mean/peak per sixth: {'  '.join(cells)}  (all: {min(span):.1f}-{max(span):.1f})")


if __name__ == "__main__":
    main(sys.argv[1])
