"""``sag config show|check``: print or validate the effective configuration."""

from __future__ import annotations

from typing import Sequence

from sag.cli_common import resolve, role_parser
from sag.config import dump_yaml


def main(argv: Sequence[str] | None = None) -> int:
    p = role_parser(
        "sag config",
        "Show (or check) the effective configuration: defaults < --config file "
        "< SAG_<SECTION>_<FIELD> environment variables < --set.",
    )
    p.add_argument("action", choices=["show", "check"], nargs="?", default="show")
    p.add_argument("--show-secrets", action="store_true", help="print passwords instead of <redacted>")
    args = p.parse_args(argv)
    cfg = resolve(args)
    if args.action == "check":
        print("configuration OK")
    else:
        print(dump_yaml(cfg, redact=not args.show_secrets), end="")
    return 0
