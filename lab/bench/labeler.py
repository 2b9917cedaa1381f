"""``sag bench labeler``: frame pairs per second per labeler process (640 x 480).

Real frame pairs are produced first by SagEnv.step(...).frame_pair (cpu profile env,
random pushes) and stored as the actors send them (``encode(fp, compress=True)``);
then labeler.pipeline.label_pair is timed per stage (flow, classifier, cut, post) in 1
and 2 processes (multiprocessing, spawn), each decoding and labelling every pair.  The
classifier is an untrained MotionClassifier with threshold 0, so every pair also goes
through the cut (the costliest path).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import tempfile
import time
from typing import Any, Sequence

from lab.bench import common

STAGES = ("decode", "flow", "classifier", "cut", "post", "carry")


def make_pairs(n: int, path: str) -> dict[str, Any]:
    import msgpack
    import numpy as np

    from actors.sim.env import SagEnv
    from actors.sim.policies import RandomPolicy
    from sag.config import load_config
    from sag.types import Stage
    from sag.wire import encode

    cfg = load_config(common.CPU_PROFILE, environ={})
    env, pol, rng = SagEnv(cfg.env, seed=5, actor_id="bench"), RandomPolicy(cfg.env), np.random.default_rng(5)
    obs, blobs = env.reset(Stage.SINGULATION), []
    shape = None
    while len(blobs) < n:
        r = env.step(pol.act(obs, Stage.SINGULATION, rng))
        shape = r.frame_pair.rgb_before.shape
        blobs.append(encode(r.frame_pair, compress=True))
        obs = r.observation if not r.done else env.reset(Stage.SINGULATION)
    env.close()
    with open(path, "wb") as fh:
        fh.write(msgpack.packb(blobs, use_bin_type=True))
    return {"pairs": n, "image_shape": list(shape), "bytes_mean": sum(map(len, blobs)) / n}


def _worker(path: str, repeat: int, barrier: Any, out: Any) -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    import cv2
    import msgpack
    import torch

    from labeler.carry import CarryState
    from labeler.classifier import MotionClassifier
    from sag.sections.labeler import LabelerConfig
    from labeler.pipeline import label_pair
    from sag.types import FramePair
    from sag.wire import decode

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    with open(path, "rb") as fh:
        blobs = msgpack.unpackb(fh.read(), raw=False)
    cfg = LabelerConfig(classifier_threshold=0.0)
    torch.manual_seed(0)
    clf = MotionClassifier().eval()
    label_pair(decode(blobs[0], FramePair), clf, cfg)  # warm-up
    barrier.wait(timeout=300)
    sums = {k: 0.0 for k in STAGES}
    carry = CarryState(cfg.carry_flow_threshold_px, cfg.carry_max_moving_fraction, cfg.carry_max_age)
    accepted, n = 0, 0
    t0w, t0 = time.time(), time.perf_counter()
    for _ in range(repeat):
        for b in blobs:
            d0 = time.perf_counter()
            pair = decode(b, FramePair)
            sums["decode"] += time.perf_counter() - d0
            res = label_pair(pair, clf, cfg, carry_state=carry)
            for k in STAGES[1:]:
                sums[k] += res.timings.get(k, 0.0)
            accepted += int(res.accepted)
            n += 1
    out.put(
        {
            "n": n,
            "accepted": accepted,
            "seconds": time.perf_counter() - t0,
            "start": t0w,
            "end": time.time(),
            "stage_s": sums,
        }
    )


def bench_processes(path: str, n_procs: int, repeat: int) -> dict[str, Any]:
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(n_procs), ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(path, repeat, barrier, out), daemon=True) for _ in range(n_procs)]
    for p in procs:
        p.start()
    res = [out.get(timeout=600) for _ in procs]
    for p in procs:
        p.join(timeout=30)
    total = sum(r["n"] for r in res)
    wall = max(r["end"] for r in res) - min(r["start"] for r in res)
    stage_ms = {k: 1e3 * sum(r["stage_s"][k] for r in res) / total for k in STAGES}
    cores = min(n_procs, os.cpu_count() or 1)
    return {
        "processes": n_procs,
        "pairs": total,
        "accepted": sum(r["accepted"] for r in res),
        "wall_s": wall,
        "pairs_per_s": total / wall,
        "per_process_per_s": [r["n"] / r["seconds"] for r in res],
        "cores": cores,
        "pairs_per_s_per_core": total / wall / cores,
        "stage_ms": stage_ms,
        "ms_per_pair": 1e3 * sum(r["seconds"] for r in res) / total,
    }


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(argv or [])
    p = common.parser("labeler", __doc__.splitlines()[0])
    p.add_argument("--pairs", type=int, default=0, help="frame pairs to generate (default 12, --quick 2)")
    p.add_argument("--repeat", type=int, default=0, help="passes over the pairs per process (default 2)")
    args = p.parse_args(argv)
    q = args.quick
    n, repeat = args.pairs or (2 if q else 12), args.repeat or (1 if q else 2)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "pairs.msgpack")
        made = make_pairs(n, path)
        runs = [bench_processes(path, k, repeat) for k in (1, 2)]
    common.print_table(
        f"label_pair on {made['pairs']} real frame pairs {made['image_shape']} (ms per pair, mean)",
        ["processes", "pairs", "accepted", *STAGES, "ms/pair", "pairs/s", "per process /s", "pairs/s/core"],
        [
            [
                r["processes"],
                r["pairs"],
                r["accepted"],
                *(r["stage_ms"][k] for k in STAGES),
                r["ms_per_pair"],
                r["pairs_per_s"],
                ", ".join(f"{v:.2f}" for v in r["per_process_per_s"]),
                r["pairs_per_s_per_core"],
            ]
            for r in runs
        ],
    )
    worst = min(r["pairs_per_s_per_core"] for r in runs)
    targets = [common.target_row("pairs/s per core (worst of 1, 2 processes)", worst, ">= 2", worst >= 2, "/s")]
    common.print_table("targets", common.TARGET_HEADER, targets)
    return common.finish(
        "labeler",
        args,
        {
            "frame_pairs": made,
            "runs": runs,
            "scaling_ratio": runs[1]["pairs_per_s"] / runs[0]["pairs_per_s"],
            "targets": {r[0]: {"measured": r[1], "target": r[3], "status": r[4]} for r in targets},
        },
        argv,
    )
