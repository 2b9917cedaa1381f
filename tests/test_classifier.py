"""The single-object-motion classifier: labels from poses, features, training, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from labeler.classifier import (
    ClassifierSample,
    MotionClassifier,
    features_from_pair,
    label_from_pair,
    load_classifier,
    predict_proba,
    roc_auc,
    save_classifier,
    train_classifier,
)
from sag.sections.labeler import LabelerConfig
from sag.types import Action, FramePair

torch.set_num_threads(1)


def _pair(poses_before: np.ndarray, poses_after: np.ndarray, h: int = 48, w: int = 64) -> FramePair:
    z = np.zeros((h, w, 3), np.uint8)
    d = np.ones((h, w), np.float32)
    n = len(poses_before)
    return FramePair(
        "a-0-1",
        "a",
        0,
        1,
        Action("push", 0, 0, 0),
        False,
        z,
        z,
        d,
        d,
        0.5,
        0.1,
        0.02,
        0.3,
        np.zeros(2, np.float32),
        np.eye(3, dtype=np.float32),
        np.eye(4, dtype=np.float32),
        np.arange(n, dtype=np.int32),
        poses_before.astype(np.float32),
        poses_after.astype(np.float32),
        np.zeros((h, w), np.int32),
        np.zeros((h, w), np.int32),
    )


def test_label_from_pair_counts_objects_moved_beyond_threshold():
    before = np.zeros((3, 7))
    before[:, 6] = 1.0
    one = before.copy()
    one[1, 0] += 0.02
    two = one.copy()
    two[2, 1] -= 0.05
    tiny = before.copy()
    tiny[0, 2] += 0.005
    assert label_from_pair(_pair(before, one)) == 1
    assert label_from_pair(_pair(before, two)) == 0
    assert label_from_pair(_pair(before, before)) == 0
    assert label_from_pair(_pair(before, tiny)) == 0
    assert label_from_pair(_pair(before, tiny), move_threshold=0.001) == 1


def test_features_from_pair_shapes_and_scaling():
    cfg = LabelerConfig()
    before = np.zeros((2, 7))
    pair = _pair(before, before, 480, 640)
    flow = np.zeros((480, 640, 2), np.float32)
    flow[..., 0] = 20.0  # uniform 20 px to the right
    small, feats = features_from_pair(pair, flow, cfg)
    assert small.shape == (3, cfg.classifier_height, cfg.classifier_width)
    assert small.dtype == np.float32
    np.testing.assert_allclose(small[0], 20.0 / cfg.flow_scale_px, rtol=1e-5)
    np.testing.assert_allclose(small[1], 0.0, atol=1e-6)
    np.testing.assert_allclose(small[2], 20.0 / cfg.flow_scale_px, rtol=1e-5)
    np.testing.assert_allclose(feats, [0.5, 0.1, 0.02, 0.3], rtol=1e-6)


def _synthetic(n: int, seed: int) -> list[ClassifierSample]:
    """Flows with 0, 1 or 2 moving rectangles; label 1 iff exactly one."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        k = int(rng.choice([0, 1, 1, 2, 2]))
        flow = rng.normal(0, 0.05, (3, 24, 32)).astype(np.float32)
        for _ in range(k):
            y, x = rng.integers(0, 18), rng.integers(0, 26)
            v = rng.uniform(-2, 2, 2)
            v *= rng.uniform(1.0, 2.5) / max(np.linalg.norm(v), 1e-3)
            flow[0, y : y + 6, x : x + 6] = v[0]
            flow[1, y : y + 6, x : x + 6] = v[1]
        flow[2] = np.hypot(flow[0], flow[1])
        feats = rng.uniform(0, 1, 4).astype(np.float32)
        out.append(ClassifierSample(flow, feats, int(k == 1)))
    return out


def test_training_separates_single_object_motion(tmp_path):
    cfg = LabelerConfig(clf_epochs=25)
    model, metrics = train_classifier(_synthetic(600, 0), cfg, seed=0)
    assert metrics["n_val"] == 150
    assert metrics["auc"] > 0.9, metrics
    assert metrics["precision"] > 0.7 and metrics["recall"] > 0.7, metrics
    path = str(tmp_path / "clf.pt")
    save_classifier(model, path)
    loaded = load_classifier(path)
    test = _synthetic(20, 1)
    flows = np.stack([s.flow_small for s in test])
    feats = np.stack([s.feats for s in test])
    np.testing.assert_allclose(predict_proba(model, flows, feats), predict_proba(loaded, flows, feats), rtol=1e-6)
    assert predict_proba(loaded, test[0].flow_small, test[0].feats).shape == (1,)


def test_untrained_classifier_is_near_chance_on_held_out():
    cfg = LabelerConfig(clf_epochs=1, clf_lr=1e-9)
    _, metrics = train_classifier(_synthetic(200, 2), cfg, seed=0)
    assert metrics["auc"] < 0.8, metrics


def test_roc_auc_hand_values():
    labels = np.array([1, 1, 0, 0])
    assert roc_auc(np.array([0.9, 0.8, 0.1, 0.2]), labels) == 1.0
    assert roc_auc(np.array([0.1, 0.2, 0.9, 0.8]), labels) == 0.0
    assert roc_auc(np.array([0.9, 0.1, 0.5, 0.05]), labels) == 0.75
    assert roc_auc(np.array([0.5, 0.5, 0.5, 0.5]), labels) == 0.5
    assert np.isnan(roc_auc(np.array([0.5]), np.array([1])))


def test_train_needs_samples():
    with pytest.raises(ValueError, match="at least 4"):
        train_classifier(_synthetic(3, 0), LabelerConfig(), seed=0)
    assert isinstance(MotionClassifier(), torch.nn.Module)


def test_binary_metrics_confusion_matrix_by_hand():
    import numpy as np

    from labeler.classifier import binary_metrics

    prob = np.array([0.9, 0.8, 0.2, 0.6, 0.1])
    labels = np.array([1, 0, 1, 1, 0])
    m = binary_metrics(prob, labels, threshold=0.5)
    assert (m["tp"], m["fp"], m["tn"], m["fn"]) == (2.0, 1.0, 1.0, 1.0)
    assert m["precision"] == 2 / 3 and m["recall"] == 2 / 3 and m["accuracy"] == 3 / 5
