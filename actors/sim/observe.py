"""From a rendered frame to the state s_t, the clutter features and r_b."""

from __future__ import annotations

import time

import numpy as np

from actors.sim.camera import Camera, Frame
from sag.sections.env import WORKSPACE, EnvConfig
from actors.sim.segmentation import finish_labels, make_segmenter, separated
from sag.clutter import border_occupancy, clutter_features, ladder_threshold, most_cluttered_mask
from sag.types import ClutterFeatures, State


class Observer:
    """Projection + segmentation + features, timed into ``timings``."""

    def __init__(self, cfg: EnvConfig, camera: Camera, timings: dict[str, float]):
        self.cfg = cfg
        self.camera = camera
        self.timings = timings
        self._segment = None  # built lazily: Mask R-CNN loads only when first needed

    def _add(self, key: str, t0: float) -> float:
        now = time.perf_counter()
        self.timings[key] = self.timings.get(key, 0.0) + now - t0
        return now

    def threshold(self, centers: np.ndarray, ladder: bool) -> float:
        """The edge threshold p (m) of G for a state with these hypothesis centres."""
        if not ladder:
            return self.cfg.cluster_threshold
        return ladder_threshold(centers, self.cfg.cluster_threshold, self.cfg.singulation_done_p)

    def observe(
        self, frame: Frame, object_ids: np.ndarray, rng: np.random.Generator, ladder: bool = False
    ) -> tuple[State, ClutterFeatures, float, float]:
        """Return (s_t with m_t of the most cluttered mask, features, r_b of that mask, p).

        ``ladder``: G is built at :meth:`threshold` (``env.cluster_ladder``), else at
        ``cluster_threshold``; p (m) is the threshold used."""
        t0 = time.perf_counter()
        proj = self.camera.project(frame.depth)
        color = proj.gather(frame.rgb)
        t0 = self._add("projection", t0)
        if self._segment is None:
            self._segment = make_segmenter(self.cfg)
        raw = self._segment(frame, proj, object_ids, rng)
        labels, centers = finish_labels(raw, self.cfg)
        t0 = self._add("segmentation", t0)
        p = self.threshold(centers, ladder)
        feats = clutter_features(centers, p, self.cfg.most_cluttered_tie)
        cluttered = most_cluttered_mask(labels, feats)
        r_b = border_occupancy(cluttered, proj.height)
        self._add("features", t0)
        if self.cfg.mask_h == "separated":
            mask = separated(labels, self.cfg.mask_gap_px)
        else:
            mask = (labels > 0).astype(np.uint8)
        state = State(
            color=color,
            depth=proj.height,
            mask=mask,
            cluttered=cluttered,
            labels=labels,
            centers=centers,
        )
        return state, feats, r_b, p

    def world_to_heightmap(self, xy: np.ndarray) -> np.ndarray:
        """World (x, y) in metres -> continuous heightmap (row, col)."""
        (x0, _), (y0, _), _ = WORKSPACE
        res = self.cfg.heightmap_resolution
        return np.array([(xy[1] - y0) / res - 0.5, (xy[0] - x0) / res - 0.5])
