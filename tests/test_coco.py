"""CocoWriter: pycocotools round trip, replace-by-frame-id, resume, manifest, AP = 1."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from pycocotools import mask as mask_util

from sag.coco import CocoWriter, load_coco
from labeler.segmetrics import coco_mask_ap


def _rect(h: int, w: int, y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def _frames():
    rng = np.random.default_rng(0)
    rgb = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(3)]
    masks = [
        [_rect(48, 64, 5, 20, 5, 25), _rect(48, 64, 25, 40, 30, 60)],
        [_rect(48, 64, 10, 30, 10, 30)],
        [_rect(48, 64, 0, 48, 50, 64), _rect(48, 64, 2, 9, 2, 9)],
    ]
    return rgb, masks


def test_writer_loads_in_pycocotools_and_self_ap_is_one(tmp_path):
    rgb, masks = _frames()
    w = CocoWriter(str(tmp_path))
    for i, (im, ms) in enumerate(zip(rgb, masks)):
        w.add(
            f"a-0-{i}",
            im,
            ms,
            ["push"] + ["carried"] * (len(ms) - 1),
            {"actor": "a", "step": i, "probability": 0.9, "episode": 0},
        )
    coco = load_coco(str(tmp_path))
    assert len(coco.getImgIds()) == 3 and len(coco.getAnnIds()) == 5
    assert coco.loadCats(coco.getCatIds())[0]["name"] == "object"
    for img in coco.loadImgs(coco.getImgIds()):
        assert os.path.exists(tmp_path / img["file_name"])
        for ann in coco.loadAnns(coco.getAnnIds(imgIds=img["id"])):
            assert ann["iscrowd"] == 0
            m = coco.annToMask(ann).astype(bool)
            assert ann["area"] == m.sum()
            ys, xs = np.nonzero(m)
            assert ann["bbox"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
    gts = [[coco.annToMask(a).astype(bool) for a in coco.loadAnns(coco.getAnnIds(imgIds=i))] for i in coco.getImgIds()]
    ap = coco_mask_ap([(g, [1.0] * len(g)) for g in gts], gts)
    assert ap == {"AP50": 1.0, "AP75": 1.0, "AP": 1.0}
    first = coco.loadImgs(coco.getImgIds())[0]
    assert first["sag"]["sources"] == ["push", "carried"] and first["sag"]["probability"] == 0.9


def test_same_frame_id_replaces_and_writer_resumes(tmp_path):
    rgb, masks = _frames()
    w = CocoWriter(str(tmp_path))
    w.add("a-0-0", rgb[0], masks[0], ["push", "carried"], {"probability": float("nan")})
    w.add("a-0-1", rgb[1], masks[1], ["grasp"])
    image_id = w.add("a-0-0", rgb[2], masks[2][:1], ["push"])
    data = json.loads((tmp_path / "annotations.json").read_text())
    assert [i["sag"]["frame_id"] for i in data["images"]] == ["a-0-0", "a-0-1"]
    anns = [a for a in data["annotations"] if a["image_id"] == image_id]
    assert len(anns) == 1 and anns[0]["sag_source"] == "push"
    assert len({a["id"] for a in data["annotations"]}) == len(data["annotations"]) == 2
    again = CocoWriter(str(tmp_path))  # a restarted labeler
    assert len(again) == 2
    again.add("a-0-2", rgb[0], masks[0], ["push", "push"])
    coco = load_coco(str(tmp_path / "annotations.json"))
    assert len(coco.getImgIds()) == 3 and len(coco.getAnnIds()) == 4
    assert not any(n.endswith(".tmp") for n in os.listdir(tmp_path))


def test_flush_every_batches_writes(tmp_path):
    rgb, masks = _frames()
    w = CocoWriter(str(tmp_path), flush_every=2)
    w.add("x-0-0", rgb[0], masks[0], ["push", "push"])
    assert not (tmp_path / "annotations.json").exists()
    w.add("x-0-1", rgb[1], masks[1], ["push"])
    assert len(load_coco(str(tmp_path)).getImgIds()) == 2
    with pytest.raises(ValueError):
        w.add("x-0-2", rgb[1], masks[1], [])
    with pytest.raises(ValueError):
        w.add("../evil", rgb[1], masks[1], ["push"])
    rle = load_coco(str(tmp_path)).loadAnns(1)[0]["segmentation"]
    assert (
        isinstance(rle["counts"], str)
        and mask_util.area({"size": rle["size"], "counts": rle["counts"].encode()}) == masks[0][0].sum()
    )


def test_sharded_writer_holds_one_shard_and_its_dataset_joins_them(tmp_path):
    """The live labeler's layout: shards of at most ``shard_images`` images, only the open one in
    memory; ids unique across shards; a restarted writer goes on filling the open shard; a frame id
    written again in a later shard replaces the earlier one when the shards are joined."""
    from labeler.dataset import merge, worker_dirs
    from sag.coco import load_dataset, shard_paths

    rgb, masks = _frames()
    coco_dir = tmp_path / "labels" / "l0" / "coco"
    w = CocoWriter(str(coco_dir), shard_images=2)
    for i in range(5):
        w.add(f"a-{i}", rgb[i % 3], masks[i % 3], ["push"] * len(masks[i % 3]))
        assert len(w._images) <= 2  # only the open shard is held
    assert len(w) == 5 and not (coco_dir / "annotations.json").exists()
    sizes = [len(json.loads(open(p).read())["images"]) for p in shard_paths(str(coco_dir))]
    assert sizes == [2, 2, 1]
    again = CocoWriter(str(coco_dir), shard_images=2)  # a restarted labeler: the open shard is filled on
    assert len(again) == 5 and len(again._images) == 1
    again.add("a-5", rgb[0], masks[0], ["push", "push"])
    again.add("a-1", rgb[1], masks[1], ["grasp"])  # a-1 again (re-claimed pair): replaces the shard-0 image
    assert [len(json.loads(open(p).read())["images"]) for p in shard_paths(str(coco_dir))] == [2, 2, 2, 1]
    data = load_dataset(str(coco_dir))
    fids = [i["sag"]["frame_id"] for i in data["images"]]
    assert sorted(fids) == [f"a-{i}" for i in range(6)]
    assert len({i["id"] for i in data["images"]}) == 6
    assert len({a["id"] for a in data["annotations"]}) == len(data["annotations"])
    a1 = next(i for i in data["images"] if i["sag"]["frame_id"] == "a-1")
    assert [a["sag_source"] for a in data["annotations"] if a["image_id"] == a1["id"]] == ["grasp"]
    coco = load_coco(str(coco_dir))
    assert len(coco.getImgIds()) == 6 and len(coco.getAnnIds()) == len(data["annotations"])
    assert worker_dirs(tmp_path / "labels") == [tmp_path / "labels" / "l0"]
    assert merge(tmp_path / "labels", tmp_path / "merged") == 6
    assert len(load_coco(str(tmp_path / "merged")).getImgIds()) == 6
