"""replay/heap.py: a reserved heap takes a thread's new items without page faults.

Counted, not timed: the minor page faults (``getrusage(RUSAGE_THREAD)``) of the thread that
copies 150 items of 100 KB into new ``bytes``, as replay's ingest thread copies samples out of
Zenoh. Each check runs in its own interpreter: the malloc tuning is process-wide.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ITEMS, ITEM = 150, 100_000
PAGES = ITEMS * ITEM // 4096

SCRIPT = r"""
import json, os, resource, sys, threading
from replay import heap
want, frac, out = int(sys.argv[1]), float(sys.argv[2]), {}
def work():
    r = heap.reserve(want, max_fraction=frac)
    src = memoryview(os.urandom(%(item)d))
    before = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    keep = [bytes(src) for _ in range(%(items)d)]
    out.update(faults=resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - before, nbytes=r.nbytes,
               reason=r.reason, thread=r.thread, mine=threading.current_thread().name)
t = threading.Thread(target=work, name="ingest")
t.start(); t.join()
print(json.dumps(out))
""" % {"item": ITEM, "items": ITEMS}


def _thp_always() -> bool:
    try:
        return "[always]" in Path("/sys/kernel/mm/transparent_hugepage/enabled").read_text()
    except OSError:
        return False


def _glibc() -> bool:
    from replay import heap

    return heap._libc() is not None


pytestmark = [
    pytest.mark.skipif(
        not sys.platform.startswith("linux") or not _glibc(),
        reason="mallopt's parameters and RUSAGE_THREAD are glibc's and Linux's",
    ),
    # huge pages back the heap 2 MiB at a time: far fewer faults to count either way
    pytest.mark.skipif(_thp_always(), reason="transparent huge pages are always on"),
]


def _interpreter(script: str, *args: str) -> dict:
    """Run ``script`` in a fresh interpreter (the malloc tuning is process-wide); its last line's JSON."""
    r = subprocess.run(
        [sys.executable, "-c", script, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def _run(want: int, max_fraction: float = 0.5) -> dict:
    return _interpreter(SCRIPT, str(want), repr(max_fraction))


def test_new_items_fault_without_a_reservation():
    got = _run(0)
    assert got["nbytes"] == 0 and got["reason"] == "nothing asked"
    assert got["faults"] > PAGES // 2, got  # the baseline the reservation must beat


def test_a_reserved_heap_takes_new_items_without_faults():
    got = _run(64 << 20)
    assert got["nbytes"] == 64 << 20 and got["reason"] == "", got
    assert got["thread"] == got["mine"] == "ingest"
    assert got["faults"] < PAGES // 20, got  # the 15 MB fit in the 64 MiB faulted in before


TUNE_SCRIPT = r"""
import json, os, resource, sys, threading
from replay import heap
tuned, out = sys.argv[1] == "1", {}
def work():
    out["tuned"] = heap.tune() if tuned else False
    src = memoryview(os.urandom(%(item)d))
    keep = [bytes(src) for _ in range(%(items)d)]
    del keep  # a batch dropped (or evicted): glibc gives the top of the heap back unless tuned
    before = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    keep = [bytes(src) for _ in range(%(items)d)]
    out["faults"] = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - before
t = threading.Thread(target=work)
t.start(); t.join()
print(json.dumps(out))
""" % {"item": ITEM, "items": ITEMS}


@pytest.mark.parametrize("tuned", [False, True])
def test_a_tuned_heap_reuses_what_was_freed(tuned):
    """heap.tune() (which `sag replay` applies): items freed and made again cost no page faults;
    untuned, glibc returned them to the kernel and the next ones fault in again."""
    got = _interpreter(TUNE_SCRIPT, "1" if tuned else "0")
    assert got["tuned"] is tuned
    if tuned:
        assert got["faults"] < PAGES // 20, got
    else:  # glibc's default gave back about a quarter of them here (994 of 3,662 pages)
        assert got["faults"] > PAGES // 10, got


def test_the_reservation_is_cut_to_the_memory_available():
    from replay import heap

    avail = heap.available_bytes()
    assert avail is not None and avail > 0
    frac = (16 << 20) / avail  # a cap of about 16 MiB: the test stays small
    got = _run(2 * avail, max_fraction=frac)  # twice the memory there is: cut, not an OOM
    assert got["reason"].startswith("cut to") and (8 << 20) < got["nbytes"] <= (20 << 20), got


def test_the_replay_server_reserves_on_its_ingest_thread_and_still_stores(make_bus):
    """``replay.reserve_bytes`` (cut to the tables' byte budget) is faulted in on the thread that
    copies transitions out of Zenoh, before the server starts, and ingest works after it.
    (In this process: the tuning it leaves keeps freed memory in the heap, which tests can bear.)"""
    from conftest import wait_for
    from sag.sections.replay import ReplayConfig, TableConfig
    from replay.server import ReplayMetrics, ReplayServer
    from lab.bench.common import sized_transition_bytes
    from sag.metrics import Metrics
    from sag.wire import TransitionMsg, decode, encode_transition

    cfg = ReplayConfig(
        tables=(TableConfig(name="push", max_bytes=12 << 20), TableConfig(name="grasp", max_bytes=4 << 20)),
        reserve_bytes=1 << 30,
    )
    m = Metrics("replay")
    server = ReplayServer(cfg, make_bus("replay"), ReplayMetrics(m), "")
    try:
        r = server.reservation
        assert r is not None and r.nbytes == 16 << 20 and r.reason == "", r  # the budget, not the 1 GiB asked
        assert r.thread.startswith("sub:") and "transitions" in r.thread
        assert server.mx.reserved._value.get() == 16 << 20
        bus = make_bus("actor", "a")
        pub = bus.publisher(bus.key("transitions", actor="a"))
        assert wait_for(pub.matching, 10)
        for i in range(5):
            t = decode(sized_transition_bytes(50_000, seed=i), TransitionMsg)
            t.seq = i + 1
            pub(*encode_transition(t))
        assert wait_for(lambda: server.tables["push"].size == 5, 20)
    finally:
        server.stop()


def test_a_restored_table_is_counted_against_the_reservation(make_bus, tmp_path):
    """Restored items take their share of the byte budget: the reservation is what is left, and
    the tables are restored on the ingest thread (whose heap later inserts reuse)."""
    from sag.sections.replay import ReplayConfig, TableConfig
    from replay.server import ReplayMetrics, ReplayServer
    from sag.metrics import Metrics

    cfg = ReplayConfig(
        tables=(TableConfig(name="push", max_bytes=12 << 20), TableConfig(name="grasp", max_bytes=4 << 20)),
        reserve_bytes=1 << 30,
    )
    first = ReplayServer(cfg, make_bus("replay", "a"), ReplayMetrics(Metrics("replay")), str(tmp_path))
    try:
        for i in range(5):
            first.tables["push"].insert(bytes([i]) * (1 << 20), {"reward": 0.0})
        assert first.checkpoint() is not None
    finally:
        first.stop()
    second = ReplayServer(cfg, make_bus("replay", "b"), ReplayMetrics(Metrics("replay")), str(tmp_path))
    try:
        assert second.tables["push"].size == 5
        r = second.reservation
        assert r is not None and r.nbytes == (16 << 20) - (5 << 20), r  # the budget less what came back
    finally:
        second.stop()


def test_no_reservation_by_default(make_bus):
    from sag.sections.replay import ReplayConfig
    from replay.server import ReplayMetrics, ReplayServer
    from sag.metrics import Metrics

    server = ReplayServer(ReplayConfig(), make_bus("replay"), ReplayMetrics(Metrics("replay")), "")
    try:
        assert ReplayConfig().reserve_bytes == 0 and server.reservation is None
    finally:
        server.stop()


@pytest.mark.parametrize("value", [-1, 1.5, True, "1G"])
def test_reserve_bytes_is_checked(value):
    from sag.sections.replay import ReplayConfig

    with pytest.raises(ValueError, match="reserve_bytes"):
        ReplayConfig(reserve_bytes=value)
