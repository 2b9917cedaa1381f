"""Bounded stepping, rest detection and timing around one BulletClient."""

from __future__ import annotations

import time

import numpy as np

from sag.sections.env import EnvConfig

REST_CHECK_EVERY = 8  #: steps between velocity checks


class Physics:
    """Steps a client, accumulating wall time in ``timings['physics']``."""

    def __init__(self, client, cfg: EnvConfig, timings: dict[str, float]):
        self.c = client
        self.cfg = cfg
        self.timings = timings
        self.steps = 0

    def step(self, n: int = 1) -> None:
        """Advance ``n`` simulation steps."""
        t0 = time.perf_counter()
        for _ in range(n):
            self.c.stepSimulation()
        self.steps += n
        self.timings["physics"] = self.timings.get("physics", 0.0) + time.perf_counter() - t0

    def at_rest(self, bodies: list[int]) -> bool:
        """Whether every body is slower than ``rest_velocity`` (Ravens' criterion)."""
        for b in bodies:
            lin, _ = self.c.getBaseVelocity(b)
            if np.linalg.norm(lin) > self.cfg.rest_velocity:
                return False
        return True

    def settle(self, bodies: list[int], max_steps: int | None = None) -> int:
        """Step until ``bodies`` are at rest or ``max_steps`` ran; return the steps taken."""
        limit = self.cfg.settle_steps if max_steps is None else max_steps
        taken = 0
        while taken < limit:
            n = min(REST_CHECK_EVERY, limit - taken)
            self.step(n)
            taken += n
            if self.at_rest(bodies):
                break
        return taken
