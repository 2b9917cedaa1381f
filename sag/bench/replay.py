"""``sag bench replay``: the replay service against raw Zenoh, the sum tree, memory.

1. inserts/s of real encoded TransitionMsg items (100 KB, 600 KB) published from an actor
   process (spawned, its own Bus session) into a real :class:`replay.server.ReplayServer`
   in this process, against raw publish/subscribe of the same payloads from the same
   process to a subscriber in this process, through the same router;
2. sampled batches/s (32 items) by a learner process with :class:`replay.client.ReplayClient`
   and their p50/p99 latency, against a raw get of a reply of the same size by that process;
3. sum-tree updates/s at 10^6 items (:func:`replay.sumtree.bench_sumtree`);
4. peak traced memory of a :class:`replay.table.Table` with ``max_bytes = B`` fed 2B.
"""
from __future__ import annotations

import collections
import os
import time
import tracemalloc
from typing import Any, Sequence

from sag.bench import common

TARGETS = {"insert_ratio": 0.8, "p99_ms": 50.0, "sumtree_updates_per_s": 200_000, "memory_ratio": 1.10}


def _peer(bcfg: Any, rid: str, role: str, conn: Any) -> None:
    """A spawned process with its own Bus session, like an actor or the learner: it
    publishes items and samples batches on command (``conn`` is a multiprocessing Pipe)."""
    from sag.bus import Bus

    bus = Bus(bcfg, rid, role, "bench")
    items: list[tuple[bytes, bytes]] = []
    pubs: dict[str, Any] = {}
    client = None
    try:
        while True:
            cmd, *args = conn.recv()
            if cmd == "stop":
                break
            if cmd == "rejoin":  # the next replay server runs under another run id
                bus.close()
                bus, client, pubs = Bus(bcfg, args[0], role, "bench"), None, {}
                conn.send(True)
            if cmd == "items":  # make the payloads (body, header) before the clock starts
                from sag.wire import TransitionMsg, decode, encode_transition

                items = [encode_transition(decode(common.sized_transition_bytes(args[0], seed=i), TransitionMsg))
                         for i in range(4)]
                conn.send(len(items[0][0]))
            elif cmd == "declare":  # a publisher that knows its subscriber is there, as an actor's
                key = args[0]
                pub = pubs.get(key) or pubs.setdefault(key, bus.publisher(key))
                # a put before the router's answer to a new publisher can be dropped: wait for it
                conn.send(common.wait_until(pub.matching, timeout=10))
            elif cmd == "publish":
                key, n = args
                pub = pubs.get(key) or bus.publisher(key)
                t0 = time.perf_counter()
                for i in range(n):
                    pub(*items[i % len(items)])  # as an actor publishes: the header as attachment
                conn.send(time.perf_counter() - t0)
            elif cmd == "sample":
                from replay.client import ReplayClient

                client = client or ReplayClient(bus)
                client.sample("push", 32, timeout=1.0)  # warm-up
                out = []
                for _ in range(args[0]):
                    t0 = time.perf_counter()
                    got = client.sample("push", 32, timeout=1.0)
                    out.append(time.perf_counter() - t0)
                    assert len(got) == 32
                conn.send(out)
            elif cmd == "rawget":
                key, nbytes, k = args
                bus.request(key, timeout=30)
                out = []
                for _ in range(k):
                    t0 = time.perf_counter()
                    r = bus.request(key, timeout=30)
                    out.append(time.perf_counter() - t0)
                    assert len(r) == nbytes
                conn.send(out)
    finally:
        bus.close()


class _Peer:
    """Parent side of :func:`_peer`."""

    def __init__(self, bcfg: Any, rid: str, role: str) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_peer, args=(bcfg, rid, role, child), daemon=True)
        self.proc.start()

    def call(self, *cmd: Any, timeout: float = 300.0) -> Any:
        self.send(*cmd)
        return self.recv(timeout)

    def send(self, *cmd: Any) -> None:
        self.conn.send(cmd)

    def recv(self, timeout: float = 300.0) -> Any:
        if not self.conn.poll(timeout):
            raise RuntimeError(f"bench peer: no answer in {timeout} s")
        return self.conn.recv()

    def close(self) -> None:
        try:
            self.conn.send(("stop",))
        except OSError:
            pass
        self.proc.join(timeout=10)
        if self.proc.is_alive():
            self.proc.kill()


def _inserts(server: Any, actor: _Peer, key: str, n: int) -> float:
    """Items/s from the first publish (in the actor process) until the replay table has stored
    n more (evicting or not)."""
    table = server.tables["push"]
    if not actor.call("declare", key):
        raise RuntimeError("the bench publisher never matched the replay subscriber")
    before = table.inserted
    t0 = time.perf_counter()
    actor.send("publish", key, n)
    # polled as the raw subscriber's count is (without the table's lock)
    ok = common.wait_until(lambda: table.inserted >= before + n, timeout=120)
    dt = time.perf_counter() - t0
    actor.recv()
    if not ok:
        raise RuntimeError(f"replay stored {table.inserted - before} of {n} items in 120 s")
    return n / dt


def _raw(sub_bus: Any, actor: _Peer, n: int, tag: str, keep: int = 0) -> float:
    """Messages/s of raw pub/sub of the same payloads from the same actor process to a plain
    subscriber in the replay's process (it copies the bytes, like Bus does). ``keep`` > 0: the
    subscriber keeps the last ``keep`` payloads (a FIFO, the least any store does), so each
    copy goes into memory that is not the one just freed, as a full table's does."""
    got = [0]
    kept: collections.deque = collections.deque(maxlen=max(keep, 1))

    def on_msg(m: Any) -> None:
        if keep:
            kept.append(m.payload)
        got[0] += 1
    key = sub_bus.key("control", role=f"rawbench{tag}")
    sub = sub_bus.subscribe(key, on_msg, queue_size=64)
    if not actor.call("declare", key):  # the subscription reached the router, which told the publisher
        raise RuntimeError("the bench publisher never matched the raw subscriber")
    t0 = time.perf_counter()
    actor.send("publish", key, n)
    ok = common.wait_until(lambda: got[0] >= n, timeout=120)
    dt = time.perf_counter() - t0
    actor.recv()
    sub.close()
    kept.clear()
    if not ok:
        raise RuntimeError(f"raw subscriber got {got[0]} of {n} messages in 120 s")
    return n / dt


def _ingest(bcfg: Any, actor: _Peer, item_bytes: int, n: int, rounds: int, budget: int, tag: str,
            reserve: int = 0) -> dict:
    """Rounds of raw pub/sub and of replay inserts, alternated, into a fresh ReplayServer whose
    push table holds ``budget`` bytes; with ``budget`` below 2 n items it is first filled, so
    the rounds insert into a full, evicting table. ``reserve``: its ``replay.reserve_bytes``."""
    from replay.config import ReplayConfig, TableConfig
    from replay.server import ReplayMetrics, ReplayServer
    from sag.bus import Bus
    from sag.metrics import Metrics

    rid = common.run_id()  # the actor publishes on this server's key: its own run id does not matter
    rcfg = ReplayConfig(tables=(TableConfig(name="push", max_items=100_000, max_bytes=budget),
                                TableConfig(name="grasp")), reserve_bytes=reserve)
    rbus = Bus(bcfg, rid, "replay")
    server = ReplayServer(rcfg, rbus, ReplayMetrics(Metrics("replay")), checkpoint_dir="")
    reserved = server.reservation.nbytes if server.reservation else 0
    key = rbus.key("transitions", actor="bench")
    try:
        time.sleep(0.5)
        full = budget < 2 * n * item_bytes
        if full:
            _inserts(server, actor, key, int(1.2 * budget / item_bytes) + 1)
        raw, svc, kept = [], [], []
        for r in range(rounds):  # alternate baseline and service: both see the same noise
            raw.append(_raw(rbus, actor, n, f"{tag}x{r}"))
            svc.append(_inserts(server, actor, key, n))
            if full:  # the same subscriber keeping as many payloads as the table holds
                kept.append(_raw(rbus, actor, n, f"{tag}k{r}", keep=max(1, budget // item_bytes)))
        info = server.tables["push"].info()
    finally:
        server.stop()
        rbus.close()
    out = {"inserts_per_s": max(svc), "raw_pubsub_per_s": max(raw), "insert_rounds_per_s": svc,
           "raw_rounds_per_s": raw, "ratio": max(svc) / max(raw), "evictions": info["evictions"],
           "full": full, "reserved_bytes": reserved}
    if kept:
        out.update(raw_kept_per_s=max(kept), raw_kept_rounds_per_s=kept, ratio_vs_kept=max(svc) / max(kept))
    return out


def bench_service(sizes: Sequence[int], n_items: dict[int, int], k_samples: int, rounds: int) -> list[dict]:
    """Replay (in this process) fed by an actor process and sampled by a learner process, as
    deployed; the baselines move the same bytes between the same processes. Ingest is measured
    three times: into an empty table with room for everything (each item is new memory), into a
    full table that evicts (a long run's steady state: memory is reused), and into an empty
    table whose server reserved its heap (``replay.reserve_bytes``, replay/heap.py). The
    reserved servers run after every other measurement: glibc keeps the tuning and the faulted
    memory for the rest of the process. The process's malloc is first tuned as ``sag replay``
    tunes its own (:func:`replay.heap.tune`), for the service and the raw subscriber alike."""
    from replay import heap
    from replay.config import ReplayConfig, TableConfig
    from replay.server import ReplayMetrics, ReplayServer
    from sag.bus import Bus
    from sag.metrics import Metrics

    out = []
    heap.tune()
    with common.router(process=True) as bcfg:  # as deployed: the router is a process of its own
        for size in sizes:
            n = n_items[size]
            actor, learner = _Peer(bcfg, common.run_id(), "actor"), _Peer(bcfg, common.run_id(), "learner")
            try:
                item_bytes = actor.call("items", size)
                fill = _ingest(bcfg, actor, item_bytes, n, rounds, 4 << 30, f"{size}f")
                full = _ingest(bcfg, actor, item_bytes, n, rounds, max(n // 2, 8) * item_bytes, f"{size}e")
                # sampling: a table of n items
                rid = common.run_id()
                learner.call("rejoin", rid)  # its ReplayClient asks this server
                rcfg = ReplayConfig(tables=(TableConfig(name="push", max_items=100_000, max_bytes=4 << 30),
                                            TableConfig(name="grasp")))
                rbus = Bus(bcfg, rid, "replay")
                server = ReplayServer(rcfg, rbus, ReplayMetrics(Metrics("replay")), checkpoint_dir="")
                try:
                    time.sleep(0.5)
                    _inserts(server, actor, rbus.key("transitions", actor="bench"), n)
                    lat = learner.call("sample", k_samples)
                    batch_bytes = 32 * item_bytes
                    blob = os.urandom(batch_bytes)
                    raw_key = rbus.key("control", role=f"rawget{size}")
                    rbus.serve(raw_key, lambda m: blob)
                    time.sleep(0.3)
                    raw_lat = learner.call("rawget", raw_key, batch_bytes, k_samples)
                finally:
                    server.stop()
                    rbus.close()
            finally:
                actor.close()
                learner.close()
            row = {"item_bytes": item_bytes, "items_per_round": n, "rounds": rounds,
                   "inserts_per_s": fill["inserts_per_s"], "raw_pubsub_per_s": fill["raw_pubsub_per_s"],
                   "insert_rounds_per_s": fill["insert_rounds_per_s"], "raw_rounds_per_s": fill["raw_rounds_per_s"],
                   "insert_ratio": fill["ratio"], "full_table": full, "full_insert_ratio": full["ratio"],
                   "batches_per_s": len(lat) / sum(lat), "raw_gets_per_s": len(raw_lat) / sum(raw_lat),
                   "batch_p50_ms": 1e3 * common.percentile(lat, 50),
                   "batch_p99_ms": 1e3 * common.percentile(lat, 99),
                   "raw_get_p50_ms": 1e3 * common.percentile(raw_lat, 50),
                   "raw_get_p99_ms": 1e3 * common.percentile(raw_lat, 99), "samples": len(lat)}
            row["batch_ratio"] = row["batches_per_s"] / row["raw_gets_per_s"]
            out.append(row)
        for row, size in zip(out, sizes):
            n = n_items[size]
            actor = _Peer(bcfg, common.run_id(), "actor")
            try:
                actor.call("items", size)
                need = (rounds + 1) * n * row["item_bytes"]  # every round's items, and some room
                res = _ingest(bcfg, actor, row["item_bytes"], n, rounds, 4 << 30, f"{size}r", reserve=need)
            finally:
                actor.close()
            row["reserved_table"] = res
            row["reserved_insert_ratio"] = res["ratio"]
    return out


def bench_memory(budget: int, item: int) -> dict[str, float]:
    """Fill a Table(max_bytes=budget) with 2 x budget of random items; peak traced bytes."""
    from replay.config import TableConfig
    from replay.table import Table

    n = 2 * budget // item
    tracemalloc.start()
    base, _ = tracemalloc.get_traced_memory()
    table = Table(TableConfig(name="mem", max_bytes=budget, max_items=max(64, 4 * budget // item)), rng=0)
    for i in range(n):
        table.insert(os.urandom(item), {"reward": 0.0})
    cur, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    info = table.info()
    return {"budget_bytes": float(budget), "item_bytes": float(item), "inserted_bytes": float(n * item),
            "stored_bytes": float(info["bytes"]), "stored_items": float(info["items"]),
            "peak_traced_bytes": float(peak - base), "final_traced_bytes": float(cur - base),
            "memory_ratio": (peak - base) / budget}


def main(argv: Sequence[str] | None = None) -> int:
    from replay.sumtree import bench_sumtree

    argv = list(argv or [])
    args = common.parser("replay", __doc__.splitlines()[0]).parse_args(argv)
    q = args.quick
    sizes = [100_000, 600_000]
    n_items = {100_000: 40, 600_000: 20} if q else {100_000: 1500, 600_000: 300}  # rounds of ~0.2 s
    # 200 batches: the p99 is the second-slowest, not the slowest of 40
    service = bench_service(sizes, n_items, k_samples=5 if q else 200, rounds=1 if q else 5)
    st = bench_sumtree(n=10**5 if q else 10**6, ops=20_000 if q else 200_000)
    mem = bench_memory(budget=(8 if q else 64) << 20, item=100_000)

    common.print_table("replay ingest vs raw Zenoh pub/sub (same router, same run; best round)",
                       ["item", "table", "inserts/s", "raw pub/sub/s", "ratio", "evictions"],
                       [row for r in service for row in (
                           [f"{r['item_bytes'] / 1e3:.0f} KB", "filling (new memory)", r["inserts_per_s"],
                            r["raw_pubsub_per_s"], r["insert_ratio"], 0],
                           [f"{r['item_bytes'] / 1e3:.0f} KB", "full (evicting)", r["full_table"]["inserts_per_s"],
                            r["full_table"]["raw_pubsub_per_s"], r["full_insert_ratio"],
                            r["full_table"]["evictions"]],
                           [f"{r['item_bytes'] / 1e3:.0f} KB",
                            f"filling, {r['reserved_table']['reserved_bytes'] >> 20} MiB reserved",
                            r["reserved_table"]["inserts_per_s"], r["reserved_table"]["raw_pubsub_per_s"],
                            r["reserved_insert_ratio"], 0])])
    common.print_table("full table vs a raw subscriber that keeps as many payloads (a FIFO; same run)",
                       ["item", "inserts/s", "raw, kept /s", "ratio"],
                       [[f"{r['item_bytes'] / 1e3:.0f} KB", r["full_table"]["inserts_per_s"],
                         r["full_table"]["raw_kept_per_s"], r["full_table"]["ratio_vs_kept"]] for r in service])
    common.print_table("replay sampling vs a raw get of the same bytes (same run)",
                       ["item", "batches/s (32)", "raw gets/s", "p50 ms", "p99 ms", "raw p50 ms", "raw p99 ms"],
                       [[f"{r['item_bytes'] / 1e3:.0f} KB", r["batches_per_s"], r["raw_gets_per_s"],
                         r["batch_p50_ms"], r["batch_p99_ms"], r["raw_get_p50_ms"], r["raw_get_p99_ms"]]
                        for r in service])
    common.print_table("sum tree", ["n", "single updates/s", "batched updates/s (256)", "batches of 8 /s",
                                    "batches of 8, vectorised /s", "samples/s"],
                       [[int(st["n"]), st["single_updates_per_s"], st["batched_updates_per_s"],
                         st["batch8_updates_per_s"], st["batch8_vectorised_updates_per_s"], st["samples_per_s"]]])
    common.print_table("table memory", ["budget MB", "inserted MB", "stored MB", "peak traced MB", "ratio"],
                       [[mem["budget_bytes"] / 2**20, mem["inserted_bytes"] / 2**20, mem["stored_bytes"] / 2**20,
                         mem["peak_traced_bytes"] / 2**20, mem["memory_ratio"]]])
    big = service[-1]
    worst_fill = min(r["insert_ratio"] for r in service)
    worst_full = min(r["full_insert_ratio"] for r in service)
    worst_res = min(r["reserved_insert_ratio"] for r in service)
    targets = [
        common.target_row("insert ratio, filling table (worst size)", worst_fill, ">= 0.8", worst_fill >= 0.8, "x"),
        common.target_row("insert ratio, filling table, heap reserved (worst size)", worst_res, ">= 0.8",
                          worst_res >= 0.8, "x"),
        common.target_row("insert ratio, full table (worst size)", worst_full, ">= 0.8", worst_full >= 0.8, "x"),
        common.target_row("p99 batch 32 x 600 KB", big["batch_p99_ms"], "< 50", big["batch_p99_ms"] < 50, "ms"),
        common.target_row("sum-tree updates/s (batched)", st["batched_updates_per_s"], ">= 200,000",
                          st["batched_updates_per_s"] >= 200_000, "/s"),
        common.target_row("peak memory / budget", mem["memory_ratio"], "<= 1.10", mem["memory_ratio"] <= 1.10, "x"),
    ]
    common.print_table("targets", common.TARGET_HEADER, targets)
    return common.finish("replay", args, {"service": service, "sumtree": st, "memory": mem,
                                          "targets": {r[0]: {"measured": r[1], "target": r[3], "status": r[4]}
                                                      for r in targets}}, argv)
