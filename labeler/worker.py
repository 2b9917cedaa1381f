"""The labeler worker: frame pairs from the Redis stream -> labels on disk -> ack.

An entry is acknowledged only after its result is durably written (the COCO
JSON is replaced atomically and the manifest line fsynced).  Entries left
pending by a labeler that died are claimed after ``claim_idle_ms``.  Labels are
keyed by frame id, so a pair processed twice (claimed after a crash between
write and ack) gives one label.  Each worker writes under
``<output_dir>/<consumer>/``; :func:`labeler.dataset.merge` joins them.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from pathlib import Path

import numpy as np

from labeler.classifier import ClassifierSample, features_from_pair, label_from_pair, load_classifier
from sag.coco import CocoWriter
from sag.sections.labeler import LabelerConfig
from labeler.flow import compute_flow
from labeler.pipeline import label_pair, mask_iou_vs_gt
from labeler.carry import CarryState
from labeler.masks import unlabelled_objects
from sag.metrics import Metrics
from sag.store import ConnectionErrors, Entry, FrameStream
from sag.types import FramePair
from sag.wire import WireError, decode

log = logging.getLogger("sag.labeler")


class LabelerMetrics:
    def __init__(self, m: Metrics) -> None:
        self.m = m
        self.pairs = m.counter("pairs_total", "Frame pairs processed", ["result"])
        self.acked = m.counter("acked_total", "Stream entries acknowledged")
        self.labels = m.counter("labels_total", "Masks written to the dataset", ["source"])
        self.claimed = m.counter("claimed_total", "Entries claimed from a dead labeler")
        self.stage_seconds = m.histogram("stage_seconds", "Time per labelling stage", ["stage"])
        self.iou = m.histogram(
            "mask_iou",
            "IoU of generated masks against the simulator's",
            buckets=(0.1, 0.3, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0),
        )
        self.pending = m.gauge("pending", "Entries pending in the consumer group")
        self.outages = m.counter("outages_total", "Times Redis was unreachable")
        self.dead_letters = m.counter(
            "dead_letters_total", "Frame pairs that failed to label twice, moved to the dead-letter stream"
        )


class Manifest:
    """Append-only JSON lines, one per processed pair (accepted or not), fsynced."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(path, "a")

    def write(self, record: dict) -> None:
        self._fh.write(json.dumps(record) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


class ClassifierShards:
    """The classifier's training samples (from the simulator's ground truth), in .npz shards."""

    def __init__(self, directory: Path, every: int) -> None:
        self.dir, self.every = directory, every
        self.dir.mkdir(parents=True, exist_ok=True)
        self.buf: list[ClassifierSample] = []

    def add(self, s: ClassifierSample) -> None:
        self.buf.append(s)
        if len(self.buf) >= self.every:
            self.flush()

    def flush(self) -> None:
        if not self.buf:
            return
        path = self.dir / f"shard-{time.time_ns()}.npz"
        tmp = path.with_suffix(".tmp.npz")
        np.savez(
            tmp,
            flow=np.stack([s.flow_small for s in self.buf]),
            feats=np.stack([s.feats for s in self.buf]),
            label=np.array([s.label for s in self.buf], dtype=np.int64),
        )
        os.replace(tmp, path)
        self.buf = []


class Worker:
    """One labeler process."""

    def __init__(
        self, cfg: LabelerConfig, stream: FrameStream, out_dir: Path, consumer: str, mx: LabelerMetrics
    ) -> None:
        self.cfg, self.stream, self.mx, self.consumer = cfg, stream, mx, consumer
        self.dir = out_dir / consumer
        self.writer = CocoWriter(str(self.dir / "coco"), shard_images=cfg.coco_shard_images)
        self.manifest = Manifest(self.dir / "manifest.jsonl")
        self.shards = ClassifierShards(self.dir / "classifier", cfg.classifier_samples_every)
        self.carry = CarryState(cfg.carry_flow_threshold_px, cfg.carry_max_moving_fraction, cfg.carry_max_age)
        clf_path = Path(cfg.classifier_path) if cfg.classifier_path else out_dir / "classifier.pt"
        self.classifier = load_classifier(str(clf_path)) if clf_path.exists() else None
        log.info(
            "labeler %s: classifier %s; writing %s",
            consumer,
            clf_path if self.classifier else "off (none trained yet)",
            self.dir,
        )

    def process(self, entry: Entry) -> None:
        """Label one entry and write the result; the caller acks after this returns."""
        try:
            pair = decode(entry.data, FramePair)
        except WireError as exc:
            self.mx.m.bad_message(exc.reason)
            self.mx.pairs.labels(result="bad").inc()
            self.manifest.write(
                {
                    "frame_id": entry.frame_id,
                    "entry": entry.entry_id,
                    "accepted": False,
                    "reason": f"bad message: {exc}",
                }
            )
            return
        flow = compute_flow(pair.rgb_before, pair.rgb_after, self.cfg.flow_method)
        res = label_pair(pair, self.classifier, self.cfg, self.carry, flow=flow)
        for stage, secs in res.timings.items():
            self.mx.stage_seconds.labels(stage=stage).observe(secs)
        ious = [mask_iou_vs_gt(pair, m) for m, s in zip(res.masks, res.sources) if s != "carried"]
        if res.masks:
            self.writer.add(
                pair.frame_id,
                pair.rgb_before,
                res.masks,
                res.sources,
                {
                    "actor": pair.actor_id,
                    "episode": pair.episode,
                    "step": pair.step,
                    "primitive": pair.action.primitive,
                    "probability": res.probability,
                },
                ignore=unlabelled_objects(pair, res.masks, self.cfg),
            )
            for s in res.sources:
                self.mx.labels.labels(source=s).inc()
        for v in ious:
            if math.isfinite(v):
                self.mx.iou.observe(v)
        flow_small, feats = features_from_pair(pair, flow, self.cfg)
        truth = label_from_pair(pair, self.cfg.move_threshold_m)
        self.shards.add(ClassifierSample(flow_small, feats, truth))
        self.manifest.write(
            {
                "frame_id": pair.frame_id,
                "entry": entry.entry_id,
                "accepted": res.accepted,
                "reason": res.reason,
                "probability": None if math.isnan(res.probability) else res.probability,
                "primitive": pair.action.primitive,
                "success": pair.success,
                "single_object_moved": truth,
                "iou": ious,
                "sources": res.sources,
                "consumer": self.consumer,
            }
        )
        self.mx.pairs.labels(result="accepted" if res.accepted else "rejected").inc()

    def process_or_dead_letter(self, entry: Entry) -> bool:
        """Process ``entry``, trying once more if it fails; a pair that fails twice (a poison
        pair: well-formed but unusable, e.g. images of two sizes) goes to the dead-letter stream
        with the reason, acknowledged and counted. True when the caller still has to ack."""
        for attempt in (1, 2):
            try:
                self.process(entry)
                return True
            except ConnectionErrors:
                raise
            except Exception as exc:  # noqa: BLE001 (any failure of one pair must not end the role)
                reason = f"{type(exc).__name__}: {exc}"
                log.warning("frame pair %s failed (attempt %d): %s", entry.frame_id, attempt, reason)
        self.stream.dead_letter(entry, reason)
        self.mx.dead_letters.inc()
        self.mx.m.bad_message("poison_frame_pair")
        self.mx.pairs.labels(result="dead-letter").inc()
        self.manifest.write(
            {"frame_id": entry.frame_id, "entry": entry.entry_id, "accepted": False, "reason": f"dead letter: {reason}"}
        )
        return False

    def run(self, stop: threading.Event) -> None:
        self.stream.ensure_group()
        last_pending = 0.0
        while not stop.is_set():
            try:
                entries = self.stream.claim_stale(self.consumer, self.cfg.claim_idle_ms, self.cfg.read_count)
                if entries:
                    self.mx.claimed.inc(len(entries))
                    log.info("claimed %d entries left pending by a dead labeler", len(entries))
                else:
                    entries = self.stream.read(self.consumer, self.cfg.read_count, block_ms=1000)
                for e in entries:
                    if stop.is_set():
                        break  # not acked: another labeler (or this one restarted) claims it
                    if self.process_or_dead_letter(e):
                        self.stream.ack([e.entry_id])
                    self.mx.acked.inc()
                if time.monotonic() - last_pending > 5:
                    self.mx.pending.set(self.stream.pending())
                    last_pending = time.monotonic()
            except ConnectionErrors as exc:
                self.mx.outages.inc()
                log.warning("redis unavailable (%s); retrying", exc)
                stop.wait(1.0)

    def close(self) -> None:
        self.shards.flush()
        self.writer.flush()
        self.manifest.close()
