"""Scripted policies for the actors before a network exists (and as baselines).

Both return an :class:`~sag.types.Action` of ``obs.primitive``.
"""
from __future__ import annotations

import numpy as np

from actors.sim.env import Observation
from sag.types import GRASP, Action, Stage

RES = 0.002  #: heightmap metres per pixel (EnvConfig.heightmap_resolution's default)
BEHIND = 0.025  #: metres outside the mask: clear of the 1 cm height patch and the fingers


def _rotation(angle: float, k: int) -> int:
    return int(np.round(angle / (2 * np.pi / k))) % k


class RandomPolicy:
    """A random pixel of h_t (anywhere if h_t is empty) and a random rotation."""

    def __init__(self, num_rotations: int = 16):
        self.k = num_rotations

    def act(self, obs: Observation, stage: Stage, rng: np.random.Generator) -> Action:
        rows, cols = np.nonzero(obs.state.mask)
        if len(rows):
            i = int(rng.integers(len(rows)))
            r, c = int(rows[i]), int(cols[i])
        else:
            h, w = obs.state.mask.shape
            r, c = int(rng.integers(h)), int(rng.integers(w))
        return Action(obs.primitive, r, c, int(rng.integers(self.k)))


class HeuristicPolicy:
    """Push the most cluttered mask away from the pile; grasp the most isolated object.

    Push: direction d from the centroid of all centres to the most cluttered centre (a
    random direction when they coincide, e.g. one merged blob); the push starts just
    outside the mask on the side facing the centroid and runs along d, through the mask.
    Grasp: the centre of the mask whose nearest neighbour is farthest, jaws closing along
    its short principal axis.
    """

    def __init__(self, num_rotations: int = 16, resolution: float = RES):
        self.k = num_rotations
        self.res = resolution

    def act(self, obs: Observation, stage: Stage, rng: np.random.Generator) -> Action:
        s = obs.state
        if len(s.centers) == 0:
            return RandomPolicy(self.k).act(obs, stage, rng)
        if obs.primitive == GRASP:
            return self._grasp(obs)
        return self._push(obs, rng)

    def _pixels(self, obs: Observation, index: int) -> np.ndarray:
        rows, cols = np.nonzero(obs.state.labels == index + 1)
        return np.stack([cols, rows], 1).astype(np.float64)  # (x, y) pixel coordinates

    def _push(self, obs: Observation, rng: np.random.Generator) -> Action:
        s = obs.state
        i = max(obs.features.most_cluttered, 0)
        c, g = s.centers[i].astype(np.float64), s.centers.mean(0)
        d = c - g
        if np.linalg.norm(d) < 2 * self.res:
            a = rng.uniform(0, 2 * np.pi)
            d = np.array([np.cos(a), np.sin(a)])
        rot = _rotation(np.arctan2(d[1], d[0]), self.k)
        ang = rot * 2 * np.pi / self.k
        d = np.array([np.cos(ang), np.sin(ang)])
        pix = self._pixels(obs, i)
        cpx = c / self.res - 0.5
        back = max(float(((pix - cpx) @ -d).max()), 0.0) + BEHIND / self.res
        x, y = cpx - back * d
        h, w = s.mask.shape
        return Action("push", int(np.clip(round(y), 0, h - 1)),
                      int(np.clip(round(x), 0, w - 1)), rot)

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
