"""Dense optical flow between the frames before and after a primitive.

A small interface: :func:`compute_flow` dispatches on a method name to one of the
:class:`FlowMethod` implementations (OpenCV DIS "medium" by default, Farneback as the
slower, slightly more accurate alternative; see ``shared/reference/measured-here.md``).
"""

from __future__ import annotations

from typing import Callable, Protocol

import cv2
import numpy as np


class FlowMethod(Protocol):
    """Computes the forward flow from ``gray0`` to ``gray1`` (both ``(H, W)`` uint8)."""

    def __call__(self, gray0: np.ndarray, gray1: np.ndarray) -> np.ndarray: ...


def _dis(gray0: np.ndarray, gray1: np.ndarray) -> np.ndarray:
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    return dis.calc(gray0, gray1, None)


def _farneback(gray0: np.ndarray, gray1: np.ndarray) -> np.ndarray:
    return cv2.calcOpticalFlowFarneback(
        gray0, gray1, None, pyr_scale=0.5, levels=5, winsize=15, iterations=3, poly_n=5, poly_sigma=1.2, flags=0
    )


METHODS: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "dis": _dis,
    "farneback": _farneback,
}


def _to_gray(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        gray = img
    elif img.ndim == 3 and img.shape[2] == 3:
        gray = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    else:
        raise ValueError(f"expected (H, W) or (H, W, 3) image, got shape {img.shape}")
    if gray.dtype != np.uint8:
        raise ValueError(f"expected uint8 image, got {gray.dtype}")
    return np.ascontiguousarray(gray)


def compute_flow(img0: np.ndarray, img1: np.ndarray, method: str = "dis") -> np.ndarray:
    """Return the forward flow ``(H, W, 2)`` float32 (u = x/column, v = y/row) in pixels.

    ``flow[y, x]`` is the displacement of pixel ``(x, y)`` of ``img0`` in ``img1``.
    Images are uint8 RGB ``(H, W, 3)`` or grayscale ``(H, W)`` of the same shape.
    """
    if method not in METHODS:
        raise ValueError(f"unknown flow method {method!r}; choose one of {sorted(METHODS)}")
    if img0.shape != img1.shape:
        raise ValueError(f"image shapes differ: {img0.shape} vs {img1.shape}")
    flow = METHODS[method](_to_gray(img0), _to_gray(img1))
    return np.ascontiguousarray(flow, dtype=np.float32)


def flow_magnitude(flow: np.ndarray) -> np.ndarray:
    """Return the per-pixel flow magnitude ``(H, W)`` float32."""
    return np.sqrt(flow[..., 0] ** 2 + flow[..., 1] ** 2).astype(np.float32)


def resize_flow(flow: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resize a flow field to ``(height, width, 2)``, scaling the vectors to the new pixels."""
    h, w = flow.shape[:2]
    out = cv2.resize(flow, (width, height), interpolation=cv2.INTER_AREA)
    out[..., 0] *= width / w
    out[..., 1] *= height / h
    return out.astype(np.float32)
