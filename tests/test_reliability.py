"""Reliability: crash recovery of every role, Redis and router outages, floods, access control.

No timed assertions: waits have generous deadlines (liveness bounds), the
assertions are about what arrived, what was counted and what was lost.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import types
from pathlib import Path

import pytest
import redis

from conftest import Router, free_port, stop_cluster, wait_for, wait_port
from sag.metrics import Metrics, scrape, total

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------- helpers
def _m(ports: dict, name: str) -> dict:
    try:
        return scrape(f"http://127.0.0.1:{ports[name]}/metrics", timeout=2)
    except (OSError, KeyError):
        return {}


def _listening(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every listening TCP socket of process ``pid`` (from /proc)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            link = os.readlink(fd)
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            cols = line.split()
            if cols[3] == "0A" and cols[9] in inodes:  # LISTEN
                addr, port = cols[1].split(":")
                if len(addr) == 8:
                    ip = ".".join(str(int(addr[i : i + 2], 16)) for i in (6, 4, 2, 0))
                else:
                    ip = "::1" if addr == "0" * 24 + "01000000" else addr
                out.append((ip, int(port, 16)))
    return out


# ---------------------------------------------------------------- 1. crash recovery, one `sag up`
@pytest.mark.slow
def test_sigkill_each_role_recovers(tmp_path):
    from lab.soak import offline_frame_accounting, read_ports

    run_id, password = "crash", "crash-test"
    cmd = [
        sys.executable,
        "-m",
        "sag.cli",
        "up",
        "--config",
        str(ROOT / "tests/data/cluster.yaml"),
        "--actors",
        "1",
        "--run-id",
        run_id,
        "--max-restarts",
        "20",
        "--set",
        f"run.runs_dir={tmp_path}",
        "--set",
        f"redis.password={password}",
        "--set",
        "labeler.claim_idle_ms=3000",
        "--set",
        "replay.checkpoint_period_s=20",
    ]
    log = open(tmp_path / "up.log", "w")
    up = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    run_dir = tmp_path / run_id
    roles = {"router", "replay", "learner", "actor-0", "labeler-0"}

    def doc() -> dict:
        return read_ports(run_dir) or {"metrics": {}, "pids": {}}

    def metric(name: str, metric_name: str) -> float:
        return total(_m(doc()["metrics"], name), metric_name)

    def kill(name: str) -> int:
        pid = doc()["pids"][name]
        os.kill(pid, signal.SIGKILL)
        return pid

    def back(name: str, old_pid: int) -> bool:
        d = doc()
        return d["pids"].get(name, old_pid) != old_pid and bool(_m(d["metrics"], name))

    try:
        assert wait_for(lambda: roles <= set(doc()["pids"]), 90, 0.5), "not every role started"
        d = doc()
        # every listening socket of every role (and the router/redis ports) is bound to loopback only
        for name, pid in d["pids"].items():
            for ip, port in _listening(pid):
                assert ip in ("127.0.0.1", "::1"), f"{name} listens on {ip}:{port}"
        for ip, port in _listening(d["launcher_pid"]):
            assert ip in ("127.0.0.1", "::1"), f"the launcher listens on {ip}:{port}"

        # data moves, a replay checkpoint holds items, the learner checkpointed, frames are pending
        assert wait_for(lambda: metric("replay", "sag_replay_inserts_total") > 0, 150, 1)
        ck = metric("replay", "sag_replay_checkpoints_total")
        assert wait_for(lambda: metric("replay", "sag_replay_checkpoints_total") > ck, 60, 1)
        assert wait_for(lambda: metric("learner", "sag_learner_checkpoints_total") >= 1, 180, 1)
        r = redis.Redis(port=d["redis_port"], password=password)
        stream = f"sag:{run_id}:framepairs"

        def pending() -> int:
            try:
                return int(r.xpending(stream, "labelers")["pending"])
            except redis.ResponseError:
                return 0

        # --- labeler: killed mid-batch (best effort); what it held pending is counted after the
        # kill, when nothing can acknowledge it any more, so the restarted one must claim it
        wait_for(lambda: pending() > 0, 60, 0.05)
        labeler_pid = kill("labeler-0")
        had_pending = pending() > 0

        # --- replay, with an item in its crash window: the actor keeps what no checkpoint holds
        # and sends it again to the restarted replay, so nothing is lost
        ck = metric("replay", "sag_replay_checkpoints_total")
        assert wait_for(lambda: metric("replay", "sag_replay_checkpoints_total") > ck, 60, 0.2)
        ins = metric("replay", "sag_replay_inserts_total")
        assert wait_for(lambda: metric("replay", "sag_replay_inserts_total") > ins, 60, 0.2)
        replay_pid = kill("replay")
        assert wait_for(lambda: back("replay", replay_pid), 90, 1), "replay did not come back"
        # "back" is its metrics endpoint answering, which starts before the checkpoint is loaded
        assert wait_for(lambda: metric("replay", "sag_replay_restored_items") > 0, 30, 0.5), "nothing restored"
        assert wait_for(lambda: metric("replay", "sag_replay_inserts_total") > 0, 90, 1), "inserts did not resume"
        assert wait_for(
            lambda: metric("actor-0", "sag_actor_transitions_resent_total") > 0, 60, 1
        ), "the actor did not send its unacknowledged transitions again"
        assert "unacknowledged transitions go again" in (run_dir / "logs" / "actor-0.log").read_text()
        assert metric("replay", "sag_replay_lost_items_total") == 0
        assert wait_for(lambda: back("labeler-0", labeler_pid), 90, 1), "labeler did not come back"
        if had_pending:
            assert wait_for(
                lambda: metric("labeler-0", "sag_labeler_claimed_total") > 0, 60, 1
            ), "the restarted labeler did not claim the pending entries"
        assert wait_for(lambda: metric("labeler-0", "sag_labeler_acked_total") > 0, 90, 1)

        # --- learner: resumes from its checkpoint, versions keep going up
        step_before = metric("learner", "sag_learner_step")
        version_before = metric("learner", "sag_learner_weight_version")
        learner_pid = kill("learner")
        assert wait_for(lambda: back("learner", learner_pid), 120, 1), "learner did not come back"
        assert wait_for(lambda: metric("learner", "sag_learner_weight_version") > 0, 60, 1)
        step_after = metric("learner", "sag_learner_step")
        assert step_after >= 20 and step_before >= 20  # checkpoint_every_steps of cluster.yaml: not back to 0
        assert metric("learner", "sag_learner_weight_version") > version_before

        # --- actor: comes back and acts with the current weights
        learner_version = metric("learner", "sag_learner_weight_version")
        actor_pid = kill("actor-0")
        assert wait_for(lambda: back("actor-0", actor_pid), 120, 1), "actor did not come back"
        assert wait_for(lambda: metric("actor-0", "sag_actor_weight_version") >= learner_version, 120, 1)
        assert wait_for(lambda: metric("actor-0", "sag_actor_transitions_total") > 0, 120, 1)

        up.send_signal(signal.SIGINT)
        assert up.wait(120) == 0, (tmp_path / "up.log").read_text()[-3000:]
    finally:
        stop_cluster(up, doc)
        log.close()
    # nothing acknowledged is lost: pushed = labelled and acked + still in Redis (pending or unread)
    pushed, acked, dead, in_redis = offline_frame_accounting(run_dir, run_id, password)
    assert pushed > 0 and acked > 0
    assert pushed == acked + dead + in_redis, (pushed, acked, dead, in_redis)


# ---------------------------------------------------------------- 2. outages
def _actor_sink(stream, outage_buffer: int = 64):
    """The real actor's frame buffer logic (Actor._flush_frames) without the simulator."""
    from actors.main import Actor, ActorMetrics

    a = Actor.__new__(Actor)
    a.stream, a.acfg = stream, types.SimpleNamespace(outage_buffer=outage_buffer)
    a.mx = ActorMetrics(Metrics("actor"))
    from collections import deque

    a.frames = deque()
    return a


def test_redis_outage_frames_buffered_and_labeler_resumes(tmp_path):
    from conftest import RedisProc
    from sag.sections.labeler import LabelerConfig
    from labeler.worker import LabelerMetrics, Worker
    from sag.store import FrameStream

    srv = RedisProc(tmp_path / "redis")
    cfg = srv.config(connect_timeout_s=0.5, max_len=1000)
    got: list[str] = []

    class CountingWorker(Worker):
        def process(self, entry):  # the labelling itself is tested elsewhere
            got.append(entry.frame_id)

    lm = LabelerMetrics(Metrics("labeler"))
    worker = CountingWorker(LabelerConfig(claim_idle_ms=1000), FrameStream(cfg, "out"), tmp_path / "labels", "l0", lm)
    stop = threading.Event()
    wt = threading.Thread(target=worker.run, args=(stop,), daemon=True)
    wt.start()
    actor = _actor_sink(FrameStream(cfg, "out"))
    sent: list[str] = []

    def produce(n: int) -> None:
        for _ in range(n):
            fid = f"a-0-{len(sent)}"
            sent.append(fid)
            actor.frames.append((fid, b"SGM" + fid.encode()))
            actor._flush_frames()

    try:
        produce(5)
        assert wait_for(lambda: len(got) == 5, 30)
        srv.stop()
        produce(10)  # Redis is away: the actor keeps going and holds the frames
        assert len(actor.frames) == 10
        assert total(scrape_registry(actor.mx.m), "sag_actor_outages_total") > 0
        srv.start()  # same port, same AOF
        produce(5)
        assert wait_for(lambda: not actor.frames, 30)
        assert wait_for(lambda: sorted(set(got)) == sorted(sent), 60), (len(got), len(sent))
        assert total(scrape_registry(lm.m), "sag_labeler_outages_total") > 0
    finally:
        stop.set()
        wt.join(10)
        srv.stop()


def scrape_registry(m: Metrics) -> dict[str, float]:
    out = {}
    for fam in m.registry.collect():
        for s in fam.samples:
            labels = ",".join(f'{k}="{v}"' for k, v in sorted(s.labels.items()))
            out[f"{s.name}{{{labels}}}" if labels else s.name] = s.value
    return out


def test_router_outage_clients_reconnect():
    """zenoh client sessions reconnect by themselves (connect/timeout_ms 0 = retry forever after the
    first connect; see sag/bus.py): subscriptions and queryables are redeclared by zenoh itself."""
    from sag.bus import Bus, run_router

    router = Router()
    pub, sub = Bus(router.cfg, "ro", "pub", "0"), Bus(router.cfg, "ro", "sub", "0")
    got: list[bytes] = []
    sub.subscribe(sub.key("weights_announce"), lambda m: got.append(m.payload))
    sub.serve(sub.key("replay_info"), lambda m: b"pong")
    put = pub.publisher(pub.key("weights_announce"))
    stop2 = threading.Event()
    try:
        assert wait_for(lambda: (put(b"before"), b"before" in got)[1], 20, 0.2)
        router.close()
        put(b"during")  # no router: dropped, never raises
        th = threading.Thread(target=run_router, args=(router.cfg, stop2), daemon=True)
        th.start()
        wait_port(router.port)
        assert wait_for(lambda: (put(b"after"), b"after" in got)[1], 60, 0.5), "no message after the restart"

        def ask() -> bool:
            try:
                return pub.request(pub.key("replay_info"), timeout=2) == b"pong"
            except Exception:
                return False

        assert wait_for(ask, 60, 0.5), "queries did not come back"
    finally:
        pub.close()
        sub.close()
        stop2.set()


# ---------------------------------------------------------------- 4. floods
def test_insert_flood_stays_in_byte_budget_and_sample_flood_does_not_starve_inserts():
    from sag.sections.replay import ReplayConfig, TableConfig
    from replay.server import ReplayMetrics, ReplayServer
    from sag.bus import BusError, Message
    from sag.wire import SampleRequest, encode
    from test_fuzz import FakeBus, transition_bytes

    item = transition_bytes()
    budget = len(item) * 20
    cfg = ReplayConfig(
        tables=(
            TableConfig(name="push", max_bytes=budget, min_size_to_sample=1),
            TableConfig(name="grasp", min_size_to_sample=1),
        ),
        checkpoint_period_s=3600,
    )
    server = ReplayServer(cfg, FakeBus(), ReplayMetrics(Metrics("replay")), "")
    table = server.tables["push"]
    stop = threading.Event()
    over: list[int] = []
    inserted = [0]
    errors: list[BaseException] = []

    def monitor() -> None:
        while not stop.is_set():
            if table.info()["bytes"] > budget:
                over.append(table.info()["bytes"])
            time.sleep(0.001)

    def producer() -> None:
        for _ in range(150):
            server._on_transition(Message("k", item, {}))
            inserted[0] += 1

    req = encode(SampleRequest(table="push", n=4, timeout_s=0.05))

    def sampler() -> None:
        while not stop.is_set():
            try:
                server._on_sample(Message("k", req, {}))
            except BusError:
                pass
            except BaseException as exc:  # noqa: BLE001
                errors.append(exc)

    threads = [threading.Thread(target=monitor, daemon=True)] + [
        threading.Thread(target=sampler, daemon=True) for _ in range(6)
    ]
    for t in threads:
        t.start()
    producers = [threading.Thread(target=producer) for _ in range(3)]
    for t in producers:
        t.start()
    for t in producers:
        t.join(120)
    stop.set()
    for t in threads:
        t.join(10)
    server.stop()
    assert inserted[0] == 450, "inserts starved by the sample flood"
    assert not errors
    assert not over, f"table held {max(over)} bytes over a budget of {budget}"
    assert table.info()["bytes"] <= budget and table.size <= 20


def test_redis_stream_stays_within_max_len(redis_server):
    from sag.store import FrameStream

    cfg = redis_server.config(max_len=10)
    producers = [FrameStream(cfg, "flood") for _ in range(4)]
    consumer = FrameStream(cfg, "flood")
    consumer.ensure_group()
    stop = threading.Event()
    lengths: list[int] = []
    acked = [0]

    def produce(fs: FrameStream, k: int) -> None:
        for i in range(30):
            fs.push(f"p{k}-{i}", b"x" * 100, wait_s=120)

    def consume() -> None:
        while not stop.is_set() or consumer.length():
            entries = consumer.read("c", count=1, block_ms=100)
            time.sleep(0.01)  # a slow labeler
            acked[0] += consumer.ack([e.entry_id for e in entries])

    def watch() -> None:
        while not stop.is_set():
            lengths.append(consumer.length())

    c, w = threading.Thread(target=consume), threading.Thread(target=watch)
    c.start()
    w.start()
    ps = [threading.Thread(target=produce, args=(fs, k)) for k, fs in enumerate(producers)]
    for t in ps:
        t.start()
    for t in ps:
        t.join(180)
    stop.set()
    c.join(60)
    w.join(10)
    assert acked[0] == 120
    assert max(lengths) <= 10, max(lengths)


# ---------------------------------------------------------------- 5. access control on the router
ACL = """{
  enabled: true,
  default_permission: "deny",
  rules: [
    { id: "alive", permission: "allow", flows: ["ingress", "egress"],
      messages: ["liveliness_token", "liveliness_query", "declare_liveliness_subscriber"],
      key_exprs: ["sag/*/alive/**"] },
    { id: "actor-put", permission: "allow", flows: ["ingress"], messages: ["put"],
      key_exprs: ["sag/*/transitions/**"] },
    { id: "watch", permission: "allow", flows: ["ingress", "egress"], messages: ["declare_subscriber"],
      key_exprs: ["sag/*/transitions/**", "sag/*/weights/announce"] },
    { id: "receive", permission: "allow", flows: ["egress"], messages: ["put"],
      key_exprs: ["sag/*/transitions/**", "sag/*/weights/announce"] },
  ],
  subjects: [ { id: "actors", usernames: ["actor"] }, { id: "watchers", usernames: ["watcher"] } ],
  policies: [
    { id: "all", subjects: ["actors", "watchers"], rules: ["alive"] },
    { id: "actor", subjects: ["actors"], rules: ["actor-put"] },
    { id: "watcher", subjects: ["watchers"], rules: ["watch", "receive"] },
  ],
}"""


def test_router_acl_and_authentication(tmp_path):
    from dataclasses import replace

    from sag.bus import Bus, BusError, run_router
    from sag.config import BusConfig

    users = tmp_path / "users.txt"
    users.write_text("actor:actor-secret\nwatcher:watcher-secret\n")
    acl = tmp_path / "acl.json5"
    acl.write_text(ACL)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    cfg = BusConfig(connect=(ep,), listen=(ep,), connect_retry_s=3)
    stop = threading.Event()
    th = threading.Thread(
        target=run_router, args=(cfg, stop), kwargs={"auth_file": str(users), "acl_file": str(acl)}, daemon=True
    )
    th.start()
    wait_port(port)
    watcher = Bus(replace(cfg, user="watcher", password="watcher-secret"), "sec", "watcher", "0")
    actor = Bus(replace(cfg, user="actor", password="actor-secret"), "sec", "actor", "0")
    got: dict[str, list[bytes]] = {"transitions": [], "announce": []}
    watcher.subscribe(watcher.key("transitions", actor="*"), lambda m: got["transitions"].append(m.payload))
    watcher.subscribe(watcher.key("weights_announce"), lambda m: got["announce"].append(m.payload))
    anonymous = []
    try:
        # no credentials, or a wrong password: refused at open (or, if it opens, delivers nothing)
        for bad in (cfg, replace(cfg, user="actor", password="wrong")):
            try:
                b = Bus(bad, "sec", "anon", "0")
            except BusError:
                continue
            anonymous.append(b)
            b.publish(b.key("transitions", actor="anon"), b"from-anonymous")
        # the actor may publish transitions ...
        assert wait_for(
            lambda: (actor.publish(actor.key("transitions", actor="a"), b"t"), b"t" in got["transitions"])[1], 20, 0.2
        )
        # ... but its announcement of weights is not delivered
        for _ in range(10):
            actor.publish(actor.key("weights_announce"), b"forged weights")
        actor.publish(actor.key("transitions", actor="a"), b"t-last")  # ordered after the forged ones
        assert wait_for(lambda: b"t-last" in got["transitions"], 20, 0.2)
        time.sleep(0.5)
        assert got["announce"] == []
        assert b"from-anonymous" not in got["transitions"]
    finally:
        for b in (*anonymous, actor, watcher):
            b.close()
        stop.set()
        th.join(10)


def test_redis_outage_never_stops_the_actor_frames_beyond_the_buffer_are_dropped(tmp_path):
    from conftest import RedisProc
    from sag.store import FrameStream

    srv = RedisProc(tmp_path / "redis")
    cfg = srv.config(connect_timeout_s=0.3, max_len=1000)
    actor = _actor_sink(FrameStream(cfg, "out"), outage_buffer=3)
    srv.stop()
    t0 = time.monotonic()
    for i in range(8):
        actor.frames.append((f"a-0-{i}", b"SGM"))
        actor._flush_frames()
    assert time.monotonic() - t0 < 60  # never waits for Redis to come back
    assert 0 < len(actor.frames) <= 3
    m = scrape_registry(actor.mx.m)
    assert total(m, "sag_actor_frame_pairs_dropped_total") == 8 - len(actor.frames)
    assert [f for f, _ in actor.frames] == [f"a-0-{i}" for i in range(8 - len(actor.frames), 8)]  # newest kept


def test_the_launcher_restarts_its_redis_server_with_its_data(tmp_path):
    import redis as redis_py

    from sag.launcher import RedisServer
    from sag.ports import free_port

    srv = RedisServer(tmp_path, free_port(), "pw")
    try:
        r = redis_py.Redis(port=srv.port, password="pw")
        r.xadd("s", {"k": "v"})
        assert not srv.restart_if_dead()
        srv.popen.kill()
        srv.popen.wait(10)
        assert srv.restart_if_dead() and srv.restarts == 1
        assert wait_for(lambda: _pings(srv.port), 10)
        assert redis_py.Redis(port=srv.port, password="pw").xlen("s") == 1  # the AOF brought it back
    finally:
        srv.stop()


def test_the_launchers_redis_server_returns_freed_pages_at_once(tmp_path, monkeypatch):
    """jemalloc's decay at 0 (sag.launcher.REDIS_MALLOC_CONF), read back from the running server;
    an operator's own MALLOC_CONF wins."""
    import redis as redis_py

    from sag.launcher import RedisServer
    from sag.ports import free_port

    def decay(conf: str | None) -> str:
        if conf is None:
            monkeypatch.delenv("MALLOC_CONF", raising=False)
        else:
            monkeypatch.setenv("MALLOC_CONF", conf)
        srv = RedisServer(tmp_path / str(conf), free_port(), "pw")
        try:
            stats = redis_py.Redis(port=srv.port, password="pw").execute_command("MEMORY MALLOC-STATS")
        finally:
            srv.stop()
        text = stats.decode() if isinstance(stats, bytes) else str(stats)
        return next(line.split(":")[1].split()[0] for line in text.splitlines() if "opt.dirty_decay_ms" in line)

    assert decay(None) == "0"
    assert decay("dirty_decay_ms:5000") == "5000"


def _pings(port: int) -> bool:
    import redis as redis_py

    try:
        return bool(redis_py.Redis(port=port, password="pw", socket_connect_timeout=0.5).ping())
    except redis_py.RedisError:
        return False


def test_sag_up_writes_owner_only_credentials_and_the_router_uses_them(tmp_path):
    """`sag up` by default: a fresh password per role, the users file and the ACL readable by
    the owner only, the router started with both, each role given its own login."""
    import stat

    from sag.config import load_config
    from sag.launcher import BUS_USERS, Cluster, read_bus_credentials

    cfg = load_config(sets=[f"run.runs_dir={tmp_path}", "run.run_id=auth"], environ={})
    clusters = [Cluster(cfg, None, [], 1, 0, 0), Cluster(cfg.with_section("run", run_id="auth2"), None, [], 1, 0, 0)]
    a, b = clusters
    try:
        auth = a.bus_auth
        for path in (auth.users_file, auth.acl_file):
            assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert set(auth.passwords) == set(BUS_USERS) and len(set(auth.passwords.values())) == len(BUS_USERS)
        assert auth.passwords != b.bus_auth.passwords  # fresh for every run
        cmd = a._command("router")
        assert cmd[-4:] == ["--auth-file", str(auth.users_file), "--acl-file", str(auth.acl_file)]
        a._write_ports()
        assert read_bus_credentials(a.run_dir, "learner") == ("learner", auth.passwords["learner"])
        clusters.append(Cluster(cfg.with_section("run", run_id="open"), None, [], 1, 0, 0, auth=False))
        assert clusters[-1].bus_auth is None and "--auth-file" not in clusters[-1]._command("router")
    finally:
        for c in clusters:
            c.redis.stop()


def test_the_clusters_acl_lets_every_path_through_and_nothing_else(tmp_path):
    """deploy/zenoh/acl.json5, the one `sag up` and compose load: the actors' declared transition
    publisher sees replay (a Zenoh client sends only to known subscribers), weights and flow
    reach the actors, samples and weights are answered; an actor cannot announce weights."""
    from dataclasses import replace

    from sag.bus import Bus, BusError, run_router
    from sag.config import BusConfig
    from sag.launcher import ACL_FILE

    users = tmp_path / "users.txt"
    users.write_text("actor:a\nlearner:l\nreplay:r\n")
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    cfg = BusConfig(connect=(ep,), listen=(ep,), connect_retry_s=3)
    stop = threading.Event()
    th = threading.Thread(
        target=run_router, args=(cfg, stop), kwargs={"auth_file": str(users), "acl_file": str(ACL_FILE)}, daemon=True
    )
    th.start()
    wait_port(port)
    buses = {
        name: Bus(replace(cfg, user=name.split("-")[0], password=name[0]), "acl", name, "0")
        for name in ("actor", "actor-2", "learner", "replay")
    }
    got: dict[str, list[bytes]] = {"transitions": [], "announce": [], "flow": [], "priorities": []}
    try:
        k = buses["actor"].key
        buses["replay"].subscribe(k("transitions", actor="*"), lambda m: got["transitions"].append(bytes(m.payload)))
        buses["replay"].subscribe(k("priorities", table="*"), lambda m: got["priorities"].append(bytes(m.payload)))
        buses["actor"].subscribe(k("weights_announce"), lambda m: got["announce"].append(bytes(m.payload)))
        buses["actor"].subscribe(k("flow"), lambda m: got["flow"].append(bytes(m.payload)))
        buses["learner"].serve(k("weights"), lambda m: b"weights")
        buses["replay"].serve(k("sample", table="push"), lambda m: b"sample")
        pub = buses["actor"].publisher(k("transitions", actor="a"))
        assert wait_for(pub.matching, 10), "the actor's publisher never saw replay's subscription"
        assert wait_for(lambda: (pub(b"t"), b"t" in got["transitions"])[1], 10, 0.2)
        buses["actor-2"].publish(k("weights_announce"), b"forged")
        buses["learner"].publish(k("weights_announce"), b"announced")
        buses["learner"].publish(k("priorities", table="push"), b"p")
        buses["replay"].publish(k("flow"), b"f")
        assert wait_for(lambda: got["announce"] and got["flow"] and got["priorities"], 10)
        assert got["announce"] == [b"announced"]
        assert buses["actor"].request(k("weights"), params={"version": "latest"}, timeout=3) == b"weights"
        assert buses["learner"].request(k("sample", table="push"), params={"n": "1"}, timeout=3) == b"sample"
        with pytest.raises(BusError):  # an actor may not draw samples
            buses["actor"].request(k("sample", table="push"), params={"n": "1"}, timeout=2)
    finally:
        for b in buses.values():
            b.close()
        stop.set()
        th.join(10)
