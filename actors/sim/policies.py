"""Scripted policies: exploration, the random baseline and the scripted heuristic.

Both return an :class:`~sag.types.Action` of ``obs.primitive``. Pushes start on free table
(:mod:`actors.sim.pushes`): a push that starts on a block slides over it and moves nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sag.sections.env import WORKSPACE, EnvConfig
from actors.sim.env import Observation
from actors.sim.pushes import SWEEP_HALF_PX, reachable_starts, sample_push
from sag.types import ANY, GRASP, PUSH, Action, Stage

#: the heuristic's goal distance (m): pairs farther apart than this gain nothing more
GOAL_DIST = 0.11
#: the heuristic never plans an object's centre closer than this (m) to the workspace edge
EDGE_MARGIN = 0.05
#: fraction of the finger's remaining stroke an object is assumed to travel (it slides and
#: turns); the heuristic's motion model
SLIDE = 0.8
#: extra pixels tried behind an object when the first start patch is not free
BACKOFF_PX = (0, 2, 4, 6, 8)


def _rotation(angle: float, k: int) -> int:
    return int(np.round(angle / (2 * np.pi / k))) % k


def _random_mask_pixel(obs: Observation, rng: np.random.Generator) -> tuple[int, int]:
    rows, cols = np.nonzero(obs.state.mask)
    if len(rows):
        i = int(rng.integers(len(rows)))
        return int(rows[i]), int(cols[i])
    h, w = obs.state.mask.shape
    return int(rng.integers(h)), int(rng.integers(w))


class RandomPolicy:
    """Uniform over the actions that can do something.

    Push: a random rotation, then a random start pixel on free table whose stroke meets an
    object (:func:`actors.sim.pushes.sample_push`; anywhere on h_t if none exists). Grasp: a
    random pixel of h_t (anywhere if h_t is empty) and a random rotation.
    """

    def __init__(self, cfg: EnvConfig | None = None):
        self.cfg = cfg or EnvConfig()
        self.k = self.cfg.num_rotations

    def act(
        self, obs: Observation, stage: Stage, rng: np.random.Generator, allowed: np.ndarray | None = None
    ) -> Action:
        """``allowed``: a ``(k, H, W)`` push mask (``actor.push_mask: inside``) drawn from first.
        When the policy picks the primitive (``any``), a push or a grasp with probability 1/2."""
        prim = obs.primitive if obs.primitive != ANY else (PUSH if rng.random() < 0.5 else GRASP)
        if prim == PUSH:
            pick = sample_push(obs.state.depth, self.cfg, rng, allowed=allowed) if allowed is not None else None
            if pick is None:
                pick = sample_push(obs.state.depth, self.cfg, rng)
            if pick is not None:
                rot, r, c = pick
                return Action(PUSH, r, c, rot)
        r, c = _random_mask_pixel(obs, rng)
        return Action(prim, r, c, int(rng.integers(self.k)))


@dataclass(frozen=True)
class PushPlan:
    """One push the heuristic considered.

    Attributes:
        action: the push.
        score: predicted gain of the spread objective (higher is better).
        target: index of the hypothesis it pushes.
        predicted: the pushed centre's predicted position (m, workspace frame x, y).
    """

    action: Action
    score: float
    target: int
    predicted: np.ndarray


def spread(centers: np.ndarray, goal: float = GOAL_DIST) -> float:
    """The heuristic's objective: sum over pairs of min(distance, goal), plus the smallest
    pair distance (capped at goal) weighted by the number of pairs, so the closest pair
    counts most."""
    n = len(centers)
    if n < 2:
        return 0.0
    d = np.linalg.norm(centers[:, None] - centers[None], axis=-1)[np.triu_indices(n, 1)]
    d = np.minimum(d, goal)
    return float(d.sum() + len(d) * d.min())


class HeuristicPolicy:
    """A model-based scripted singulator; grasps the most isolated object.

    Push: for every hypothesis and every rotation, the start is on free table just behind the
    object (the push patch clear of every object, backing off a few pixels if needed); the
    object is predicted to move along the push by :data:`SLIDE` of the stroke left after
    contact, and the objects ahead of it in its corridor by what is left when it reaches
    them. Plans that would bring a moved centre within :data:`EDGE_MARGIN` of the workspace
    edge are dropped (it never pushes an object out on purpose). The plan with the largest
    gain of :func:`spread` is taken: this pushes the most cluttered object away from its
    neighbours whenever that helps most. With no plan left, a random push that can move
    something (:class:`RandomPolicy`).

    Grasp: the centre of the mask whose nearest neighbour is farthest, jaws closing along
    its short principal axis.
    """

    def __init__(self, cfg: EnvConfig | None = None):
        self.cfg = cfg or EnvConfig()
        self.k = self.cfg.num_rotations
        self.res = self.cfg.heightmap_resolution
        self.fallback = RandomPolicy(self.cfg)
        self.planned = False  #: the last act() came from a plan, not the random fallback

    def act(self, obs: Observation, stage: Stage, rng: np.random.Generator) -> Action:
        """The heuristic's action; :attr:`planned` says afterwards whether it came from a plan
        (a grasp or a push plan: a demonstration) or from the random fallback."""
        s = obs.state
        self.planned = False
        if len(s.centers) == 0:
            return self.fallback.act(obs, stage, rng)
        if obs.primitive == GRASP or (obs.primitive == ANY and obs.features.density == 0):
            self.planned = True
            return self._grasp(obs)  # any: SaG's rule, push while d(G) > 0
        plans = self.plans(obs)
        if plans:
            self.planned = True
            return plans[0].action
        return self.fallback.act(obs, stage, rng)

    def _pixels(self, obs: Observation, index: int) -> np.ndarray:
        rows, cols = np.nonzero(obs.state.labels == index + 1)
        return np.stack([cols, rows], 1).astype(np.float64)  # (x, y) pixel coordinates

    def plans(self, obs: Observation) -> list[PushPlan]:
        """Every feasible push plan with a positive predicted gain, best first."""
        s, cfg, res = obs.state, self.cfg, self.res
        centers = s.centers.astype(np.float64)
        n = len(centers)
        starts = reachable_starts(s.depth, cfg)  # free patch and (faithful grippers) a palm that lands on nothing
        h, w = s.depth.shape
        base = spread(centers)
        stroke = cfg.push_length / res
        (x0, x1), (y0, y1), _ = WORKSPACE
        lo = np.full(2, EDGE_MARGIN)
        hi = np.array([x1 - x0, y1 - y0]) - EDGE_MARGIN
        pix = [self._pixels(obs, i) for i in range(n)]
        out: list[PushPlan] = []
        for i in range(n):
            if len(pix[i]) == 0:
                continue
            cpx = centers[i] / res - 0.5
            rel = pix[i] - cpx
            for rot in range(self.k):
                ang = rot * 2 * np.pi / self.k
                d = np.array([np.cos(ang), np.sin(ang)])
                perp = np.array([-d[1], d[0]])
                along = rel @ d
                back = max(float(-along.min()), 0.0)
                for extra in BACKOFF_PX:
                    gap = cfg.push_patch + 1 + extra  # patch edge clear of the object
                    x, y = cpx - (back + gap) * d
                    col, row = int(round(x)), int(round(y))
                    if 0 <= row < h and 0 <= col < w and starts[rot, row, col]:
                        break
                else:
                    continue
                contact = gap - 2.5  # the finger is 5 px thick along the push
                move = SLIDE * max(stroke - contact, 0.0)
                if move < 3:
                    continue
                moved = self._predict(centers, pix, i, cpx, d, perp, move, along.max(), float(np.abs(rel @ perp).max()))
                shifted = np.any(moved != centers, axis=1)
                if (moved[shifted] < lo).any() or (moved[shifted] > hi).any():
                    continue  # it would put an object at the edge: never on purpose
                out.append(PushPlan(Action(PUSH, row, col, rot), spread(moved) - base, i, moved[i]))
        out.sort(key=lambda p: -p.score)
        return [p for p in out if p.score > 0]

    def _predict(
        self,
        centers: np.ndarray,
        pix: list[np.ndarray],
        i: int,
        cpx: np.ndarray,
        d: np.ndarray,
        perp: np.ndarray,
        move: float,
        front: float,
        width: float,
    ) -> np.ndarray:
        """Centres after pushing object ``i`` by ``move`` px along ``d``: the objects in the
        corridor it sweeps (its half-width across the push, at least the finger's) ahead of
        it are pushed on by what is left of the motion when it reaches them."""
        moved = centers.copy()
        moved[i] = centers[i] + move * self.res * d
        half = max(width, SWEEP_HALF_PX) + 1.0
        for j, pj in enumerate(pix):
            if j == i or len(pj) == 0:
                continue
            rel = pj - cpx
            ahead = (rel @ d > 0) & (np.abs(rel @ perp) < half)
            if ahead.any():
                left = move - max(float((rel @ d)[ahead].min()) - front, 0.0)
                if left > 0:
                    moved[j] = centers[j] + left * self.res * d
        return moved

    def _grasp(self, obs: Observation) -> Action:
        s = obs.state
        n = len(s.centers)
        if n > 1:
            d = np.linalg.norm(s.centers[:, None] - s.centers[None], axis=-1)
            np.fill_diagonal(d, np.inf)
            i = int(np.argmax(d.min(1)))
        else:
            i = 0
        pix = self._pixels(obs, i)
        centred = pix - pix.mean(0)
        _, vecs = np.linalg.eigh(centred.T @ centred)
        short = vecs[:, 0]  # smallest variance: the short axis
        rot = _rotation(np.arctan2(short[1], short[0]), self.k)
        cx, cy = s.centers[i] / self.res - 0.5
        return Action(GRASP, int(round(cy)), int(round(cx)), rot)
