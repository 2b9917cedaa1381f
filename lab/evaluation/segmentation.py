"""Segmentation evaluation (paper Table seg / section 5.3) on the committed test scenes.

Each scene of ``actors/testcases/segmentation-<set>.jsonl`` is loaded into a
:class:`~actors.sim.env.SagEnv` and rendered once; the ground truth is the simulator's
segmentation buffer, one mask per env object id (``seg == id``, empty masks dropped).
Methods:

* a Mask R-CNN checkpoint (``sag.maskrcnn.load_segmenter`` +
  ``predict_with_scores``): AP uses every mask with score >= ``score_thresh``; P/R/F
  those with score >= ``prf_thresh``;
* ``components``: connected components (8-connected) of the camera pixels higher than
  ``component_height`` above the table (the camera looks straight down, so height =
  ``camera_height_m - depth``), score 1.0 each: AP is not meaningful, P/R/F is.

Metrics: COCO mask AP50 / AP75 / AP50:95 over all images of a set
(``labeler.segmetrics.coco_mask_ap``); overlap and boundary P/R/F
(``overlap_prf``, ``boundary_prf``, Hungarian matching) per image, averaged over images; and
what became of each object at the P/R/F threshold (``object_errors``: good, loose, merged,
split, missed), summed over the set.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable

import numpy as np

from lab.evaluation.common import TESTCASES, env_config

SCENE_SETS = ("toy-10", "toy-18", "novel-8", "novel-15")
MIN_COMPONENT_PX = 50

Predict = Callable[[np.ndarray, np.ndarray], tuple[list[np.ndarray], list[float]]]


def scene_path(name: str) -> Path:
    p = Path(name)
    return p if p.suffix == ".jsonl" else TESTCASES / f"segmentation-{name}.jsonl"


def render_scenes(set_name: str, limit: int | None = None, env_cfg=None, seed: int = 0) -> list[dict[str, Any]]:
    """``[{"name", "rgb", "depth", "gt": [bool masks]}]`` for the scenes of one set."""
    from actors.sim.env import SagEnv
    from actors.sim.testcases import load_testcases
    from sag.types import Stage

    cases = load_testcases(scene_path(set_name))[:limit]
    cfg = env_cfg or env_config(None)
    env = SagEnv(cfg, seed=seed, actor_id="seg-eval")
    out = []
    try:
        for tc in cases:
            obs = env.reset(Stage.SINGULATION, tc)
            gt = [obs.seg == int(i) for i in obs.object_ids]
            out.append(
                {"name": tc.name, "rgb": obs.rgb.copy(), "depth": obs.depth.copy(), "gt": [m for m in gt if m.any()]}
            )
    finally:
        env.close()
    return out


def components_predict(cfg) -> Predict:
    """The connected-components baseline in camera space (scores 1.0)."""
    from scipy import ndimage

    def predict(rgb, depth):
        labels, n = ndimage.label((cfg.camera_height_m - depth) > cfg.component_height, structure=np.ones((3, 3), bool))
        masks = [labels == i for i in range(1, n + 1)]
        masks = [m for m in masks if m.sum() >= MIN_COMPONENT_PX]
        return masks, [1.0] * len(masks)

    return predict


def maskrcnn_predict(path: str, device: str, score_thresh: float) -> Predict:
    from sag.maskrcnn import load_segmenter, predict_with_scores

    seg = load_segmenter(path, device, score_thresh)

    def predict(rgb, depth):
        masks, scores = predict_with_scores(seg, rgb)
        return [m for m in masks], [float(s) for s in scores]

    return predict


def score(
    frames: list[dict[str, Any]], predictions: list[tuple[list[np.ndarray], list[float]]], prf_thresh: float = 0.0
) -> dict[str, Any]:
    """AP over the set and image-averaged overlap / boundary P/R/F."""
    from labeler.segmetrics import ERROR_KINDS, boundary_prf, coco_mask_ap, object_errors, overlap_prf

    gts = [f["gt"] for f in frames]
    ap = coco_mask_ap([(list(m), list(s)) for m, s in predictions], gts)
    over, bound = [], []
    errors = dict.fromkeys(ERROR_KINDS, 0)
    for (masks, scores), gt in zip(predictions, gts):
        kept = [m.astype(bool) for m, s in zip(masks, scores) if s >= prf_thresh]
        over.append(asdict(overlap_prf(kept, gt)))
        bound.append(asdict(boundary_prf(kept, gt)))
        for k, v in object_errors(kept, gt).items():
            errors[k] += v

    def mean(rows):
        return {k: float(np.mean([r[k] for r in rows])) if rows else 0.0 for k in ("precision", "recall", "f")}

    return {
        "images": len(frames),
        "objects": int(sum(len(g) for g in gts)),
        "predicted": int(sum(len(p[0]) for p in predictions)),
        "ap": ap,
        "overlap": mean(over),
        "boundary": mean(bound),
        "objects_by_kind": errors,
    }


def _named(spec: str) -> tuple[str, str]:
    if "=" in spec:
        name, path = spec.split("=", 1)
        return name, path
    return Path(spec).stem, spec


def evaluate(
    checkpoints: list[str],
    scene_sets: list[str],
    baselines: list[str] = (),
    limit: int | None = None,
    score_thresh: float = 0.05,
    prf_thresh: float = 0.5,
    config: str | None = None,
    device: str = "cpu",
) -> dict[str, Any]:
    from lab.evaluation.parallel import Progress

    cfg = env_config(config)
    t0 = time.perf_counter()
    frames = {s: render_scenes(s, limit, cfg) for s in scene_sets}
    methods: list[tuple[str, str, Predict, bool, float]] = []
    for b in baselines:
        methods.append((b, b, components_predict(cfg), False, 0.0))
    for spec in checkpoints:
        name, path = _named(spec)
        methods.append((name, path, maskrcnn_predict(path, device, score_thresh), True, prf_thresh))
    out = []
    for name, source, predict, meaningful, thresh in methods:
        per_set = {}
        bar = Progress(sum(len(v) for v in frames.values()), f"segmentation {name}")
        for s, fs in frames.items():
            preds = []
            for f in fs:
                preds.append(predict(f["rgb"], f["depth"]))
                bar.update()
            per_set[s] = score(fs, preds, thresh)
        out.append({"name": name, "source": source, "ap_meaningful": meaningful, "per_set": per_set})
    return {
        "kind": "segmentation",
        "scene_sets": list(scene_sets),
        "limit": limit,
        "score_thresh": score_thresh,
        "prf_thresh": prf_thresh,
        "config": config or "deploy/configs/cpu.yaml (default)",
        "seconds": round(time.perf_counter() - t0, 1),
        "methods": out,
    }
