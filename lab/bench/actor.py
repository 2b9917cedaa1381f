"""``sag bench actor``: where an actor's time per primitive goes, and how actors scale.

Per trunk (``small`` with the cpu profile's net settings, ``resnet18``, ``densenet121``):
wall time per primitive split into physics, render, projection, segmentation (the
env's own ``timings``), the rest of ``env.step``, network forward (NetworkPolicy),
encoding (``encode(transition_to_msg(t))`` and ``encode(frame_pair, compress=True)``)
and publishing (a real Bus publisher to an in-process router, a subscriber draining it).
Then transitions/s of 1 and 2 actor processes (multiprocessing, spawn) with the small
trunk, all publishing to the same router.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from typing import Any, Sequence

from lab.bench import common

PARTS = ("physics", "render", "projection", "segmentation", "env_other", "forward", "encode", "publish")


def _configs(trunk: str) -> tuple[Any, Any]:
    from sag.config import load_config
    from sag.qnet import NetConfig

    cfg = load_config(common.CPU_PROFILE, environ={})
    net = cfg.net if trunk == "small" else NetConfig(trunk=trunk)
    return cfg.env, net


class _Loop:
    """env + NetworkPolicy + encode + publish, one primitive at a time."""

    def __init__(self, trunk: str, bus: Any, seed: int, actor_id: str) -> None:
        import numpy as np
        import torch

        from actors.policy import NetworkPolicy
        from actors.sim.env import SagEnv
        from sag.qnet import SagQNet
        from sag.types import Stage

        env_cfg, net_cfg = _configs(trunk)
        torch.manual_seed(seed)
        self.env = SagEnv(env_cfg, seed=seed, actor_id=actor_id)
        self.policy = NetworkPolicy(SagQNet(net_cfg).eval(), "cpu")
        self.stage = Stage.SINGULATION
        self.rng = np.random.default_rng(seed)
        self.pub = bus.publisher(bus.key("transitions", actor=actor_id))
        self.actor_id = actor_id
        self.obs = self.env.reset(self.stage)
        self.episode = self.steps = 0
        self.resets = 0.0

    def step(self) -> dict[str, float]:
        from sag.types import Transition
        from sag.wire import encode, transition_to_msg

        obs = self.obs
        t = {}
        t0 = time.perf_counter()
        action = self.policy.act(obs.state.as_network_input(), obs.primitive, obs.state.mask, "none")
        t1 = time.perf_counter()
        before = dict(self.env.timings)
        res = self.env.step(action)
        t2 = time.perf_counter()
        d = {k: v - before.get(k, 0.0) for k, v in self.env.timings.items()}
        tr = Transition(
            obs.state,
            action,
            float(res.reward),
            res.observation.state,
            bool(res.done),
            int(self.stage),
            1,
            self.actor_id,
            self.episode,
            self.steps,
        )
        blob = encode(transition_to_msg(tr))
        fp = encode(res.frame_pair, compress=True)
        t3 = time.perf_counter()
        self.pub(blob)
        t4 = time.perf_counter()
        t["forward"], t["encode"], t["publish"] = t1 - t0, t3 - t2, t4 - t3
        for k in ("physics", "render", "projection", "segmentation"):
            t[k] = d.get(k, 0.0)
        t["env_other"] = (t2 - t1) - sum(t[k] for k in ("physics", "render", "projection", "segmentation"))
        t["total"] = t4 - t0
        t["transition_bytes"], t["frame_pair_bytes"] = float(len(blob)), float(len(fp))
        self.steps += 1
        self.obs = res.observation
        if res.done:
            r0 = time.perf_counter()
            self.obs = self.env.reset(self.stage)
            self.resets += time.perf_counter() - r0
            self.episode += 1
        return t


def _drain(bus: Any) -> list[int]:
    got = [0]
    bus.subscribe(bus.key("transitions", actor="*"), lambda m: got.__setitem__(0, got[0] + 1), queue_size=256)
    return got


def bench_breakdown(bcfg: Any, trunk: str, steps: int) -> dict[str, Any]:
    import torch

    from sag.bus import Bus

    torch.set_num_threads(1)
    rid = common.run_id()
    sub = Bus(bcfg, rid, "replay")
    got = _drain(sub)
    bus = Bus(bcfg, rid, "actor", trunk)
    time.sleep(0.3)
    loop = _Loop(trunk, bus, seed=1, actor_id=f"bench-{trunk}")
    loop.step()  # warm-up (first forward allocates)
    rows = [loop.step() for _ in range(steps)]
    common.wait_until(lambda: got[0] >= steps + 1, timeout=10)
    loop.env.close()
    bus.close()
    sub.close()
    mean = {k: sum(r[k] for r in rows) / len(rows) for k in rows[0]}
    other = mean["total"] - mean["physics"] - mean["render"] - mean["forward"]
    return {
        "trunk": trunk,
        "steps": steps,
        "received": got[0],
        "mean_s": mean,
        "other_fraction": other / mean["total"],
        "reset_s_total": loop.resets,
    }


def _worker(trunk: str, bcfg: Any, rid: str, idx: int, steps: int, barrier: Any, out: Any) -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    from sag.bus import Bus

    torch.set_num_threads(1)
    bus = Bus(bcfg, rid, "actor", str(idx))
    loop = _Loop(trunk, bus, seed=100 + idx, actor_id=f"mp-{idx}")
    loop.step()
    barrier.wait(timeout=300)
    t0 = time.perf_counter()
    t0_wall = time.time()
    for _ in range(steps):
        loop.step()
    out.put((idx, t0_wall, time.time(), steps, time.perf_counter() - t0))
    loop.env.close()
    bus.close()


def bench_processes(bcfg: Any, n_procs: int, steps: int, trunk: str = "small") -> dict[str, Any]:
    from sag.bus import Bus

    ctx = mp.get_context("spawn")
    rid = common.run_id()
    sub = Bus(bcfg, rid, "replay")
    got = _drain(sub)
    barrier, out = ctx.Barrier(n_procs), ctx.Queue()
    procs = [
        ctx.Process(target=_worker, args=(trunk, bcfg, rid, i, steps, barrier, out), daemon=True)
        for i in range(n_procs)
    ]
    for p in procs:
        p.start()
    res = [out.get(timeout=600) for _ in procs]
    for p in procs:
        p.join(timeout=30)
    common.wait_until(lambda: got[0] >= n_procs * (steps + 1), timeout=10)
    sub.close()
    start, end = min(r[1] for r in res), max(r[2] for r in res)
    total = sum(r[3] for r in res)
    return {
        "processes": n_procs,
        "steps_each": steps,
        "transitions": total,
        "received": got[0],
        "wall_s": end - start,
        "transitions_per_s": total / (end - start),
        "per_process_per_s": [r[3] / r[4] for r in sorted(res)],
    }


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(argv or [])
    p = common.parser("actor", __doc__.splitlines()[0])
    p.add_argument(
        "--trunks", default="", help="comma-separated trunks (default small,resnet18,densenet121; " "--quick: small)"
    )
    p.add_argument("--steps", type=int, default=0, help="primitives timed with the small trunk")
    p.add_argument("--big-steps", type=int, default=0, help="primitives timed with resnet18/densenet121")
    p.add_argument("--mp-steps", type=int, default=0, help="primitives per process in the scaling run")
    args = p.parse_args(argv)
    q = args.quick
    trunks = [t for t in (args.trunks or ("small" if q else "small,resnet18,densenet121")).split(",") if t]
    steps = args.steps or (1 if q else 8)
    big = args.big_steps or (1 if q else 2)
    mp_steps = args.mp_steps or (1 if q else 6)
    with common.router() as bcfg:
        breakdown = [bench_breakdown(bcfg, t, steps if t == "small" else big) for t in trunks]
        scaling = [bench_processes(bcfg, n, mp_steps) for n in (1, 2)]
    rows = []
    for b in breakdown:
        m = b["mean_s"]
        rows.append(
            [b["trunk"], b["steps"]] + [1e3 * m[k] for k in PARTS] + [1e3 * m["total"], 100 * b["other_fraction"]]
        )
    common.print_table("wall time per primitive (ms, mean)", ["trunk", "steps", *PARTS, "total", "other %"], rows)
    common.print_table(
        "actor processes (small trunk, spawn, publishing to one router)",
        ["processes", "transitions", "received", "wall s", "transitions/s", "per process /s"],
        [
            [
                s["processes"],
                s["transitions"],
                s["received"],
                s["wall_s"],
                s["transitions_per_s"],
                ", ".join(f"{v:.3f}" for v in s["per_process_per_s"]),
            ]
            for s in scaling
        ],
    )
    ratio = scaling[1]["transitions_per_s"] / scaling[0]["transitions_per_s"]
    small = next((b for b in breakdown if b["trunk"] == "small"), breakdown[0])
    targets = [
        common.target_row(
            f"other fraction ({small['trunk']})",
            100 * small["other_fraction"],
            "< 10",
            small["other_fraction"] < 0.10,
            "%",
        ),
        common.target_row("2 / 1 process transitions/s", ratio, ">= 1.8", ratio >= 1.8, "x"),
    ]
    common.print_table("targets", common.TARGET_HEADER, targets)
    return common.finish(
        "actor",
        args,
        {
            "breakdown": breakdown,
            "scaling": scaling,
            "scaling_ratio": ratio,
            "targets": {r[0]: {"measured": r[1], "target": r[3], "status": r[4]} for r in targets},
        },
        argv,
    )
