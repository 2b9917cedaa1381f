"""Mask generation from one frame pair (paper section 4.3).

A push (``push_label: rigid``, the default): :func:`rigid_mask`, the pixels that move with the
pushed object's planar rigid motion (``labeler.rigid``). A push (``push_label: motion``):
:func:`motion_cue_mask`, the changed pixels near the action grown over the pushed object's colour
at full resolution. A push (``push_label:
ncut``, the paper's pipeline): flow -> SLIC superpixels on the foreground -> numpy RAG -> normalized cut ->
the segment that satisfies the constraints below -> motion-cue post-processing -> a
binary mask in frame I_t.  A successful grasp: the removed object's mask from the
before/after depth and colour difference.

Segment constraints, all required (``LabelerConfig`` holds the numbers):

1. moving: mean flow magnitude above ``motion_threshold_px``;
2. near the action: some pixel within ``max_action_dist_px`` of the action's start pixel;
3. size: area in ``[min_mask_area_px, max_mask_area_px]`` (full-resolution pixels).

Among the segments that satisfy them the one with the largest mean flow wins; touching
segments whose mean flow vector is within ``ncut_sigma_px`` of it join it (a cut that split
one rigidly moving object).

Post-processing: dilate by one grid cell and intersect with the full-resolution
foreground (pixels in front of the fitted table plane), open/close, fill holes, keep the
largest component, drop pixels whose depth is more than ``depth_tolerance_m`` from the
mask's median depth, then re-check the size.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage
from skimage import measure

from sag.sections.labeler import LabelerConfig
from labeler.flow import flow_magnitude
from labeler.morph import clean_mask, component_near
from labeler.ncut import adjacent_pairs, mean_per_label, ncut_segments, superpixels
from labeler.rigid import rigid_motion_mask
from sag.types import GRASP, FramePair

PUSH_SOURCE = "push"
GRASP_SOURCE = "grasp"


@dataclass
class MaskResult:
    """The outcome of mask generation for one pair.

    Attributes:
        mask: ``(H, W)`` bool mask of the object in frame I_t, or None.
        source: ``"push"`` (flow + normalized cut) or ``"grasp"`` (removed object).
        reason: why this mask was chosen, or why there is none.
        timings: seconds per stage (``cut``: superpixels + graph + cut; ``post``).
    """

    mask: np.ndarray | None
    source: str
    reason: str
    timings: dict[str, float] = field(default_factory=dict)


def table_depth(depth: np.ndarray, cfg: LabelerConfig, out_shape: tuple[int, int] | None = None) -> np.ndarray | None:
    """Fit the table plane (1/z linear in pixel coordinates, robustly) and return its depth.

    The plane is fitted on ``depth`` and evaluated on a grid of ``out_shape`` (same field
    of view); None when fewer than ``table_min_inliers`` of the pixels lie on it.
    """
    h, w = depth.shape
    ys, xs = np.mgrid[0:h, 0:w]
    u, v, z = (xs.ravel() + 0.5) / w, (ys.ravel() + 0.5) / h, depth.ravel().astype(np.float64)
    ok = np.isfinite(z) & (z > 0)
    if not ok.any():  # no valid depth at all (a blank or broken frame): no table to fit
        return None
    inl = ok & (z >= np.percentile(z[ok], 50))
    coef = np.zeros(3)
    for _ in range(4):
        if inl.sum() < 3:
            return None
        a = np.stack([u[inl], v[inl], np.ones(inl.sum())], axis=1)
        coef = np.linalg.lstsq(a, 1.0 / z[inl], rcond=None)[0]
        pred = 1.0 / np.maximum(coef[0] * u + coef[1] * v + coef[2], 1e-6)
        inl = ok & (np.abs(z - pred) < cfg.table_tolerance_m)
    if inl.mean() < cfg.table_min_inliers:
        return None
    oh, ow = out_shape if out_shape is not None else (h, w)
    oy, ox = np.mgrid[0:oh, 0:ow]
    inv = coef[0] * (ox + 0.5) / ow + coef[1] * (oy + 0.5) / oh + coef[2]
    return (1.0 / np.maximum(inv, 1e-6)).astype(np.float32)


def foreground(depth: np.ndarray, table: np.ndarray | None, cfg: LabelerConfig) -> np.ndarray:
    """Pixels in front of the table plane by more than ``table_tolerance_m`` (all if no plane)."""
    if table is None:
        return np.ones(depth.shape, bool)
    return depth < table - cfg.table_tolerance_m


def full_foreground(depth: np.ndarray, cfg: LabelerConfig) -> np.ndarray:
    """:func:`foreground` of a full-resolution depth image, the table plane fitted on the work grid."""
    depth_w = cv2.resize(depth, (cfg.work_width, cfg.work_height), interpolation=cv2.INTER_NEAREST)
    return foreground(depth, table_depth(depth_w, cfg, depth.shape), cfg)


def depth_consistent(mask: np.ndarray, depth: np.ndarray, tol_m: float) -> np.ndarray:
    """Drop mask pixels whose depth is more than ``tol_m`` from the mask's median depth."""
    if not mask.any():
        return mask
    med = float(np.median(depth[mask]))
    return mask & (np.abs(depth - med) <= tol_m)


def connected_segments(seg: np.ndarray) -> np.ndarray:
    """Split segments into 4-connected pieces (a cut may group disjoint regions): 0..n-1, -1."""
    return (measure.label(seg + 1, background=0, connectivity=1) - 1).astype(np.int32)


def select_segment(
    seg: np.ndarray, mag_w: np.ndarray, action_px_w: np.ndarray, scale: float, cfg: LabelerConfig
) -> tuple[int | None, str]:
    """Pick the segment id by the module's constraints; returns (id or None, reason)."""
    ys, xs = np.mgrid[0 : seg.shape[0], 0 : seg.shape[1]]
    dist = np.hypot(xs - action_px_w[0], ys - action_px_w[1]) * scale
    best, best_mag, fails = None, -1.0, {"static": 0, "far": 0, "size": 0}
    for s in np.unique(seg[seg >= 0]):
        sel = seg == s
        mag, area = float(mag_w[sel].mean()), float(sel.sum()) * scale * scale
        if mag <= cfg.motion_threshold_px:
            fails["static"] += 1
        elif float(dist[sel].min()) > cfg.max_action_dist_px:
            fails["far"] += 1
        elif not cfg.min_mask_area_px <= area <= cfg.max_mask_area_px:
            fails["size"] += 1
        elif mag > best_mag:
            best, best_mag = int(s), mag
    if best is None:
        return None, f"no segment satisfies the constraints (failed: {fails})"
    return best, f"segment {best}: mean flow {best_mag:.1f} px"


def merge_similar(seg: np.ndarray, flow_w: np.ndarray, best: int, cfg: LabelerConfig) -> np.ndarray:
    """The chosen segment plus touching segments that move like it (transitively)."""
    ids = seg + 1
    means = mean_per_label(ids, flow_w)
    pairs = adjacent_pairs(ids)
    ref = means[best + 1]
    close = np.linalg.norm(means - ref, axis=1) <= cfg.ncut_sigma_px
    members, frontier = {best + 1}, [best + 1]
    while frontier:
        node = frontier.pop()
        for a, b in pairs[(pairs[:, 0] == node) | (pairs[:, 1] == node)]:
            other = int(b if a == node else a)
            if other not in members and close[other]:
                members.add(other)
                frontier.append(other)
    return np.isin(ids, sorted(members))


def _refine(
    coarse: np.ndarray, pair: FramePair, cfg: LabelerConfig, fg_full: np.ndarray, scale: float
) -> tuple[np.ndarray | None, str]:
    h, w = pair.depth_before.shape
    up = cv2.resize(coarse.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
    grow = max(1, int(round(scale)))
    up = cv2.dilate(up, np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)) > 0
    m = clean_mask(up & fg_full, cfg)
    m = component_near(m)
    m = depth_consistent(m, pair.depth_before, cfg.depth_tolerance_m)
    m = component_near(clean_mask(m, cfg))
    area = int(m.sum())
    if not cfg.min_mask_area_px <= area <= cfg.max_mask_area_px:
        return None, f"post-processed mask area {area} px outside the limits"
    return m, ""


def push_mask(pair: FramePair, flow: np.ndarray, cfg: LabelerConfig) -> MaskResult:
    """The moving object's mask in I_t from the flow (normalized cut + post-processing)."""
    t0 = time.perf_counter()
    h, w = pair.depth_before.shape
    gw, gh = cfg.work_width, cfg.work_height
    scale = w / gw
    flow_w = cv2.resize(flow, (gw, gh), interpolation=cv2.INTER_AREA)
    rgb_w = cv2.resize(pair.rgb_before, (gw, gh), interpolation=cv2.INTER_AREA)
    depth_w = cv2.resize(pair.depth_before, (gw, gh), interpolation=cv2.INTER_NEAREST)
    table_w = table_depth(depth_w, cfg)
    labels = superpixels(flow_w, rgb_w, foreground(depth_w, table_w, cfg), cfg)
    seg = connected_segments(ncut_segments(labels, flow_w, cfg))
    t1 = time.perf_counter()
    action_w = np.asarray(pair.action_px, np.float64) / scale
    best, reason = select_segment(seg, flow_magnitude(flow_w), action_w, scale, cfg)
    timings = {"cut": t1 - t0}
    if best is None:
        timings["post"] = time.perf_counter() - t1
        return MaskResult(None, PUSH_SOURCE, reason, timings)
    fg_full = foreground(pair.depth_before, table_depth(depth_w, cfg, (h, w)), cfg)
    mask, why = _refine(merge_similar(seg, flow_w, best, cfg), pair, cfg, fg_full, scale)
    timings["post"] = time.perf_counter() - t1
    return MaskResult(mask, PUSH_SOURCE, why or reason, timings)


def motion_seed(pair: FramePair, cfg: LabelerConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(fg, lab0, seed)``: I_t's foreground, its CIE Lab image, and the connected component
    nearest the action of the foreground pixels whose colour changed by more than
    ``motion_color_change`` or whose depth by more than ``motion_depth_change_m``."""
    fg = full_foreground(pair.depth_before, cfg)
    lab0 = cv2.cvtColor(pair.rgb_before, cv2.COLOR_RGB2LAB).astype(np.float32)
    lab1 = cv2.cvtColor(pair.rgb_after, cv2.COLOR_RGB2LAB).astype(np.float32)
    changed = (np.linalg.norm(lab1 - lab0, axis=2) > cfg.motion_color_change) | (
        np.abs(pair.depth_after - pair.depth_before) > cfg.motion_depth_change_m
    )
    changed = cv2.morphologyEx((changed & fg).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0
    return fg, lab0, component_near(changed, pair.action_px)


def rigid_mask(pair: FramePair, cfg: LabelerConfig) -> MaskResult:
    """The pushed object's mask in I_t from its rigid motion (``push_label: rigid``,
    :mod:`labeler.rigid`), seeded by :func:`motion_seed`."""
    t0 = time.perf_counter()
    fg, _, seed = motion_seed(pair, cfg)
    if seed.sum() < cfg.min_mask_area_px / 4:
        timings = {"cut": 0.0, "post": time.perf_counter() - t0}
        return MaskResult(None, PUSH_SOURCE, f"rigid: {int(seed.sum())} changed pixels near the action", timings)
    mask, reason, _ = rigid_motion_mask(pair, fg, seed, cfg)
    return MaskResult(mask, PUSH_SOURCE, reason, {"cut": 0.0, "post": time.perf_counter() - t0})


def motion_cue_mask(pair: FramePair, cfg: LabelerConfig) -> MaskResult:
    """The pushed object's mask in I_t from motion cues at full resolution (``push_label: motion``).

    The pixels of I_t's foreground whose CIE Lab colour changed by more than
    ``motion_color_change`` or whose depth changed by more than ``motion_depth_change_m`` are
    where a moved object was (or what covered them moved); their connected component nearest
    the action's start is the seed. A rigid object pushed a few centimetres also covers pixels
    in both frames, unchanged: the seed grows over the foreground pixels connected to it whose
    colour lies within ``motion_grow_color`` of the seed's median colour (the seed itself stays:
    shading makes a novel object's colour vary; keeping only the similar pixels cut the mean IoU
    on single-object pushes from 0.81 to 0.59), then open/close, fill holes, keep the component
    nearest the action and check the size.
    """
    t0 = time.perf_counter()
    fg, lab0, seed = motion_seed(pair, cfg)
    timings = {"cut": 0.0}
    if seed.sum() < cfg.min_mask_area_px / 4:
        timings["post"] = time.perf_counter() - t0
        return MaskResult(None, PUSH_SOURCE, f"motion cues: {int(seed.sum())} changed pixels near the action", timings)
    ref = np.median(lab0[seed], axis=0)
    similar = fg & (np.linalg.norm(lab0 - ref, axis=2) < cfg.motion_grow_color)
    regions, _ = ndimage.label(similar | seed)
    ids = np.unique(regions[seed])
    m = component_near(clean_mask(np.isin(regions, ids[ids > 0]), cfg), pair.action_px)
    timings["post"] = time.perf_counter() - t0
    area = int(m.sum())
    if not cfg.min_mask_area_px <= area <= cfg.max_mask_area_px:
        return MaskResult(None, PUSH_SOURCE, f"motion-cue mask area {area} px outside the limits", timings)
    return MaskResult(m, PUSH_SOURCE, f"motion cues: {int(seed.sum())} changed pixels grown to {area}", timings)


def grasp_mask(pair: FramePair, cfg: LabelerConfig) -> MaskResult:
    """The removed object's mask in I_t from the depth/colour change of a successful grasp."""
    t0 = time.perf_counter()
    deeper = (pair.depth_after - pair.depth_before) > cfg.grasp_depth_change_m
    dcol = np.abs(pair.rgb_after.astype(np.int16) - pair.rgb_before.astype(np.int16)).max(axis=2)
    fg = full_foreground(pair.depth_before, cfg)
    changed = clean_mask((deeper | (dcol > cfg.grasp_color_change)) & fg, cfg)
    m = component_near(changed, pair.action_px)
    m = component_near(clean_mask(depth_consistent(m, pair.depth_before, cfg.depth_tolerance_m), cfg))
    timings = {"cut": 0.0, "post": time.perf_counter() - t0}
    area = int(m.sum())
    if not cfg.min_mask_area_px <= area <= cfg.max_mask_area_px:
        return MaskResult(None, GRASP_SOURCE, f"removed-object area {area} px outside the limits", timings)
    return MaskResult(m, GRASP_SOURCE, "removed object from the depth/colour change", timings)


#: pixels around a label left out of the unlabelled region (its own boundary is not another object)
UNLABELLED_MARGIN_PX = 3


def unlabelled_objects(pair: FramePair, masks: list[np.ndarray], cfg: LabelerConfig) -> np.ndarray:
    """``(H, W)`` bool of I_t: where something stands in front of the table plane that none of
    ``masks`` covers (each widened by :data:`UNLABELLED_MARGIN_PX`), in regions of at least a
    quarter of ``min_mask_area_px``: the objects this image carries no label for, ignored by
    fine-tuning rather than taught as background (``sag.coco.CocoWriter.add(ignore=...)``)."""
    fg = full_foreground(pair.depth_before, cfg)
    covered = np.zeros_like(fg)
    for m in masks:
        covered |= m.astype(bool)
    if covered.any():
        covered = ndimage.binary_dilation(covered, iterations=UNLABELLED_MARGIN_PX)
    rest = fg & ~covered
    regions, n = ndimage.label(rest)
    if n == 0:
        return rest
    sizes = ndimage.sum(rest, regions, index=np.arange(1, n + 1))
    big = np.flatnonzero(sizes >= cfg.min_mask_area_px / 4) + 1
    return np.isin(regions, big)


def warp_mask(mask: np.ndarray, flow: np.ndarray, depth_after: np.ndarray, cfg: LabelerConfig) -> np.ndarray:
    """Transport a mask of I_t into I_t+1 along the forward flow (then close and gate).

    Used to carry the mask of an object that just moved; pixels that land on the table
    (fitted on ``depth_after``) are removed.
    """
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    tx = np.rint(xs + flow[ys, xs, 0]).astype(int)
    ty = np.rint(ys + flow[ys, xs, 1]).astype(int)
    ok = (tx >= 0) & (tx < w) & (ty >= 0) & (ty < h)
    out = np.zeros((h, w), bool)
    out[ty[ok], tx[ok]] = True
    return component_near(clean_mask(out, cfg) & full_foreground(depth_after, cfg))


def generate_mask(pair: FramePair, flow: np.ndarray, cfg: LabelerConfig) -> MaskResult:
    """Mask of the object the primitive moved (push) or removed (successful grasp)."""
    if pair.action.primitive == GRASP:
        if not pair.success:
            return MaskResult(None, GRASP_SOURCE, "failed grasp: no object removed", {"cut": 0.0, "post": 0.0})
        return grasp_mask(pair, cfg)
    if cfg.push_label == "motion":
        return motion_cue_mask(pair, cfg)
    if cfg.push_label == "rigid":
        return rigid_mask(pair, cfg)
    return push_mask(pair, flow, cfg)
