"""``sag learner``: train the Q-network on replayed batches and broadcast its weights.

Keeps I/O out of the inner loop (Acme): a prefetch thread asks replay for
batches and decodes them ahead of time, a second thread sends the new
priorities, and the :class:`~sag.variables.WeightsServer` answers the actors'
weight fetches from its own threads.  The loop itself only trains.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from learner import checkpoint as ckpt
from learner.trainer import Trainer, collate
from sag.replay_client import NotReadyError, ReplayClient
from sag.bus import Bus, BusError
from sag.cli_common import check_and_exit, resolve, role_parser
from sag.role import role_process
from sag.config import Config
from sag.metrics import Metrics
from sag.types import GRASP, PUSH, Stage
from sag.variables import BackgroundPublisher, WeightsServer
from sag.weights import encode_state
from sag.wire import ActionLimits, WeightsAnnouncement, WireError

log = logging.getLogger("sag.learner")


class LearnerMetrics:
    def __init__(self, m: Metrics) -> None:
        self.m = m
        self.steps = m.counter("steps_total", "Gradient steps taken")
        self.loss = m.gauge("loss", "Loss of the last step")
        self.td = m.histogram(
            "td_error", "|TD error| of trained samples", buckets=(0.01, 0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0)
        )
        self.q_mean = m.gauge("q_mean", "Mean Q(s,a) at executed actions of the last batch")
        self.q_max = m.gauge("q_max", "Max Q(s,a) at executed actions of the last batch")
        self.margin_total = m.counter(
            "demo_margin_total", "Sum over steps of the large-margin term (learner.demo_margin_weight)"
        )
        self.demos = m.counter("demo_samples_total", "Trained samples that were demonstrations (Transition.demo)")
        self.steps_per_s = m.gauge("steps_per_second", "Gradient steps per second (last 10 s)")
        self.wait = m.histogram("batch_wait_seconds", "Time the loop waited for a prefetched batch")
        self.step_seconds = m.histogram("step_seconds", "Time of one gradient step")
        self.version = m.gauge("weight_version", "Latest weight version published")
        self.broadcast_bytes = m.counter("broadcast_bytes_total", "Bytes of weights published")
        self.broadcast_seconds = m.histogram(
            "broadcast_seconds", "Time to serialise and announce a version " "(on the publisher thread)"
        )
        self.snapshot_seconds = m.histogram(
            "weights_snapshot_seconds", "Time the training loop spends copying " "the network for a new version"
        )
        self.superseded = m.gauge(
            "weights_superseded", "Snapshots replaced by a newer one before they were " "published"
        )
        self.not_ready = m.counter("not_ready_total", "Sample requests replay answered 'not ready'")
        self.stage = m.gauge("stage", "Training stage")
        self.checkpoints = m.counter("checkpoints_total", "Checkpoints written")
        self.step = m.gauge("step", "The trainer's step (continues from the checkpoint after a restart)")


def tables_for(stage: int) -> list[str]:
    """Stage I trains on pushes, II on grasps, III on both (alternating batches)."""
    return {Stage.SINGULATION: [PUSH], Stage.GRASPING: [GRASP]}.get(Stage(stage), [PUSH, GRASP])


class Prefetcher:
    """Fetch and collate batches ahead of the training loop."""

    def __init__(self, client: ReplayClient, trainer: Trainer, batch_size: int, depth: int, mx: LearnerMetrics) -> None:
        self.client, self.trainer, self.n, self.mx = client, trainer, batch_size, mx
        self.q: queue.Queue = queue.Queue(maxsize=max(1, depth))
        self.stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="prefetch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        turn = 0
        while not self.stop.is_set():
            tables = tables_for(self.trainer.stage)
            table = tables[turn % len(tables)]
            turn += 1
            try:
                samples = self.client.sample(table, self.n, timeout=1.0)
            except NotReadyError:
                self.mx.not_ready.inc()
                continue
            except WireError as exc:  # a bad batch: counted, the next one asked for
                self.mx.m.bad_message(exc.reason)
                log.debug("bad sample batch: %s", exc)
                time.sleep(0.5)
                continue
            except BusError as exc:
                log.debug("sample failed: %s", exc)
                time.sleep(0.5)
                continue
            except Exception:  # never let the thread die: the learner would wait for batches for good
                self.mx.m.bad_message("handler_error")
                log.exception("prefetch: sampling failed")
                time.sleep(0.5)
                continue
            good, keys, weights, bad = [], [], [], []
            for s in samples:
                try:
                    good.append(s.transition())
                    keys.append(s.info.key)
                    weights.append(s.info.weight)
                except WireError as exc:
                    self.mx.m.bad_message(exc.reason)
                    log.warning("dropped sampled item %d of %s: %s", s.info.key, table, exc)
                    bad.append(s.info.key)
            if bad:  # removed from replay: a bad item is never sampled again, by any sampler
                try:
                    self.client.remove(table, sorted(set(bad)))
                except Exception as exc:
                    log.warning("cannot remove bad items: %s", exc)
            if good:
                batch = collate(good, self.trainer.device, weights=weights)
                while not self.stop.is_set():
                    try:
                        self.q.put((table, np.array(keys, dtype=np.int64), batch), timeout=0.5)
                        break
                    except queue.Full:
                        continue

    def get(self, timeout: float) -> tuple | None:
        try:
            return self.q.get(timeout=timeout)
        except queue.Empty:
            return None


class Learner:
    def __init__(self, cfg: Config, bus: Bus, mx: LearnerMetrics, resume_from: str = "") -> None:
        self.cfg, self.bus, self.mx = cfg, bus, mx
        self.trainer = Trainer(cfg.net, cfg.learner)
        self.ckpt_dir = Path(cfg.learner.checkpoint_dir or cfg.run.run_dir / "checkpoints")
        self._resume(resume_from)
        self.client = ReplayClient(bus, ActionLimits.from_env(cfg.env))
        # a restarted learner numbers its versions on from the checkpoint's: actors only switch up
        # (those published after the checkpoint are skipped over: at most checkpoint_every/weights_every
        # + 1, and one more that the publisher thread had in hand when the checkpoint was written)
        base = int(self.trainer.extra.get("weight_version", 0) or 0)
        if base:
            lc = cfg.learner
            base += -(-lc.checkpoint_every_steps // max(1, lc.weights_every_steps)) + 2
        self.weights = WeightsServer(bus, on_bad=mx.m.bad_message, base_version=base)
        # the loop takes a snapshot; encoding, checksums and puts run on the publisher's thread
        self.publisher = BackgroundPublisher(self.weights, on_published=self._published)
        mx.step.set(self.trainer.step)
        self._prio_q: queue.Queue = queue.Queue(maxsize=64)
        threading.Thread(target=self._send_priorities, name="priorities", daemon=True).start()

    def _resume(self, resume_from: str) -> None:
        """The run's own latest checkpoint if it has one (a restart after a crash), else
        ``resume_from`` / ``learner.init_from`` (e.g. Stage II from a Stage I checkpoint)."""
        found = ckpt.load_latest(self.ckpt_dir) if self.ckpt_dir.exists() else None
        if found and found[0] is not None:
            state, path = found[0], found[1]
            self.trainer.load_state_dict(state)
            log.info("resumed from %s at step %d (stage %d)", path, self.trainer.step, self.trainer.stage)
            return
        resume_from = resume_from or self.cfg.learner.init_from
        if not resume_from:
            return
        state = ckpt.load(resume_from)
        want = self.cfg.learner.stage
        if int(state["stage"]) != want:
            # a new stage continues from the previous one's network, with a fresh optimiser
            self.trainer.net.load_state_dict(state["model"])
            self.trainer.sync_target()
            self.trainer.set_stage(want)
            self.trainer.step = int(state["step"])
            log.info(
                "stage %d starts from %s (stage %s, step %d)", want, resume_from, state["stage"], self.trainer.step
            )
            return
        self.trainer.load_state_dict(state)
        log.info("resumed from %s at step %d", resume_from, self.trainer.step)

    def _send_priorities(self) -> None:
        while True:
            table, keys, td = self._prio_q.get()
            try:
                self.client.update_priorities(table, keys, td)
            except Exception as exc:  # never let the updater die
                log.warning("priority update failed: %s", exc)

    def publish_weights(self) -> None:
        """Snapshot the network (a copy, written as the message's bytes) and hand it to the
        publisher thread, which then only checksums and sends it."""
        t0 = time.perf_counter()
        self.publisher.submit(encode_state(self.trainer.net), int(self.trainer.stage), self.trainer.step)
        self.mx.snapshot_seconds.observe(time.perf_counter() - t0)

    def _published(self, ann: WeightsAnnouncement, seconds: float) -> None:
        self.mx.broadcast_seconds.observe(seconds)
        self.mx.broadcast_bytes.inc(ann.nbytes)
        self.mx.version.set(ann.version)
        self.mx.superseded.set(self.publisher.superseded)

    def save(self) -> None:
        self.trainer.extra = {"weight_version": self.weights.version}
        ckpt.save_step(self.ckpt_dir, self.trainer.state_dict(), keep_last=self.cfg.learner.keep_checkpoints)
        self.mx.checkpoints.inc()

    def run(self, stop: threading.Event) -> None:
        lc = self.cfg.learner
        self.mx.stage.set(self.trainer.stage)
        self.publish_weights()
        pre = Prefetcher(self.client, self.trainer, lc.batch_size, lc.prefetch_batches, self.mx)
        window, t_window = 0, time.monotonic()
        try:
            while not stop.is_set() and (lc.max_steps == 0 or self.trainer.step < lc.max_steps):
                t0 = time.perf_counter()
                item = pre.get(timeout=0.5)
                self.mx.wait.observe(time.perf_counter() - t0)
                if item is None:
                    continue
                table, keys, batch = item
                t1 = time.perf_counter()
                stats = self.trainer.train_batch(batch)
                self.mx.step_seconds.observe(time.perf_counter() - t1)
                self._prio_q.put((table, keys, stats.td_errors))
                self._record(stats)
                window += 1
                if time.monotonic() - t_window > 10:
                    self.mx.steps_per_s.set(window / (time.monotonic() - t_window))
                    window, t_window = 0, time.monotonic()
                if self.trainer.step % lc.weights_every_steps == 0:
                    self.publish_weights()
                if lc.checkpoint_every_steps and self.trainer.step % lc.checkpoint_every_steps == 0:
                    self.save()
        finally:
            pre.stop.set()
            self.publisher.flush()  # the last version goes out (and is counted) before the checkpoint
            self.save()

    def _record(self, stats: object) -> None:
        self.mx.steps.inc()
        self.mx.step.set(self.trainer.step)
        self.mx.loss.set(stats.loss)
        self.mx.q_mean.set(stats.q_mean)
        self.mx.q_max.set(stats.q_max)
        self.mx.margin_total.inc(stats.margin)
        self.mx.demos.inc(stats.demos)
        for v in stats.td_errors[:64]:
            self.mx.td.observe(float(v))
        if self.trainer.step % 50 == 0:
            log.info("step %d stage %d loss %.4f q_mean %.3f", stats.step, stats.stage, stats.loss, stats.q_mean)


def main(argv: Sequence[str] | None = None) -> int:
    p = role_parser(
        "sag learner",
        "Train the SaG Q-network (PushNet, GraspNet) on batches from replay and "
        "broadcast each new weight version to the actors.",
    )
    p.add_argument("--stage", type=int, choices=[1, 2, 3], help="override learner.stage")
    p.add_argument(
        "--from",
        dest="resume_from",
        default="",
        help="start from this checkpoint when the run has none of its own (e.g. a Stage I "
        "checkpoint for --stage 2); same as learner.init_from",
    )
    p.add_argument("--max-steps", type=int, help="override learner.max_steps")
    p.add_argument("--device", help="override learner.device (cpu or cuda)")
    args = p.parse_args(argv)
    extra = [
        f"learner.{k}={v}"
        for k, v in (("stage", args.stage), ("max_steps", args.max_steps), ("device", args.device))
        if v is not None
    ]
    cfg = resolve(args, extra)
    check_and_exit(args, "learner")
    torch.set_num_threads(cfg.learner.torch_threads)
    with role_process(cfg, "learner") as rp:
        learner = Learner(cfg, rp.bus, LearnerMetrics(rp.metrics), args.resume_from)
        log.info(
            "learner: stage %d, trunk %s, device %s, batch %d",
            learner.trainer.stage,
            cfg.net.trunk,
            cfg.learner.device,
            cfg.learner.batch_size,
        )
        learner.run(rp.stop)
    log.info("learner stopped at step %d", learner.trainer.step)
    return 0
