"""An incremental, atomic COCO instances writer keyed by frame id, and its reader.

Layout of ``dir``: ``images/<frame_id>.png`` and ``annotations.json`` (COCO instances with
one category "object", RLE masks), or, for a writer with ``shard_images`` (the live labeler),
``shards/annotations-<k>.json`` of at most that many images each: only the open shard is held
in memory and rewritten, so the cost of a label does not grow with the dataset.  Image and
annotation ids are unique across a directory's shards; :func:`load_dataset` joins them (a frame
id written again in a later shard replaces the earlier one).  Each image entry carries a
``sag`` record (actor, episode, step, classifier probability, label sources, reason) and each
annotation a ``sag_source`` ("push", "grasp" or "carried"; "unlabelled" for the ``iscrowd``
regions of objects that carry no label): the manifest of where labels came from.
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
SHARDS = "shards"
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
    """Writes labelled images into a COCO dataset directory, resuming an existing one.

    ``shard_images`` 0: one ``annotations.json`` holding everything (offline datasets);
    ``> 0``: shards of at most that many images, only the open one held in memory."""

    def __init__(self, directory: str, flush_every: int = 1, shard_images: int = 0) -> None:
        if flush_every < 1:
            raise ValueError(f"flush_every must be >= 1, got {flush_every}")
        if shard_images < 0:
            raise ValueError(f"shard_images must be >= 0, got {shard_images}")
        self.directory = directory
        self.flush_every, self.shard_images = flush_every, shard_images
        self._pending = 0
        os.makedirs(os.path.join(directory, IMAGES), exist_ok=True)
        self._images: dict[str, dict[str, Any]] = {}
        self._anns: dict[str, list[dict[str, Any]]] = {}
        self._closed = 0  # images in the closed shards
        self._next_image = self._next_ann = 1
        if shard_images:
            os.makedirs(os.path.join(directory, SHARDS), exist_ok=True)
            shards = shard_paths(directory)
            self._shard = len(shards)
            for i, path in enumerate(shards):
                data = load_json(path)
                self._next_image = max([self._next_image] + [1 + img["id"] for img in data["images"]])
                self._next_ann = max([self._next_ann] + [1 + a["id"] for a in data["annotations"]])
                if i == len(shards) - 1 and len(data["images"]) < shard_images:
                    self._shard = i
                    self._take(data)  # the open shard: go on filling it
                else:
                    self._closed += len(data["images"])
            self.path = self._shard_path(self._shard)
        else:
            self.path = os.path.join(directory, ANNOTATIONS)
            if os.path.exists(self.path):
                self._take(load_json(self.path))
            self._next_image = 1 + max((i["id"] for i in self._images.values()), default=0)
            self._next_ann = 1 + max((a["id"] for v in self._anns.values() for a in v), default=0)

    def _shard_path(self, k: int) -> str:
        return os.path.join(self.directory, SHARDS, f"annotations-{k:06d}.json")

    def _take(self, data: dict[str, Any]) -> None:
        for img in data["images"]:
            self._images[img["sag"]["frame_id"]] = img
        by_id = {img["id"]: fid for fid, img in self._images.items()}
        for ann in data["annotations"]:
            self._anns.setdefault(by_id[ann["image_id"]], []).append(ann)

    def __len__(self) -> int:
        """Images written (in a sharded directory, a frame id written again in a later shard
        counts twice here and once in :func:`load_dataset`)."""
        return self._closed + len(self._images)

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
        if self.shard_images and not self._images:
            return  # no empty shard files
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
        if self.shard_images and len(self._images) >= self.shard_images:  # close it, open the next
            self._closed += len(self._images)
            self._images, self._anns = {}, {}
            self._shard += 1
            self.path = self._shard_path(self._shard)


def encode_rle_bytes(rle: dict[str, Any]) -> dict[str, Any]:
    """The RLE with ``counts`` as bytes, as pycocotools' C functions want it."""
    counts = rle["counts"]
    return {"size": rle["size"], "counts": counts.encode("ascii") if isinstance(counts, str) else counts}


def load_json(path: str) -> dict[str, Any]:
    """The raw annotations JSON."""
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def shard_paths(directory: str) -> list[str]:
    """The shard files of a sharded writer's directory, in order (empty for a one-file one)."""
    d = os.path.join(directory, SHARDS)
    if not os.path.isdir(d):
        return []
    return [os.path.join(d, n) for n in sorted(os.listdir(d)) if n.startswith("annotations-") and n.endswith(".json")]


def has_dataset(directory: str) -> bool:
    """Whether ``directory`` holds a writer's dataset (one file or shards)."""
    return os.path.exists(os.path.join(directory, ANNOTATIONS)) or bool(shard_paths(directory))


def load_dataset(directory: str) -> dict[str, Any]:
    """The COCO dict of a writer's directory: its ``annotations.json``, or its shards joined
    (a frame id in a later shard replaces the earlier image and its annotations)."""
    shards = shard_paths(directory)
    if not shards:
        return load_json(os.path.join(directory, ANNOTATIONS))
    images: dict[str, dict[str, Any]] = {}
    anns: dict[str, list[dict[str, Any]]] = {}
    for path in shards:
        data = load_json(path)
        by_id = {img["id"]: img["sag"]["frame_id"] for img in data["images"]}
        for img in data["images"]:
            images[img["sag"]["frame_id"]] = img
            anns[img["sag"]["frame_id"]] = []
        for a in data["annotations"]:
            anns[by_id[a["image_id"]]].append(a)
    return {
        "info": {"description": "SaG self-labelled instances"},
        "categories": [CATEGORY],
        "images": sorted(images.values(), key=lambda i: i["id"]),
        "annotations": sorted((a for v in anns.values() for a in v), key=lambda a: a["id"]),
    }


def load_coco(path: str) -> COCO:
    """A pycocotools ``COCO`` of a writer's directory (one file or shards) or of an annotations file."""
    if not os.path.isdir(path):
        return COCO(path)
    coco = COCO()
    coco.dataset = load_dataset(path)
    coco.createIndex()
    return coco
