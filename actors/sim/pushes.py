"""Where a push starts and what it can move: VPG's push height and free-table candidates.

A push (``actors.sim.primitives.push``) comes down at its start pixel with the fingertips
``push_tip_clearance`` above the highest point of the finger's patch (VPG's safe height:
the maximum of a ``2 * push_patch + 1`` square around the pixel), then travels
``push_length`` along its rotation. So a push whose patch lies on free table runs just above
the table and moves what lies in its way, while one whose patch touches a block starts above
that block and slides over it: VPG's no-op.

:func:`push_candidates` is the set of start pixels at one rotation that can move something:
the patch is free table, and the finger's swept path (its width included) meets an object
pixel within the stroke, and (the faithful grippers, :func:`palm_clear`) the palm comes down
on nothing. Exploration, the random baseline, the heuristic and the oracle all draw from it.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage, signal

from sag.sections.env import EnvConfig

#: finger half-width across the push direction in heightmap pixels (the 2 cm finger at 2 mm)
SWEEP_HALF_PX = 5
#: ``push_mask: contact``: the finger meets an object within this distance (m) of its start, so
#: most of the stroke drives it (a movable push may first travel 9 cm over free table)
CONTACT_M = 0.03
PUSH_MASKS = ("none", "movable", "inside", "contact")
#: the masks uniform exploration (and the random floor) draws from too; `movable` pushes are what
#: it draws from anyway
EXPLORED_MASKS = ("inside", "contact")


def free_patch(height: np.ndarray, cfg: EnvConfig) -> np.ndarray:
    """``(H, W)`` bool: the push patch around each pixel holds no object (VPG's safe start)."""
    k = 2 * cfg.push_patch + 1
    return ndimage.maximum_filter(height, size=k, mode="nearest") < cfg.component_height


def palm_clear(height: np.ndarray, rotation: int, cfg: EnvConfig) -> np.ndarray:
    """``(H, W)`` bool: a push starting here at ``rotation`` lands no part of the palm on an object.

    The faithful presets' palm (:mod:`actors.sim.gripper`: the RG2's is 13 x 4 cm, long along the
    push) sits the finger length (5 cm) above the fingertip, so with
    ``env.push_collision_stop`` a push whose palm would come down on anything taller than that
    stops in its descent and is not stroked (:func:`actors.sim.primitives.push`): a start that
    the gripper cannot reach. All True for the ``legacy`` gripper and with the stop off, whose
    pushes are not stopped by a landing.
    """
    from actors.sim.gripper import SPECS

    spec = SPECS[cfg.gripper]
    if not spec.push_stops(cfg):
        return np.ones(height.shape, dtype=bool)
    tall = height >= cfg.push_tip_clearance + 2 * spec.finger_half[2]
    if not tall.any():
        return np.ones(height.shape, dtype=bool)
    # a dilation by the (centrally symmetric) footprint, as an FFT convolution: for a footprint
    # this large (71 x 71 pixels) far cheaper than ndimage.binary_dilation, and the same result
    foot = _palm_footprint(rotation, cfg, spec.palm_half[:2])
    return signal.fftconvolve(tall.astype(np.float32), foot.astype(np.float32), mode="same") < 0.5


def reachable_starts(height: np.ndarray, cfg: EnvConfig) -> np.ndarray:
    """``(k, H, W)`` bool: the start pixels of each rotation that a push can come down on:
    :func:`free_patch` and :func:`palm_clear`."""
    free = free_patch(height, cfg)
    return np.stack([free & palm_clear(height, r, cfg) for r in range(cfg.num_rotations)])


def _palm_footprint(rotation: int, cfg: EnvConfig, half: tuple[float, float]) -> np.ndarray:
    """The palm's rectangle (``half`` extents along and across the push, m) as a pixel mask
    centred on the start, at ``rotation`` (centrally symmetric, so a dilation by it marks every
    start whose palm covers a marked pixel)."""
    key = (rotation, cfg.num_rotations, cfg.heightmap_resolution, tuple(half))
    if key not in _PALMS:
        res = cfg.heightmap_resolution
        a = int(np.ceil(np.hypot(*half) / res))
        dr, dc = np.mgrid[-a : a + 1, -a : a + 1] * res
        yaw = rotation * 2 * np.pi / cfg.num_rotations
        along = dc * np.cos(yaw) + dr * np.sin(yaw)
        across = -dc * np.sin(yaw) + dr * np.cos(yaw)
        _PALMS[key] = (np.abs(along) <= half[0]) & (np.abs(across) <= half[1])
    return _PALMS[key]


_PALMS: dict[tuple, np.ndarray] = {}


def direction(rotation: int, num_rotations: int) -> np.ndarray:
    """Unit push direction ``(d_row, d_col)`` in heightmap pixels for ``rotation``.

    The push travels along (cos yaw, sin yaw) in world x-y; columns follow x, rows y.
    """
    yaw = rotation * 2 * np.pi / num_rotations
    return np.array([np.sin(yaw), np.cos(yaw)])


def swept_hits(objects: np.ndarray, rotation: int, cfg: EnvConfig, reach_m: float | None = None) -> np.ndarray:
    """``(H, W)`` bool: a push starting here at ``rotation`` sweeps over an object pixel
    within ``reach_m`` of its start (default: the whole stroke, ``push_length``).

    ``objects`` is a bool map of object pixels; it is widened by the finger's half-width and
    then shifted back along the stroke, one pixel step at a time.
    """
    wide = ndimage.binary_dilation(objects, iterations=SWEEP_HALF_PX)
    d = direction(rotation, cfg.num_rotations)
    reach = cfg.push_length if reach_m is None else min(reach_m, cfg.push_length)
    length = int(round(reach / cfg.heightmap_resolution))
    h, w = objects.shape
    hit = np.zeros_like(wide)
    for t in range(1, length + 1):
        dr, dc = (int(round(v)) for v in t * d)
        # hit[r, c] |= wide[r + dr, c + dc]
        r0, r1 = max(0, -dr), min(h, h - dr)
        c0, c1 = max(0, -dc), min(w, w - dc)
        if r0 < r1 and c0 < c1:
            hit[r0:r1, c0:c1] |= wide[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
    return hit


def push_candidates(height: np.ndarray, rotation: int, cfg: EnvConfig, objects: np.ndarray | None = None) -> np.ndarray:
    """``(H, W)`` bool: start pixels at ``rotation`` on free table whose push meets an object.

    ``objects`` defaults to the heightmap pixels above ``component_height``.
    """
    occupied = height > cfg.component_height if objects is None else objects
    return free_patch(height, cfg) & palm_clear(height, rotation, cfg) & swept_hits(occupied, rotation, cfg)


def movable_pushes(height: np.ndarray, cfg: EnvConfig, objects: np.ndarray | None = None) -> np.ndarray:
    """``(k, H, W)`` bool: :func:`push_candidates` at every rotation (``actor.push_mask: movable``)."""
    occupied = height > cfg.component_height if objects is None else objects
    starts = reachable_starts(height, cfg)
    return np.stack([starts[r] & swept_hits(occupied, r, cfg) for r in range(cfg.num_rotations)])


def ends_inside(shape: tuple[int, int], cfg: EnvConfig) -> np.ndarray:
    """``(k, H, W)`` bool: a push starting here ends (after ``push_length``) at least
    ``cfg.push_edge_margin`` metres inside the workspace's edge (the heightmap covers exactly the
    workspace)."""
    margin = cfg.push_edge_margin
    key = (tuple(shape), cfg.num_rotations, cfg.heightmap_resolution, cfg.push_length, margin)
    if key not in _INSIDE:
        _INSIDE[key] = _ends_inside(shape, cfg, margin)
    return _INSIDE[key]


_INSIDE: dict[tuple, np.ndarray] = {}


def _ends_inside(shape: tuple[int, int], cfg: EnvConfig, margin: float) -> np.ndarray:
    h, w = shape
    m = margin / cfg.heightmap_resolution
    length = cfg.push_length / cfg.heightmap_resolution
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float64)
    out = np.empty((cfg.num_rotations, h, w), dtype=bool)
    for r in range(cfg.num_rotations):
        dr, dc = length * direction(r, cfg.num_rotations)
        er, ec = rows + 0.5 + dr, cols + 0.5 + dc  # the stroke's end in pixel units
        out[r] = (er >= m) & (er <= h - m) & (ec >= m) & (ec <= w - m)
    return out


def contact_pushes(height: np.ndarray, cfg: EnvConfig, reach_m: float = CONTACT_M) -> np.ndarray:
    """``(k, H, W)`` bool: pushes from free table whose finger meets an object within ``reach_m``."""
    occupied = height > cfg.component_height
    starts = reachable_starts(height, cfg)
    return np.stack([starts[r] & swept_hits(occupied, r, cfg, reach_m) for r in range(cfg.num_rotations)])


def allowed_pushes(height: np.ndarray, cfg: EnvConfig, mode: str) -> np.ndarray | None:
    """``(k, H, W)`` bool, the pushes ``actor.push_mask`` lets the greedy policy take: None for
    ``none``; :func:`movable_pushes` for ``movable``; those that also :func:`ends_inside` for
    ``inside``; :func:`contact_pushes` that end inside for ``contact``."""
    if mode not in PUSH_MASKS:
        raise ValueError(f"push_mask must be one of {PUSH_MASKS}, got {mode!r}")
    if mode == "none":
        return None
    if mode == "contact":
        return contact_pushes(height, cfg) & ends_inside(height.shape, cfg)
    movable = movable_pushes(height, cfg)
    return movable & ends_inside(height.shape, cfg) if mode == "inside" else movable


def filter_pushes(allowed: np.ndarray | None, mask: np.ndarray, mode: str, cfg: EnvConfig) -> np.ndarray | None:
    """The paper's Q filter (``actor.q_filter``) on pushes that start on free table.

    SaG-maskall keeps Q on h_t, SaG-maskone on m_t: object pixels. A push here starts on free
    table (:func:`free_patch`), so a start pixel is never on an object; the filter keeps, among
    ``allowed`` (``(k, H, W)``), the pushes whose stroke meets ``mask`` (h_t or m_t). ``allowed``
    unchanged for ``none``, an empty mask, or when no allowed push meets the mask (as
    :func:`actors.policy.filter_q` leaves Q unchanged on an empty mask).
    """
    if allowed is None or mode == "none" or not mask.any():
        return allowed
    hits = np.stack([swept_hits(mask > 0, r, cfg) for r in range(cfg.num_rotations)])
    kept = allowed & hits
    return kept if kept.any() else allowed


def sample_push(
    height: np.ndarray,
    cfg: EnvConfig,
    rng: np.random.Generator,
    objects: np.ndarray | None = None,
    tries: int = 8,
    allowed: np.ndarray | None = None,
) -> tuple[int, int, int] | None:
    """A random ``(rotation, row, col)`` from :func:`push_candidates` (and ``allowed``, a
    ``(k, H, W)`` mask, when given); None if none exists.

    The rotation is drawn first (uniformly), then a pixel among its candidates; a rotation
    with no candidate is redrawn up to ``tries`` times.
    """
    for rot in rng.permutation(cfg.num_rotations)[:tries]:
        cand = push_candidates(height, int(rot), cfg, objects)
        if allowed is not None:
            cand &= allowed[int(rot)]
        rows, cols = np.nonzero(cand)
        if len(rows):
            i = int(rng.integers(len(rows)))
            return int(rot), int(rows[i]), int(cols[i])
    return None
