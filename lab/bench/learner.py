"""``sag bench learner``: steps/s fed by replay vs in memory; weight delivery; per-trunk costs.

1. learner steps/s with batches from a real ReplayServer over Zenoh (learner.main.Prefetcher
   + ReplayClient; the table holds real encoded transitions from SagEnv via sag.wire) vs
   the same Trainer.train_batch on an in-memory batch, in the same run;
2. time to deliver a new weight version to 4 actor processes (spawned; each a WeightsClient
   on its own Bus session; "delivered" = decoded, checked and ready for the actor to switch)
   vs the raw transfer of the same bytes to the same 4 processes (one put, the same
   fan-out, same router); one raw get by one client is reported too. The time is broken
   down (medians over rounds): the learner's publish call, until the last actor's handler has
   the announcement, and the slowest actor's work from the announcement to ready;
3. a weight version's CPU time in one process: encode, CRC-32, the copy out of the
   transport, the client's decode (small net and resnet18);
4. per trunk: learner.trainer.bench_net (forward at 16 orientations, a train step);
5. ``target``: learner samples/s of one train step with the actor's max Q(s') attached
   (``learner.target: actor``) against the target network's 16 orientations of s'
   (``learner.target: network``), on the same in-memory batch of real transitions, the cpu
   profile's network and learner, rounds alternated, medians.
"""

from __future__ import annotations

import os
import time
from typing import Any, Sequence

from lab.bench import common


def _real_transitions(n: int) -> list[Any]:
    """n transitions from SagEnv (cpu profile env) with a random policy."""
    import numpy as np

    from actors.sim.env import SagEnv
    from actors.sim.policies import RandomPolicy
    from sag.config import load_config
    from sag.types import Stage, Transition

    cfg = load_config(common.CPU_PROFILE, environ={})
    env, pol, rng = SagEnv(cfg.env, seed=3, actor_id="bench"), RandomPolicy(cfg.env), np.random.default_rng(3)
    obs, out, ep = env.reset(Stage.SINGULATION), [], 0
    while len(out) < n:
        a = pol.act(obs, Stage.SINGULATION, rng)
        r = env.step(a)
        out.append(
            Transition(obs.state, a, float(r.reward), r.observation.state, bool(r.done), 1, 1, "bench", ep, len(out))
        )
        obs = r.observation
        if r.done:
            obs, ep = env.reset(Stage.SINGULATION), ep + 1
    env.close()
    return out


def bench_feed(bcfg: Any, steps: int, n_items: int) -> dict[str, Any]:
    import torch

    from learner.main import LearnerMetrics, Prefetcher
    from learner.trainer import Trainer, collate
    from sag.replay_client import ReplayClient
    from sag.sections.replay import ReplayConfig, TableConfig
    from replay.server import ReplayMetrics, ReplayServer
    from sag.bus import Bus
    from sag.config import load_config
    from sag.metrics import Metrics
    from sag.wire import encode, transition_to_msg

    cfg = load_config(common.CPU_PROFILE, environ={})
    torch.set_num_threads(cfg.learner.torch_threads)
    bs = cfg.learner.batch_size
    trans = _real_transitions(n_items)
    rid = common.run_id()
    rbus, lbus, abus = Bus(bcfg, rid, "replay"), Bus(bcfg, rid, "learner"), Bus(bcfg, rid, "actor", "b")
    server = ReplayServer(
        ReplayConfig(tables=(TableConfig(name="push"), TableConfig(name="grasp"))),
        rbus,
        ReplayMetrics(Metrics("replay")),
        checkpoint_dir="",
    )
    time.sleep(0.3)
    pub = abus.publisher(abus.key("transitions", actor="b"))
    blobs = [encode(transition_to_msg(t, seq=i + 1)) for i, t in enumerate(trans)]
    for b in blobs:
        pub(b)
    common.wait_until(lambda: server.tables["push"].size >= len(blobs), timeout=60)

    trainer = Trainer(cfg.net, cfg.learner)
    mem_batch = collate(trans[:bs], trainer.device)
    trainer.train_batch(mem_batch)  # warm-up
    client = ReplayClient(lbus)
    mx = LearnerMetrics(Metrics("learner"))
    mem_s, rep_s, waits = [], [], []
    pre = Prefetcher(client, trainer, bs, cfg.learner.prefetch_batches, mx)
    first = pre.get(timeout=60)
    if first is None:
        raise RuntimeError("no batch from replay in 60 s")
    # alternate the two feeds step by step so both see the same machine noise
    for _ in range(steps):
        t0 = time.perf_counter()
        trainer.train_batch(mem_batch)
        mem_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        item = pre.get(timeout=60)
        t1 = time.perf_counter()
        table, keys, batch = item
        stats = trainer.train_batch(batch)
        client.update_priorities(table, keys, stats.td_errors)
        rep_s.append(time.perf_counter() - t0)
        waits.append(t1 - t0)
    pre.stop.set()
    server.stop()
    for b in (abus, lbus, rbus):
        b.close()
    mem_rate, rep_rate = len(mem_s) / sum(mem_s), len(rep_s) / sum(rep_s)
    return {
        "batch_size": bs,
        "steps": steps,
        "table_items": len(blobs),
        "item_bytes_mean": sum(map(len, blobs)) / len(blobs),
        "in_memory_steps_per_s": mem_rate,
        "replay_steps_per_s": rep_rate,
        "ratio": rep_rate / mem_rate,
        "replay_wait_ms_mean": 1e3 * sum(waits) / len(waits),
        "replay_wait_ms_max": 1e3 * max(waits),
    }


def _now() -> float:
    return time.clock_gettime(time.CLOCK_MONOTONIC)  # one clock for every process on the host


def _weights_actor(bcfg: Any, rid: str, index: int, nbytes: int, events: Any, stop: Any) -> None:
    """One actor process of bench_weights: a WeightsClient plus a raw subscriber; reports
    ``(index, "weights", version, t)`` when a version is installed and ``(index, "raw", seq, t)``
    when a raw blob arrives (t on CLOCK_MONOTONIC)."""
    from sag.bus import Bus
    from sag.variables import WeightsClient

    bus = Bus(bcfg, rid, "actor", str(index))

    def on_raw(msg: Any) -> None:
        if len(msg.payload) == nbytes:
            events.put((index, "raw", int.from_bytes(bytes(msg.payload[:4]), "little"), _now(), 0.0))

    bus.subscribe(bus.key("control", role="rawfanout"), on_raw, queue_size=4)
    client = WeightsClient(bus, on_fetch=lambda v, secs, n: events.put((index, "weights", v, _now(), secs)))
    events.put((index, "ready", 0, _now(), 0.0))
    while not stop.wait(0.05):
        client.poll()  # the actor switches between steps (the cost is not on the clock)
    client.close()
    time.sleep(0.3)
    bus.close()


def bench_weights(bcfg: Any, trunk: str, rounds: int, actors: int = 4, chunk_bytes: int = 0) -> dict[str, Any]:
    """Deliver weight versions to ``actors`` actor processes vs one raw put of the same bytes
    to the same processes (and one raw get by one of them); ``chunk_bytes`` > 0 sets the
    learner's chunk size."""
    import multiprocessing as mp

    from sag.bus import Bus
    from sag.config import load_config
    from sag.qnet import NetConfig, SagQNet
    from sag.variables import WeightsServer
    from sag.weights import encode_state

    cfg = load_config(common.CPU_PROFILE, environ={})
    net_cfg = cfg.net if trunk == "small" else NetConfig(trunk=trunk)
    net = SagQNet(net_cfg)
    nbytes = len(encode_state(net))  # as the learner hands a version to WeightsServer.publish
    rid = common.run_id()
    lbus = Bus(bcfg, rid, "learner")
    server = WeightsServer(lbus)
    server.chunk_bytes = chunk_bytes or server.chunk_bytes
    ctx = mp.get_context("spawn")
    events, stop = ctx.Queue(), ctx.Event()
    procs = [
        ctx.Process(target=_weights_actor, args=(bcfg, rid, i, nbytes, events, stop), daemon=True)
        for i in range(actors)
    ]
    for pr in procs:
        pr.start()

    work: list[float] = []  # per round, the slowest client's seconds from announcement to ready
    arrive: list[float] = []  # per round, when the last client's handler got the announcement

    def collect(kind: str, tag: int, timeout: float = 120.0) -> list[float]:
        times: dict[int, float] = {}
        secs_of: dict[int, float] = {}
        deadline = time.monotonic() + timeout
        while len(times) < actors:
            try:
                i, k, t, when, secs = events.get(timeout=max(0.01, deadline - time.monotonic()))
            except Exception:
                raise RuntimeError(f"{kind} {tag} reached {len(times)} of {actors} actors in {timeout} s") from None
            if k == kind and t == tag:
                times[i], secs_of[i] = when, secs
        if kind == "weights":
            work.append(max(secs_of.values()))
            arrive.append(max(times[i] - secs_of[i] for i in times))
        return list(times.values())

    try:
        collect("ready", 0)
        time.sleep(1.0)  # their first "latest" fetch fails (nothing published) and they go idle
        deliver, publish, fanout = [], [], []
        blob = bytearray(os.urandom(nbytes))
        put = lbus.publisher(lbus.key("control", role="rawfanout"))
        # alternate a weight version and a raw put of the same bytes, so both see the same
        # state of the processes (warm-up, page cache, other load)
        for seq in range(rounds + 1):
            snapshot = encode_state(net)  # the learner's training loop takes it (off the clock)
            t0 = _now()
            ann = server.publish(snapshot, stage=1, learner_step=0)
            publish.append(_now() - t0)
            deliver.append(max(collect("weights", ann.version)) - t0)
            arrive[-1] -= t0
            time.sleep(0.3)
            blob[:4] = seq.to_bytes(4, "little")
            raw_bytes = bytes(blob)
            t0 = _now()
            put(raw_bytes)
            fanout.append(max(collect("raw", seq)) - t0)
            time.sleep(0.3)
        # the first round warms the sessions
        deliver, fanout, arrive, work = deliver[1:], fanout[1:], arrive[1:], work[1:]
    finally:
        stop.set()
        for pr in procs:
            pr.join(timeout=10)
            if pr.is_alive():
                pr.kill()
    # one raw get of the same bytes by one client (the first runs' baseline)
    abus = Bus(bcfg, rid, "actor", "get")
    key = lbus.key("control", role="rawweights")
    data = bytes(blob)
    lbus.serve(key, lambda m: data)
    time.sleep(0.3)
    raw = []
    for _ in range(rounds + 1):
        t0 = time.perf_counter()
        assert len(abus.request(key, timeout=60)) == nbytes
        raw.append(time.perf_counter() - t0)
    raw = raw[1:]
    for b in (abus, lbus):
        b.close()
    d, r, f = common.median(deliver), common.median(raw), common.median(fanout)
    return {
        "trunk": trunk,
        "bytes": nbytes,
        "rounds": rounds,
        "actors": actors,
        "chunk_bytes": server.chunk_bytes,
        "deliver_4_ms": 1e3 * d,
        "raw_fanout_4_ms": 1e3 * f,
        "raw_get_ms": 1e3 * r,
        "publish_ms": 1e3 * common.median(publish[1:]),
        "client_work_ms": 1e3 * common.median(work),
        "to_handlers_ms": 1e3 * common.median(arrive),
        "deliver_rounds_ms": [1e3 * x for x in deliver],
        "raw_fanout_rounds_ms": [1e3 * x for x in fanout],
        "raw_rounds_ms": [1e3 * x for x in raw],
        "ratio": d / f,
        "ratio_vs_one_get": d / r,
    }


def bench_codec(trunk: str, reps: int) -> dict[str, Any]:
    """CPU time (``time.thread_time``, median of ``reps``) of each step a weight version takes
    in this process: the learner's snapshot (the network's tensors as arrays, then encoded, as
    before; or written straight into the message, as the learner does), the encode alone and
    the CRC-32, the client's copy out of the transport, its check and decode (the layout
    cached, as for every version after the first), and the actor's install of a version into
    its network: decoded into arrays, then ``load_state_dict`` (as before), or checked and
    copied straight in (``load_arrays``, as the actor does)."""
    import zlib

    from sag.config import load_config
    from sag.qnet import NetConfig, SagQNet
    from sag.weights import arrays_to_state_dict, encode_state, load_arrays, state_dict_to_arrays
    from sag.wire import check_arrays, decode_arrays, encode_arrays

    cfg = load_config(common.CPU_PROFILE, environ={})
    net = SagQNet(cfg.net if trunk == "small" else NetConfig(trunk=trunk))
    arrays = state_dict_to_arrays(net)
    blob = encode_arrays(arrays, level=0)

    def cpu_us(fn: Any) -> float:
        fn()  # warm (the first decode validates the index)
        times = []
        for _ in range(reps):
            t0 = time.thread_time()
            fn()
            times.append(time.thread_time() - t0)
        return 1e6 * common.median(times)

    return {
        "trunk": trunk,
        "bytes": len(blob),
        "arrays": len(arrays),
        "snapshot_then_encode_us": cpu_us(lambda: encode_arrays(state_dict_to_arrays(net), level=0)),
        "snapshot_encoded_us": cpu_us(lambda: encode_state(net)),
        "encode_us": cpu_us(lambda: encode_arrays(arrays, level=0)),
        "crc32_us": cpu_us(lambda: zlib.crc32(blob)),
        "copy_us": cpu_us(lambda: bytes(blob)),
        "decode_us": cpu_us(lambda: decode_arrays(blob)),
        "check_us": cpu_us(lambda: check_arrays(blob)),
        "install_decoded_us": cpu_us(lambda: net.load_state_dict(arrays_to_state_dict(decode_arrays(blob)))),
        "install_checked_us": cpu_us(lambda: load_arrays(net, check_arrays(blob))),
    }


def bench_target(rounds: int, steps: int) -> dict[str, Any]:
    """Samples/s of ``learner.target`` actor vs network (item 5 of the module docstring)."""
    import dataclasses

    import numpy as np
    import torch

    from learner.trainer import Trainer, collate
    from sag.config import load_config

    cfg = load_config(common.CPU_PROFILE, environ={})
    transitions = _real_transitions(cfg.learner.batch_size)
    for i, t in enumerate(transitions):
        t.next_q = None if t.done else 0.1 * (i % 5)
    batch = collate(transitions)
    torch.set_num_threads(1)
    trainers = {
        name: Trainer(cfg.net, dataclasses.replace(cfg.learner, target=name, torch_threads=1))
        for name in ("network", "actor")
    }
    per: dict[str, list[float]] = {name: [] for name in trainers}
    for name, tr in trainers.items():
        tr.train_batch(batch)  # warm-up
    for _ in range(rounds):
        for name, tr in trainers.items():
            t0 = time.perf_counter()
            for _ in range(steps):
                tr.train_batch(batch)
            per[name].append(steps * len(transitions) / (time.perf_counter() - t0))
    old, new = float(np.median(per["network"])), float(np.median(per["actor"]))
    return {
        "batch_size": len(transitions),
        "rounds": rounds,
        "steps_per_round": steps,
        "terminal_in_batch": sum(t.done for t in transitions),
        "network_samples_per_s": old,
        "actor_samples_per_s": new,
        "ratio": new / old,
        "rounds_network": per["network"],
        "rounds_actor": per["actor"],
    }


def main(argv: Sequence[str] | None = None) -> int:
    import torch

    from learner.trainer import bench_net

    argv = list(argv or [])
    p = common.parser("learner", __doc__.splitlines()[0])
    p.add_argument("--trunks", default="", help="trunks for bench_net (default small,resnet18,densenet121)")
    known = {"feed", "weights", "codec", "nets", "target"}
    p.add_argument(
        "--parts",
        default="feed,weights,codec,nets,target",
        help="which parts to run (comma-separated subset of feed,weights,codec,nets,target)",
    )
    p.add_argument(
        "--chunk-mib",
        type=float,
        default=0.0,
        help="weights: the learner's chunk size in MiB (default: sag.variables.CHUNK_BYTES)",
    )
    args = p.parse_args(argv)
    chunk_bytes = int(args.chunk_mib * (1 << 20))
    if args.chunk_mib < 0 or (args.chunk_mib and chunk_bytes < 1):
        p.error("--chunk-mib must be at least one byte (0: the default)")
    q = args.quick
    parts = set(args.parts.split(","))
    if not parts <= known:
        p.error(f"--parts: unknown {sorted(parts - known)}")
    trunks = [t for t in (args.trunks or ("small" if q else "small,resnet18,densenet121")).split(",") if t]
    trunks = trunks if "nets" in parts else []
    nan = float("nan")
    feed = {
        "batch_size": 0,
        "steps": 0,
        "in_memory_steps_per_s": nan,
        "replay_steps_per_s": nan,
        "ratio": nan,
        "replay_wait_ms_mean": nan,
        "replay_wait_ms_max": nan,
    }
    weights = []
    with common.router() as bcfg:
        if "feed" in parts:
            feed = bench_feed(bcfg, steps=1 if q else 4, n_items=8 if q else 24)
        if "weights" in parts:
            weights = [
                bench_weights(bcfg, t, rounds=1 if q else 9, chunk_bytes=chunk_bytes)
                for t in (["small"] if q else ["small", "resnet18"])
            ]
    codec = (
        [bench_codec(t, reps=5 if q else 200) for t in (["small"] if q else ["small", "resnet18"])]
        if "codec" in parts
        else []
    )
    torch.set_num_threads(1)
    nets = []
    for t in trunks:
        r = bench_net(t, size=64 if q else 224, repeats=1 if (q or t != "small") else 3)
        nets.append({"trunk": t, "size": 64 if q else 224, **r})

    common.print_table(
        "learner steps/s: replay over Zenoh vs in memory (cpu profile net, same run)",
        ["batch", "steps", "in memory /s", "from replay /s", "ratio", "wait ms mean", "wait ms max"],
        [
            [
                feed["batch_size"],
                feed["steps"],
                feed["in_memory_steps_per_s"],
                feed["replay_steps_per_s"],
                feed["ratio"],
                feed["replay_wait_ms_mean"],
                feed["replay_wait_ms_max"],
            ]
        ],
    )
    common.print_table(
        "weight delivery to 4 actors vs raw transfer of the same bytes (median)",
        [
            "net",
            "MB",
            "4 actors ms",
            "raw put to 4 ms",
            "ratio",
            "publish ms",
            "to handlers ms",
            "client work ms",
            "raw get (1) ms",
            "ratio vs get",
        ],
        [
            [
                w["trunk"],
                w["bytes"] / 1e6,
                w["deliver_4_ms"],
                w["raw_fanout_4_ms"],
                w["ratio"],
                w["publish_ms"],
                w["to_handlers_ms"],
                w["client_work_ms"],
                w["raw_get_ms"],
                w["ratio_vs_one_get"],
            ]
            for w in weights
        ],
    )
    common.print_table(
        "a weight version's CPU time in one process (us, median)",
        [
            "net",
            "MB",
            "arrays",
            "snapshot, then encode",
            "snapshot as the message",
            "encode",
            "CRC-32",
            "copy",
            "decode",
            "check",
            "decode + load_state_dict",
            "check + load_arrays",
        ],
        [
            [
                c["trunk"],
                c["bytes"] / 1e6,
                c["arrays"],
                c["snapshot_then_encode_us"],
                c["snapshot_encoded_us"],
                c["encode_us"],
                c["crc32_us"],
                c["copy_us"],
                c["decode_us"],
                c["check_us"],
                c["install_decoded_us"],
                c["install_checked_us"],
            ]
            for c in codec
        ],
    )
    common.print_table(
        "bench_net (1 torch thread; paper NetConfig defaults per trunk)",
        ["trunk", "size", "params M", "forward 16 ms", "train step ms", "update 1 ms"],
        [
            [n["trunk"], n["size"], n["parameters_m"], n["forward_16_ms"], n["train_step_ms"], n["update_1_ms"]]
            for n in nets
        ],
    )
    target = bench_target(rounds=1 if q else 5, steps=1 if q else 4) if "target" in parts else {}
    if target:
        common.print_table(
            "learner samples/s: the actor's max Q(s') vs the target network's (cpu profile, "
            "1 thread, same batch, median of rounds)",
            ["batch", "rounds", "target: network /s", "target: actor /s", "ratio"],
            [
                [
                    target["batch_size"],
                    target["rounds"],
                    target["network_samples_per_s"],
                    target["actor_samples_per_s"],
                    target["ratio"],
                ]
            ],
        )
    worst_w = max((w["ratio"] for w in weights), default=nan)
    targets = []
    if "feed" in parts:
        targets.append(
            common.target_row("replay-fed / in-memory steps/s", feed["ratio"], ">= 0.9", feed["ratio"] >= 0.9, "x")
        )
    if "weights" in parts:
        targets.append(
            common.target_row("weights to 4 actors / raw put to 4 (worst)", worst_w, "<= 1.5", worst_w <= 1.5, "x")
        )
    if target:
        targets.append(
            common.target_row("samples/s, target actor / network", target["ratio"], ">= 5", target["ratio"] >= 5, "x")
        )
    common.print_table("targets", common.TARGET_HEADER, targets)
    return common.finish(
        "learner",
        args,
        {
            "feed": feed,
            "weights": weights,
            "codec": codec,
            "nets": nets,
            "target": target,
            "targets": {r[0]: {"measured": r[1], "target": r[3], "status": r[4]} for r in targets},
        },
        argv,
    )
