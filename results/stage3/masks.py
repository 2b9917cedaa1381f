"""What Stage III's rule sees with the simulator's masks and with a Mask R-CNN's, on the first
scenes of a committed clutter set: hypotheses |V| against objects, the graph's edges at the
env's cluster_threshold (6 cm), and how often d(G) = 0 (the rule grasps) before any push.

    python results/stage3/masks.py [--trials-file actors/testcases/clear-6.jsonl] [--scenes 20]
        [--segmenter results/segmentation/initial/segmenter.pt] [--out results/stage3/masks-clear-6.md]
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from actors.sim.env import SagEnv
from actors.sim.testcases import TestCase
from sag.config import load_config
from sag.types import Stage

SCENE = {"layout": "random", "object_set": "vpg-blocks", "gripper": "rg2"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials-file", default="actors/testcases/clear-6.jsonl")
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--segmenter", default="results/segmentation/initial/segmenter.pt")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    base = replace(load_config("deploy/configs/cpu.yaml", []).env, **SCENE)
    sources = {
        "simulator": base,
        "maskrcnn": replace(base, segmenter="maskrcnn", segmenter_checkpoint=args.segmenter),
    }
    lines = Path(args.trials_file).read_text().splitlines()[: args.scenes]
    rows = []
    for name, cfg in sources.items():
        env = SagEnv(cfg, seed=0, actor_id=f"masks-{name}")
        n_obj, n_hyp, edges, zero = [], [], [], 0
        try:
            for line in lines:
                obs = env.reset(Stage.COORDINATION, TestCase.from_json(line))
                n_obj.append(len(env.bodies))
                n_hyp.append(obs.features.n)
                edges.append(obs.features.edges)
                zero += obs.features.density == 0
        finally:
            env.close()
        rows.append(
            f"| {name} | {len(lines)} | {np.mean(n_obj):.2f} | {np.mean(n_hyp):.2f} | "
            f"{sum(h > o for h, o in zip(n_hyp, n_obj))} | {sum(h < o for h, o in zip(n_hyp, n_obj))} | "
            f"{np.mean(edges):.2f} | {zero} |"
        )
    text = "\n".join(
        [
            f"Stage III's rule on the first scenes of `{args.trials_file}` before any action "
            f"(`python results/stage3/masks.py --segmenter {args.segmenter}`), p = {base.cluster_threshold} m",
            "",
            "| masks | scenes | objects (mean) | hypotheses |V| (mean) | scenes with more | scenes with fewer "
            "| edges |E| (mean) | scenes with d(G) = 0 |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
            *rows,
        ]
    )
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
