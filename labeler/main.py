"""``sag labeler``: the labeler worker, and its offline commands.

* ``sag labeler [run]``: consume frame pairs from Redis, write masks (COCO) and ack;
* ``sag labeler train-classifier``: train the single-object-motion classifier on the
  samples the workers logged (simulator labels) and report precision, recall, ROC AUC;
* ``sag labeler finetune``: merge the workers' datasets and fine-tune Mask R-CNN;

``sag labeler experiment`` (the segmentation comparison end to end) is a tool, not the role:
:mod:`lab.segmentation_experiment`, which ``sag.cli`` dispatches to.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import sys
from pathlib import Path
from typing import Sequence

from sag.cli_common import check_and_exit, resolve, role_parser
from sag.config import Config

log = logging.getLogger("sag.labeler")


def labels_dir(cfg: Config) -> Path:
    return Path(cfg.labeler.output_dir) if cfg.labeler.output_dir else cfg.run.run_dir / "labels"


def run_worker(cfg: Config) -> int:
    from labeler.worker import LabelerMetrics, Worker
    from sag.role import role_process
    from sag.store import FrameStream

    consumer = cfg.labeler.consumer or f"{socket.gethostname()}-{os.getpid()}"
    with role_process(cfg, "labeler", consumer, bus=False) as rp:
        worker = Worker(
            cfg.labeler, FrameStream(cfg.redis, cfg.run.run_id), labels_dir(cfg), consumer, LabelerMetrics(rp.metrics)
        )
        try:
            worker.run(rp.stop)
        finally:
            worker.close()
    log.info("labeler %s stopped", consumer)
    return 0


def train_classifier(cfg: Config, out: str, as_json: str) -> int:
    from labeler.classifier import save_classifier, train_classifier as train
    from labeler.dataset import classifier_samples

    samples = classifier_samples(labels_dir(cfg))
    if len(samples) < 8:
        print(
            f"only {len(samples)} classifier samples under {labels_dir(cfg)}: run the cluster longer", file=sys.stderr
        )
        return 1
    model, metrics = train(samples, cfg.labeler, seed=cfg.run.seed)
    path = out or str(labels_dir(cfg) / "classifier.pt")
    save_classifier(model, path)
    print(f"{'samples':<12}{len(samples):>8}\n" + "".join(f"{k:<12}{v:>8.3f}\n" for k, v in metrics.items()))
    print(f"classifier written to {path}")
    if as_json:
        Path(as_json).write_text(json.dumps({"samples": len(samples), **metrics}, indent=2))
    return 0


def finetune(cfg: Config, out: str, init: str, sources: str, device: str, as_json: str) -> int:
    from labeler.dataset import merge
    from sag.maskrcnn import finetune as run_finetune

    merged = labels_dir(cfg) / "merged"
    n = merge(labels_dir(cfg), merged, tuple(sources.split(",")))
    if n == 0:
        print(f"no labelled images under {labels_dir(cfg)}", file=sys.stderr)
        return 1
    path = out or str(cfg.run.run_dir / "segmenter.pt")
    res = run_finetune(str(merged), cfg.labeler, init or None, path, device=device, seed=cfg.run.seed)
    losses = res.get("losses", [])
    print(
        f"fine-tuned {cfg.labeler.maskrcnn_variant} on {n} images for {len(losses)} iterations; "
        f"loss {losses[0]:.3f} -> {losses[-1]:.3f}; checkpoint {path}"
        if losses
        else f"checkpoint {path}"
    )
    if as_json:
        Path(as_json).write_text(json.dumps({"images": n, **{k: v for k, v in res.items()}}, indent=2, default=str))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = role_parser(
        "sag labeler",
        "Turn logged frame pairs into object masks (optical flow, single-object-motion "
        "classifier, normalized cut, motion cues), a COCO dataset and a fine-tuned Mask R-CNN.",
    )
    p.add_argument(
        "action",
        nargs="?",
        default="run",
        choices=["run", "train-classifier", "finetune"],
        help="run: the worker; train-classifier / finetune: offline steps on a run's labels "
        "(`sag labeler experiment --help`: the segmentation comparison)",
    )
    p.add_argument("--out", default="", help="output checkpoint path (train-classifier, finetune)")
    p.add_argument("--init", default="", help="finetune: initial Mask R-CNN checkpoint (default: from scratch)")
    p.add_argument(
        "--sources",
        default="push,grasp,carried",
        help="finetune: label kinds to train on (drop 'carried' for the ablation)",
    )
    p.add_argument("--device", default="cpu", help="finetune: torch device")
    p.add_argument("--json", default="", metavar="FILE", help="also write the figures to FILE")
    args = p.parse_args(argv)
    cfg = resolve(args)
    check_and_exit(args, "labeler")
    if args.action == "train-classifier":
        return train_classifier(cfg, args.out, args.json)
    if args.action == "finetune":
        return finetune(cfg, args.out, args.init, args.sources, args.device, args.json)
    return run_worker(cfg)
