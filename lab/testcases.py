"""``sag testcases``: generate the committed test-case sets (deterministic) and fresh ones.

The same name, seed and count always give the same scenes; ``--seed`` gives scenes the
project has never seen (:data:`actors.sim.testcases.DEFAULT_SETS` lists the sets).
"""

from __future__ import annotations

from pathlib import Path

from actors.sim.env import SagEnv
from actors.sim.testcases import DEFAULT_SETS, NOVEL_SPLIT_OF, TESTCASE_DIR, TestCase, save_testcases
from sag.sections.env import EnvConfig
from sag.types import Stage


def generate(
    kind: str, n: int, seed: int, object_set: str = "toy-blocks", name: str = "", novel_split: str = "test"
) -> TestCase:
    """Build and settle a ``kind`` layout of ``n`` objects with ``seed``; record it.

    Novel objects come from ``novel_split``: the test split (ids 800-999) unless a set says
    otherwise (:data:`actors.sim.testcases.NOVEL_SPLIT_OF`).
    """
    cfg = EnvConfig(object_set=object_set, novel_split=novel_split, num_objects=n, layout=kind)
    env = SagEnv(cfg, seed)
    try:
        env.reset(Stage.SINGULATION, render=False)
        objs = env.object_specs()
    finally:
        env.close()
    return TestCase(name or f"{kind}-{n}-{seed}", seed, kind, object_set, objs)


def generate_set(name: str, seed: int | None = None, count: int | None = None) -> list[TestCase]:
    """Generate one of :data:`DEFAULT_SETS` (its own first seed and size unless given)."""
    layout, n, object_set, default_count, seed0 = DEFAULT_SETS[name]
    seed0 = seed0 if seed is None else seed
    return [
        generate(layout, n, seed0 + i, object_set, f"{name}-{i:04d}", NOVEL_SPLIT_OF.get(name, "test"))
        for i in range(default_count if count is None else count)
    ]


def write_default_sets(
    folder: str | Path = TESTCASE_DIR,
    names: tuple[str, ...] = tuple(DEFAULT_SETS),
    seed: int | None = None,
    count: int | None = None,
) -> list[Path]:
    """(Re)generate the sets ``names`` into ``folder``; returns the files written."""
    out = []
    Path(folder).mkdir(parents=True, exist_ok=True)
    for name in names:
        path = Path(folder) / f"{name}.jsonl"
        save_testcases(path, generate_set(name, seed, count))
        out.append(path)
    return out


def main(argv=None) -> int:
    """``sag testcases``: regenerate the committed test-case sets (deterministic)."""
    import argparse

    p = argparse.ArgumentParser(
        prog="sag testcases",
        description="Regenerate the committed test cases "
        "(200 singulation trials with 6 toy blocks; the segmentation test scenes). "
        "The same seed always gives the same scenes.",
    )
    p.add_argument("--out", default=str(TESTCASE_DIR), help="folder to write the .jsonl sets into")
    p.add_argument(
        "--only",
        action="append",
        choices=sorted(DEFAULT_SETS),
        help="generate only this set (repeatable; default: all)",
    )
    p.add_argument(
        "--seed", type=int, default=None, help="first seed instead of the set's own (fresh, never-seen scenes)"
    )
    p.add_argument("--count", type=int, default=None, help="scenes per set instead of the set's own")
    args = p.parse_args(argv)
    if args.count is not None and args.count < 1:
        p.error("--count must be >= 1")
    if (args.seed is not None or args.count is not None) and Path(args.out) == TESTCASE_DIR:
        p.error("--seed/--count make other scenes: give --out DIR so the committed sets stay")
    written = write_default_sets(args.out, tuple(args.only or DEFAULT_SETS), args.seed, args.count)
    for path in written if isinstance(written, (list, tuple)) else [written]:
        print(path)
    return 0
