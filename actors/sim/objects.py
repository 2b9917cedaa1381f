"""The object sets: generated toy blocks, VPG's block set and pybullet_data's random_urdfs.

Toy blocks (VPG's basic shapes) are built in memory with ``createCollisionShape`` /
``createVisualShape`` (boxes, cylinders, convex hulls of generated vertices, and a
three-box compound for the arch): no mesh files. ``size`` is the object's bounding box
(x, y, z) in metres; ``toy-blocks`` draws each side in [0.025, 0.05].

``vpg-blocks`` are VPG's eight blocks (``objects/blocks`` meshes of
andyzeng/visual-pushing-grasping) at their own sizes, built from the same generators
(:data:`VPG_BLOCKS`, bounding boxes in mm): triangular prism 93 x 50 x 49, arch 100 x 50 x
50 (VPG's has a semicircular tunnel of radius ~25 mm; here two 25 mm legs and a 17 mm
top), square slab 50 x 50 x 25, flat cuboid 100 x 50 x 25, cube 50, long cuboid 50 x 50 x
100, half cylinder 50 x 50 x 25 (radius 25) and cylinder 45 x 50 (diameter x height). Three
are 10 cm long, longer than an 8-8.5 cm jaw is wide: their grasp angle matters. Each
object is drawn uniformly from the eight; sizes are fixed, as in VPG.

Mass: every block is ``OBJECT_MASS`` (0.1 kg), as the toy blocks (VPG's V-REP scene sets
its own; a 5 cm wooden cube is about 75-90 g); friction ``FRICTION`` (0.6, wood on
rubber or plastic).

Novel objects are ``random_urdfs/NNN``. The split is fixed by id: **000-799 train,
800-999 test**; test ids are never drawn with ``split="train"``. ``split="pool"`` draws from
the 40 train ids 000-039 only (``NOVEL_POOL_IDS``): a small object set that interaction episodes
and the "seen objects" test scenes share, as the paper's real robot interacts with 41 training
objects (the segmentation issue's bar is on test-split objects). Their meshes are about
10 cm across at scale 1, too large for the 8.5 cm gripper, so they are loaded with a
global scaling in ``NOVEL_SCALE`` (stored as ``size[0]``), i.e. roughly 4-6 cm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p
import pybullet_data

TOY_KINDS = ("cube", "cuboid", "cylinder", "prism", "half_cylinder", "arch")
TOY_SIZE = (0.025, 0.05)
#: VPG's block set: (kind, bounding box x, y, z in m); see the module docstring.
VPG_BLOCKS = (
    ("prism", (0.093, 0.050, 0.049)),
    ("arch", (0.100, 0.050, 0.050)),
    ("cuboid", (0.050, 0.050, 0.025)),
    ("cuboid", (0.100, 0.050, 0.025)),
    ("cube", (0.050, 0.050, 0.050)),
    ("cuboid", (0.050, 0.050, 0.100)),
    ("half_cylinder", (0.050, 0.050, 0.025)),
    ("cylinder", (0.045, 0.045, 0.050)),
)
NOVEL_TRAIN_IDS = tuple(range(0, 800))
NOVEL_TEST_IDS = tuple(range(800, 1000))
NOVEL_POOL_IDS = NOVEL_TRAIN_IDS[:40]
NOVEL_SPLITS = {"train": NOVEL_TRAIN_IDS, "test": NOVEL_TEST_IDS, "pool": NOVEL_POOL_IDS}
NOVEL_SCALE = (0.4, 0.6)
OBJECT_MASS = 0.1
FRICTION = 0.6
ROLLING = 2e-3  #: rolling and spinning friction: cylinders stop instead of rolling away
#: Tableau 10, as VPG colours its blocks.
TABLEAU = (
    np.array(
        [
            [78, 121, 167],
            [89, 161, 79],
            [156, 117, 95],
            [242, 142, 43],
            [237, 201, 72],
            [186, 176, 172],
            [255, 87, 89],
            [176, 122, 161],
            [118, 183, 178],
            [255, 157, 167],
        ]
    )
    / 255.0
)


@dataclass
class ObjectSpec:
    """One object of a scene, enough to rebuild it exactly.

    Attributes:
        kind: a toy block kind in ``TOY_KINDS`` or ``"urdf:NNN"`` for random_urdfs/NNN.
        size: toy blocks: bounding box (x, y, z) in metres; novel: (scale, scale, scale).
        color: RGB in [0, 1].
        position: world position (m) of the base.
        orientation: world quaternion (x, y, z, w) of the base.
    """

    kind: str
    size: tuple[float, float, float]
    color: tuple[float, float, float]
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    @property
    def footprint_radius(self) -> float:
        """Radius (m) of a circle around the object's x-y extent."""
        if self.kind.startswith("urdf:"):
            return 0.05 * self.size[0] / 0.5 * 0.75
        return 0.5 * float(np.hypot(self.size[0], self.size[1]))

    @property
    def height(self) -> float:
        """Height (m) when lying in its canonical pose."""
        if self.kind.startswith("urdf:"):
            return 0.1 * self.size[0]
        return float(self.size[2])


def sample_spec(object_set: str, split: str, rng: np.random.Generator) -> ObjectSpec:
    """Draw an object's kind, size and colour (pose left at the origin)."""
    color = tuple(float(c) for c in TABLEAU[rng.integers(len(TABLEAU))])
    if object_set == "novel":
        ids = NOVEL_SPLITS[split]
        s = float(rng.uniform(*NOVEL_SCALE))
        return ObjectSpec(f"urdf:{int(rng.choice(ids)):03d}", (s, s, s), color)
    if object_set == "vpg-blocks":
        kind, size = VPG_BLOCKS[rng.integers(len(VPG_BLOCKS))]
        return ObjectSpec(kind, size, color)
    kind = TOY_KINDS[rng.integers(len(TOY_KINDS))]
    lo, hi = TOY_SIZE
    if kind == "cube":
        s = float(rng.uniform(lo, hi))
        size = (s, s, s)
    elif kind == "cylinder":
        d = float(rng.uniform(lo, hi))
        size = (d, d, float(rng.uniform(lo, hi)))
    else:
        size = tuple(float(v) for v in rng.uniform(lo, hi, size=3))
    return ObjectSpec(kind, size, color)


def _prism_vertices(sx: float, sy: float, sz: float) -> list[list[float]]:
    """A triangular prism: triangle in x-z, extruded along y, centred on its box."""
    tri = [(-sx / 2, -sz / 2), (sx / 2, -sz / 2), (0.0, sz / 2)]
    return [[x, y, z] for y in (-sy / 2, sy / 2) for x, z in tri]


def _half_cylinder_vertices(sx: float, sy: float, sz: float, n: int = 12) -> list[list[float]]:
    """A half cylinder: half ellipse (width sx, height sz) in x-z, extruded along y."""
    ang = np.linspace(0.0, np.pi, n)
    arc = [(sx / 2 * np.cos(a), -sz / 2 + sz * np.sin(a)) for a in ang]
    return [[float(x), y, float(z)] for y in (-sy / 2, sy / 2) for x, z in arc]


def _hull_indices(vertices: list[list[float]]) -> list[int]:
    """Outward-wound (counter-clockwise) triangles of the convex hull of ``vertices``."""
    from scipy.spatial import ConvexHull

    pts = np.asarray(vertices, dtype=np.float64)
    hull = ConvexHull(pts)
    tris = hull.simplices.copy()
    a, b, c = pts[tris[:, 0]], pts[tris[:, 1]], pts[tris[:, 2]]
    normal = np.cross(b - a, c - a)
    outward = (a + b + c) / 3 - pts.mean(0)
    flip = (normal * outward).sum(1) < 0
    tris[flip] = tris[flip][:, [0, 2, 1]]
    return [int(i) for i in tris.reshape(-1)]


def _toy_shapes(client, spec: ObjectSpec) -> tuple[int, int]:
    """Create the collision and visual shapes of a toy block."""
    sx, sy, sz = spec.size
    rgba = list(spec.color) + [1.0]
    if spec.kind in ("cube", "cuboid"):
        half = [sx / 2, sy / 2, sz / 2]
        return (
            client.createCollisionShape(p.GEOM_BOX, halfExtents=half),
            client.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba),
        )
    if spec.kind == "cylinder":
        return (
            client.createCollisionShape(p.GEOM_CYLINDER, radius=sx / 2, height=sz),
            client.createVisualShape(p.GEOM_CYLINDER, radius=sx / 2, length=sz, rgbaColor=rgba),
        )
    if spec.kind in ("prism", "half_cylinder"):
        fn = _prism_vertices if spec.kind == "prism" else _half_cylinder_vertices
        verts = fn(sx, sy, sz)
        return (
            client.createCollisionShape(p.GEOM_MESH, vertices=verts),
            client.createVisualShape(p.GEOM_MESH, vertices=verts, indices=_hull_indices(verts), rgbaColor=rgba),
        )
    if spec.kind == "arch":
        leg = sx / 4
        top = sz / 3
        halves = [[leg / 2, sy / 2, (sz - top) / 2]] * 2 + [[sx / 2, sy / 2, top / 2]]
        pos = [[-sx / 2 + leg / 2, 0, -top / 2], [sx / 2 - leg / 2, 0, -top / 2], [0, 0, sz / 2 - top / 2]]
        n = len(halves)
        return (
            client.createCollisionShapeArray([p.GEOM_BOX] * n, halfExtents=halves, collisionFramePositions=pos),
            client.createVisualShapeArray(
                [p.GEOM_BOX] * n, halfExtents=halves, visualFramePositions=pos, rgbaColors=[rgba] * n
            ),
        )
    raise ValueError(f"unknown toy block kind {spec.kind!r}")


def spawn(client, spec: ObjectSpec) -> int:
    """Create ``spec`` in ``client`` at its pose and return the body id."""
    if spec.kind.startswith("urdf:"):
        idx = spec.kind.split(":", 1)[1]
        path = f"{pybullet_data.getDataPath()}/random_urdfs/{idx}/{idx}.urdf"
        body = client.loadURDF(path, spec.position, spec.orientation, globalScaling=float(spec.size[0]))
        client.changeVisualShape(body, -1, rgbaColor=list(spec.color) + [1.0])
    else:
        col, vis = _toy_shapes(client, spec)
        body = client.createMultiBody(OBJECT_MASS, col, vis, spec.position, spec.orientation)
    client.changeDynamics(body, -1, lateralFriction=FRICTION, rollingFriction=ROLLING, spinningFriction=ROLLING)
    return body
