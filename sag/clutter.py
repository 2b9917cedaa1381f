"""Clutter measures of a segmentation (paper section 4.2) and the border occupancy ratio.

Shared by the actors (rewards, the most-cluttered mask m_t) and the labeler (task features).

Conventions, where the paper is silent:

* the graph G has an edge between nodes i != j when their centres are *strictly* closer
  than the threshold p;
* with fewer than two nodes d(G), a_d and a_var are 0 (no pairs); |Sigma| is 0 with fewer
  than three nodes (two points give a singular covariance anyway);
* |Sigma| is the determinant of the maximum-likelihood covariance (``ddof=0``) of the
  centres, i.e. of the fitted 2-D Gaussian;
* a_var is the population variance of the pairwise distances;
* the most cluttered node is the one with the most edges; ties go to the lowest index
  (``tie="index"``, every committed checkpoint's rule) or to the node whose nearest neighbour
  is closest (``tie="nearest"``: once no pair is closer than p every degree is 0 and m_t still
  marks the tightest spot); it is -1 only when there are no nodes (a single blob is its own
  most cluttered mask).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from sag.types import ClutterFeatures

#: grasping-the-invisible's ring and height band for r_b.
BORDER_DILATION_ITERATIONS = 10
BORDER_HEIGHT_RANGE = (0.02, 0.3)


def pairwise_distances(centers: np.ndarray) -> np.ndarray:
    """Return the ``(n, n)`` Euclidean distance matrix of ``(n, 2)`` centres."""
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    diff = c[:, None, :] - c[None, :, :]
    return np.sqrt((diff**2).sum(-1))


def clutter_features(centers: np.ndarray, p: float, tie: str = "index") -> ClutterFeatures:
    """Compute d(G), a_d, a_var, |Sigma| and the most cluttered node of ``(n, 2)`` centres.

    Args:
        centers: instance centres in metres.
        p: the edge threshold in metres.
        tie: how nodes of equal degree are ranked, ``index`` or ``nearest`` (module doc).
    """
    if tie not in ("index", "nearest"):
        raise ValueError(f"tie must be 'index' or 'nearest', got {tie!r}")
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    n = len(c)
    if n == 0:
        return ClutterFeatures(0, 0, 0.0, 0.0, 0.0, 0.0, -1)
    dist = pairwise_distances(c)  # once: the edges, the tie-break and a_d / a_var read it
    adj = dist < p  # an edge where centres are strictly closer than p
    np.fill_diagonal(adj, False)
    degree = adj.sum(1)
    edges = int(adj.sum()) // 2
    most = int(np.argmax(degree))  # argmax returns the first maximum: ties -> lowest index
    if tie == "nearest" and n >= 2:
        tied = np.flatnonzero(degree == degree.max())
        nearest = np.where(np.eye(n, dtype=bool), np.inf, dist)[tied].min(1)
        most = int(tied[np.argmin(nearest)])  # stable: equal distances -> lowest index
    if n < 2:
        return ClutterFeatures(n, 0, 0.0, 0.0, 0.0, 0.0, most)
    d = dist[np.triu_indices(n, k=1)]
    cov_det = 0.0
    if n >= 3:
        cov_det = float(np.linalg.det(np.cov(c.T, ddof=0)))
    return ClutterFeatures(
        n=n,
        edges=edges,
        density=2.0 * edges / (n * (n - 1)),
        mean_dist=float(d.mean()),
        var_dist=float(d.var()),
        cov_det=cov_det,
        most_cluttered=most,
    )


def ladder_threshold(centers: np.ndarray, low: float, high: float, step: float = 0.01) -> float:
    """The smallest p of ``low``, ``low + step``, ..., ``high`` at which ``centers`` are not
    singulated (some pair of centres closer than p); ``high`` when they are apart at every rung.

    ``env.cluster_ladder``: once the observed pile is apart at 6 cm the state and the reward are
    built at 7 cm, and so on up to the largest p the evaluation scores.
    """
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    rungs = np.arange(int(round((high - low) / step)) + 1) * step + low
    if len(c) < 2:
        return float(high)
    d = pairwise_distances(c)[np.triu_indices(len(c), k=1)].min()
    open_rungs = rungs[d < rungs - 1e-12]
    return float(open_rungs[0]) if len(open_rungs) else float(high)


def border_occupancy(
    mask: np.ndarray,
    heightmap: np.ndarray,
    iterations: int = BORDER_DILATION_ITERATIONS,
    height_range: tuple[float, float] = BORDER_HEIGHT_RANGE,
) -> float:
    """Return r_b of a mask (grasping-the-invisible): occupied ring pixels / ring pixels.

    The ring is ``dilate(mask, iterations) - mask`` with a 3x3 square kernel (as
    ``cv2.dilate(mask, np.ones((3, 3)), iterations=10)`` in grasping-the-invisible);
    occupied pixels have a height in ``height_range`` (inclusive). An empty mask or an
    empty ring gives 0.
    """
    m = np.asarray(mask).astype(bool)
    if not m.any():
        return 0.0
    ring = ndimage.binary_dilation(m, structure=np.ones((3, 3), bool), iterations=iterations) & ~m
    total = int(ring.sum())
    if total == 0:
        return 0.0
    h = np.asarray(heightmap)
    occupied = ring & (h >= height_range[0]) & (h <= height_range[1])
    return float(occupied.sum()) / total


def most_cluttered_mask(labels: np.ndarray, features: ClutterFeatures) -> np.ndarray:
    """Return m_t: the uint8 mask of label ``features.most_cluttered + 1`` (zeros if none).

    Labels are 1..n in the order of the centres the features were computed from.
    """
    if features.most_cluttered < 0:
        return np.zeros(np.shape(labels), np.uint8)
    return (np.asarray(labels) == features.most_cluttered + 1).astype(np.uint8)
