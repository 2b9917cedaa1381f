"""Segmentation metrics: COCO mask AP (pycocotools) and the overlap / boundary P/R/F of
Dave et al. with Hungarian matching (paper section 5.1)."""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass

import cv2
import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval
from scipy.optimize import linear_sum_assignment

from sag.coco import CATEGORY, encode_mask


@dataclass
class PRF:
    """Precision, recall and F-measure.

    Attributes:
        precision: P.
        recall: R.
        f: 2PR / (P + R), 0 when P + R = 0.
    """

    precision: float
    recall: float
    f: float


def _prf(tp_p: float, n_p: float, tp_r: float, n_r: float) -> PRF:
    p = tp_p / n_p if n_p else 0.0
    r = tp_r / n_r if n_r else 0.0
    return PRF(p, r, 2 * p * r / (p + r) if p + r else 0.0)


def coco_mask_ap(preds: list[tuple[list[np.ndarray], list[float]]], gts: list[list[np.ndarray]]) -> dict[str, float]:
    """AP50, AP75 and AP (50:95) of predicted masks+scores against ground truth, per image."""
    if len(preds) != len(gts):
        raise ValueError(f"{len(preds)} predicted images but {len(gts)} ground-truth images")
    images, anns, dets = [], [], []
    for i, (gt_masks, (masks, scores)) in enumerate(zip(gts, preds), start=1):
        shape = (gt_masks[0] if gt_masks else masks[0]).shape if (gt_masks or masks) else (1, 1)
        images.append({"id": i, "height": int(shape[0]), "width": int(shape[1])})
        for m in gt_masks:
            rle = encode_mask(m)
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": i,
                    "category_id": 1,
                    "segmentation": rle,
                    "area": float(m.sum()),
                    "iscrowd": 0,
                    "bbox": _bbox(m),
                }
            )
        for m, s in zip(masks, scores):
            dets.append({"image_id": i, "category_id": 1, "segmentation": encode_mask(m), "score": float(s)})
    if not dets or not anns:
        return {"AP50": 0.0, "AP75": 0.0, "AP": 0.0}
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = {"images": images, "annotations": anns, "categories": [CATEGORY]}
        gt.createIndex()
        ev = COCOeval(gt, gt.loadRes(dets), "segm")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return {"AP50": float(ev.stats[1]), "AP75": float(ev.stats[2]), "AP": float(ev.stats[0])}


def _bbox(m: np.ndarray) -> list[float]:
    ys, xs = np.nonzero(m)
    if len(xs) == 0:
        return [0.0, 0.0, 0.0, 0.0]
    return [float(xs.min()), float(ys.min()), float(xs.max() - xs.min() + 1), float(ys.max() - ys.min() + 1)]


def overlaps(preds: list[np.ndarray], gts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(len(preds), len(gts))`` pixel intersections of bool masks, and each mask's area."""
    if not preds or not gts:
        return (
            np.zeros((len(preds), len(gts))),
            np.array([float(m.sum()) for m in preds]),
            np.array([float(m.sum()) for m in gts]),
        )
    p = np.stack([m.reshape(-1) for m in preds]).astype(np.float64)
    g = np.stack([m.reshape(-1) for m in gts]).astype(np.float64)
    return p @ g.T, p.sum(1), g.sum(1)


def _iou(inter: np.ndarray, area_p: np.ndarray, area_g: np.ndarray) -> np.ndarray:
    union = area_p[:, None] + area_g[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1), 0.0)


def iou_matrix(preds: list[np.ndarray], gts: list[np.ndarray]) -> np.ndarray:
    """``(len(preds), len(gts))`` IoU of bool masks."""
    return _iou(*overlaps(preds, gts))


def hungarian_match(preds: list[np.ndarray], gts: list[np.ndarray]) -> list[tuple[int, int]]:
    """Pairs (i, j) maximising the total IoU; pairs with zero IoU are left out."""
    iou = iou_matrix(preds, gts)
    if iou.size == 0:
        return []
    rows, cols = linear_sum_assignment(-iou)
    return [(int(i), int(j)) for i, j in zip(rows, cols) if iou[i, j] > 0]


def overlap_prf(preds: list[np.ndarray], gts: list[np.ndarray]) -> PRF:
    """P = sum|a_i ∩ g(a_i)| / sum|a_i|, R = sum|a_i ∩ g(a_i)| / sum|g_j|, F."""
    inter = sum(float((preds[i] & gts[j]).sum()) for i, j in hungarian_match(preds, gts))
    n_p = float(sum(m.sum() for m in preds))
    n_g = float(sum(m.sum() for m in gts))
    return _prf(inter, n_p, inter, n_g)


def boundary(mask: np.ndarray) -> np.ndarray:
    """The mask's inner boundary: pixels of the mask with a 4-neighbour outside it."""
    m = mask.astype(np.uint8)
    eroded = cv2.erode(
        m, np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0
    )
    return (m > 0) & (eroded == 0)


def boundary_prf(preds: list[np.ndarray], gts: list[np.ndarray], tol_px: int = 2) -> PRF:
    """Boundary P/R/F: matched boundaries count within ``tol_px`` (square dilation)."""
    k = np.ones((2 * tol_px + 1, 2 * tol_px + 1), np.uint8)
    bp = [boundary(m) for m in preds]
    bg = [boundary(m) for m in gts]
    tp_p = tp_r = 0.0
    for i, j in hungarian_match(preds, gts):
        tp_p += float((bp[i] & (cv2.dilate(bg[j].astype(np.uint8), k) > 0)).sum())
        tp_r += float((bg[j] & (cv2.dilate(bp[i].astype(np.uint8), k) > 0)).sum())
    return _prf(tp_p, float(sum(b.sum() for b in bp)), tp_r, float(sum(b.sum() for b in bg)))


#: the kinds of :func:`object_errors`, in the order of the tests
ERROR_KINDS = ("good", "loose", "merged", "split", "missed")


def object_errors(preds: list[np.ndarray], gts: list[np.ndarray], good_iou: float = 0.75) -> dict[str, int]:
    """What happened to each ground-truth object, by the first test it passes:

    * ``good``: a predicted mask has IoU >= ``good_iou`` with it (AP75 counts it);
    * ``loose``: the best IoU is in [0.5, ``good_iou``) (AP50 counts it, AP75 does not);
    * ``merged``: below 0.5, and a predicted mask covers at least half of the object while
      most of that mask is something else (the object is part of a larger mask);
    * ``split``: below 0.5, and masks lying mostly on the object cover at least half of it
      together but none does alone;
    * ``missed``: none of these (no mask, or only masks that miss most of it).

    One count per object; ``preds`` are the masks kept (the caller's score threshold)."""
    out = dict.fromkeys(ERROR_KINDS, 0)
    if not gts:
        return out
    inters, areas_p, areas_g = overlaps(preds, gts)
    iou = _iou(inters, areas_p, areas_g)
    for j in range(len(gts)):
        best = float(iou[:, j].max()) if len(preds) else 0.0
        if best >= good_iou:
            out["good"] += 1
            continue
        if best >= 0.5:
            out["loose"] += 1
            continue
        inter = inters[:, j]
        covers = inter >= 0.5 * areas_g[j]
        mostly_on = inter >= 0.5 * np.maximum(areas_p, 1.0)
        if (covers & ~mostly_on).any():
            out["merged"] += 1
        elif inter[mostly_on].sum() >= 0.5 * areas_g[j]:
            out["split"] += 1
        else:
            out["missed"] += 1
    return out
