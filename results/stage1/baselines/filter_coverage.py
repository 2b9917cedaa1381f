"""How much of the `inside` push set the mask baselines' filter keeps (baselines/README.md).

    python results/stage1/baselines/filter_coverage.py [EPISODES] [SEED]

Runs EPISODES (default 8) singulation episodes of cpu.yaml's env with uniform `inside` pushes
(at most 6 each) and, on every state, counts the allowed pushes and those
`actors.sim.pushes.filter_pushes` keeps for mask_all (h_t) and mask_one (m_t).
"""

from __future__ import annotations

import sys

import numpy as np

from actors.policy import filter_mask
from actors.sim.env import SagEnv
from actors.sim.pushes import allowed_pushes, filter_pushes
from lab.evaluation.common import env_config
from sag.types import Action, Stage


def main(episodes: int = 8, seed: int = 123) -> None:
    cfg = env_config(None)
    env = SagEnv(cfg, seed=seed)
    rng = np.random.default_rng(seed)
    states, allowed_n = 0, 0
    kept = {"mask_all": 0, "mask_one": 0}
    try:
        for _ in range(episodes):
            obs = env.reset(Stage.SINGULATION)
            for _ in range(6):
                allowed = allowed_pushes(obs.state.depth, cfg, "inside")
                if allowed is None or not allowed.any():
                    break
                states += 1
                allowed_n += int(allowed.sum())
                for mode in kept:
                    kept[mode] += int(filter_pushes(allowed, filter_mask(obs.state, mode), mode, cfg).sum())
                r, rows, cols = np.nonzero(allowed)
                i = int(rng.integers(len(r)))
                result = env.step(Action("push", int(rows[i]), int(cols[i]), int(r[i])))
                if result.done:
                    break
                obs = result.observation
    finally:
        env.close()
    shares = ", ".join(f"{mode} keeps {n / allowed_n:.4f}" for mode, n in kept.items())
    print(f"states {states}; allowed pushes {allowed_n}; {shares}")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:3]))
