"""Contract tests of the frame-pair stream against a real redis-server on a free port."""

from __future__ import annotations

import pytest
import redis

from sag.store import FrameStream, StreamFull


def test_push_read_ack_deletes_only_acknowledged(redis_server):
    s = FrameStream(redis_server.config(), "t")
    s.ensure_group()
    for i in range(5):
        s.push(f"f{i}", bytes([i]))
    got = s.read("c1", count=3, block_ms=100)
    assert [e.frame_id for e in got] == ["f0", "f1", "f2"]
    assert s.ack([got[0].entry_id]) == 1
    assert s.length() == 4 and s.pending() == 2


def test_stale_entries_are_claimed_by_another_consumer(redis_server):
    s = FrameStream(redis_server.config(), "t")
    s.ensure_group()
    s.push("a", b"1")
    first = s.read("dead", count=1, block_ms=100)
    assert first and not s.read("alive", count=1, block_ms=50)
    claimed = s.claim_stale("alive", min_idle_ms=0)
    assert [e.frame_id for e in claimed] == ["a"]
    s.ack([claimed[0].entry_id])
    assert s.pending() == 0 and s.length() == 0


def test_full_stream_makes_the_producer_wait_instead_of_trimming(redis_server):
    s = FrameStream(redis_server.config(max_len=2), "t")
    s.ensure_group()
    s.push("a", b"1")
    s.push("b", b"2")
    with pytest.raises(StreamFull):
        s.push("c", b"3", wait_s=0.3)
    assert s.length() == 2  # nothing unread was dropped


def test_unauthenticated_client_is_refused(redis_server):
    from sag.config import RedisConfig

    s = FrameStream(RedisConfig(host="127.0.0.1", port=redis_server.port), "t")
    with pytest.raises(redis.AuthenticationError):
        s.r.xlen(s.key)
