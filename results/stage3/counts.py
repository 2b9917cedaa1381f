"""Where Stage III's runs go, from each row's trials (`primitives`, `end_reason`):

    python results/stage3/counts.py [ROW_JSON ...]   (default: every row of results/stage3/*/ and the VPG rows)

For each: runs, end reasons, the runs that lost an object by the primitive that lost it (the last
one), and the grasps that came only after the rule's full max_pushes (8) (d(G) never reached 0 before).
"""

from __future__ import annotations

import collections
import json
import re
import sys
from pathlib import Path


def counts(path: Path) -> str:
    result = json.loads(path.read_text())
    trials, max_pushes = result["trials"], result["env"]["max_pushes"]
    reasons = collections.Counter(t["end_reason"] for t in trials)
    lost_by = collections.Counter(t["primitives"][-1] for t in trials if t["end_reason"] == "object-lost")
    runs = [len(m) for t in trials for m in re.findall(r"(p*)g", t["primitives"])]
    return (
        f"| {path.parent.name}/{path.name} | {len(trials)} | {dict(sorted(reasons.items()))} | "
        f"{lost_by.get('p', 0)} | {lost_by.get('g', 0)} | {sum(r >= max_pushes for r in runs)} of {len(runs)} |"
    )


def main() -> None:
    paths = [Path(p) for p in sys.argv[1:]]
    if not paths:
        paths = sorted(Path("results/stage3").glob("*/clear-*-clear-*.json"))
        paths += sorted(Path("results/grasp/downstream/vpg-push-grasp").glob("clear-*.json"))
    print("| row | runs | end reasons | object lost on a push | on a grasp | grasps after 8 pushes |")
    print("| --- | --- | --- | --- | --- | --- |")
    for p in paths:
        print(counts(p))


if __name__ == "__main__":
    main()
