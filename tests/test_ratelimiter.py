"""RateLimiter: Reverb's inequalities, blocking and release across threads, timeouts."""

from __future__ import annotations

import threading

import pytest

from sag.sections.replay import TableConfig
from replay.ratelimiter import NotReady, RateLimited, RateLimiter
from replay.table import Table


def _table(**kw) -> Table:
    return Table(TableConfig(name="t", max_items=1000, **kw), rng=0)


def _run_in_thread(fn):
    """Start fn in a thread; return (thread, done event, result box)."""
    done, box = threading.Event(), {}

    def body() -> None:
        try:
            box["value"] = fn()
        except Exception as exc:  # noqa: BLE001 - reported to the test
            box["error"] = exc
        done.set()

    t = threading.Thread(target=body, daemon=True)
    t.start()
    return t, done, box


def test_inequalities_match_reverb_on_a_grid() -> None:
    spi, min_size, buf = 2.0, 3, 4.0
    lim = RateLimiter(min_size, spi, buf)
    lo, hi = min_size * spi - buf, min_size * spi + buf
    for inserts in range(0, 12):
        for samples in range(0, 30):
            for deletes in (0, min(2, inserts)):
                lim.inserts, lim.samples, lim.deletes = inserts, samples, deletes
                size = inserts - deletes
                assert lim.can_insert(1) == (size + 1 <= min_size or (inserts + 1) * spi - samples <= hi)
                assert lim.can_sample(2) == (size >= min_size and inserts * spi - (samples + 2) >= lo)


def test_insert_blocks_when_ahead_and_proceeds_after_a_sample() -> None:
    table = _table(samples_per_insert=1.0, error_buffer=2.0, min_size_to_sample=1)
    for i in range(3):  # (inserts + 1) * 1 - 0 <= 1 + 2 allows 3 inserts
        table.insert(b"x", {"i": i}, timeout=0)
    with pytest.raises(RateLimited, match="ratio"):
        table.insert(b"x", timeout=0)
    t, done, box = _run_in_thread(lambda: table.insert(b"late", timeout=5.0))
    assert not done.wait(0.2), "the fourth insert should block"
    assert table.info()["insert_waits"] == 2
    table.sample(1, timeout=0)
    assert done.wait(5.0), "the insert should proceed once a sample moved the ratio"
    t.join()
    assert box == {"value": 3}
    info = table.info()
    assert info["inserts"] == 4 and info["insert_timeouts"] == 1
    assert info["rate_limiter_wait_s"] >= 0.2


def test_sample_blocks_below_min_size_then_proceeds() -> None:
    table = _table(min_size_to_sample=3)
    t, done, box = _run_in_thread(lambda: table.sample(2, timeout=5.0))
    for i in range(3):
        assert not done.wait(0.1), f"sampling must wait with {i} items"
        table.insert(bytes([i]))
    assert done.wait(5.0)
    t.join()
    assert len(box["value"]) == 2 and table.info()["sample_waits"] == 1


def test_sample_blocks_on_the_ratio_then_proceeds_after_an_insert() -> None:
    table = _table(samples_per_insert=1.0, error_buffer=1.0, min_size_to_sample=1)
    table.insert(b"a")
    table.sample(1, timeout=0)  # inserts*1 - (samples+1) >= 1 - 1 holds once
    with pytest.raises(RateLimited) as err:
        table.sample(1, timeout=0.05)
    assert err.value.side == "sample" and err.value.waited_s >= 0.05
    t, done, box = _run_in_thread(lambda: table.sample(1, timeout=5.0))
    assert not done.wait(0.2)
    table.insert(b"b")
    assert done.wait(5.0)
    t.join()
    assert "value" in box
    info = table.info()
    assert info["sample_timeouts"] == 1 and info["sample_waits"] == 2 and info["samples"] == 2


def test_min_size_timeout_is_not_ready_but_not_rate_limited() -> None:
    table = _table(min_size_to_sample=2)
    table.insert(b"a")
    with pytest.raises(NotReady) as err:
        table.sample(1, timeout=0.01)
    assert not isinstance(err.value, RateLimited)
    assert "below min size (1 < 2)" in err.value.reason


def test_no_ratio_never_blocks_inserts() -> None:
    table = _table(samples_per_insert=None, min_size_to_sample=1)
    for _ in range(200):
        table.insert(b"z", timeout=0)
    assert len(table.sample(64, timeout=0)) == 64
    assert table.info()["insert_waits"] == 0


def test_close_wakes_waiters() -> None:
    table = _table(min_size_to_sample=5)
    t, done, box = _run_in_thread(lambda: table.sample(1, timeout=10.0))
    assert not done.wait(0.1)
    table.close()
    assert done.wait(5.0)
    t.join()
    assert isinstance(box["error"], NotReady) and box["error"].reason == "closed"
    with pytest.raises(NotReady, match="closed"):
        table.insert(b"x")


def test_impossible_batches_and_buffers_are_refused() -> None:
    table = _table(samples_per_insert=1.0, error_buffer=2.0)
    with pytest.raises(ValueError, match="never be sampled"):
        table.sample(5, timeout=0)
    with pytest.raises(ValueError, match="error_buffer"):
        TableConfig(name="t", samples_per_insert=4.0, error_buffer=2.0)
    with pytest.raises(ValueError, match="error_buffer"):
        RateLimiter(1, 4.0, 2.0)


def test_state_round_trip() -> None:
    lim = RateLimiter(2, 1.0, 3.0)
    lim.inserts, lim.samples, lim.deletes, lim.insert_waits = 9, 4, 2, 1
    other = RateLimiter(2, 1.0, 3.0)
    other.load_state(lim.state())
    assert other.state() == lim.state()
    with pytest.raises(ValueError, match="deletes"):
        other.load_state({**lim.state(), "deletes": 10})
