"""Mask R-CNN: build both variants, a 2-iteration fine-tune on a CocoWriter set,
checkpoint round trip (weights_only=True), predict shapes."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch

from sag.coco import CocoWriter
from sag.sections.labeler import LabelerConfig
from sag.maskrcnn import CocoDataset, build_model, finetune, load_checkpoint, load_segmenter, predict_with_scores

torch.set_num_threads(1)


def _tiny_set(path) -> None:
    rng = np.random.default_rng(0)
    w = CocoWriter(str(path))
    for i in range(2):
        rgb = np.full((96, 128, 3), 90, np.uint8)
        masks = []
        for k in range(2):
            y, x = rng.integers(5, 50), rng.integers(5, 80)
            m = np.zeros((96, 128), bool)
            m[y : y + 30, x : x + 35] = True
            rgb[m] = rng.integers(0, 255, 3)
            masks.append(m)
        w.add(f"t-0-{i}", rgb, masks, ["push", "carried"])


def test_dataset_reads_writer_output(tmp_path):
    _tiny_set(tmp_path)
    ds = CocoDataset(str(tmp_path))
    img, target = ds[0]
    assert len(ds) == 2 and img.shape == (3, 96, 128) and float(img.max()) <= 1.0
    assert target["masks"].shape == (2, 96, 128) and target["labels"].tolist() == [1, 1]
    x0, y0, x1, y1 = target["boxes"][0].tolist()
    assert (x1 - x0, y1 - y0) == (35.0, 30.0)


def test_finetune_roundtrip_and_predict(tmp_path, caplog):
    _tiny_set(tmp_path / "coco")
    cfg = LabelerConfig(
        maskrcnn_variant="mobilenet_v3_fpn",
        maskrcnn_iterations=2,
        maskrcnn_batch_size=2,
        maskrcnn_min_size=96,
        maskrcnn_max_size=128,
        maskrcnn_detections=10,
    )
    out = str(tmp_path / "seg.pt")
    with caplog.at_level(logging.INFO, logger="sag.maskrcnn"):
        report = finetune(str(tmp_path / "coco"), cfg, None, out, "cpu", seed=0)
    assert len(report["losses"]) == 2 and all(np.isfinite(report["losses"]))
    assert sum("finetune iteration" in r.message for r in caplog.records) == 2
    model, meta = load_checkpoint(out)
    assert meta["variant"] == "mobilenet_v3_fpn" and meta["iterations"] == 2
    blob = torch.load(out, weights_only=True)
    for k, v in model.state_dict().items():
        assert torch.equal(v, blob["state_dict"][k])
    report2 = finetune(str(tmp_path / "coco"), cfg, out, str(tmp_path / "seg2.pt"), "cpu")
    assert len(report2["losses"]) == 2
    seg = load_segmenter(out, score_thresh=0.0)
    rgb = np.zeros((96, 128, 3), np.uint8)
    masks, scores = predict_with_scores(seg, rgb)
    assert masks.dtype == bool and masks.shape[1:] == (96, 128)
    assert masks.shape[0] == scores.shape[0] <= 10
    assert seg(rgb).shape == masks.shape
    strict = load_segmenter(out, score_thresh=1.0)
    assert strict(rgb).shape[1:] == (96, 128)
    with pytest.raises(ValueError):
        seg(np.zeros((96, 128), np.uint8))


def test_resnet50_variant_builds_without_weights():
    model = build_model("resnet50_fpn", num_classes=2, min_size=64, max_size=64)
    assert model.roi_heads.box_predictor.cls_score.out_features == 2
    with pytest.raises(ValueError, match="unknown variant"):
        build_model("vit")


def test_the_small_object_variant_has_stride_4_levels_and_small_anchors():
    """resnet18_fpn_small: FPN maps at strides 4-32 (+ pool) and 8-128 px anchors; it trains
    one step and predicts on a 120 x 160 image."""
    import torch

    model = build_model("resnet18_fpn_small", num_classes=2, min_size=120, max_size=160)
    x = torch.rand(1, 3, 120, 160)
    feats = model.backbone(x)
    assert [f.shape[-1] for f in feats.values()] == [40, 20, 10, 5, 3]  # 160 / 4, 8, 16, 32, pool
    assert [s[0] for s in model.rpn.anchor_generator.sizes] == [8, 16, 32, 64, 128]
    model.train()
    mask = torch.zeros(1, 120, 160, dtype=torch.uint8)
    mask[0, 40:60, 50:70] = 1
    target = {"boxes": torch.tensor([[50.0, 40.0, 70.0, 60.0]]), "labels": torch.tensor([1]), "masks": mask}
    losses = model([x[0]], [target])
    sum(losses.values()).backward()
    model.eval()
    with torch.no_grad():
        out = model([x[0]])
    assert set(out[0]) >= {"boxes", "scores", "masks"}


def test_unlabelled_objects_are_ignored_not_taught_as_background():
    """A target box labelled IGNORE_LABEL (an object the heightmap sees and no mask labels):
    anchors and proposals on it get -1 (never sampled, so never background), those on the
    labelled object stay positive, those on free table stay negative; the mask indices still
    point at the labelled object's mask."""
    import torch

    from sag.maskrcnn import IGNORE_LABEL, build_model

    model = build_model("resnet18_fpn_small", min_size=128, max_size=128)
    boxes = torch.tensor([[10.0, 10.0, 40.0, 40.0], [80.0, 80.0, 110.0, 110.0]])
    labels = torch.tensor([IGNORE_LABEL, 1])
    anchors = torch.tensor(
        [
            [12.0, 12.0, 38.0, 38.0],  # on the unlabelled object
            [80.0, 80.0, 110.0, 110.0],  # on the labelled one
            [50.0, 0.0, 70.0, 20.0],  # free table
        ]
    )
    (lab,), _ = model.rpn.assign_targets_to_anchors([anchors], [{"boxes": boxes, "labels": labels}])
    assert lab.tolist() == [-1.0, 1.0, 0.0]
    (idx,), (plab,) = model.roi_heads.assign_targets_to_proposals([anchors], [boxes], [labels])
    assert plab.tolist() == [-1, 1, 0] and int(idx[1]) == 1  # index 1: the labelled box's mask
    # without an ignored region torchvision's assignment is unchanged: the same anchor is background
    (lab,), _ = model.rpn.assign_targets_to_anchors([anchors], [{"boxes": boxes[1:], "labels": labels[1:]}])
    assert lab.tolist() == [0.0, 1.0, 0.0]
    # a training step on such targets gives finite losses
    model.train()
    masks = torch.zeros(2, 128, 128, dtype=torch.uint8)
    masks[0, 10:40, 10:40] = 1
    masks[1, 80:110, 80:110] = 1
    losses = model([torch.rand(3, 128, 128)], [{"boxes": boxes, "labels": labels, "masks": masks}])
    assert all(torch.isfinite(v) for v in losses.values())


def test_iscrowd_annotations_become_ignored_targets(tmp_path):
    """The COCO set's iscrowd regions (sag.coco.CocoWriter's ``ignore``) load as IGNORE_LABEL
    targets; an image with nothing but ignored regions is no training image."""
    import numpy as np

    from sag.coco import CocoWriter
    from sag.maskrcnn import IGNORE_LABEL, CocoDataset

    w = CocoWriter(str(tmp_path))
    rgb = np.zeros((60, 80, 3), np.uint8)
    m, other = np.zeros((60, 80), bool), np.zeros((60, 80), bool)
    m[5:20, 5:20] = True
    other[30:50, 40:70] = True
    w.add("a", rgb, [m], ["push"], ignore=other)
    w.add("b", rgb, [], [], ignore=other)
    w.flush()
    data = CocoDataset(str(tmp_path))
    assert len(data) == 1
    _, t = data[0]
    assert t["labels"].tolist() == [1, IGNORE_LABEL]
    assert t["boxes"][1].tolist() == [40.0, 30.0, 70.0, 50.0]
