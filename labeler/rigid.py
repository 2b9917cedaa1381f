"""The pushed object's mask from its rigid motion (``labeler.push_label: rigid``).

A pushed object slides on the table: its points move by one rotation about the vertical and one
horizontal translation. The camera looks straight down (``actors/sim/camera.py``), so a point
seen at pixel (u, v) with depth Z moves, in camera coordinates, by a rotation about the optical
axis and a translation in the image plane, and its depth stays Z. For a candidate motion T every
pixel x of I_t can be checked against I_t+1 twice:

* **moves with T**: the colour of I_t at x is the colour of I_t+1 at T(x), and the depth of
  I_t+1 there is x's depth (the point is where T put it);
* **stays**: I_t+1 at x has x's colour and depth.

T is the motion under which most of the changed pixels near the push's start move consistently
(a coarse grid of translations and turns, then a finer one around the best). Pixels that move
with T and do not stay are the object for sure, pixels that stay and do not move with T (and the
table) are not; the pixels that fit both (an object's inside that it still covers after a short
push, in one colour) or neither are given to one side by a watershed on I_t's colour edges.
The accepted mask's ``fit`` is the share of its pixels that move with T: a mask of two objects
that moved differently, or of one that tipped, fits badly. A label needs a motion that explains
most of the seed (``rigid_min_score``), a mask that moves with it (``rigid_min_fit``) and a shift
of at least ``rigid_min_shift_m``: an object nudged a centimetre or two is most often the
neighbour of the one the push drove, and its short motion leaves most of it ambiguous.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from labeler.morph import clean_mask, component_near
from sag.sections.labeler import LabelerConfig
from sag.types import FramePair

#: seed pixels drawn for the motion search (the search costs candidates x this)
SEARCH_SAMPLES = 250
#: motions within this share of the best score count as explaining as much (the shortest wins)
TIE_SCORE = 0.02
#: the search's levels: (shift step in metres, turn step in degrees, blur in pixels); each level
#: after the first covers one step of the level before on either side of its best
LEVELS = ((0.015, 7.5, 5.0), (0.004, 2.0, 2.0), (0.001, 0.5, 0.0))
#: hypotheses the first level keeps for the finer ones
HYPOTHESES = 6


@dataclass
class Motion:
    """A planar rigid motion in camera coordinates: turn ``theta`` (rad) about the vertical
    through ``pivot`` (X, Y in metres), then shift by ``t`` (X, Y in metres); ``score`` is the
    share of the search's seed pixels it explains."""

    theta: float
    t: tuple[float, float]
    pivot: tuple[float, float]
    score: float


def _camera_xy(pair: FramePair) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera X, Y (metres) of every pixel of I_t, and its depth Z."""
    h, w = pair.depth_before.shape
    k = pair.intrinsics.astype(np.float64)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    z = pair.depth_before.astype(np.float64)
    return z * (u + 0.5 - k[0, 2]) / k[0, 0], z * (v + 0.5 - k[1, 2]) / k[1, 1], z


def _moved_pixels(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    k: np.ndarray,
    theta: np.ndarray,
    tx: np.ndarray,
    ty: np.ndarray,
    pivot: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (u, v), rounded, of points (x, y, z) after each motion: arrays broadcast as
    ``theta[:, None]`` against ``x[None, :]``."""
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    dx, dy = x[None, :] - pivot[0], y[None, :] - pivot[1]
    x2 = c * dx - s * dy + pivot[0] + tx[:, None]
    y2 = s * dx + c * dy + pivot[1] + ty[:, None]
    u = np.rint(k[0, 0] * x2 / z[None, :] + k[0, 2] - 0.5).astype(np.int64)
    v = np.rint(k[1, 1] * y2 / z[None, :] + k[1, 2] - 0.5).astype(np.int64)
    return u, v


def _agrees(
    lab0: np.ndarray,
    z0: np.ndarray,
    lab1: np.ndarray,
    depth1: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    cfg: LabelerConfig,
) -> np.ndarray:
    """Whether I_t+1 at (u, v) shows the colours ``lab0`` at depths ``z0`` (outside the image: no)."""
    h, w = depth1.shape
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    at = np.clip(v, 0, h - 1) * w + np.clip(u, 0, w - 1)  # flat indices: one gather per image
    diff = lab1.reshape(-1, lab1.shape[-1])[at] - lab0
    colour = np.einsum("...c,...c->...", diff, diff) <= cfg.rigid_color_tol**2
    depth = np.abs(depth1.reshape(-1)[at] - z0) <= cfg.rigid_depth_tol_m
    return inside & colour & depth


def estimate_motion(
    pair: FramePair,
    seed: np.ndarray,
    lab0: np.ndarray,
    lab1: np.ndarray,
    cfg: LabelerConfig,
    rng: np.random.Generator,
    xyz: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> Motion:
    """The planar motion under which most of ``seed``'s pixels of I_t reappear in I_t+1.

    Coarse to fine (:data:`LEVELS`): a pixel's agreement is sharp (one pixel off and an edge no
    longer matches), so each level compares images blurred to about its grid's step. The first
    level keeps its :data:`HYPOTHESES` best motions (apart from each other), each is refined on
    the finer levels around itself, and :func:`_shortest` picks among the refined ones. ``xyz``:
    :func:`_camera_xy` of the pair, when the caller has it."""
    x, y, z = xyz if xyz is not None else _camera_xy(pair)
    k = pair.intrinsics.astype(np.float64)
    ys, xs = np.nonzero(seed)
    pick = rng.choice(len(ys), size=min(SEARCH_SAMPLES, len(ys)), replace=False)
    ys, xs = ys[pick], xs[pick]
    px, py, pz = x[ys, xs], y[ys, xs], z[ys, xs]
    pivot = (float(px.mean()), float(py.mean()))
    depth0, depth1 = pair.depth_before.astype(np.float64), pair.depth_after.astype(np.float64)
    blurred: dict[float, tuple[np.ndarray, ...]] = {}

    def search(
        thetas: np.ndarray, shifts_x: np.ndarray, shifts_y: np.ndarray, sigma: float, keep: int = 1
    ) -> list[Motion]:
        if sigma not in blurred:  # each level's images once, for all its hypotheses
            blur = (lambda a: cv2.GaussianBlur(a, (0, 0), sigma)) if sigma > 0 else (lambda a: a)
            blurred[sigma] = blur(lab0), blur(lab1), blur(depth0), blur(depth1)
        l0, l1, d0, d1 = blurred[sigma]
        pl, pd = l0[ys, xs], d0[ys, xs]
        th, sx, sy = (a.reshape(-1) for a in np.meshgrid(thetas, shifts_x, shifts_y, indexing="ij"))
        score = np.empty(len(th))
        for start in range(0, len(th), 512):  # bounded memory: 512 candidates x the samples
            sl = slice(start, start + 512)
            u, v = _moved_pixels(px, py, pz, k, th[sl], sx[sl], sy[sl], pivot)
            score[sl] = _agrees(pl[None], pd[None], l1, d1, u, v, cfg).mean(axis=1)
        motions = [Motion(float(th[i]), (float(sx[i]), float(sy[i])), pivot, float(score[i])) for i in range(len(th))]
        if keep > 1:  # the best few, one per coarse neighbourhood
            out: list[Motion] = []
            for i in np.argsort(-score):
                m = motions[i]
                if all(
                    math.hypot(m.t[0] - o.t[0], m.t[1] - o.t[1]) > 0.02 or abs(m.theta - o.theta) > 0.2 for o in out
                ):
                    out.append(m)
                if len(out) == keep:
                    break
            return out
        return [_shortest(motions)]

    turn, shift = math.radians(cfg.rigid_max_turn_deg), cfg.rigid_max_shift_m
    (step_m, step_deg, sigma_px), rest = LEVELS[0], LEVELS[1:]
    grid = np.arange(-shift, shift + 1e-9, step_m)
    found = search(np.arange(-turn, turn + 1e-9, math.radians(step_deg)), grid, grid, sigma_px, keep=HYPOTHESES)
    refined = []
    for best in found:  # each hypothesis refined on the finer levels
        prev_m, prev_deg = step_m, step_deg
        for level_m, level_deg, level_sigma in rest:
            best = search(
                best.theta + np.radians(np.arange(-prev_deg, prev_deg + 1e-9, level_deg)),
                best.t[0] + np.arange(-prev_m, prev_m + 1e-9, level_m),
                best.t[1] + np.arange(-prev_m, prev_m + 1e-9, level_m),
                level_sigma,
            )[0]
            prev_m, prev_deg = level_m, level_deg
        refined.append(best)
    return _shortest(refined)


def _shortest(motions: list[Motion]) -> Motion:
    """Of the motions within :data:`TIE_SCORE` of the best score, the shortest shift, then the
    least turn: a one-coloured object pushed less than its length is explained as well by every
    longer shift along the push (its vacated pixels land on it too), and the true one is the
    shortest of them."""
    top = max(m.score for m in motions)
    return min(
        (m for m in motions if m.score >= top - TIE_SCORE), key=lambda m: (round(math.hypot(*m.t), 4), abs(m.theta))
    )


def consistency(
    pair: FramePair,
    motion: Motion,
    region: np.ndarray,
    lab0: np.ndarray,
    lab1: np.ndarray,
    cfg: LabelerConfig,
    xyz: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(moves, stays)``: bool images over ``region`` (False elsewhere): which pixels of I_t
    reappear under ``motion``, and which are unchanged."""
    x, y, z = xyz if xyz is not None else _camera_xy(pair)
    k = pair.intrinsics.astype(np.float64)
    ys, xs = np.nonzero(region)
    u, v = _moved_pixels(
        x[ys, xs],
        y[ys, xs],
        z[ys, xs],
        k,
        np.array([motion.theta]),
        np.array([motion.t[0]]),
        np.array([motion.t[1]]),
        motion.pivot,
    )
    depth1 = pair.depth_after.astype(np.float64)
    z0, l0 = z[ys, xs], lab0[ys, xs]
    mv = _agrees(l0[None], z0[None], lab1, depth1, u, v, cfg)[0]
    st = _agrees(l0[None], z0[None], lab1, depth1, xs[None], ys[None], cfg)[0]
    moves, stays = np.zeros(region.shape, bool), np.zeros(region.shape, bool)
    moves[ys, xs], stays[ys, xs] = mv, st
    return moves, stays


def rigid_motion_mask(
    pair: FramePair, fg: np.ndarray, seed: np.ndarray, cfg: LabelerConfig, rng: np.random.Generator | None = None
) -> tuple[np.ndarray | None, str, dict[str, float]]:
    """The pushed object's mask in I_t: ``fg`` is I_t's foreground (objects), ``seed`` the
    changed pixels near the push (``labeler.masks.motion_seed``). Returns
    ``(mask or None, reason, figures)`` with the motion's ``score`` and the mask's ``fit``."""
    t0 = time.perf_counter()
    rng = rng or np.random.default_rng(0)
    lab0 = cv2.cvtColor(pair.rgb_before, cv2.COLOR_RGB2LAB).astype(np.float64)
    lab1 = cv2.cvtColor(pair.rgb_after, cv2.COLOR_RGB2LAB).astype(np.float64)
    xyz = _camera_xy(pair)  # one back-projection for the search and the check
    motion = estimate_motion(pair, seed, lab0, lab1, cfg, rng, xyz)
    figures = {"score": motion.score, "theta_deg": math.degrees(motion.theta), "t_m": math.hypot(*motion.t)}
    if motion.score < cfg.rigid_min_score:
        figures["seconds"] = time.perf_counter() - t0
        return None, f"rigid: no motion explains the change (best {motion.score:.2f})", figures
    # the region an object seeded here can cover: the seed, grown by the motion's reach
    reach = int(
        math.ceil(
            max(abs(motion.t[0]), abs(motion.t[1]), 0.03)
            * pair.intrinsics[0, 0]
            / max(float(np.median(pair.depth_before[seed])), 1e-3)
        )
    )
    near = ndimage.binary_dilation(seed, iterations=max(3, reach)) & fg
    moves, stays = consistency(pair, motion, near, lab0, lab1, cfg, xyz)
    sure = moves & ~stays
    sure = component_near(ndimage.binary_opening(sure, iterations=1) | (sure & seed), pair.action_px)
    if not sure.any():
        figures["seconds"] = time.perf_counter() - t0
        return None, "rigid: no pixel moves with the motion near the push", figures
    markers = np.zeros(fg.shape, np.int32)
    markers[~fg | (stays & ~moves)] = 2
    markers[~near & fg] = 2
    markers[sure] = 1
    cv2.watershed(np.ascontiguousarray(pair.rgb_before[..., ::-1]), markers)
    # the watershed's lines (-1) run along the object's own outline: keep those of the foreground
    # that touch the object's side and do not stay put
    line = (markers == -1) & fg & ~(stays & ~moves) & ndimage.binary_dilation(markers == 1)
    m = component_near(clean_mask(((markers == 1) | line) & fg, cfg), pair.action_px)
    area = int(m.sum())
    figures["fit"] = float(moves[m].mean()) if area else 0.0
    figures["seconds"] = time.perf_counter() - t0
    if not cfg.min_mask_area_px <= area <= cfg.max_mask_area_px:
        return None, f"rigid: mask area {area} px outside the limits", figures
    if figures["fit"] < cfg.rigid_min_fit:
        return None, f"rigid: only {figures['fit']:.2f} of the mask moves with the motion", figures
    if figures["t_m"] < cfg.rigid_min_shift_m:
        return None, f"rigid: the object moved {100 * figures['t_m']:.1f} cm, less than the minimum", figures
    return (
        m,
        f"rigid: turn {figures['theta_deg']:.0f} deg, shift {100 * figures['t_m']:.1f} cm, fit {figures['fit']:.2f}",
        figures,
    )
