"""Test cases: deterministic scenes stored as JSON lines (no pickle).

A file holds one test case per line::

    {"name": "singulation-6-0000", "seed": 0, "layout": "packed",
     "object_set": "toy-blocks",
     "objects": [{"kind": "cube", "size": [..3], "color": [..3],
                  "position": [..3], "orientation": [x, y, z, w]}, ...]}

Poses are those *after settling*, so a loaded scene starts at rest. ``lab.testcases``
builds scenes with :class:`~actors.sim.env.SagEnv` and records them; the same arguments
give the same scene. Committed sets (``actors/testcases/``, :data:`DEFAULT_SETS`):
200 singulation trials with 6 toy blocks packed together, 100 with 6 novel objects of the test
split packed together, 50 development trials like the first (seed 900000: the learning
curve's and the heuristic's development, never a reported result), and 20 segmentation scenes
for each of toy blocks 10 (random drop) / 18 (pile) and novel test-split objects 8 / 15 (and
``seen`` 8 / 15: the objects of the ``pool`` split, which interaction episodes may share); 50
clearing trials each of 6 and 10 of VPG's blocks dropped at random (``sag eval clear``).
``sag testcases --only NAME --seed S --count N``
makes fresh sets like them from other seeds (trials the project has never seen).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from actors.sim.objects import ObjectSpec

TESTCASE_DIR = Path(__file__).resolve().parent.parent / "testcases"
DIGITS = 7  #: decimals kept in the files (well under the 1e-6 reproducibility check)
#: name -> (layout, number of objects, object set, number of scenes, first seed)
DEFAULT_SETS = {
    "singulation-6": ("packed", 6, "toy-blocks", 200, 0),
    "segmentation-toy-10": ("random", 10, "toy-blocks", 20, 10_000),
    "segmentation-toy-18": ("pile", 18, "toy-blocks", 20, 20_000),
    "segmentation-novel-8": ("random", 8, "novel", 20, 30_000),
    "segmentation-novel-15": ("pile", 15, "novel", 20, 40_000),
    # VPG's blocks dropped at random, as Stage III's clutter trials (the segmenter's own domain)
    "segmentation-vpg-10": ("random", 10, "vpg-blocks", 20, 70_000),
    "singulation-novel-6": ("packed", 6, "novel", 100, 50_000),
    # the novel objects of the `pool` split (ids 000-039), which the segmentation experiment's
    # episodes draw from with `--exp novel_split=pool`: seen objects, unseen scenes
    "segmentation-seen-8": ("random", 8, "novel", 20, 80_000),
    "segmentation-seen-15": ("pile", 15, "novel", 20, 90_000),
    # development trials (seeds of the heuristic's development and of the learning curve):
    # never the figures a result is judged by
    "singulation-dev-6": ("packed", 6, "toy-blocks", 50, 900_000),
    # clearing the table (Stage III, VPG's test; `sag eval clear`): VPG's blocks dropped at random
    "clear-6": ("random", 6, "vpg-blocks", 50, 60_000),
    "clear-10": ("random", 10, "vpg-blocks", 50, 61_000),
}
#: the novel split each set draws from (every other novel set: ``test``)
NOVEL_SPLIT_OF = {"segmentation-seen-8": "pool", "segmentation-seen-15": "pool"}


@dataclass
class TestCase:
    """One scene.

    Attributes:
        name: identifier, e.g. ``singulation-6-0007``.
        seed: the seed :func:`generate` used (-1 if hand-made).
        layout: the layout it was generated with.
        object_set: ``toy-blocks`` or ``novel``.
        objects: the objects with their settled poses.
    """

    __test__ = False  # not a pytest class

    name: str
    seed: int = -1
    layout: str = ""
    object_set: str = "toy-blocks"
    objects: list[ObjectSpec] = field(default_factory=list)

    def specs(self) -> list[ObjectSpec]:
        """Copies of the object specs (spawning never mutates the test case)."""
        return [ObjectSpec(**asdict(o)) for o in self.objects]

    def to_json(self) -> str:
        """One JSON line."""
        d = asdict(self)
        for o in d["objects"]:
            for k in ("size", "color", "position", "orientation"):
                o[k] = [round(float(v), DIGITS) for v in o[k]]
        return json.dumps(d, separators=(",", ":"))

    @classmethod
    def from_json(cls, line: str) -> "TestCase":
        """Parse one JSON line."""
        d = json.loads(line)
        objs = [
            ObjectSpec(o["kind"], tuple(o["size"]), tuple(o["color"]), tuple(o["position"]), tuple(o["orientation"]))
            for o in d.pop("objects")
        ]
        return cls(objects=objs, **d)

    def save(self, path: str | Path) -> None:
        """Write this test case alone as a one-line file."""
        save_testcases(path, [self])

    @classmethod
    def load(cls, path: str | Path, index: int = 0) -> "TestCase":
        """Read the ``index``-th test case of a file."""
        return load_testcases(path)[index]


def save_testcases(path: str | Path, cases: list[TestCase]) -> None:
    """Write test cases, one JSON line each."""
    Path(path).write_text("".join(c.to_json() + "\n" for c in cases))


def load_testcases(path: str | Path) -> list[TestCase]:
    """Read every test case of a JSON-lines file."""
    lines = Path(path).read_text().splitlines()
    return [TestCase.from_json(s) for s in lines if s.strip()]
