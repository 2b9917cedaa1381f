"""``sag bench churn``: the router's resident memory as sessions come and go, with Zenoh's
shared-memory transport off (the default, ``bus.shared_memory: false``) and on, in the same run.

A router process (``sag.bus.run_router``) and one long-lived subscriber; then, one after
another, ``--sessions`` client processes that each open a session, publish ``--messages``
messages of ``--bytes`` bytes, live ``--life`` seconds more and die (SIGKILL, as ``sag soak`` kills roles). The router's
RSS is read from /proc after each. A role restart is such a session: the figure is the
router's growth per restart (target: under 1 MB per session, i.e. bounded).
"""

from __future__ import annotations

import os
import signal
import time
from typing import Any, Sequence

from lab.bench import common
from sag.ports import free_port, wait_port
from lab.soak import rss_kb


def _rss_mb(pid: int) -> float:
    kb = rss_kb(pid)
    if kb is None:
        raise RuntimeError(f"no VmRSS for pid {pid}")
    return kb / 1024


def _router(cfg: Any) -> None:
    import threading

    from sag.bus import run_router

    run_router(cfg, threading.Event())


def _client(cfg: Any, rid: str, messages: int, nbytes: int, ready: Any) -> None:
    from sag.bus import Bus

    bus = Bus(cfg, rid, "actor", str(os.getpid()))
    pub = bus.publisher(bus.key("transitions", actor=str(os.getpid())))
    blob = os.urandom(nbytes)
    for _ in range(messages):
        pub(blob)
    ready.set()
    time.sleep(600)  # killed before


def churn(shared_memory: bool, sessions: int, messages: int, nbytes: int, life: float) -> dict[str, Any]:
    import multiprocessing as mp

    from sag.bus import Bus
    from sag.config import BusConfig

    port = free_port()
    ep = (f"tcp/127.0.0.1:{port}",)
    cfg = BusConfig(connect=ep, listen=ep, connect_retry_s=20.0, shared_memory=shared_memory)
    ctx = mp.get_context("spawn")
    router = ctx.Process(target=_router, args=(cfg,), daemon=True)
    router.start()
    wait_port(port, 20)
    rid = common.run_id()
    sub_bus = Bus(cfg, rid, "replay")
    got = [0]
    sub_bus.subscribe(sub_bus.key("transitions", actor="*"), lambda m: got.__setitem__(0, got[0] + 1))
    time.sleep(1.0)
    rss = [_rss_mb(router.pid)]
    try:
        for i in range(sessions):
            ready = ctx.Event()
            c = ctx.Process(target=_client, args=(cfg, rid, messages, nbytes, ready), daemon=True)
            c.start()
            if not ready.wait(60):
                raise RuntimeError(f"session {i} did not publish in 60 s")
            common.wait_until(lambda: got[0] >= (i + 1) * messages, timeout=30, poll=0.01)
            time.sleep(life)  # a role lives on after sending
            os.kill(c.pid, signal.SIGKILL)
            c.join()
            time.sleep(1.0)  # the router notices the closed link
            rss.append(_rss_mb(router.pid))
    finally:
        sub_bus.close()
        router.kill()
        router.join()
    per = (rss[-1] - rss[1]) / max(1, sessions - 1)  # after the first session (its start-up)
    return {
        "shared_memory": shared_memory,
        "sessions": sessions,
        "messages": messages,
        "bytes": nbytes,
        "life_s": life,
        "received": got[0],
        "router_rss_mb": rss,
        "growth_mb_per_session": per,
    }


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(argv or [])
    p = common.parser("churn", __doc__.splitlines()[0])
    p.add_argument("--sessions", type=int, default=6)
    p.add_argument("--messages", type=int, default=5)
    p.add_argument("--bytes", type=int, default=600_000)
    p.add_argument("--life", type=float, default=3.0, help="seconds a session lives after publishing")
    args = p.parse_args(argv)
    n, life = (3, min(args.life, 1.0)) if args.quick else (args.sessions, args.life)
    runs = [churn(shm, n, args.messages, args.bytes, life) for shm in (False, True)]
    common.print_table(
        f"router RSS (MB) after each of {n} sessions that published {args.messages} x "
        f"{args.bytes} bytes and were killed",
        ["shared memory", "start", *[f"after {i + 1}" for i in range(n)], "MB per session"],
        [
            ["on" if r["shared_memory"] else "off (default)", *r["router_rss_mb"], r["growth_mb_per_session"]]
            for r in runs
        ],
    )
    off = runs[0]["growth_mb_per_session"]
    targets = [common.target_row("router growth per session, shared memory off", off, "< 1", off < 1.0, "MB")]
    common.print_table("targets", common.TARGET_HEADER, targets)
    return common.finish(
        "churn",
        args,
        {"runs": runs, "targets": {r[0]: {"measured": r[1], "target": r[3], "status": r[4]} for r in targets}},
        argv,
    )
