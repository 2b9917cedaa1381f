"""Segmentation hypotheses h_t behind one interface, chosen by ``EnvConfig.segmenter``.

A segmenter maps a rendered frame and its projection to heightmap instance labels
(int16, 0 = none). :func:`finish_labels` then drops tiny hypotheses, relabels 1..n in
the order of their ids (components: raster order; ground truth: object order) and
computes the centres of their axis-aligned boxes.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from scipy import ndimage

from actors.sim.camera import Frame, Projection
from sag.sections.env import EnvConfig

_EIGHT = np.ones((3, 3), bool)


class Segmenter(Protocol):
    """``segment(frame, projection, object_ids, rng) -> (S, S) int labels``."""

    def __call__(
        self, frame: Frame, proj: Projection, object_ids: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray: ...


def components(cfg: EnvConfig) -> Segmenter:
    """Connected components (8-connected) of the heightmap above ``component_height``."""

    def segment(frame, proj, object_ids, rng):
        labels, _ = ndimage.label(proj.height > cfg.component_height, structure=_EIGHT)
        return labels

    return segment


def separated(labels: np.ndarray, gap: int) -> np.ndarray:
    """h_t as the hypotheses' union less every pixel within ``gap`` pixels (Chebyshev) of a
    pixel of another hypothesis: a cut ``2 * gap`` pixels wide where two masks meet, none
    where a mask meets the background."""
    size = 2 * gap + 1
    big = np.iinfo(np.int32).max
    lab = labels.astype(np.int32)
    hi = ndimage.maximum_filter(lab, size=size, mode="constant", cval=0)
    lo = ndimage.minimum_filter(np.where(lab > 0, lab, big), size=size, mode="constant", cval=big)
    inside = lab > 0
    return (inside & (hi == lab) & (lo == lab)).astype(np.uint8)


def _split(labels: np.ndarray, lab: int, new: int) -> None:
    """Split mask ``lab`` in two along its principal axis (in place); one half -> ``new``."""
    rr, cc = np.nonzero(labels == lab)
    if len(rr) < 2:
        return
    pts = np.stack([rr, cc], 1).astype(np.float64)
    pts -= pts.mean(0)
    _, vecs = np.linalg.eigh(pts.T @ pts)
    side = pts @ vecs[:, -1] > 0
    labels[rr[side], cc[side]] = new


def corrupt(labels: np.ndarray, cfg: EnvConfig, rng: np.random.Generator) -> np.ndarray:
    """Corrupt ground-truth labels: merge touching neighbours, split, drop (in that order)."""
    out = labels.copy()
    if cfg.merge_prob > 0:
        ids = [int(v) for v in np.unique(out) if v > 0]
        for lab in ids:
            grown = ndimage.binary_dilation(out == lab, structure=_EIGHT, iterations=2)
            touching = sorted(int(v) for v in np.unique(out[grown]) if v > 0 and v != lab)
            if touching and rng.random() < cfg.merge_prob:
                out[out == touching[0]] = lab
    nxt = int(out.max()) + 1
    for lab in [int(v) for v in np.unique(out) if v > 0]:
        if cfg.split_prob > 0 and rng.random() < cfg.split_prob:
            _split(out, lab, nxt)
            nxt += 1
        if cfg.drop_prob > 0 and rng.random() < cfg.drop_prob:
            out[out == lab] = 0
    return out


def ground_truth(cfg: EnvConfig) -> Segmenter:
    """The simulator segmentation buffer projected into the heightmap, then corrupted."""

    def segment(frame, proj, object_ids, rng):
        seg = proj.gather(frame.seg, fill=-1)
        labels = np.zeros(seg.shape, np.int32)
        for i, body in enumerate(np.asarray(object_ids).tolist()):
            labels[seg == body] = i + 1
        return corrupt(labels, cfg, rng)

    return segment


def maskrcnn(cfg: EnvConfig) -> Segmenter:
    """A Mask R-CNN checkpoint; ``sag.maskrcnn.load_segmenter`` is imported lazily.

    The predictor's ``(n, H, W)`` bool camera-space masks become one label image by
    :func:`paint_instances` (highest score first, duplicates dropped), which is then projected.
    """
    from sag.maskrcnn import load_segmenter  # lazy: torch only when asked for

    predictor = load_segmenter(cfg.segmenter_checkpoint)

    def segment(frame, proj, object_ids, rng):
        masks, scores = predictor.predict_with_scores(frame.rgb)
        return proj.gather(paint_instances(masks, scores), fill=0)

    return segment


#: a lower-scoring mask is dropped when less than this share of its pixels is still unclaimed
#: (Detectron2's panoptic merge, ``overlap_threshold`` 0.5)
PAINT_OVERLAP = 0.5


def paint_instances(masks: np.ndarray, scores: np.ndarray, overlap: float = PAINT_OVERLAP) -> np.ndarray:
    """One instance label image (0 background, 1..k) from overlapping scored masks, as a
    panoptic merge does: masks in descending score claim only pixels no better mask holds, and a
    mask left with less than ``overlap`` of its own pixels is a duplicate (a part of an object a
    better mask already covers) and is dropped. Painting in the detector's order instead, with
    later masks overwriting, let a low-scoring half of a long block cut a better mask in two."""
    masks = np.asarray(masks, dtype=bool)
    out = np.zeros(masks.shape[1:], np.int32)
    label = 0
    for i in np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable"):
        area = int(masks[i].sum())
        free = masks[i] & (out == 0)
        if area == 0 or free.sum() < overlap * area:
            continue
        label += 1
        out[free] = label
    return out


def none(cfg: EnvConfig) -> Segmenter:
    """No hypotheses at all (VPG's input: h_t = 0, no centres); random grasps then go anywhere."""

    def segment(frame, proj, object_ids, rng):
        return np.zeros(proj.height.shape, np.int32)

    return segment


def make_segmenter(cfg: EnvConfig) -> Segmenter:
    """Build the segmenter named by ``cfg.segmenter``."""
    makers = {"components": components, "ground-truth": ground_truth, "maskrcnn": maskrcnn, "none": none}
    return makers[cfg.segmenter](cfg)


def finish_labels(labels: np.ndarray, cfg: EnvConfig) -> tuple[np.ndarray, np.ndarray]:
    """Drop hypotheses under ``min_mask_pixels``, relabel 1..n, return (labels, centres).

    Centres are the middles of the axis-aligned boxes in metres, in the heightmap frame
    (origin at the workspace's (x_min, y_min) corner; x along columns, y along rows).
    """
    lab = np.asarray(labels)
    ids, counts = np.unique(lab[lab > 0], return_counts=True)
    keep = ids[counts >= cfg.min_mask_pixels]
    lut = np.zeros(int(lab.max()) + 1 if lab.size else 1, np.int16)
    lut[keep] = np.arange(1, len(keep) + 1, dtype=np.int16)
    out = lut[np.clip(lab, 0, None)]
    res = cfg.heightmap_resolution
    centers = np.zeros((len(keep), 2), np.float32)
    for i, sl in enumerate(ndimage.find_objects(out)):
        if sl is None:
            continue
        rows, cols = sl
        centers[i] = [(cols.start + cols.stop) / 2 * res, (rows.start + rows.stop) / 2 * res]
    return out.astype(np.int16), centers
