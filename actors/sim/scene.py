"""The table and the four start layouts (random drop, pile, packed, scattered)."""

from __future__ import annotations

import numpy as np
import pybullet as p

from sag.sections.env import WORKSPACE, EnvConfig
from actors.sim.objects import ObjectSpec, spawn
from actors.sim.physics import Physics

TABLE_HALF = (0.5, 0.5, 0.02)
PACK_CANDIDATES = 2000
PACK_RADIUS = 0.13
DROP_STEPS = 60  #: at most this many steps between two drops


def make_table(client) -> int:
    """A static 1 m x 1 m slab whose top is z = 0, centred on the workspace."""
    (x0, x1), (y0, y1), _ = WORKSPACE
    col = client.createCollisionShape(p.GEOM_BOX, halfExtents=TABLE_HALF)
    vis = client.createVisualShape(p.GEOM_BOX, halfExtents=TABLE_HALF, rgbaColor=[0.55, 0.5, 0.45, 1])
    body = client.createMultiBody(0, col, vis, [(x0 + x1) / 2, (y0 + y1) / 2, -TABLE_HALF[2]])
    client.changeDynamics(body, -1, lateralFriction=0.5)
    return body


def in_workspace(xyz: np.ndarray) -> np.ndarray:
    """Boolean per row of ``(n, 3)`` world positions: inside the workspace's x-y square."""
    (x0, x1), (y0, y1), _ = WORKSPACE
    xyz = np.asarray(xyz).reshape(-1, 3)
    return (xyz[:, 0] >= x0) & (xyz[:, 0] <= x1) & (xyz[:, 1] >= y0) & (xyz[:, 1] <= y1) & (xyz[:, 2] > -0.05)


def _random_quat(client, rng: np.random.Generator) -> list[float]:
    return list(client.getQuaternionFromEuler(rng.uniform(-np.pi, np.pi, 3).tolist()))


def _drop(client, specs: list[ObjectSpec], xy: np.ndarray, rng, physics: Physics) -> list[int]:
    """Drop objects one at a time (as VPG) at ``xy`` with random orientations, each from
    just above whatever lies below it, stepping ``DROP_STEPS`` between drops."""
    bodies: list[int] = []
    for spec, pt in zip(specs, xy):
        spec.position = (float(pt[0]), float(pt[1]), 1.0)
        spec.orientation = tuple(_random_quat(client, rng))
        body = spawn(client, spec)
        lo, hi = client.getAABB(body)
        top = 0.0
        for o in bodies:
            olo, ohi = client.getAABB(o)
            if olo[0] < hi[0] and ohi[0] > lo[0] and olo[1] < hi[1] and ohi[1] > lo[1]:
                top = max(top, ohi[2])
        z = top + 0.005 + (1.0 - lo[2])
        client.resetBasePositionAndOrientation(body, [pt[0], pt[1], z], spec.orientation)
        bodies.append(body)
        physics.settle(bodies, DROP_STEPS)
    return bodies


def _flat(client, body: int, xy: np.ndarray, yaw: float) -> None:
    """Put ``body`` upright at ``xy`` with ``yaw``, its lowest point 1 mm above the table."""
    quat = client.getQuaternionFromEuler([0, 0, yaw])
    client.resetBasePositionAndOrientation(body, [xy[0], xy[1], 1.0], quat)
    lo, _ = client.getAABB(body)
    client.resetBasePositionAndOrientation(body, [xy[0], xy[1], 1.0 - lo[2] + 0.001], quat)


def _overlaps(client, body: int, others: list[int], gap: float) -> bool:
    return any(client.getClosestPoints(body, o, gap) for o in others)


def _packed(client, specs, centre, cfg: EnvConfig, rng) -> list[int]:
    """Objects upright, each at the free spot nearest the centre (``packed_gap`` apart)."""
    bodies: list[int] = []
    for spec in specs:
        body = spawn(client, spec)
        ang = rng.uniform(0, 2 * np.pi, PACK_CANDIDATES)
        rad = PACK_RADIUS * np.sqrt(rng.uniform(0, 1, PACK_CANDIDATES))
        cand = centre + np.stack([rad * np.cos(ang), rad * np.sin(ang)], 1)
        yaws = rng.uniform(-np.pi, np.pi, PACK_CANDIDATES)
        order = np.argsort(rad)
        for k in order:
            _flat(client, body, cand[k], yaws[k])
            if not _overlaps(client, body, bodies, cfg.packed_gap):
                break
        bodies.append(body)
    return bodies


def _scattered(client, specs, cfg: EnvConfig, rng) -> list[int]:
    """Objects upright at random spots at least ``scattered_min_dist`` apart (relaxed
    by 10 % whenever 200 draws fail)."""
    lo, hi = _margin_box(cfg)
    pts: list[np.ndarray] = []
    dmin = cfg.scattered_min_dist
    for _ in specs:
        for attempt in range(10_000):
            q = rng.uniform(lo, hi)
            if all(np.linalg.norm(q - o) >= dmin for o in pts):
                break
            if attempt % 200 == 199:
                dmin *= 0.9
        pts.append(q)
    bodies = []
    for spec, q in zip(specs, pts):
        body = spawn(client, spec)
        _flat(client, body, q, float(rng.uniform(-np.pi, np.pi)))
        bodies.append(body)
    return bodies


def _margin_box(cfg: EnvConfig) -> tuple[np.ndarray, np.ndarray]:
    (x0, x1), (y0, y1), _ = WORKSPACE
    m = cfg.drop_margin
    return np.array([x0 + m, y0 + m]), np.array([x1 - m, y1 - m])


def build_layout(
    client, specs: list[ObjectSpec], layout: str, cfg: EnvConfig, rng: np.random.Generator, physics: Physics
) -> list[int]:
    """Spawn ``specs`` in ``layout`` (not settled); returns body ids in spec order."""
    lo, hi = _margin_box(cfg)
    if layout == "random":
        return _drop(client, specs, rng.uniform(lo, hi, (len(specs), 2)), rng, physics)
    centre = rng.uniform(lo + 0.03, hi - 0.03)
    if layout == "pile":
        ang = rng.uniform(0, 2 * np.pi, len(specs))
        rad = cfg.pile_radius * np.sqrt(rng.uniform(0, 1, len(specs)))
        xy = centre + np.stack([rad * np.cos(ang), rad * np.sin(ang)], 1)
        return _drop(client, specs, xy, rng, physics)
    if layout == "packed":
        return _packed(client, specs, centre, cfg, rng)
    if layout == "scattered":
        return _scattered(client, specs, cfg, rng)
    raise ValueError(f"unknown layout {layout!r}")


def spawn_at_poses(client, specs: list[ObjectSpec]) -> list[int]:
    """Spawn ``specs`` at their stored poses (a test case)."""
    return [spawn(client, s) for s in specs]


def poses(client, bodies: list[int]) -> np.ndarray:
    """``(n, 7)`` float64 position + quaternion (xyzw) of ``bodies``."""
    out = np.zeros((len(bodies), 7))
    for i, b in enumerate(bodies):
        pos, orn = client.getBasePositionAndOrientation(b)
        out[i, :3], out[i, 3:] = pos, orn
    return out


def settle_and_prune(client, physics: Physics, bodies: list[int]) -> tuple[list[int], list[int]]:
    """Settle, then remove bodies outside the workspace; returns (kept, removed)."""
    physics.settle(bodies)
    inside = in_workspace(poses(client, bodies)[:, :3]) if bodies else np.zeros(0, bool)
    kept = [b for b, ok in zip(bodies, inside) if ok]
    removed = [b for b, ok in zip(bodies, inside) if not ok]
    for b in removed:
        client.removeBody(b)
    return kept, removed
