"""Optical flow on known shifts, the flow helpers, and the config's validation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sag.sections.labeler import LabelerConfig
from labeler.flow import compute_flow, flow_magnitude, resize_flow


def _textured(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    return cv2.normalize(cv2.GaussianBlur(noise, (0, 0), 2), None, 0, 255, cv2.NORM_MINMAX)


@pytest.mark.parametrize("method", ["dis", "farneback"])
def test_flow_recovers_a_known_shift(method):
    img0 = _textured()
    dx, dy = 4, -3
    img1 = np.roll(img0, (dy, dx), axis=(0, 1))
    flow = compute_flow(img0, img1, method)
    assert flow.shape == (480, 640, 2) and flow.dtype == np.float32
    inner = flow[40:-40, 40:-40]
    assert np.median(inner[..., 0]) == pytest.approx(dx, abs=0.2)
    assert np.median(inner[..., 1]) == pytest.approx(dy, abs=0.25)
    still = compute_flow(img0, img0, method)
    assert np.abs(still[40:-40, 40:-40]).max() < 0.1


def test_flow_rejects_bad_input():
    img = _textured()
    with pytest.raises(ValueError, match="unknown flow method"):
        compute_flow(img, img, "flownet2")
    with pytest.raises(ValueError, match="shapes differ"):
        compute_flow(img, img[:100], "dis")
    with pytest.raises(ValueError, match="uint8"):
        compute_flow(img.astype(np.float32), img.astype(np.float32))


def test_helpers():
    flow = np.zeros((48, 64, 2), np.float32)
    flow[..., 0], flow[..., 1] = 3.0, 4.0
    assert np.allclose(flow_magnitude(flow), 5.0)
    small = resize_flow(flow, 16, 12)
    assert small.shape == (12, 16, 2)
    assert np.allclose(small[..., 0], 0.75) and np.allclose(small[..., 1], 1.0)


def test_config_validation_messages():
    cfg = LabelerConfig()
    assert cfg.maskrcnn_lr == 0.0005 and cfg.maskrcnn_momentum == 0.9
    assert cfg.maskrcnn_weight_decay == 1e-4
    with pytest.raises(ValueError, match="flow_method"):
        LabelerConfig(flow_method="flownet2")
    with pytest.raises(ValueError, match="maskrcnn_variant"):
        LabelerConfig(maskrcnn_variant="vit")
    with pytest.raises(ValueError, match="n_superpixels must be >= 1"):
        LabelerConfig(n_superpixels=0)
    with pytest.raises(ValueError, match="classifier_threshold must be in"):
        LabelerConfig(classifier_threshold=1.5)
    with pytest.raises(ValueError, match="max_mask_area_px"):
        LabelerConfig(min_mask_area_px=500, max_mask_area_px=100)
    with pytest.raises(ValueError, match="depth_tolerance_m must be > 0"):
        LabelerConfig(depth_tolerance_m=0.0)
    with pytest.raises(Exception):
        cfg.flow_method = "farneback"  # frozen
