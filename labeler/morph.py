"""The mask clean-up the push and grasp labels share (``labeler.masks``, ``labeler.rigid``)."""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

from sag.sections.labeler import LabelerConfig


def clean_mask(mask: np.ndarray, cfg: LabelerConfig) -> np.ndarray:
    """Open, close and fill holes."""
    k = np.ones((cfg.morph_kernel_px, cfg.morph_kernel_px), np.uint8)
    m = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, k)
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)
    return ndimage.binary_fill_holes(m > 0)


def component_near(mask: np.ndarray, point: np.ndarray | None = None) -> np.ndarray:
    """The connected component containing/nearest ``point`` (u, v), else the largest."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    if point is None:
        return lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    ys, xs = np.nonzero(lab > 0)
    d2 = (xs - float(point[0])) ** 2 + (ys - float(point[1])) ** 2
    return lab == lab[ys[np.argmin(d2)], xs[np.argmin(d2)]]
