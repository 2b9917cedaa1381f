"""Where replay's resident memory goes: one ``ReplayServer`` watched from the inside.

    python lab/replay_memory.py serve --rate 20 --duration 300 --item 60000
    python lab/replay_memory.py checkpoint --items 80 --item 100000

``serve`` runs a real router and a feeder in processes of their own (the feeder publishes
transitions of about ``--item`` bytes at ``--rate`` per second, alternating push and grasp, and
samples and reprioritises 2 items of each table every 4 transitions) into a ``ReplayServer`` in
this process, with the soak's tables (64 items each) and a checkpoint every 10 s. Every 10 s it
prints one JSON row: resident MB, glibc's heap in use and free (``mallinfo2``, every arena), and
the tables' bytes; at the end, the mappings of ``/proc/self/smaps`` whose resident size grew
most since 30 s. A heap in use that stays level while one arena's resident pages grow is
allocator high water, not a leak.

``checkpoint`` writes and reads one checkpoint of a table of ``--items`` random items under
tracemalloc and prints the peak Python allocation of each, beside the tables' bytes.

``--root DIR`` imports ``replay`` and ``sag`` from another checkout (a ``git worktree`` of an
older commit), so a figure before a change is measured by the same command.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class _MallInfo2(ctypes.Structure):
    _fields_ = [
        (n, ctypes.c_size_t)
        for n in "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks fordblks keepcost".split()
    ]


def _smaps() -> dict[tuple[str, str], int]:
    """Resident KB of each mapping of this process."""
    out: dict[tuple[str, str], int] = {}
    cur = ("", "")
    with open("/proc/self/smaps") as f:
        for line in f:
            parts = line.split()
            if "-" in parts[0] and not parts[0].endswith(":"):
                cur = (parts[0], parts[5] if len(parts) > 5 else "[anon]")
                out[cur] = 0
            elif parts[0] == "Rss:":
                out[cur] = int(parts[1])
    return out


def _feeder(bcfg, rid: str, rate: float, duration: float, item: int, root: str) -> None:
    sys.path.insert(0, root)
    import numpy as np

    from lab.bench import common
    from sag.bus import Bus
    from sag.replay_client import ReplayClient
    from sag.wire import TransitionMsg, decode, encode_transition

    bus = Bus(bcfg, rid, "actor", "feeder")
    items = [
        encode_transition(decode(common.sized_transition_bytes(item + 997 * i, seed=i, primitive=p), TransitionMsg))
        for i in range(8)
        for p in ("push", "grasp")
    ]
    pub = bus.publisher(bus.key("transitions", actor="feeder"))
    common.wait_until(pub.matching, timeout=10)
    client = ReplayClient(bus)
    t0, i = time.time(), 0
    try:
        while time.time() - t0 < duration:
            pub(*items[i % len(items)])  # seq 0: stored untracked, so the same items may come again
            i += 1
            if i % 4 == 0:
                for table in ("push", "grasp"):
                    try:
                        got = client.sample(table, 2, timeout=1.0)
                    except Exception:  # not ready yet
                        continue
                    client.update_priorities(table, [s.info.key for s in got], np.random.rand(len(got)))
            time.sleep(1.0 / rate)
    finally:
        bus.close()


def serve(args: argparse.Namespace) -> int:
    from lab.bench import common
    from lab.soak import rss_kb
    from replay import heap
    from replay.server import ReplayMetrics, ReplayServer
    from sag.bus import Bus
    from sag.metrics import Metrics
    from sag.sections.replay import ReplayConfig, TableConfig

    if not args.no_tune:
        heap.tune()  # as `sag replay` does (replay.tune_malloc)
    libc = ctypes.CDLL("libc.so.6")
    libc.mallinfo2.restype = _MallInfo2
    with common.router(process=True) as bcfg, tempfile.TemporaryDirectory() as ckpt:
        rid = common.run_id()
        bus = Bus(bcfg, rid, "replay", "0")
        tables = tuple(TableConfig(name=n, min_size_to_sample=2, max_items=64) for n in ("push", "grasp"))
        rcfg = ReplayConfig(tables=tables, checkpoint_period_s=10, reserve_bytes=args.reserve)
        server = ReplayServer(rcfg, bus, ReplayMetrics(Metrics("replay")), ckpt)
        feeder = mp.get_context("spawn").Process(
            target=_feeder, args=(bcfg, rid, args.rate, args.duration, args.item, str(args.root)), daemon=True
        )
        feeder.start()
        t0, early = time.time(), None
        while feeder.is_alive():
            t = time.time() - t0
            mi = libc.mallinfo2()
            row = {
                "t": round(t),
                "rss_mb": round((rss_kb(os.getpid()) or 0) / 1024, 1),
                "heap_in_use_mb": round((mi.uordblks + mi.hblkhd) / 2**20, 1),
                "heap_free_mb": round(mi.fordblks / 2**20, 1),
                "tables_mb": round(sum(tb.info()["bytes"] for tb in server.tables.values()) / 2**20, 1),
            }
            print(json.dumps(row), flush=True)
            if early is None and t >= 30:
                early = _smaps()
            time.sleep(10)
        server.stop()
        bus.close()
    if early is not None:
        late = _smaps()
        grew = sorted(((kb - early.get(k, 0), k) for k, kb in late.items()), reverse=True)[:5]
        for kb, (addr, name) in grew:
            print(f"smaps since 30 s: {kb:+6d} KB  {name} {addr} (now {late[(addr, name)]} KB)")
    return 0


def checkpoint(args: argparse.Namespace) -> int:
    from replay.checkpoint import read_tables, save_checkpoint
    from replay.table import Table
    from sag.sections.replay import TableConfig

    table = Table(TableConfig(name="push", max_items=2 * args.items), rng=0)
    for i in range(args.items):
        table.insert(os.urandom(args.item + i), {"reward": 0.0, "actor": "a0", "seq": i + 1})
    size = table.info()["bytes"] / 2**20
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "replay-00000001.ckpt"
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        save_checkpoint(path, {"push": table})
        write = (tracemalloc.get_traced_memory()[1] - base) / 2**20
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        read_tables(path)
        read = (tracemalloc.get_traced_memory()[1] - base) / 2**20
        tracemalloc.stop()
    print(f"tables {size:.2f} MB; checkpoint write peak {write:.2f} MB; read peak {read:.2f} MB (tracemalloc)")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python lab/replay_memory.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, default=ROOT, help="the checkout to import replay and sag from")
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("serve", help="a ReplayServer fed and sampled; RSS, heap and smaps every 10 s")
    s.add_argument("--rate", type=float, default=20.0, help="transitions per second")
    s.add_argument("--duration", type=float, default=300.0, help="seconds of feeding")
    s.add_argument("--item", type=int, default=60_000, help="bytes per transition")
    s.add_argument("--reserve", type=int, default=0, help="replay.reserve_bytes")
    s.add_argument("--no-tune", action="store_true", help="glibc's defaults (replay.tune_malloc false)")
    c = sub.add_parser("checkpoint", help="peak allocation of one checkpoint's write and read")
    c.add_argument("--items", type=int, default=80)
    c.add_argument("--item", type=int, default=100_000, help="bytes per item")
    args = p.parse_args(argv)
    for name, v in vars(args).items():
        if isinstance(v, (int, float)) and not isinstance(v, bool) and v <= 0 and name != "reserve":
            p.error(f"--{name} must be above 0, got {v}")
    if args.cmd == "serve" and args.reserve < 0:
        p.error(f"--reserve must be >= 0, got {args.reserve}")
    sys.path.insert(0, str(args.root.resolve()))
    return serve(args) if args.cmd == "serve" else checkpoint(args)


if __name__ == "__main__":
    sys.exit(main())
