"""When a policy first reaches 6 cm, and how far it gets after (per trial, counting every p a
trial reached before it lost an object: what the pushes do, not the paper's score).

    python results/stage1/after6.py [NAME=JSON ...]   (default: sag.pt, seed1 and the heuristic
                                                       on the 200 committed toy trials)
"""

from __future__ import annotations

import collections
import json
import sys

R = "results/singulation/toy"
DEFAULT = [
    f"sag.pt={R}/sag-stage1/singulation-sag.json",
    f"seed1={R}/sag-stage1-seed1/singulation-sag.json",
    f"heuristic={R}/heuristic/singulation-heuristic.json",
]


def main(args: list[str]) -> None:
    for arg in args or DEFAULT:
        name, path = arg.split("=", 1)
        trials = json.load(open(path))["trials"]
        reached = [t["reached_before_loss"] or t["first_success"] for t in trials]
        at6 = [r["6"] for r in reached if r["6"] is not None]
        early = [r for r in reached if r["6"] is not None and r["6"] <= 4]
        when = dict(sorted(collections.Counter(at6).items()))
        print(f"{name}: {len(trials)} trials; 6 cm reached in {len(at6)}, at push {when}")
        for p in (7, 8, 9, 10):
            got = sum(1 for r in reached if r[str(p)] is not None)
            late = sum(1 for r in early if r[str(p)] is not None)
            print(f"  {p} cm reached in {got}; of the {len(early)} trials at 6 cm by push 4 (4 pushes left): {late}")


if __name__ == "__main__":
    main(sys.argv[1:])
