"""``sag up`` and ``sag scale``: the local cluster's command line (see :mod:`sag.launcher`)."""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Sequence

from sag.cli_common import check_and_exit, count, positive_seconds, refuse_unusable_file, resolve, role_parser


def main_up(argv: Sequence[str] | None = None) -> int:
    p = role_parser(
        "sag up",
        "Start the whole local cluster as processes: the Zenoh router, a private "
        "redis-server, replay, learner, N actors and the labeler(s). Logs stream with a prefix "
        "and are kept under runs/<run_id>/logs/. Ctrl-C or SIGTERM stops it cleanly; SIGUSR1 "
        "adds an actor, SIGUSR2 removes one (or `sag scale N`).",
    )
    p.add_argument("--actors", type=count, default=2, help="number of actor processes")
    p.add_argument("--labelers", type=count, default=1, help="number of labeler processes")
    p.add_argument(
        "--duration",
        type=positive_seconds,
        default=None,
        help="stop after this many seconds (default: run until stopped)",
    )
    p.add_argument(
        "--max-restarts", type=count, default=3, help="restarts allowed per role (with backoff) before the run fails"
    )
    p.add_argument(
        "--no-auth",
        action="store_true",
        help="an open router: no Zenoh user/password and no ACL (by default each run gets fresh "
        "credentials per role and deploy/zenoh/acl.json5; any local process could otherwise "
        "join and read the transitions)",
    )
    args = p.parse_args(argv)
    cfg = resolve(args, [f"run.run_id={args.run_id}"] if args.run_id else [])
    refuse_unusable_file("sag up", cfg.learner.init_from, "learner.init_from")
    check_and_exit(args, "up")
    from sag.launcher import run

    logging.getLogger("sag.up").setLevel(logging.INFO)
    return run(
        cfg,
        args.config,
        list(args.sets) + ([f"run.run_id={args.run_id}"] if args.run_id else []),
        args.actors,
        args.labelers,
        args.duration or 0,
        args.max_restarts,
        auth=not args.no_auth,
    )


def main_scale(argv: Sequence[str] | None = None) -> int:
    p = role_parser("sag scale", "Change the number of actors of a running `sag up` of the same run id.")
    p.add_argument("actors", type=count, help="the number of actors wanted")
    args = p.parse_args(argv)
    cfg = resolve(args)
    control = Path(cfg.run.run_dir) / "control" / "actors"
    if not control.parent.is_dir():
        print(f"sag scale: no running cluster for run {cfg.run.run_id!r} ({control.parent} missing)", file=sys.stderr)
        return 1
    control.write_text(str(args.actors))
    print(f"asked run {cfg.run.run_id} for {args.actors} actors")
    return 0


main = main_up
