"""Superpixels, a numpy-built region adjacency graph, and the normalized cut.

SLIC runs on the work grid over the foreground (flow and colour channels); the RAG's
edges come from horizontally and vertically adjacent label pairs and their mean-flow
differences (numpy, not skimage's per-pixel ``rag_mean_color``); skimage's
``cut_normalized`` then splits the graph into segments of coherent motion.
"""

from __future__ import annotations

import cv2
import networkx as nx
import numpy as np
from skimage.graph import RAG, cut_normalized
from skimage.segmentation import slic

from sag.sections.labeler import LabelerConfig


def superpixels(flow_w: np.ndarray, rgb_w: np.ndarray, foreground: np.ndarray, cfg: LabelerConfig) -> np.ndarray:
    """SLIC labels ``(h, w)`` int32 on the work grid: 0 outside ``foreground``, else 1..n.

    ``flow_w`` must be in full-resolution pixels (so ``slic_flow_weight`` does not depend
    on the grid size); ``rgb_w`` is the uint8 image on the same grid.
    """
    if foreground.sum() < 4:
        return np.zeros(foreground.shape, np.int32)
    lab = cv2.cvtColor(rgb_w.astype(np.float32) / 255.0, cv2.COLOR_RGB2LAB)
    feats = np.concatenate([flow_w * cfg.slic_flow_weight, lab * cfg.slic_color_weight], axis=2)
    labels = slic(
        feats,
        n_segments=cfg.n_superpixels,
        compactness=cfg.slic_compactness,
        mask=foreground.astype(bool),
        channel_axis=-1,
        convert2lab=False,
        start_label=1,
        enforce_connectivity=True,
    )
    return labels.astype(np.int32)


def adjacent_pairs(labels: np.ndarray) -> np.ndarray:
    """Unique ``(k, 2)`` pairs (a < b) of positive labels that touch 4-connectedly."""
    u = np.concatenate([labels[:, :-1].ravel(), labels[:-1, :].ravel()])
    v = np.concatenate([labels[:, 1:].ravel(), labels[1:, :].ravel()])
    keep = (u != v) & (u > 0) & (v > 0)
    pairs = np.stack([np.minimum(u[keep], v[keep]), np.maximum(u[keep], v[keep])], axis=1)
    if len(pairs) == 0:
        return np.zeros((0, 2), np.int64)
    return np.unique(pairs, axis=0)


def mean_per_label(labels: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Mean of ``values`` ``(h, w, c)`` per label: ``(labels.max() + 1, c)``."""
    n = int(labels.max()) + 1
    flat = labels.ravel()
    counts = np.maximum(np.bincount(flat, minlength=n), 1).astype(np.float64)
    chans = values.reshape(-1, values.shape[-1])
    return np.stack(
        [np.bincount(flat, weights=chans[:, c], minlength=n) / counts for c in range(chans.shape[1])], axis=1
    )


def build_rag(labels: np.ndarray, flow_w: np.ndarray, sigma_px: float) -> RAG:
    """The similarity RAG: one node per positive label, edge weight from mean-flow distance."""
    means = mean_per_label(labels, flow_w)
    rag = RAG()
    present = np.unique(labels)
    for lab in present[present > 0]:
        rag.add_node(int(lab), labels=[int(lab)])
    pairs = adjacent_pairs(labels)
    if len(pairs):
        diff = means[pairs[:, 0]] - means[pairs[:, 1]]
        weights = np.exp(-(diff**2).sum(axis=1) / sigma_px**2)
        rag.add_weighted_edges_from((int(a), int(b), float(w)) for (a, b), w in zip(pairs, weights))
    return rag


def _coherent(means: np.ndarray, sigma_px: float) -> bool:
    """All mean flows within sigma/2 of their average: one rigid motion, nothing to cut."""
    return bool(np.linalg.norm(means - means.mean(axis=0), axis=1).max() <= 0.5 * sigma_px)


def ncut_segments(labels: np.ndarray, flow_w: np.ndarray, cfg: LabelerConfig, seed: int = 0) -> np.ndarray:
    """Normalized-cut segment ids ``(h, w)`` int32; -1 where ``labels`` is 0 (background).

    The cut runs per connected component of the RAG (disjoint objects are separate
    already, and a disconnected graph makes the eigensolver slow); components with fewer
    than 3 superpixels or a single coherent motion stay whole.
    """
    out = np.full(labels.shape, -1, np.int32)
    if labels.max() == 0:
        return out
    rag = build_rag(labels, flow_w, cfg.ncut_sigma_px)
    means = mean_per_label(labels, flow_w)
    lut = np.full(int(labels.max()) + 1, -1, np.int32)
    next_id = 0
    for comp in nx.connected_components(rag):
        nodes = sorted(comp)
        if len(nodes) < 3 or _coherent(means[nodes], cfg.ncut_sigma_px):
            lut[nodes] = next_id
            next_id += 1
            continue
        sub = rag.subgraph(nodes).copy()
        cut_normalized(labels, sub, thresh=cfg.ncut_threshold, num_cuts=cfg.ncut_num_cuts, in_place=True, rng=seed)
        cut_ids: dict[int, int] = {}
        for node, data in sub.nodes(data=True):
            if data["ncut label"] not in cut_ids:
                cut_ids[data["ncut label"]] = next_id
                next_id += 1
            lut[node] = cut_ids[data["ncut label"]]
    out[labels > 0] = lut[labels[labels > 0]]
    return out
