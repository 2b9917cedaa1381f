"""An incremental, atomic COCO instances writer keyed by frame id, and its reader.

Layout of ``dir``: ``images/<frame_id>.png`` and ``annotations.json`` (COCO instances with
one category "object", RLE masks).  Each image entry carries a ``sag`` record (actor,
episode, step, classifier probability, label sources, reason) and each annotation a
``sag_source`` ("push", "grasp" or "carried"; "unlabelled" for the ``iscrowd`` regions of
objects that carry no label): the manifest of where labels came from.
The JSON is rewritten through a temporary file and ``os.replace`` after every
``flush_every`` adds; adding a frame id again replaces its image and annotations.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

import cv2
import numpy as np
from pycocotools import mask as mask_util
from pycocotools.coco import COCO
from scipy import ndimage

ANNOTATIONS = "annotations.json"
IMAGES = "images"
CATEGORY = {"id": 1, "name": "object", "supercategory": "object"}
UNLABELLED_SOURCE = "unlabelled"  #: iscrowd regions: objects the labeler saw but did not label


def encode_mask(mask: np.ndarray) -> dict[str, Any]:
    """COCO RLE of a bool mask with ``counts`` as a str (JSON-serialisable)."""
    rle = mask_util.encode(np.asfortranarray(mask.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode("ascii")
    return rle


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(float(x)) else None


class CocoWriter:
    """Writes labelled images into a COCO dataset directory, resuming an existing one."""

    def __init__(self, directory: str, flush_every: int = 1) -> None:
        if flush_every < 1:
            raise ValueError(f"flush_every must be >= 1, got {flush_every}")
        self.directory = directory
        self.flush_every = flush_every
        self._pending = 0
        os.makedirs(os.path.join(directory, IMAGES), exist_ok=True)
        self.path = os.path.join(directory, ANNOTATIONS)
        data = load_json(self.path) if os.path.exists(self.path) else None
        self._images: dict[str, dict[str, Any]] = {}
        self._anns: dict[str, list[dict[str, Any]]] = {}
        if data:
            for img in data["images"]:
                self._images[img["sag"]["frame_id"]] = img
            by_id = {img["id"]: fid for fid, img in self._images.items()}
            for ann in data["annotations"]:
                self._anns.setdefault(by_id[ann["image_id"]], []).append(ann)
        self._next_image = 1 + max((i["id"] for i in self._images.values()), default=0)
        self._next_ann = 1 + max((a["id"] for v in self._anns.values() for a in v), default=0)

    def __len__(self) -> int:
        return len(self._images)

    def add(
        self,
        frame_id: str,
        rgb: np.ndarray,
        masks: list[np.ndarray],
        sources: list[str],
        info: dict[str, Any] | None = None,
        ignore: np.ndarray | None = None,
    ) -> int:
        """Add (or replace) the image ``frame_id`` with its instance masks; returns its id.

        ``ignore``: pixels of objects that carry no label (``iscrowd`` annotations, one per
        connected region, source :data:`UNLABELLED_SOURCE`): fine-tuning ignores them instead of
        teaching them as background (:data:`sag.maskrcnn.IGNORE_LABEL`)."""
        if len(masks) != len(sources):
            raise ValueError(f"{len(masks)} masks but {len(sources)} sources")
        if "/" in frame_id or frame_id.startswith("."):
            raise ValueError(f"frame_id {frame_id!r} is not a safe file name")
        h, w = rgb.shape[:2]
        file_name = f"{IMAGES}/{frame_id}.png"
        tmp_png = os.path.join(self.directory, f"{IMAGES}/.{frame_id}.tmp.png")
        cv2.imwrite(tmp_png, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        os.replace(tmp_png, os.path.join(self.directory, file_name))
        old = self._images.get(frame_id)
        image_id = old["id"] if old else self._next_image
        self._next_image += 0 if old else 1
        meta = {k: (_finite_or_none(v) if isinstance(v, float) else v) for k, v in (info or {}).items()}
        meta.update(frame_id=frame_id, sources=list(sources))
        self._images[frame_id] = {
            "id": image_id,
            "file_name": file_name,
            "width": int(w),
            "height": int(h),
            "sag": meta,
        }
        self._anns[frame_id] = [self._annotation(image_id, m, s) for m, s in zip(masks, sources)]
        if ignore is not None and ignore.any():
            regions, n = ndimage.label(ignore)
            for k in range(1, n + 1):
                self._anns[frame_id].append(self._annotation(image_id, regions == k, UNLABELLED_SOURCE, crowd=True))
        self._pending += 1
        if self._pending >= self.flush_every:
            self.flush()
        return image_id

    def _annotation(self, image_id: int, mask: np.ndarray, source: str, crowd: bool = False) -> dict[str, Any]:
        rle = encode_mask(mask)
        ann = {
            "id": self._next_ann,
            "image_id": image_id,
            "category_id": CATEGORY["id"],
            "segmentation": rle,
            "area": float(mask_util.area(encode_rle_bytes(rle))),
            "bbox": [float(x) for x in mask_util.toBbox(encode_rle_bytes(rle))],
            "iscrowd": int(crowd),
            "sag_source": source,
        }
        self._next_ann += 1
        return ann

    def flush(self) -> None:
        """Write the JSON atomically (temporary file + fsync + os.replace)."""
        data = {
            "info": {"description": "SaG self-labelled instances"},
            "categories": [CATEGORY],
            "images": sorted(self._images.values(), key=lambda i: i["id"]),
            "annotations": sorted((a for v in self._anns.values() for a in v), key=lambda a: a["id"]),
        }
        tmp = self.path + ".tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(data, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)
        self._pending = 0


def encode_rle_bytes(rle: dict[str, Any]) -> dict[str, Any]:
    """The RLE with ``counts`` as bytes, as pycocotools' C functions want it."""
    counts = rle["counts"]
    return {"size": rle["size"], "counts": counts.encode("ascii") if isinstance(counts, str) else counts}


def load_json(path: str) -> dict[str, Any]:
    """The raw annotations JSON."""
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def load_coco(path: str) -> COCO:
    """A pycocotools ``COCO`` of a writer's directory or of its annotations file."""
    if os.path.isdir(path):
        path = os.path.join(path, ANNOTATIONS)
    return COCO(path)
