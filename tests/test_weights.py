"""Weight broadcast over a real Zenoh router: inline, chunked in parallel, late joiners, bad data."""
from __future__ import annotations

import hashlib

import numpy as np

from conftest import wait_for
from sag.metrics import Metrics


def _bad(m: Metrics) -> float:
    return sum(s.value for fam in m.registry.collect() for s in fam.samples
               if s.name == "sag_bad_messages_total")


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
    monkeypatch.setattr(variables.WeightsServer, "_handle", lambda self, msg: (queries.append(msg.params),
                                                                               orig(self, msg))[1])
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


def test_large_weights_are_fetched_in_parallel_chunks(make_bus, monkeypatch):
    from sag import variables

    monkeypatch.setattr(variables, "CHUNK_BYTES", 4096)
    srv = variables.WeightsServer(make_bus("learner"))
    srv.inline_bytes = 0
    cli = variables.WeightsClient(make_bus("actor", "0"))
    try:
        rng = np.random.default_rng(0)
        w = {"a": rng.random(5000).astype(np.float32), "b": rng.integers(0, 9, 300).astype(np.int64)}
        ann = srv.publish(w, stage=2, learner_step=9)
        assert ann.num_chunks >= 4
        v, arrays = _poll_until(cli, 1)
        assert np.array_equal(arrays["a"], w["a"]) and np.array_equal(arrays["b"], w["b"])
        assert cli.stage == 2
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
    from sag.variables import WeightsClient
    from sag.wire import WeightsAnnouncement, encode, encode_arrays

    m = Metrics("actor")
    cli = WeightsClient(make_bus("actor", "0"), on_bad=m.bad_message)
    evil = make_bus("learner", "evil")
    pub = evil.publisher(evil.key("weights_announce"))
    try:
        blob = encode_arrays({"w": np.ones(3, np.float32)})
        good = hashlib.sha256(blob).hexdigest()
        bad_sha = WeightsAnnouncement(version=7, stage=1, learner_step=0, nbytes=len(blob), sha256="0" * 64,
                                      num_chunks=1, data=blob)
        bad_blob = WeightsAnnouncement(version=8, stage=1, learner_step=0, nbytes=len(blob) + 1,
                                       sha256=good, num_chunks=1, data=blob + b"x")
        assert wait_for(lambda: (pub(encode(bad_sha)), pub(encode(bad_blob)), _bad(m) >= 2)[2], 10, 0.3)
        assert cli.poll() is None and cli.version == 0
    finally:
        cli.close()
