"""``sag bench {actor,replay,learner,labeler,churn} [--json FILE] [--quick]``.

Each benchmark lives in its own module (:mod:`lab.bench.actor`, ...), measures its
baseline in the same run and prints a table of figures against their targets.
See BENCHMARKS.md for the recorded runs.
"""

from __future__ import annotations

import importlib
import sys
from typing import Sequence

BENCHES = {
    "actor": "wall time per primitive by part, per trunk; transitions/s with 1 and 2 actor processes",
    "replay": "inserts and sampled batches per second through the replay service vs raw Zenoh; "
    "sum tree; memory vs byte budget",
    "learner": "learner steps/s fed by replay vs in memory; weight delivery to 4 actors vs raw Zenoh; "
    "per-trunk forward and train step",
    "labeler": "frame pairs per second per labeler process by stage, 1 and 2 processes",
    "churn": "the router's memory as sessions publish and die, Zenoh shared memory off and on",
}


def usage() -> str:
    lines = ["usage: sag bench {actor,replay,learner,labeler,churn} [--json FILE] [--quick] [options]", ""]
    lines += [f"  {k:<8} {v}" for k, v in BENCHES.items()]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in BENCHES:
        print(f"sag bench: unknown benchmark {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(f"lab.bench.{name}")
    return int(module.main(rest) or 0)
