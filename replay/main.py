"""``sag replay``: the prioritized replay service."""

from __future__ import annotations

import logging
from typing import Sequence

from replay import heap
from replay.server import ReplayMetrics, ReplayServer
from sag.cli_common import check_and_exit, resolve, role_parser
from sag.role import role_process
from sag.wire import ActionLimits

log = logging.getLogger("sag.replay")


def main(argv: Sequence[str] | None = None) -> int:
    p = role_parser(
        "sag replay",
        "Run the prioritized replay service: store transitions from every actor, "
        "answer sample requests, apply priority updates, checkpoint and restore.",
    )
    p.add_argument("--checkpoint-dir", help="override replay.checkpoint_dir (default runs/<run_id>/replay)")
    args = p.parse_args(argv)
    cfg = resolve(args, [f"replay.checkpoint_dir={args.checkpoint_dir}"] if args.checkpoint_dir else [])
    check_and_exit(args, "replay")
    if cfg.replay.tune_malloc and heap.tune():  # evicted items' pages are reused, not faulted in again
        log.info("malloc tuned to keep freed memory (replay.tune_malloc; replay/heap.py)")
    ckpt_dir = cfg.replay.checkpoint_dir or str(cfg.run.run_dir / "replay")
    with role_process(cfg, "replay") as rp:
        server = ReplayServer(cfg.replay, rp.bus, ReplayMetrics(rp.metrics), ckpt_dir, ActionLimits.from_env(cfg.env))
        log.info("replay serving tables %s; checkpoints in %s", list(server.tables), ckpt_dir)
        rp.stop.wait()
        log.info("stopping: writing a final checkpoint")
        server.stop()
        path = server.checkpoint()
        log.info("checkpoint written to %s", path)
    return 0
