"""The paper's segmentation comparison (section 5.3, Table "uois") end to end, on a CPU.

``sag labeler experiment --out DIR`` runs every step below and can be rerun: a step whose
output exists is skipped, so an interrupted run resumes. Steps 2-4 run first (they need no
segmenter; ``--until label`` stops there), then 1, 5 and 6.

1. **Initial segmenter** (``initial.pt``): ``initial`` (a checkpoint of ``sag labeler
   pretrain``), or else a Mask R-CNN trained here from scratch (no downloadable weights) on
   the simulator's masks of ``pretrain_scenes`` random toy-block scenes: the source domain,
   as the paper's segmenter was trained on synthetic data.
2. **Frame pairs** (``pairs/``): ``episodes`` episodes on *novel* objects of the train split
   (ids 000-799), the target domain: Stage III episodes by default (``episode_stage``, the
   paper's: push while d(G) > 0, grasp once singulated, so grasp labels, the removed object,
   appear), the scripted heuristic acting, ``random_push`` of the pushes uniformly random;
   every pair the actors would queue in Redis, written as wire-encoded
   :class:`sag.types.FramePair` files.  The held-out test scenes use ids 800-999.
3. **Classifier** (``classifier.pt``): the single-object-motion classifier (OPF) trained on
   the simulator's "exactly one object moved" labels of the first ``classifier_episodes``
   episodes (precision, recall, ROC AUC and confusion matrix on a held-out split in
   ``classifier.json``); those episodes are not labelled.
4. **Labels**, one COCO dataset per variant, from the pairs of the other episodes and the same flow:
   ``sag`` (classifier filter on, the paper's SaG), ``sag-noopf`` (filter off), ``sag-push``
   (SaG's push labels only: the paper's "SaG push"), ``sag-grasp`` (its grasp labels only: not
   the paper's, a measure of what the best label source alone does),
   ``sag-carried`` (SaG plus the masks carried forward, this project's extension) and
   ``sbi`` (the frame-difference baseline), and two ceilings on the images ``sag`` labels:
   ``oracle-sag`` (the simulator's mask of each object SaG labelled, in place of SaG's mask:
   what perfect label precision would give) and ``oracle`` (the simulator's masks of every
   visible object: what perfect precision and coverage would give); push masks from the pushed
   object's rigid motion (``labeler.push_label: rigid``, the default), and ``sag-ncut``, scored
   but not fine-tuned on, with the paper's flow + normalized-cut push masks.  Label quality per
   variant: accepted pairs, masks, and IoU of each push/grasp mask with the simulator's mask of
   the moved object (a ceiling's IoU against the moved object is not a label quality: ``oracle``
   labels every object).
5. **Fine-tuning** (``<variant>.pt``): each dataset fine-tunes the initial segmenter with
   the paper's SGD (lr 0.0005, momentum 0.9, weight decay 1e-4), the same iterations.
6. **Evaluation** (``segmentation.json`` / ``.md``): ``sag eval segmentation`` of the
   initial segmenter and the fine-tuned ones on the held-out novel-object scenes
   (and the toy-block ones), ground truth from the simulator.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from sag.cli_common import check_and_exit, parse_field_changes, resolve, role_parser
from sag.config import Config

log = logging.getLogger(__name__)

#: ceilings, not methods: the images SaG labels, with the simulator's masks in place of its labels
#: (``oracle-sag``: of the objects SaG labelled; ``oracle``: of every visible object)
CEILINGS = ("oracle-sag", "oracle")
VARIANTS = ("sag", "sag-noopf", "sag-push", "sag-grasp", "sag-carried", "sbi") + CEILINGS
#: label sets scored for label quality but not fine-tuned on: ``sag-ncut``, SaG with the paper's
#: flow + normalized-cut push masks (``labeler.push_label: ncut``) instead of the configured ones
LABEL_ONLY = ("sag-ncut",)


@dataclass(frozen=True)
class ExperimentConfig:
    """Sizes of the experiment (defaults: about 40 minutes on 2 cores).

    Attributes:
        pretrain_scenes: toy-block scenes (simulator masks) for the initial segmenter.
        pretrain_iterations: its training iterations (from scratch).
        pretrain_lr: its SGD learning rate (from scratch needs more than the paper's 0.0005;
            0.01 diverged with batch 2).
        episodes: novel-object episodes (the first ``classifier_episodes`` train the
            classifier, the others are labelled).
        pushes_per_episode: primitives (pushes and grasps) per episode.
        episode_stage: ``coordination`` (Stage III: pushes and grasps, the paper's) or
            ``singulation`` (pushes only).
        ignore_unlabelled: write the objects a labelled image carries no label for as COCO
            ``iscrowd`` regions, which fine-tuning ignores instead of teaching them as
            background (``labeler.masks.unlabelled_objects``).
        num_objects: novel objects per episode (the paper's default novel scene: 8).
        novel_split: the novel ids the episodes draw from: ``train`` (000-799) or ``pool``
            (000-039, the objects of the ``seen-8`` / ``seen-15`` test scenes: the paper's
            protocol, where the test objects are the ones the robot interacted with).
        random_push: fraction of pushes drawn uniformly at random instead of the heuristic.
        classifier_episodes: the first this many episodes train the classifier only.
        finetune_iterations: fine-tuning iterations per variant (paper: 150-250).
        finetune_variants: the label variants fine-tuned and scored (every one of ``VARIANTS``
            by default; fewer to spend a larger budget, e.g. ``labeler.maskrcnn_batch_size``,
            on some).
        scene_sets: the test scene sets of the evaluation.
        min_size: Mask R-CNN's input resize (shorter side); 240 halves 640 x 480.
        proposals: RPN proposals kept while training (torchvision: 2000).
        roi_batch: RoIs per image for the heads while training (torchvision: 512).
        finetune_trainable: what fine-tuning trains: ``mask_head`` or ``all`` (the paper's;
            with one self-label per image it taught the detector that the other objects are
            background, see BENCHMARKS.md).
        initial: an initial segmenter trained by ``sag labeler pretrain`` (its ``.sha256``
            checked); step 1 then uses it instead of training one here.
        seed: every random choice.
    """

    pretrain_scenes: int = 80
    pretrain_iterations: int = 600
    pretrain_lr: float = 0.005
    episodes: int = 60
    pushes_per_episode: int = 12
    episode_stage: str = "coordination"
    ignore_unlabelled: bool = True
    num_objects: int = 8
    novel_split: str = "train"
    random_push: float = 0.3
    classifier_episodes: int = 20
    finetune_iterations: int = 200
    finetune_variants: tuple[str, ...] = VARIANTS
    scene_sets: tuple[str, ...] = ("novel-8", "novel-15", "toy-10", "toy-18")
    min_size: int = 240
    proposals: int = 500
    roi_batch: int = 128
    finetune_trainable: str = "mask_head"
    initial: str = ""
    seed: int = 0


QUICK = ExperimentConfig(
    pretrain_scenes=4,
    pretrain_iterations=2,
    episodes=5,
    pushes_per_episode=3,
    num_objects=4,
    classifier_episodes=3,
    finetune_iterations=1,
    scene_sets=("novel-8",),
    proposals=100,
    roi_batch=32,
)


def parse_changes(changes: list[str]) -> dict[str, Any]:
    """``["episodes=80", "scene_sets=novel-8,toy-10"]`` -> typed ExperimentConfig fields."""
    out = parse_field_changes(ExperimentConfig(), changes)
    if out.get("episode_stage", "coordination") not in ("coordination", "singulation"):
        raise ValueError(f"episode_stage is coordination or singulation, got {out['episode_stage']!r}")
    unknown = set(out.get("finetune_variants", ())) - set(VARIANTS)
    if unknown:
        raise ValueError(f"finetune_variants: unknown {sorted(unknown)}; known: {', '.join(VARIANTS)}")
    if out.get("novel_split", "train") not in ("train", "pool"):
        raise ValueError(
            f"novel_split must be train or pool (test ids are never trained on), not {out['novel_split']!r}"
        )
    return out


def _env(object_set: str, num_objects: int, layout: str, config: str | None, novel_split: str = "train"):
    from lab.evaluation.common import env_config

    return env_config(
        config,
        object_set=object_set,
        novel_split=novel_split,
        num_objects=num_objects,
        layout=layout,
        segmenter="ground-truth",
        merge_prob=0.0,
        split_prob=0.0,
    )


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=float))
    os.replace(tmp, path)


def _mrcnn_cfg(lcfg, xcfg: ExperimentConfig, **changes):
    return replace(
        lcfg,
        maskrcnn_variant="mobilenet_v3_fpn",
        maskrcnn_min_size=xcfg.min_size,
        maskrcnn_max_size=xcfg.min_size * 4 // 3,
        maskrcnn_proposals=xcfg.proposals,
        maskrcnn_roi_batch=xcfg.roi_batch,
        maskrcnn_detections=30,
        **changes,
    )


# ---------------------------------------------------------------- 1. initial segmenter
def pretrain(out: Path, lcfg, xcfg: ExperimentConfig, config: str | None, device: str) -> dict[str, Any]:
    """Simulator-labelled toy-block scenes -> ``initial.pt`` trained from scratch."""
    from actors.sim.env import SagEnv
    from sag.coco import CocoWriter
    from sag.maskrcnn import finetune
    from sag.types import Stage

    ckpt = out / "initial.pt"
    coco_dir = out / "datasets" / "pretrain"
    if ckpt.exists():
        return {"checkpoint": str(ckpt), "skipped": True}
    if xcfg.initial:
        from sag.integrity import verified_bytes

        tmp = ckpt.with_suffix(".tmp")
        tmp.write_bytes(verified_bytes(xcfg.initial))
        os.replace(tmp, ckpt)
        return {"checkpoint": str(ckpt), "from": xcfg.initial}
    rng = np.random.default_rng(xcfg.seed)
    writer = CocoWriter(str(coco_dir), flush_every=10**9)
    env = SagEnv(_env("toy-blocks", 10, "random", config), seed=xcfg.seed, actor_id="pretrain")
    try:
        for i in range(xcfg.pretrain_scenes):
            env.cfg = replace(
                env.cfg, num_objects=int(rng.integers(4, 16)), layout=str(rng.choice(["random", "pile", "scattered"]))
            )
            obs = env.reset(Stage.SINGULATION)
            masks = [m for m in (obs.seg == int(k) for k in obs.object_ids) if m.sum() >= 20]
            if masks:
                writer.add(f"pretrain-{i:04d}", obs.rgb, masks, ["simulator"] * len(masks))
    finally:
        env.close()
        writer.flush()
    res = finetune(
        str(coco_dir),
        _mrcnn_cfg(lcfg, xcfg, maskrcnn_iterations=xcfg.pretrain_iterations, maskrcnn_lr=xcfg.pretrain_lr),
        None,
        str(ckpt),
        device=device,
        seed=xcfg.seed,
    )
    return {
        "checkpoint": str(ckpt),
        "images": res["images"],
        "seconds": res["seconds"],
        "final_loss": res["losses"][-1],
    }


# ---------------------------------------------------------------- 2. frame pairs
def collect(out: Path, xcfg: ExperimentConfig, config: str | None) -> list[Path]:
    """Episodes on novel (train-split) objects (``episode_stage``); one wire-encoded FramePair
    file per primitive."""
    from actors.sim.env import SagEnv
    from actors.sim.policies import HeuristicPolicy, RandomPolicy
    from sag.types import PUSH, Stage
    from sag.wire import encode

    pairs_dir = out / "pairs"
    done = pairs_dir / "DONE"
    if done.exists():
        return sorted(pairs_dir.glob("*.sagmsg"))
    pairs_dir.mkdir(parents=True, exist_ok=True)
    cfg = _env("novel", xcfg.num_objects, "pile", config, xcfg.novel_split)
    rng = np.random.default_rng(xcfg.seed + 1)
    env = SagEnv(cfg, seed=xcfg.seed + 1, actor_id="exp")
    heuristic, rand = HeuristicPolicy(cfg), RandomPolicy(cfg)
    try:
        stage = Stage.COORDINATION if xcfg.episode_stage == "coordination" else Stage.SINGULATION
        for ep in range(xcfg.episodes):
            obs = env.reset(stage)
            for _ in range(xcfg.pushes_per_episode):
                random_push = obs.primitive == PUSH and rng.random() < xcfg.random_push
                pol = rand if random_push else heuristic
                r = env.step(pol.act(obs, stage, rng))
                pair = r.frame_pair
                path = pairs_dir / f"{pair.frame_id}.sagmsg"
                tmp = path.with_suffix(".tmp")
                tmp.write_bytes(encode(pair, compress=True))
                os.replace(tmp, path)
                obs = r.observation
                if r.done:
                    break
    finally:
        env.close()
    done.write_text("")
    return sorted(pairs_dir.glob("*.sagmsg"))


def _episode_of(path: Path) -> tuple[int, int]:
    """(episode, step) from ``<actor>-<episode>-<step>.sagmsg``."""
    _, ep, step = path.stem.rsplit("-", 2)
    return int(ep), int(step)


# ---------------------------------------------------------------- 3.-4. classifier and labels
#: the smallest visible part of an object the ``oracle`` ceiling labels (the pretraining's rule)
ORACLE_MIN_PX = 20


def _gt_masks(pair) -> list[np.ndarray]:
    """The simulator's mask of every object visible in I_t (at least :data:`ORACLE_MIN_PX`)."""
    masks = [pair.gt_seg_before == int(i) for i in pair.gt_ids]
    return [m for m in masks if int(m.sum()) >= ORACLE_MIN_PX]


def _gt_mask_of(gt: list[np.ndarray], mask: np.ndarray) -> np.ndarray:
    """Of the simulator's masks ``gt`` (:func:`_gt_masks`), the one ``mask`` overlaps most (IoU)."""
    from labeler.carry import mask_iou

    return max(gt, key=lambda g: mask_iou(mask.astype(bool), g), default=mask.astype(bool))


def label(out: Path, paths: list[Path], lcfg, xcfg: ExperimentConfig) -> dict[str, Any]:
    """Train the classifier on the first episodes, then write one COCO dataset per variant."""
    import torch

    from labeler.carry import CarryState
    from labeler.classifier import (
        ClassifierSample,
        features_from_pair,
        label_from_pair,
        load_classifier,
        save_classifier,
        train_classifier,
    )
    from sag.coco import CocoWriter
    from labeler.flow import compute_flow
    from labeler.pipeline import (
        CARRIED_SOURCE,
        frame_difference_mask,
        label_pair,
        mask_best_iou_vs_gt,
        mask_iou_vs_gt,
    )
    from labeler.masks import PUSH_SOURCE, unlabelled_objects
    from sag.types import GRASP, FramePair
    from sag.wire import decode

    summary_path = out / "labels.json"
    if summary_path.exists():
        return json.loads(summary_path.read_text())
    torch.manual_seed(xcfg.seed)
    paths = sorted(paths, key=_episode_of)

    def pairs_of(selected: list[Path]):  # one pair in memory at a time (a pair is ~6 MB)
        for path in selected:
            pair = decode(path.read_bytes(), FramePair)
            yield pair, compute_flow(pair.rgb_before, pair.rgb_after, lcfg.flow_method)

    # the classifier's episodes train it and nothing else: the labels come from the others, so
    # the filter never sees the simulator's answer for a pair it filters
    train = [p for p in paths if _episode_of(p)[0] < xcfg.classifier_episodes]
    labelled = [p for p in paths if _episode_of(p)[0] >= xcfg.classifier_episodes]
    samples = []
    for pair, flow in pairs_of(train):
        f_small, feats = features_from_pair(pair, flow, lcfg)
        samples.append(ClassifierSample(f_small, feats, label_from_pair(pair, lcfg.move_threshold_m)))
    clf_path = out / "classifier.pt"
    if clf_path.exists():
        clf, clf_metrics = load_classifier(str(clf_path)), json.loads((out / "classifier.json").read_text())
    else:
        clf, clf_metrics = train_classifier(samples, lcfg, seed=xcfg.seed)
        clf_metrics["positives"] = float(sum(s.label for s in samples))
        clf_metrics["samples"] = float(len(samples))
        save_classifier(clf, str(clf_path))
        _write_json(out / "classifier.json", clf_metrics)
    sets = VARIANTS + LABEL_ONLY
    writers = {v: CocoWriter(str(out / "datasets" / v), flush_every=10**9) for v in sets}
    stats = {
        v: {"pairs": len(labelled), "accepted": 0, "masks": 0, "iou": [], "best_iou": [], "by_source": {}} for v in sets
    }
    ncut = replace(lcfg, push_label="ncut", carry_forward=False)
    carry_on = CarryState(lcfg.carry_flow_threshold_px, lcfg.carry_max_moving_fraction, lcfg.carry_max_age)
    nocarry = replace(lcfg, carry_forward=False)
    for pair, flow in pairs_of(labelled):
        info = {"episode": pair.episode, "step": pair.step, "primitive": pair.action.primitive}
        with_opf = label_pair(pair, clf, lcfg, carry_on, flow=flow)  # SaG (+ carried)
        no_opf = label_pair(pair, None, nocarry, None, flow=flow)  # SaG without OPF
        sbi = frame_difference_mask(pair, lcfg)
        own = [(m, s) for m, s in zip(with_opf.masks, with_opf.sources) if s != CARRIED_SOURCE]
        gt = _gt_masks(pair) if own else []  # the ceilings' masks, once per pair
        paper = label_pair(pair, clf, ncut, None, flow=flow)  # the paper's normalized-cut push masks
        results = {
            "sag-ncut": list(zip(paper.masks, paper.sources)),
            "sag": own,
            "sag-push": [(m, s) for m, s in own if s == PUSH_SOURCE],  # the paper's "SaG push"
            "sag-grasp": [(m, s) for m, s in own if s == GRASP],  # not the paper's: grasp labels alone
            "sag-carried": list(zip(with_opf.masks, with_opf.sources)),
            "sag-noopf": list(zip(no_opf.masks, no_opf.sources)),
            "sbi": [(sbi, "sbi")] if sbi is not None else [],
            "oracle-sag": [(_gt_mask_of(gt, m), s) for m, s in own],
            "oracle": [(m, "oracle") for m in gt] if own else [],
        }
        for v, ms in results.items():
            if not ms:
                continue
            writers[v].add(
                pair.frame_id,
                pair.rgb_before,
                [m for m, _ in ms],
                [s for _, s in ms],
                dict(info, probability=with_opf.probability),
                ignore=unlabelled_objects(pair, [m for m, _ in ms], lcfg) if xcfg.ignore_unlabelled else None,
            )
            st = stats[v]
            st["accepted"] += 1
            st["masks"] += len(ms)
            scored = [(s, mask_iou_vs_gt(pair, m), mask_best_iou_vs_gt(pair, m)) for m, s in ms if s != CARRIED_SOURCE]
            st["iou"] += [x for _, x, _ in scored]
            st["best_iou"] += [b for _, _, b in scored]
            for s, x, b in scored:
                st["by_source"].setdefault(s, []).append((x, b))
    for w in writers.values():
        w.flush()
    interactions = {PUSH_SOURCE: 0, GRASP: 0}
    for p in labelled:
        interactions[decode(p.read_bytes(), FramePair).action.primitive] += 1
    for st in stats.values():
        ious = [x for x in st.pop("iou") if math.isfinite(x)]
        best = [x for x in st.pop("best_iou") if math.isfinite(x)]
        st["mean_iou"] = float(np.mean(ious)) if ious else math.nan
        st["mean_best_iou"] = float(np.mean(best)) if best else math.nan
        st["iou_above_0.5"] = float(np.mean([x > 0.5 for x in ious])) if ious else math.nan
        # per label source: accepted labels per interaction of that primitive and their IoU (the
        # issue's bar: mean IoU >= 0.8 with at least one accepted label per three interactions)
        by = {}
        for s, xs in sorted(st.pop("by_source").items()):
            xs = [(x, b) for x, b in xs if math.isfinite(x)]
            n = interactions.get(s, len(labelled))  # sbi: every pair
            by[s] = {
                "labels": len(xs),
                "interactions": n,
                "per_interaction": len(xs) / n if n else math.nan,
                "mean_iou": float(np.mean([x for x, _ in xs])) if xs else math.nan,
                "mean_best_iou": float(np.mean([b for _, b in xs])) if xs else math.nan,
            }
        st["by_source"] = by
        st["accepted_fraction"] = st["accepted"] / max(1, st["pairs"])
    summary = {"pairs": len(labelled), "classifier_pairs": len(train), "classifier": clf_metrics, "variants": stats}
    _write_json(summary_path, summary)
    return summary


# ---------------------------------------------------------------- 5.-6. fine-tune and evaluate
def finetune_all(out: Path, lcfg, xcfg: ExperimentConfig, device: str) -> dict[str, Any]:
    from sag.maskrcnn import CocoDataset, finetune

    done = {}
    for v in xcfg.finetune_variants:
        ckpt = out / f"{v}.pt"
        coco = out / "datasets" / v
        if ckpt.exists():
            done[v] = {"checkpoint": str(ckpt), "skipped": True}
            continue
        if len(CocoDataset(str(coco))) == 0:
            done[v] = {"checkpoint": None, "reason": "no labelled images"}
            continue
        res = finetune(
            str(coco),
            _mrcnn_cfg(
                lcfg, xcfg, maskrcnn_iterations=xcfg.finetune_iterations, maskrcnn_trainable=xcfg.finetune_trainable
            ),
            str(out / "initial.pt"),
            str(ckpt),
            device=device,
            seed=xcfg.seed,
        )
        done[v] = {
            "checkpoint": str(ckpt),
            "images": res["images"],
            "images_seen": res["images_seen"],
            "seconds": res["seconds"],
            "final_loss": res["losses"][-1],
        }
    return done


#: ``--until``: where a run may stop (frame pairs and labels need no segmenter, so they come
#: first: they can be made while ``sag labeler pretrain`` trains the initial segmenter)
UNTIL = ("label", "pretrain", "evaluate")


def run(
    out: Path,
    lcfg,
    xcfg: ExperimentConfig,
    config: str | None = None,
    device: str = "cpu",
    limit: int | None = None,
    until: str = "evaluate",
    export: str | None = None,
) -> dict[str, Any]:
    """Every step up to ``until``; returns (and writes to ``summary.json``) what each produced.

    ``export``: a folder that receives the initial and every fine-tuned segmenter in half
    precision with its ``.sha256`` (``<name>.pt``, for committing); the evaluation then scores
    those copies, so the committed files reproduce the table."""
    from lab.evaluation.output import write_all
    from lab.evaluation.segmentation import evaluate

    out.mkdir(parents=True, exist_ok=True)
    t0, times = time.perf_counter(), {}
    _write_json(out / "experiment.json", asdict(xcfg))
    steps: dict[str, Any] = {}
    paths = collect(out, xcfg, config)
    times["collect"] = time.perf_counter() - t0
    steps["labels"] = label(out, paths, lcfg, xcfg)
    times["label"] = time.perf_counter() - t0 - sum(times.values())
    (out / "labels.md").write_text(labels_table(steps["labels"]))
    if until == "label":
        steps["seconds"] = {k: round(v, 1) for k, v in times.items()}
        return steps
    steps["pretrain"] = pretrain(out, lcfg, xcfg, config, device)
    times["pretrain"] = time.perf_counter() - t0 - sum(times.values())
    if until == "pretrain":
        steps["seconds"] = {k: round(v, 1) for k, v in times.items()}
        return steps
    steps["finetune"] = finetune_all(out, lcfg, xcfg, device)
    times["finetune"] = time.perf_counter() - t0 - sum(times.values())
    ckpts = [f"initial={out / 'initial.pt'}"] + [
        f"{v}={r['checkpoint']}" for v, r in steps["finetune"].items() if r.get("checkpoint")
    ]
    if export:
        from sag.maskrcnn import export_half

        exported = []
        for spec in ckpts:
            name, path = spec.split("=", 1)
            dst = str(Path(export) / f"{name}.pt")
            export_half(path, dst)
            exported.append(f"{name}={dst}")
        ckpts, steps["exported"] = exported, exported
    result = evaluate(ckpts, list(xcfg.scene_sets), baselines=["components"], limit=limit, config=config, device=device)
    result["experiment"] = {"labels": steps["labels"], "config": asdict(xcfg)}
    steps["evaluation"] = write_all(result, None, out, "segmentation")
    times["evaluate"] = time.perf_counter() - t0 - sum(times.values())
    steps["seconds"] = {k: round(v, 1) for k, v in times.items()}
    _write_json(out / "summary.json", steps)
    return steps


def labels_table(summary: dict[str, Any]) -> str:
    """Label quality per variant (Markdown)."""
    c = summary["classifier"]
    lines = [
        f"Label quality on {summary['pairs']} novel-object frame pairs. IoU against the simulator's "
        "mask of the object that moved most (moved), and of the object the label overlaps best "
        "(best: is it one object's mask, whichever); carried masks not scored",
        "",
        "| labels | pairs labelled | masks | mean IoU (moved) | IoU (moved) > 0.5 | mean IoU (best) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    nan = float("nan")
    for v, st in summary["variants"].items():
        lines.append(
            f"| {v} | {st['accepted']} / {st['pairs']} | {st['masks']} | "
            f"{st['mean_iou']:.3f} | {100 * st['iou_above_0.5']:.1f} % | {st.get('mean_best_iou', nan):.3f} |"
        )
    lines += [
        "",
        "Per label source (bar: mean IoU >= 0.8, at least one accepted label per three interactions)",
        "",
        "| labels | source | accepted labels / interactions | per interaction | mean IoU (moved) | mean IoU (best) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for v, st in summary["variants"].items():
        for s, b in st.get("by_source", {}).items():
            lines.append(
                f"| {v} | {s} | {b['labels']} / {b['interactions']} | {b['per_interaction']:.2f} | "
                f"{b['mean_iou']:.3f} | {b.get('mean_best_iou', nan):.3f} |"
            )
    lines += [
        "",
        f"Classifier (OPF) trained on {summary.get('classifier_pairs', '?')} pairs of separate "
        f"episodes; on {int(c['n_val'])} held-out pairs of those: precision "
        f"{c['precision']:.3f}, recall {c['recall']:.3f}, ROC AUC {c['auc']:.3f}; confusion matrix "
        f"(positive = exactly one object moved): TP {int(c.get('tp', 0))}, FP {int(c.get('fp', 0))}, "
        f"TN {int(c.get('tn', 0))}, FN {int(c.get('fn', 0))}.",
    ]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- command line
def experiment(
    cfg: Config,
    out: str,
    device: str,
    quick: bool,
    limit: int,
    threads: int,
    finetune_iterations: int,
    changes: list[str],
    until: str = "evaluate",
    export: str = "",
) -> int:
    import torch

    torch.set_num_threads(threads)
    xcfg = QUICK if quick else ExperimentConfig(seed=cfg.run.seed)
    if finetune_iterations:
        xcfg = dataclasses.replace(xcfg, finetune_iterations=finetune_iterations)
    try:
        xcfg = dataclasses.replace(xcfg, **parse_changes(changes))
    except (TypeError, ValueError) as exc:
        print(f"sag labeler experiment: --exp: {exc}", file=sys.stderr)
        return 2
    steps = run(
        Path(out or "results/segmentation"),
        cfg.labeler,
        xcfg,
        device=device,
        limit=limit or None,
        until=until,
        export=export or None,
    )
    if "evaluation" in steps:
        print(Path(steps["evaluation"]["table"]).read_text())
    else:
        print(labels_table(steps["labels"]))
    print(f"steps (s): {steps['seconds']}; everything under {out or 'results/segmentation'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``sag labeler experiment``: the paper's segmentation comparison end to end."""
    p = role_parser(
        "sag labeler experiment",
        "The paper's segmentation comparison end to end: initial "
        "segmenter, frame pairs on novel objects, classifier, four label variants, four "
        "fine-tuned segmenters, sag eval segmentation.",
    )
    p.add_argument("--out", default="", help="output folder (default results/segmentation)")
    p.add_argument("--device", default="cpu", help="torch device")
    p.add_argument("--quick", action="store_true", help="a tiny version (a smoke test, minutes)")
    p.add_argument("--limit", type=int, default=0, help="first N test scenes of each set")
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument(
        "--finetune-iterations",
        type=int,
        default=0,
        help="fine-tuning iterations per variant (default 200; the paper: 150-250)",
    )
    p.add_argument(
        "--exp",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a field of ExperimentConfig (repeatable)",
    )
    p.add_argument(
        "--until",
        choices=UNTIL,
        default="evaluate",
        help="stop after this step: label (frame pairs, classifier, label sets), pretrain, evaluate (all)",
    )
    p.add_argument(
        "--export",
        default="",
        metavar="DIR",
        help="write the initial and the fine-tuned segmenters here in half precision with .sha256 "
        "(DIR/<name>.pt, for committing) and evaluate those copies",
    )
    args = p.parse_args(argv)
    cfg = resolve(args)
    check_and_exit(args, "labeler")
    return experiment(
        cfg,
        args.out,
        args.device,
        args.quick,
        args.limit,
        args.threads,
        args.finetune_iterations,
        args.exp,
        args.until,
        args.export,
    )
