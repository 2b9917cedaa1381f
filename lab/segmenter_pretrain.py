"""The initial segmenter: Mask R-CNN trained from scratch on simulated toy-block scenes.

The paper fine-tunes a segmenter pretrained on another domain; no weights can be downloaded
here, so the stand-in is a Mask R-CNN (``resnet18_fpn_small``: FPN strides 4-32, anchors
8-128 px, for 10-50 px objects) trained on the simulator's masks of random toy-block scenes,
another domain than the novel objects it is later fine-tuned on.

``sag labeler pretrain --out DIR [--minutes M]`` renders the training scenes once
(``DIR/datasets/train``, a COCO folder) and a development set drawn the same way with another
seed (never the committed test scenes), then trains with SGD and a cosine schedule over
``iterations``. Every ``checkpoint_every`` iterations the whole training state (weights,
optimizer, schedule, iteration) goes to ``DIR/state.pt``; a rerun resumes from it, so the
training may be spread over several runs (``--minutes`` bounds one). A rerun must use the
recipe of ``DIR/pretrain.json``, except that ``iterations`` may change during the warm-up
(which does not depend on it). Every ``eval_every``
iterations the development set is scored (COCO mask AP): ``DIR/curve.json`` and ``curve.png``.
At the last iteration ``DIR/initial.pt`` (the segmenter, the checkpoint format of
:func:`sag.maskrcnn.save_checkpoint`) is written; ``--export FILE`` writes the model as it is at
the end of every run in half precision with its ``.sha256`` for committing (its meta:
``iterations`` of ``of``). Batches are drawn from ``(seed, iteration)``,
so an interrupted run continues with the batches it would have seen.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import sys
import time
import typing
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from sag.cli_common import check_and_exit, parse_field_changes, resolve, role_parser
from sag.sections.env import ObjectSet

log = logging.getLogger(__name__)

#: ``object_sets`` name of the novel objects' train split (ids 000-799): not the initial
#: segmenter's domain but the supervised ceiling of fine-tuning (the simulator's masks of novel
#: objects in many scenes; the test scenes hold the test split, ids 800-999)
NOVEL_TRAIN = "novel-train"


@dataclass(frozen=True)
class PretrainConfig:
    """Sizes and the recipe of the initial segmenter (defaults: about 85 min on 2 cores).

    Attributes:
        scenes: training scenes (random toy-block scenes, simulator masks).
        dev_scenes: development scenes for the curve (same distribution, another seed).
        min_objects / max_objects: objects per scene, uniform (the test sets hold 10 and 18).
        layouts: scene layouts, uniform.
        object_sets: object sets, uniform per scene (``toy-blocks``; ``vpg-blocks`` adds VPG's
            eight blocks, up to 10 cm long, which Stage III's clutter trials drop;
            ``novel-train`` the novel objects' train split, for the supervised ceiling of
            fine-tuning only: :data:`NOVEL_TRAIN`).
        init_from: a segmenter checkpoint (``sag.maskrcnn.save_checkpoint``) whose weights the
            model starts from instead of random ones: a second phase of the same toy-block
            pretraining (its variant and sizes must be this recipe's); the optimizer and the
            schedule start afresh. Empty: from scratch.
        iterations: SGD iterations in all (across runs).
        batch: images per iteration.
        lr / momentum / weight_decay: SGD; the learning rate follows a cosine from ``lr`` to 0
            after a linear warm-up of ``warmup`` iterations from lr / 1000.
        flip: random horizontal and vertical flips of each training image.
        min_size: the model's resize (the 640 x 480 camera -> 320 x 240 at 240).
        proposals / roi_batch / detections: see :func:`sag.maskrcnn.build_model`.
        min_mask_px: training masks smaller than this (hidden objects) are dropped.
        checkpoint_every / eval_every: iterations between state saves / development scores.
        seed: every random choice (scenes: seed; development scenes: seed + 1).
    """

    variant: str = "resnet18_fpn_small"
    scenes: int = 400
    dev_scenes: int = 24
    min_objects: int = 4
    max_objects: int = 20
    layouts: tuple[str, ...] = ("random", "pile", "scattered")
    object_sets: tuple[str, ...] = ("toy-blocks",)
    init_from: str = ""
    iterations: int = 2400
    batch: int = 2
    lr: float = 0.02
    momentum: float = 0.9
    weight_decay: float = 1e-4
    warmup: int = 200
    flip: bool = True
    min_size: int = 240
    proposals: int = 500
    roi_batch: int = 128
    detections: int = 50
    min_mask_px: int = 20
    clip_grad: float = 10.0
    checkpoint_every: int = 50
    eval_every: int = 200
    seed: int = 0


QUICK = PretrainConfig(scenes=4, dev_scenes=2, iterations=4, checkpoint_every=2, eval_every=2, warmup=1, proposals=100)


def parse_changes(changes: list[str]) -> dict[str, Any]:
    """``["iterations=4000", "layouts=pile,random"]`` -> typed PretrainConfig fields."""
    return parse_field_changes(PretrainConfig(), changes)


def lr_factor(it: int, pcfg: PretrainConfig) -> float:
    """The schedule at iteration ``it`` (0-based): linear warm-up, then a cosine to 0."""
    if it < pcfg.warmup:
        return 1e-3 + (1 - 1e-3) * it / max(1, pcfg.warmup)
    span = max(1, pcfg.iterations - pcfg.warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (it - pcfg.warmup) / span)))


def render_dataset(coco_dir: Path, n: int, seed: int, pcfg: PretrainConfig, config: str | None) -> int:
    """``n`` random toy-block scenes with the simulator's masks into a COCO folder; returns
    the images written (skipped when the folder is complete)."""
    from actors.sim.env import SagEnv
    from lab.evaluation.common import env_config
    from sag.coco import ANNOTATIONS, CocoWriter
    from sag.types import Stage

    done = coco_dir / "complete.json"
    if done.exists():
        return int(json.loads(done.read_text())["images"])
    rng = np.random.default_rng(seed)
    writer = CocoWriter(str(coco_dir), flush_every=10**9)
    cfg = env_config(
        config, object_set="toy-blocks", num_objects=10, layout="random", segmenter="ground-truth",
        merge_prob=0.0, split_prob=0.0,
    )  # fmt: skip
    env = SagEnv(cfg, seed=seed, actor_id=f"pretrain-{seed}")
    images = 0
    try:
        for i in range(n):
            changes = {
                "num_objects": int(rng.integers(pcfg.min_objects, pcfg.max_objects + 1)),
                "layout": str(rng.choice(list(pcfg.layouts))),
            }
            if pcfg.object_sets != ("toy-blocks",):  # the toy-only recipe's draws stay as they were
                chosen = str(rng.choice(list(pcfg.object_sets)))
                changes["object_set"] = chosen
                if chosen == NOVEL_TRAIN:
                    changes.update(object_set="novel", novel_split="train")
            env.cfg = dataclasses.replace(env.cfg, **changes)
            obs = env.reset(Stage.SINGULATION)
            masks = [m for m in (obs.seg == int(k) for k in obs.object_ids) if m.sum() >= pcfg.min_mask_px]
            if masks:
                writer.add(f"scene-{seed}-{i:04d}", obs.rgb, masks, ["simulator"] * len(masks))
                images += 1
    finally:
        env.close()
        writer.flush()
    if not (coco_dir / ANNOTATIONS).exists():
        raise RuntimeError(f"no scene of {coco_dir} held an object")
    done.write_text(json.dumps({"images": images, "seed": seed}))
    return images


def _flip(img, target, rng: np.random.Generator):
    """Random horizontal / vertical flips of a ``(3, H, W)`` image and its boxes and masks."""
    h, w = img.shape[1:]
    boxes, masks = target["boxes"].clone(), target["masks"]
    if rng.random() < 0.5:
        img, masks = img.flip(2), masks.flip(2)
        boxes[:, [0, 2]] = w - boxes[:, [2, 0]]
    if rng.random() < 0.5:
        img, masks = img.flip(1), masks.flip(1)
        boxes[:, [1, 3]] = h - boxes[:, [3, 1]]
    return img, {**target, "boxes": boxes, "masks": masks}


def dev_frames(coco_dir: Path) -> list[dict[str, Any]]:
    """The development scenes as ``lab.evaluation.segmentation.score`` frames (RGB + masks)."""
    from sag.maskrcnn import CocoDataset

    data = CocoDataset(str(coco_dir))
    out = []
    for i in range(len(data)):
        img, target = data[i]
        rgb = (img.permute(1, 2, 0).numpy() * 255.0 + 0.5).astype(np.uint8)
        out.append({"rgb": rgb, "gt": [m.numpy().astype(bool) for m in target["masks"]]})
    return out


def score_dev(model, frames: list[dict[str, Any]], device: str) -> dict[str, Any]:
    """COCO mask AP (and P/R/F at score 0.5) of ``model`` on the development frames."""
    from lab.evaluation.segmentation import score
    from sag.maskrcnn import Segmenter

    seg = Segmenter(model, device, 0.05)
    preds = []
    for f in frames:
        masks, scores = seg.predict_with_scores(f["rgb"])
        preds.append((list(masks), [float(s) for s in scores]))
    model.train()
    return score(frames, preds, 0.5)


def plot_curve(curve: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    its = [c["iteration"] for c in curve]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for key, label in (("AP50", "AP50"), ("AP75", "AP75"), ("AP", "AP50:95")):
        ax[0].plot(its, [100 * c["ap"][key] for c in curve], marker="o", label=label)
    ax[0].set(xlabel="iteration", ylabel="mask AP (%)", title="development scenes", ylim=(0, 100))
    ax[0].grid(alpha=0.3)
    ax[0].legend()
    ax[1].plot([c["hours"] for c in curve], [100 * c["ap"]["AP"] for c in curve], marker="o")
    ax[1].set(xlabel="training wall time (h)", ylabel="mask AP50:95 (%)", title="against wall time", ylim=(0, 100))
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def pretrain(
    out: Path, pcfg: PretrainConfig, minutes: float, config: str | None, device: str, export: str | None
) -> dict[str, Any]:
    """Train (or resume) the initial segmenter; returns a summary of this run."""
    import torch

    from sag.integrity import write_sha256
    from sag.maskrcnn import CocoDataset, build_model, save_checkpoint, sgd_step

    out.mkdir(parents=True, exist_ok=True)
    state_path, curve_path = out / "state.pt", out / "curve.json"
    state = torch.load(state_path, map_location=device, weights_only=True) if state_path.exists() else None
    cfg_path = out / "pretrain.json"
    want = json.loads(json.dumps(asdict(pcfg)))
    if cfg_path.exists():
        stored = json.loads(cfg_path.read_text())
        if stored != want:
            done = int(state["iteration"]) if state is not None else 0
            if {k for k in want if stored.get(k) != want[k]} == {"iterations"} and done < pcfg.warmup:
                # still in the warm-up, which does not depend on the total: the run so far is the
                # one a fresh run with the new total would have made
                log.warning("iterations %d -> %d during the warm-up", stored["iterations"], pcfg.iterations)
                cfg_path.write_text(json.dumps(want, indent=2))
            else:
                raise ValueError(f"{cfg_path} holds another recipe: {stored}; use another --out or the same --exp")
    else:
        cfg_path.write_text(json.dumps(want, indent=2))
    t_render = time.perf_counter()
    n_train = render_dataset(out / "datasets" / "train", pcfg.scenes, pcfg.seed, pcfg, config)
    n_dev = render_dataset(out / "datasets" / "dev", pcfg.dev_scenes, pcfg.seed + 1, pcfg, config)
    log.info("datasets: %d train, %d development images (%.0f s)", n_train, n_dev, time.perf_counter() - t_render)
    data = CocoDataset(str(out / "datasets" / "train"))
    frames = dev_frames(out / "datasets" / "dev")

    torch.manual_seed(pcfg.seed)
    model = build_model(
        pcfg.variant, 2, pcfg.min_size, pcfg.min_size * 4 // 3, pcfg.detections, pcfg.proposals, pcfg.roi_batch
    ).to(device)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.SGD(params, lr=pcfg.lr, momentum=pcfg.momentum, weight_decay=pcfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda it: lr_factor(it, pcfg))
    it, trained_s = 0, 0.0
    if state is None and pcfg.init_from:
        start = torch.load(pcfg.init_from, map_location=device, weights_only=True)
        meta0 = start["meta"]
        mine = {"variant": pcfg.variant, "min_size": pcfg.min_size, "num_classes": 2}
        if {k: meta0.get(k) for k in mine} != mine:
            raise ValueError(f"init_from {pcfg.init_from} is {meta0}, not this recipe's {mine}")
        model.load_state_dict(start["state_dict"])  # a half-precision export is copied into float weights
        log.info("weights from %s (%s iterations)", pcfg.init_from, meta0.get("iterations"))
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["schedule"])
        it, trained_s = int(state["iteration"]), float(state["seconds"])
        log.info("resumed at iteration %d (%.1f min trained)", it, trained_s / 60)
        state = None  # the tensors live in the model and the optimizer now
    curve: list[dict[str, Any]] = json.loads(curve_path.read_text()) if curve_path.exists() else []

    def save_state() -> None:
        tmp = state_path.with_suffix(".tmp")
        torch.save(
            {
                "model": model.state_dict(),
                "optimizer": opt.state_dict(),
                "schedule": sched.state_dict(),
                "iteration": it,
                "seconds": trained_s,
            },
            tmp,
        )
        os.replace(tmp, state_path)

    def record() -> None:
        t = time.perf_counter()
        res = score_dev(model, frames, device)
        curve.append(
            {
                "iteration": it,
                "hours": round(trained_s / 3600, 4),
                **res,
                "eval_seconds": round(time.perf_counter() - t, 1),
            }
        )
        tmp = curve_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(curve, indent=1, default=float))
        os.replace(tmp, curve_path)
        plot_curve(curve, out / "curve.png")
        ap = res["ap"]
        log.info(
            "iteration %d: development AP50 %.1f AP75 %.1f AP50:95 %.1f",
            it,
            100 * ap["AP50"],
            100 * ap["AP75"],
            100 * ap["AP"],
        )

    start_it, deadline = it, time.monotonic() + minutes * 60 if minutes > 0 else math.inf
    model.train()
    skipped, recent = 0, []
    while it < pcfg.iterations:  # at least one iteration per run, then the budget is checked
        t = time.perf_counter()
        rng = np.random.default_rng([pcfg.seed, it])
        batch = [data[int(i)] for i in rng.choice(len(data), size=min(pcfg.batch, len(data)), replace=False)]
        if pcfg.flip:
            batch = [_flip(img, tg, rng) for img, tg in batch]
        images = [b[0].to(device) for b in batch]
        targets = [{k: v.to(device) for k, v in b[1].items()} for b in batch]
        parts = sgd_step(model, opt, sched, params, images, targets, pcfg.clip_grad)
        it += 1
        trained_s += time.perf_counter() - t
        if parts is None:
            skipped += 1
            log.warning("iteration %d: non-finite loss, step skipped", it)
            if skipped > 10:
                raise RuntimeError("Mask R-CNN training diverged (10 non-finite losses); lower the lr")
        else:
            recent.append(sum(parts.values()))
        if it % 10 == 0 and recent:
            log.info(
                "iteration %d/%d loss %.4f lr %.5f (%.2f s/it)",
                it,
                pcfg.iterations,
                float(np.mean(recent)),
                opt.param_groups[0]["lr"],
                trained_s / max(1, it),
            )
            recent = []
        if it % pcfg.checkpoint_every == 0 or it == pcfg.iterations:
            save_state()
        if it % pcfg.eval_every == 0 or it == pcfg.iterations:
            record()
        if time.monotonic() >= deadline:
            break
    save_state()
    summary: dict[str, Any] = {
        "iterations_this_run": it - start_it,
        "iteration": it,
        "of": pcfg.iterations,
        "training_minutes": round(trained_s / 60, 1),
        "train_images": n_train,
        "dev_images": n_dev,
    }
    meta = {
        "variant": pcfg.variant,
        "num_classes": 2,
        "min_size": pcfg.min_size,
        "max_size": pcfg.min_size * 4 // 3,
        "detections": pcfg.detections,
        "iterations": it,
        "of": pcfg.iterations,
        "proposals": pcfg.proposals,
        "trainable": "all",
        "roi_batch": pcfg.roi_batch,
        "images": n_train,
        "object_sets": ",".join(pcfg.object_sets),
        "init_from": pcfg.init_from,
        "final_loss": float("nan"),  # curve.json holds the figures
    }
    if it >= pcfg.iterations:
        save_checkpoint(model, str(out / "initial.pt"), meta)
        summary["checkpoint"] = str(out / "initial.pt")
    if export:  # also after a partial run: meta says how far (iterations of "of")
        Path(export).parent.mkdir(parents=True, exist_ok=True)
        save_checkpoint(model, export, meta, half=True)
        write_sha256(export)
        summary["exported"] = export
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """``sag labeler pretrain``: train (or resume) the initial segmenter."""
    p = role_parser(
        "sag labeler pretrain",
        "Train the initial Mask R-CNN from scratch on simulated toy-block scenes (resumable; "
        "a development-set curve as it trains).",
    )
    p.add_argument(
        "--out", default="runs/segmenter", help="output folder (state, datasets, curve; default runs/segmenter)"
    )
    p.add_argument(
        "--minutes", type=float, default=0.0, help="stop this run after M minutes of training (0: run to the end)"
    )
    p.add_argument(
        "--export", default="", help="at the end, also write the segmenter in half precision here, with .sha256"
    )
    p.add_argument("--device", default="cpu", help="torch device")
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--quick", action="store_true", help="a tiny version (a smoke test)")
    p.add_argument(
        "--exp",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a field of PretrainConfig (repeatable)",
    )
    args = p.parse_args(argv)
    resolve(args)
    check_and_exit(args, "labeler")
    import torch

    torch.set_num_threads(args.threads)
    try:
        changes = parse_changes(args.exp)
    except ValueError as e:
        p.error(str(e))
    if args.minutes < 0:
        p.error("--minutes must be >= 0")
    pcfg = dataclasses.replace(QUICK if args.quick else PretrainConfig(), **changes)
    # novel: the held-out domain; novel-train (its train split) only for the supervised ceiling
    known = tuple(o for o in typing.get_args(ObjectSet) if o != "novel") + (NOVEL_TRAIN,)
    if not pcfg.object_sets or any(o not in known for o in pcfg.object_sets):
        p.error(f"object_sets must name some of {', '.join(known)}, not {','.join(pcfg.object_sets)!r}")
    if pcfg.init_from and not Path(pcfg.init_from).is_file():
        p.error(f"init_from {pcfg.init_from}: no such file")
    try:
        summary = pretrain(Path(args.out), pcfg, args.minutes, args.config, args.device, args.export or None)
    except ValueError as e:  # another recipe in --out, an empty dataset: a usage error, not a crash
        print(f"sag labeler pretrain: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0
