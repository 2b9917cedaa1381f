"""Join the per-worker datasets and read the classifier's training shards."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from labeler.classifier import ClassifierSample
from sag.coco import ANNOTATIONS, has_dataset, load_dataset


def worker_dirs(labels_dir: Path) -> list[Path]:
    return sorted(p for p in labels_dir.iterdir() if has_dataset(str(p / "coco"))) if labels_dir.exists() else []


def merge(
    labels_dir: Path, out_dir: Path, sources: tuple[str, ...] = ("push", "grasp", "carried", "unlabelled")
) -> int:
    """One COCO dataset from every worker's, one image per frame id; returns the image count.

    ``sources`` keeps only annotations of those kinds (e.g. without ``carried`` for the ablation,
    without ``unlabelled`` to teach unlabelled objects as background); an image with no
    instance left (only ``iscrowd`` regions) is left out.
    """
    images, anns = {}, {}
    for d in worker_dirs(labels_dir):
        data = load_dataset(str(d / "coco"))
        by_id = {img["id"]: img for img in data["images"]}
        for img in data["images"]:
            images[img["sag"]["frame_id"]] = (d / "coco", img)
            anns[img["sag"]["frame_id"]] = []
        for a in data["annotations"]:
            fid = by_id[a["image_id"]]["sag"]["frame_id"]
            if a.get("sag_source") in sources and images[fid][0] == d / "coco":
                anns[fid].append(a)
    (out_dir / "images").mkdir(parents=True, exist_ok=True)
    out = {"images": [], "annotations": [], "categories": [{"id": 1, "name": "object"}]}
    for i, (fid, (src, img)) in enumerate(sorted(images.items()), start=1):
        if not any(not a.get("iscrowd") for a in anns[fid]):
            continue
        shutil.copy2(src / img["file_name"], out_dir / img["file_name"])
        out["images"].append({**img, "id": i})
        for a in anns[fid]:
            out["annotations"].append({**a, "id": len(out["annotations"]) + 1, "image_id": i})
    tmp = out_dir / (ANNOTATIONS + ".tmp")
    tmp.write_text(json.dumps(out))
    os.replace(tmp, out_dir / ANNOTATIONS)
    return len(out["images"])


def classifier_samples(labels_dir: Path) -> list[ClassifierSample]:
    out = []
    for shard in sorted(labels_dir.glob("*/classifier/shard-*.npz")):
        with np.load(shard, allow_pickle=False) as z:
            out += [ClassifierSample(f, x, int(y)) for f, x, y in zip(z["flow"], z["feats"], z["label"])]
    return out
