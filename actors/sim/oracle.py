"""A ground-truth lookahead planner: what this simulation allows in a few pushes.

Before each push the planner simulates ``candidates`` pushes from the saved PyBullet state
(:meth:`actors.sim.env.SagEnv.lookahead`) and executes the one whose outcome scores best:
the heuristic's best-predicted plans (:meth:`HeuristicPolicy.plans`) and random pushes that
can move something (:func:`actors.sim.pushes.sample_push`). The score reads the simulator's
true poses, never the segmentation:

* an outcome that loses an object scores -inf (never chosen while another exists);
* +10 for every evaluated p (6..10 cm) at which the paper's test would hold;
* + :func:`actors.sim.policies.spread` of the true centres (pairs pulled apart, the closest
  pair most);
* -0.05 for every object whose centre ends within ``EDGE_RISK`` of the workspace edge.

It is greedy (one push ahead) and so a lower bound of the true ceiling, but a ceiling for
every policy that, like the learned one, sees one push at a time.
"""

from __future__ import annotations

import numpy as np

from sag.sections.env import WORKSPACE, EnvConfig
from actors.sim.policies import HeuristicPolicy, RandomPolicy, spread
from actors.sim.pushes import sample_push
from sag.clutter import clutter_features
from sag.types import PUSH, Action, Stage

THRESHOLDS_M = (0.06, 0.07, 0.08, 0.09, 0.10)
EDGE_RISK = 0.03  #: metres from the edge where an object is one push from being lost


def outcome_score(xy: np.ndarray, inside: np.ndarray) -> float:
    """The planner's score of the true object centres ``xy`` (m, world) after a push."""
    if not inside.all():
        return -np.inf
    n = len(xy)
    score = 0.0
    if n >= 2:
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)[np.triu_indices(n, 1)]
        for p in THRESHOLDS_M:
            if (d > p).all() and clutter_features(xy, p).density == 0:
                score += 10.0
    (x0, x1), (y0, y1), _ = WORKSPACE
    edge = np.minimum.reduce([xy[:, 0] - x0, x1 - xy[:, 0], xy[:, 1] - y0, y1 - xy[:, 1]])
    return score + spread(xy) - 0.05 * float((edge < EDGE_RISK).sum())


class OraclePolicy:
    """Greedy ground-truth lookahead over ``candidates`` simulated pushes (pushes only)."""

    def __init__(self, cfg: EnvConfig, candidates: int = 16, planned: int = 8):
        self.cfg = cfg
        self.candidates = candidates
        self.planned = min(planned, candidates)
        self.heuristic = HeuristicPolicy(cfg)
        self.random = RandomPolicy(cfg)
        self.simulated = 0  #: pushes simulated so far

    def proposals(self, obs, rng: np.random.Generator) -> list[Action]:
        """The candidate pushes: the heuristic's best plans, then random ones, no repeats."""
        seen: set[tuple[int, int, int]] = set()
        out: list[Action] = []

        def add(a: Action) -> None:
            key = (a.rotation, a.row, a.col)
            if key not in seen:
                seen.add(key)
                out.append(a)

        for plan in self.heuristic.plans(obs)[: self.planned]:
            add(plan.action)
        for _ in range(4 * self.candidates):
            if len(out) >= self.candidates:
                break
            pick = sample_push(obs.state.depth, self.cfg, rng)
            if pick is None:
                break
            add(Action(PUSH, pick[1], pick[2], pick[0]))
        return out

    def act(self, obs, stage: Stage, rng: np.random.Generator, env) -> Action:
        if obs.primitive != PUSH:
            return self.heuristic.act(obs, stage, rng)
        best, best_score = None, -np.inf
        for a in self.proposals(obs, rng):
            poses, inside = env.lookahead(a)
            self.simulated += 1
            score = outcome_score(poses[:, :2], inside)
            if best is None or score > best_score:
                best, best_score = a, score
        return best if best is not None else self.random.act(obs, stage, rng)
