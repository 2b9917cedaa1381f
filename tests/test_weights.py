"""Weight broadcast over a real Zenoh router: inline, chunked in parallel, late joiners, bad data."""

from __future__ import annotations

import dataclasses
import threading
import time
import types
import zlib

import numpy as np
import pytest

from conftest import wait_for
from sag.metrics import Metrics


def _bad(m: Metrics) -> float:
    return sum(s.value for fam in m.registry.collect() for s in fam.samples if s.name == "sag_bad_messages_total")


def _poll_until(cli, version: int, timeout: float = 20.0):
    got = []

    def ready() -> bool:
        r = cli.poll()
        if r is not None:
            got.append(r)
        return cli.version >= version

    assert wait_for(ready, timeout), f"client at version {cli.version}, wanted {version}"
    return got[-1]


def test_small_weights_ride_in_the_announcement(make_bus, monkeypatch):
    from sag import variables

    queries = []
    orig = variables.WeightsServer._handle
    monkeypatch.setattr(
        variables.WeightsServer, "_handle", lambda self, msg: (queries.append(msg.params), orig(self, msg))[1]
    )
    srv = variables.WeightsServer(make_bus("learner"))
    clients = [variables.WeightsClient(make_bus("actor", str(i))) for i in range(2)]
    try:
        assert wait_for(lambda: len(queries) >= 2, 10)  # each asks "latest" once at start
        queries.clear()
        w = {"conv.weight": np.arange(12, dtype=np.float32).reshape(3, 4)}
        srv.publish(w, stage=1, learner_step=5)
        for c in clients:
            v, arrays = _poll_until(c, 1)
            assert v == 1 and np.array_equal(arrays["conv.weight"], w["conv.weight"])
        assert [q for q in queries if q.get("version") != "latest"] == []  # no chunk was queried
    finally:
        for c in clients:
            c.close()


def test_a_client_that_hears_inline_versions_does_not_ask_for_the_latest(make_bus, monkeypatch):
    from sag import variables

    monkeypatch.setattr(variables, "QUIET_S", 0.3)
    queries = []
    orig = variables.WeightsServer._handle
    monkeypatch.setattr(
        variables.WeightsServer, "_handle", lambda self, msg: (queries.append(msg.params), orig(self, msg))[1]
    )
    srv = variables.WeightsServer(make_bus("learner"))
    cli = variables.WeightsClient(make_bus("actor", "0"))
    try:
        for step in range(20):  # a version every 0.1 s for 2 s
            srv.publish({"w": np.full(4, step, np.float32)}, stage=1, learner_step=step)
            if step == 0:  # once the client acts with a version its start-up queries stop
                _poll_until(cli, 1, timeout=5)
            if step == 4:
                queries.clear()
            cli.poll()
            time.sleep(0.1)
        assert wait_for(lambda: (cli.poll(), cli.version >= 20)[1], 10), cli.version
        assert queries == []  # 1.5 s of versions: 5 quiet periods' worth
        assert wait_for(lambda: queries, 5), "a quiet client asks for the latest version"
        assert queries[0].get("version") == "latest"
    finally:
        cli.close()


def _large_setup(make_bus, monkeypatch):
    from sag import variables

    monkeypatch.setattr(variables, "CHUNK_BYTES", 4096)
    srv = variables.WeightsServer(make_bus("learner"))
    srv.inline_bytes = 0
    m = Metrics("actor")
    cli = variables.WeightsClient(make_bus("actor", "0"), on_bad=m.bad_message)
    # the client's first "latest" query finds nothing; wait until its subscription is live
    time.sleep(0.5)
    rng = np.random.default_rng(0)
    w = {"a": rng.random(5000).astype(np.float32), "b": rng.integers(0, 9, 300).astype(np.int64)}
    return variables, srv, cli, m, w


def test_large_weights_are_pushed_in_chunks_and_need_no_query(make_bus, monkeypatch):
    _, srv, cli, m, w = _large_setup(make_bus, monkeypatch)
    try:
        ann = srv.publish(w, stage=2, learner_step=9)
        assert ann.num_chunks >= 4
        v, arrays = _poll_until(cli, 1)
        assert np.array_equal(arrays["a"], w["a"]) and np.array_equal(arrays["b"], w["b"])
        assert cli.stage == 2 and cli.queried_chunks == 0 and _bad(m) == 0
    finally:
        cli.close()


def test_a_lost_or_corrupt_pushed_chunk_is_queried_alone(make_bus, monkeypatch):
    """A pushed chunk that never arrives, and one that fails its CRC (counted), are fetched
    from the queryable; the others come from the push."""
    variables, srv, cli, m, w = _large_setup(make_bus, monkeypatch)
    push = srv._push
    sent = []

    def lossy(frame: bytes) -> None:
        i = len(sent)
        sent.append(i)
        if i == 1:
            return  # lost
        if i == 2:
            frame = frame[:-1] + bytes([frame[-1] ^ 0xFF])  # corrupted on the way
        push(frame)

    srv._push = lossy
    try:
        ann = srv.publish(w, stage=1, learner_step=1)
        v, arrays = _poll_until(cli, 1)
        assert np.array_equal(arrays["a"], w["a"])
        assert cli.queried_chunks == 2 and len(sent) == ann.num_chunks
        assert _bad(m) == 1  # the corrupt one
    finally:
        cli.close()


def test_a_chunked_version_is_announced_without_checksums_and_each_frame_carries_its_own(make_bus, monkeypatch):
    """The announcement goes out before any chunk is checksummed; a frame whose CRC-32 field
    does not match its data is refused (counted) and the chunk queried; a query for a chunk
    the publish has not framed yet is answered from the version's bytes."""

    from sag.bus import Message
    from sag.wire import WeightsAnnouncement, decode

    variables, srv, cli, m, w = _large_setup(make_bus, monkeypatch)
    announced, mid_publish = [], []
    announce, push = srv._announce, srv._push

    def spy_announce(payload: bytes) -> None:
        announced.append(decode(payload, WeightsAnnouncement))
        assert srv._versions[announced[-1].version].chunks == []  # announced before any chunk is framed
        announce(payload)

    def bad_crc(frame: bytes) -> None:
        if not mid_publish:  # while chunk 0 is pushed, the last chunk is not framed yet
            ann = announced[-1]
            assert len(srv._versions[ann.version].chunks) < ann.num_chunks
            mid_publish.append(
                srv._handle(Message("k", b"", {"version": str(ann.version), "chunk": str(ann.num_chunks - 1)}))
            )
        if frame[12:16] == (1).to_bytes(4, "little"):  # chunk 1: the CRC field is wrong, its data is not
            frame = frame[:16] + bytes([frame[16] ^ 1]) + frame[17:]
        push(frame)

    srv._announce, srv._push = spy_announce, bad_crc
    try:
        ann = srv.publish(w, stage=1, learner_step=3)
        v, arrays = _poll_until(cli, 1)
        assert announced[0].crc32 == [] and ann.num_chunks >= 4
        assert np.array_equal(arrays["a"], w["a"]) and np.array_equal(arrays["b"], w["b"])
        assert cli.queried_chunks == 1 and _bad(m) == 1
        version, index, crc, data = variables._parse_frame(mid_publish[0])
        assert (version, index) == (ann.version, ann.num_chunks - 1)
        assert variables._frame_crc(version, index, data) == crc
        assert srv._versions[ann.version].blob == b""  # framed: the version is held once
    finally:
        cli.close()


def test_a_chunk_cannot_pass_for_another_slot_and_an_inline_version_needs_its_checksums():
    """The frame's CRC-32 covers its version and index: a chunk relabelled as another slot (or
    version) fails it; an inline announcement that lists no checksums is refused."""
    import pytest

    from sag import variables
    from sag.wire import WeightsAnnouncement

    ann = WeightsAnnouncement(version=3, stage=1, learner_step=0, nbytes=8, num_chunks=2, chunk_bytes=4, crc32=[])
    frame = variables.chunk_frame(3, 0, b"abcd")
    version, index, crc, data = variables._parse_frame(frame)
    variables._check_chunk(ann, 0, data, crc)  # as sent
    for v, i in ((3, 1), (4, 0)):
        relabelled = variables._parse_frame(frame[:4] + v.to_bytes(8, "little") + i.to_bytes(4, "little") + frame[16:])
        with pytest.raises(ValueError):
            variables._check_chunk(
                dataclasses.replace(ann, version=relabelled[0]), relabelled[1], relabelled[3], relabelled[2]
            )
    with pytest.raises(ValueError):  # no checksum at all
        variables._check_chunk(ann, 0, b"abcd")
    inline = dataclasses.replace(ann, nbytes=4, num_chunks=1, chunk_bytes=4)
    with pytest.raises(ValueError):
        variables._check_chunk(inline, 0, b"abcd")
    variables._check_chunk(dataclasses.replace(inline, crc32=[zlib.crc32(b"abcd")]), 0, b"abcd")


def test_a_client_reuses_a_mapping_only_once_nothing_refers_to_it(make_bus, monkeypatch):
    """Arrays an actor still holds are never overwritten by a later version; a mapping whose
    arrays were let go is reused for the next version of the same size."""
    variables, srv, cli, m, w = _large_setup(make_bus, monkeypatch)
    try:
        srv.publish(w, stage=1, learner_step=1)
        _, held = _poll_until(cli, 1)  # the actor keeps version 1's arrays
        kept = {k: a.copy() for k, a in held.items()}
        for step in range(2, 7):
            srv.publish({"a": w["a"] + step, "b": w["b"] + step}, stage=1, learner_step=step)
            _, arrays = _poll_until(cli, step)
            assert np.array_equal(arrays["a"], w["a"] + step)
            del arrays  # let go, as an actor does once it loaded them
        assert all(np.array_equal(held[k], kept[k]) for k in kept)
        assert cli.reused_mappings >= 2 and _bad(m) == 0
    finally:
        cli.close()


def test_a_late_joiner_gets_the_current_version_at_once(make_bus):
    from sag.variables import WeightsClient, WeightsServer

    srv = WeightsServer(make_bus("learner"))
    for step in range(3):
        srv.publish({"w": np.full(4, step, np.float32)}, stage=1, learner_step=step)
    cli = WeightsClient(make_bus("actor", "late"))
    try:
        v, arrays = _poll_until(cli, 3, timeout=10)
        assert v == 3 and arrays["w"][0] == 2
    finally:
        cli.close()


def test_inline_weights_with_a_wrong_checksum_are_refused_and_counted(make_bus):
    import zlib

    from sag.variables import WeightsClient
    from sag.wire import WeightsAnnouncement, encode, encode_arrays

    m = Metrics("actor")
    cli = WeightsClient(make_bus("actor", "0"), on_bad=m.bad_message)
    evil = make_bus("learner", "evil")
    pub = evil.publisher(evil.key("weights_announce"))
    try:
        blob = encode_arrays({"w": np.ones(3, np.float32)})
        n = len(blob)
        bad_crc = WeightsAnnouncement(
            version=7,
            stage=1,
            learner_step=0,
            nbytes=n,
            num_chunks=1,
            chunk_bytes=n,
            crc32=[zlib.crc32(blob) ^ 1],
            data=blob,
        )
        bad_len = WeightsAnnouncement(
            version=8,
            stage=1,
            learner_step=0,
            nbytes=n,
            num_chunks=1,
            chunk_bytes=n,
            crc32=[zlib.crc32(blob + b"x")],
            data=blob + b"x",
        )
        bad_layout = WeightsAnnouncement(
            version=9,
            stage=1,
            learner_step=0,
            nbytes=n,
            num_chunks=2,
            chunk_bytes=n,
            crc32=[zlib.crc32(blob)],
            data=blob,
        )
        assert wait_for(
            lambda: (pub(encode(bad_crc)), pub(encode(bad_len)), pub(encode(bad_layout)), _bad(m) >= 3)[3], 10, 0.3
        )
        # the learner's form: the weights as the payload, the announcement as the attachment
        from sag.variables import inline_header

        def checksum_failures() -> float:
            return sum(
                s.value
                for fam in m.registry.collect()
                for s in fam.samples
                if s.name == "sag_bad_messages_total" and s.labels.get("reason") == "bad_checksum"
            )

        before = checksum_failures()
        attached = inline_header(dataclasses.replace(bad_crc, version=10, data=b""))
        assert wait_for(lambda: (pub(bytes(blob), attached), checksum_failures() > before)[1], 10, 0.3)
        assert cli.poll() is None and cli.version == 0
        # and the same form with the right checksum is installed (the attachment did arrive)
        good = inline_header(dataclasses.replace(bad_crc, version=11, crc32=[zlib.crc32(blob)], data=b""))
        pub(bytes(blob), good)
        got = _poll_until(cli, 11)
        assert got is not None and np.array_equal(got[1]["w"], np.ones(3, np.float32))
    finally:
        cli.close()


def test_a_corrupt_chunk_from_the_queryable_is_refused_and_counted(make_bus, monkeypatch):
    """A chunk that does not match the announcement's CRC-32 is never installed; the next
    good version is."""
    from sag import variables

    monkeypatch.setattr(variables, "CHUNK_BYTES", 4096)
    m = Metrics("actor")
    srv = variables.WeightsServer(make_bus("learner"))
    srv.inline_bytes = 0
    w = {"a": np.arange(3000, dtype=np.float32)}
    ann = srv.publish(w, stage=1, learner_step=1)
    pub = srv._versions[ann.version]
    frame = pub.chunks[1]
    pub.chunks[1] = frame[:20] + bytes([frame[20] ^ 0xFF]) + frame[21:]  # flipped in the server after the CRC
    cli = variables.WeightsClient(make_bus("actor", "0"), on_bad=m.bad_message)
    try:
        assert wait_for(lambda: _bad(m) >= 1, 10)
        assert cli.poll() is None and cli.version == 0
        srv.publish({"a": w["a"] + 1}, stage=1, learner_step=2)
        v, arrays = _poll_until(cli, 2)
        assert v == 2 and arrays["a"][0] == 1.0
    finally:
        cli.close()


def test_forged_announcements_are_counted_and_do_not_stop_the_real_versions(make_bus):
    """Huge or inconsistent numbers, a version far ahead that nobody serves: each is refused
    or given up, and the learner's next real version still reaches the client."""
    import zlib

    from sag.variables import WeightsClient, WeightsServer
    from sag.wire import WeightsAnnouncement, encode

    m = Metrics("actor")
    srv = WeightsServer(make_bus("learner"))
    cli = WeightsClient(make_bus("actor", "0"), on_bad=m.bad_message)
    evil = make_bus("learner", "evil")
    pub = evil.publisher(evil.key("weights_announce"))
    try:
        huge = WeightsAnnouncement(
            version=5, stage=1, learner_step=0, nbytes=2**64 - 1, num_chunks=1, chunk_bytes=2**64 - 1, crc32=[0]
        )
        negative = WeightsAnnouncement(
            version=6, stage=1, learner_step=0, nbytes=-5, num_chunks=1, chunk_bytes=4, crc32=[0]
        )
        assert wait_for(lambda: (pub(encode(huge)), pub(encode(negative)), _bad(m) >= 2)[2], 10, 0.3)
        ahead = WeightsAnnouncement(
            version=2**61, stage=1, learner_step=0, nbytes=8, num_chunks=1, chunk_bytes=8, crc32=[zlib.crc32(bytes(8))]
        )
        pub(encode(ahead))  # well formed, but no one serves it: the fetch fails and is given up
        time.sleep(1.0)
        srv.publish({"w": np.full(3, 7.0, np.float32)}, stage=1, learner_step=1)
        v, arrays = _poll_until(cli, 1)
        assert v == 1 and arrays["w"][0] == 7.0
    finally:
        cli.close()


def test_background_publisher_returns_at_once_and_publishes_the_newest():
    """Logic only (a fake server): the loop hands over snapshots; a snapshot replaced while
    an older one is being published is dropped and counted; flush waits for the last."""
    from sag.variables import BackgroundPublisher

    release, entered = threading.Event(), threading.Event()
    published = []

    class SlowServer:
        def publish(self, arrays, stage, learner_step):
            entered.set()
            release.wait(10)
            published.append(learner_step)
            return types.SimpleNamespace(version=len(published), nbytes=0)

    seen = []
    pub = BackgroundPublisher(SlowServer(), on_published=lambda ann, secs: seen.append(ann.version))
    t0 = time.monotonic()
    pub.submit({"w": np.zeros(2, np.float32)}, 1, 1)
    assert entered.wait(5)  # the thread is inside the slow publish of step 1
    for step in range(2, 5):
        pub.submit({"w": np.zeros(2, np.float32)}, 1, step)
    assert time.monotonic() - t0 < 1.0  # none of the submits waited for the slow publish
    release.set()
    assert pub.flush(10)
    assert published[0] == 1 and published[-1] == 4 and len(published) == 2  # 2 and 3 were superseded
    assert pub.superseded == 2 and seen == [1, 2]
    pub.close()


def test_an_inline_header_round_trips_and_its_lengths_are_checked():
    """The attachment of an inline version: fixed fields and its CRC-32s, read back exactly;
    a cut one, one whose count of checksums lies and a payload of the wrong length are refused."""
    import struct

    from sag.variables import INLINE_MAGIC, _INLINE_HEAD, _parse_inline, inline_header
    from sag.wire import WeightsAnnouncement, WireError

    blob = bytes(range(256)) * 40
    ann = WeightsAnnouncement(
        version=2**40,
        stage=3,
        learner_step=12345,
        nbytes=len(blob),
        num_chunks=3,
        chunk_bytes=4096,
        crc32=[1, 2**32 - 1, zlib.crc32(blob)],
    )
    head = inline_header(ann)
    got, data = _parse_inline(head, blob)
    assert got == ann and bytes(data) == blob
    lying = INLINE_MAGIC + _INLINE_HEAD.pack(1, 1, 0, len(blob), 4, 4096) + struct.pack("<3I", 1, 2, 3)
    for bad, payload in (
        (head[:-1], blob),
        (head[:10], blob),
        (lying, blob),
        (head, blob[:-1]),
        (INLINE_MAGIC + _INLINE_HEAD.pack(1, 1, 0, 0, 0, 1), b""),
    ):
        with pytest.raises(WireError):
            _parse_inline(bad, payload)
