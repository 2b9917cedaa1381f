"""``sag router``: a Zenoh router run from Python (no zenohd binary needed)."""

from __future__ import annotations

import logging
from typing import Sequence

from sag.bus import run_router
from sag.cli_common import check_and_exit, resolve, role_parser
from sag.role import role_process

log = logging.getLogger("sag.router")


def main(argv: Sequence[str] | None = None) -> int:
    p = role_parser("sag router", "Run the Zenoh router every role connects to.")
    p.add_argument("--listen", action="append", help="endpoint to listen on (repeatable); default bus.listen")
    p.add_argument("--auth-file", default="", help="user:password dictionary file (enables authentication)")
    p.add_argument("--acl-file", default="", help="JSON5 access_control section (see deploy/zenoh/acl.json5)")
    args = p.parse_args(argv)
    extra = [f"bus.listen={args.listen}"] if args.listen else []
    cfg = resolve(args, extra)
    check_and_exit(args, "router")
    with role_process(cfg, "router", bus=False) as rp:
        run_router(cfg.bus, rp.stop, auth_file=args.auth_file, acl_file=args.acl_file)
    log.info("router stopped")
    return 0
