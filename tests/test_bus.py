"""Contract tests of the transport against a real Zenoh router on a free port."""

from __future__ import annotations

import threading

import pytest

from sag.bus import BusError
from tests.conftest import wait_for


def test_publish_subscribe_delivers_in_order(make_bus):
    a, b = make_bus("actor", "1"), make_bus("replay")
    got = []
    b.subscribe(b.key("transitions", actor="*"), lambda m: got.append((m.key, m.payload)))
    pub = a.publisher(a.key("transitions", actor="1"))
    wait_for(lambda: False, 0.3)
    for i in range(50):
        pub(bytes([i]) * 1000)
    assert wait_for(lambda: len(got) == 50)
    assert [p[0] for _, p in got] == list(range(50))
    assert got[0][0] == "sag/t/transitions/1"


def test_request_reply_and_error_reply(make_bus):
    server, client = make_bus("replay"), make_bus("learner")

    def handler(msg):
        if msg.params.get("fail"):
            raise BusError("not ready")
        return msg.payload[::-1] + msg.params.get("n", "").encode()

    server.serve(server.key("sample", table="push"), handler)
    wait_for(lambda: False, 0.3)
    assert client.request(client.key("sample", table="push"), b"abc", {"n": "32"}) == b"cba32"
    with pytest.raises(BusError, match="not ready"):
        client.request(client.key("sample", table="push"), b"", {"fail": "1"})


def test_request_without_responder_times_out(make_bus):
    c = make_bus("learner")
    with pytest.raises(BusError):
        c.request(c.key("sample", table="nobody"), b"", timeout=0.5)


def test_liveliness_shows_joins_and_leaves(make_bus, router):
    from sag.bus import Bus

    watcher = make_bus("launcher")
    events = []
    watcher.watch_alive(lambda role, inst, alive: events.append((role, inst, alive)))
    actor = Bus(router.cfg, "t", "actor", "7")
    assert wait_for(lambda: ("actor", "7") in watcher.alive())
    actor.close()
    assert wait_for(lambda: ("actor", "7", False) in events)
    assert ("actor", "7") not in watcher.alive()


def test_handler_may_block_without_stalling_other_keys(make_bus):
    a, b = make_bus("x"), make_bus("y")
    release = threading.Event()
    fast = []
    b.subscribe(b.key("heartbeat", role="slow", instance="0"), lambda m: release.wait(5))
    b.subscribe(b.key("heartbeat", role="fast", instance="0"), lambda m: fast.append(1))
    wait_for(lambda: False, 0.3)
    a.publish(a.key("heartbeat", role="slow", instance="0"), b"x")
    a.publish(a.key("heartbeat", role="fast", instance="0"), b"y")
    assert wait_for(lambda: fast == [1], 3)
    release.set()


def test_a_request_on_a_closed_session_is_a_bus_error(make_bus):
    """A background fetch racing a role's shutdown must see BusError, not zenoh's ZError."""
    import pytest

    from sag.bus import BusError

    b = make_bus("actor", "closing")
    b.close()
    with pytest.raises(BusError):
        b.request(b.key("weights"), params={"version": "latest"}, timeout=1)


def test_shared_memory_is_off_unless_configured():
    """Zenoh's implicit shared-memory pools (16 MiB per session that sends >= 3 KB) outlive
    their session in the router, so every role restart grew it by ~20 MB: off by default."""
    import json

    from sag.bus import _session_config
    from sag.config import BusConfig

    for mode, listen in (("client", False), ("router", True)):
        off = json.loads(
            _session_config(BusConfig(), mode, ["tcp/127.0.0.1:1"], listen).get_json("transport/shared_memory/enabled")
        )
        on = json.loads(
            _session_config(BusConfig(shared_memory=True), mode, ["tcp/127.0.0.1:1"], listen).get_json(
                "transport/shared_memory/enabled"
            )
        )
        assert (off, on) == (False, True)


def test_pushed_chunks_may_wait_for_queue_room():
    """DROP publishers of fragmented messages (pushed weight chunks over TCP) wait up to
    bus.drop_fragments_wait_s for queue room (Zenoh's 50 ms dropped most 4 MiB chunks)."""
    import json

    from sag.bus import _session_config
    from sag.config import BusConfig, ConfigError

    conf = _session_config(
        BusConfig(drop_fragments_wait_s=0.25, drop_wait_s=0.015), "client", ["tcp/127.0.0.1:1"], False
    )
    assert (
        json.loads(conf.get_json("transport/link/tx/queue/congestion_control/drop/" "max_wait_before_drop_fragments"))
        == 250_000
    )
    assert json.loads(conf.get_json("transport/link/tx/queue/congestion_control/drop/wait_before_drop")) == 15_000
    with pytest.raises(ConfigError):
        BusConfig(drop_wait_s=-1)
    assert json.loads(conf.get_json("transport/link/tx/queue/size/data")) == 16
