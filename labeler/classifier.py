"""The single-object-motion classifier (paper section 4.3, "OPF").

Input: the flow downsampled to ``classifier_width x classifier_height`` (channels u, v,
magnitude, divided by ``flow_scale_px``) and the task features d(G), a_d, a_var, r_b.
Output: P(exactly one object moved).  A small CNN reads the flow, an MLP the features,
a linear head their concatenation.  Ground truth comes from the simulator's poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import nn

from sag.sections.labeler import LabelerConfig
from labeler.flow import flow_magnitude
from sag.types import FramePair

N_FEATURES = 4


@dataclass
class ClassifierSample:
    """One training example.

    Attributes:
        flow_small: ``(3, h, w)`` float32 scaled (u, v, magnitude).
        feats: ``(4,)`` float32 (d(G), a_d, a_var, r_b).
        label: 1 iff exactly one object moved.
    """

    flow_small: np.ndarray
    feats: np.ndarray
    label: int


class MotionClassifier(nn.Module):
    """CNN on the small flow + MLP on the task features -> one logit."""

    def __init__(self, n_features: int = N_FEATURES, width: int = 16) -> None:
        super().__init__()
        self.cnn = nn.Sequential(
            nn.Conv2d(3, width, 3, padding=1),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(width, 2 * width, 3, padding=1),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(2 * width, 2 * width, 3, padding=1),
            nn.ReLU(),
            nn.AdaptiveMaxPool2d(2),
            nn.Flatten(),
        )
        self.mlp = nn.Sequential(nn.Linear(n_features, 16), nn.ReLU())
        self.head = nn.Sequential(nn.Linear(8 * width + 16, 32), nn.ReLU(), nn.Linear(32, 1))

    def forward(self, flow_small: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        """Logits ``(B,)`` for flows ``(B, 3, h, w)`` and features ``(B, 4)``."""
        return self.head(torch.cat([self.cnn(flow_small), self.mlp(feats)], dim=1)).squeeze(1)


def features_from_pair(
    pair: FramePair, flow: np.ndarray, cfg: LabelerConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(flow_small (3, h, w), feats (4,))`` float32, the classifier's input for one pair."""
    cfg = cfg or LabelerConfig()
    # area average; vectors stay in full-resolution pixels
    small = cv2.resize(flow, (cfg.classifier_width, cfg.classifier_height), interpolation=cv2.INTER_AREA)
    stack = np.dstack([small, flow_magnitude(small)]) / cfg.flow_scale_px
    feats = np.array([pair.density, pair.mean_dist, pair.var_dist, pair.border_occupancy], np.float32)
    return np.ascontiguousarray(stack.transpose(2, 0, 1), np.float32), feats


def label_from_pair(pair: FramePair, move_threshold: float = 0.01) -> int:
    """1 iff exactly one object's ground-truth position changed by more than the threshold."""
    moved = np.linalg.norm(pair.gt_poses_after[:, :3] - pair.gt_poses_before[:, :3], axis=1)
    return int(int((moved > move_threshold).sum()) == 1)


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """ROC AUC as the Mann-Whitney statistic (ties count one half); nan with one class."""
    pos, neg = scores[labels == 1], scores[labels == 0]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    greater = (pos[:, None] > neg[None, :]).sum()
    ties = (pos[:, None] == neg[None, :]).sum()
    return float((greater + 0.5 * ties) / (len(pos) * len(neg)))


def _tensors(samples: list[ClassifierSample]) -> tuple[torch.Tensor, ...]:
    return (
        torch.from_numpy(np.stack([s.flow_small for s in samples])),
        torch.from_numpy(np.stack([s.feats for s in samples])),
        torch.tensor([float(s.label) for s in samples]),
    )


def predict_proba(model: MotionClassifier, flow_small: np.ndarray, feats: np.ndarray) -> np.ndarray:
    """Probabilities for a batch ``(B, 3, h, w)``, ``(B, 4)`` (or one unbatched sample)."""
    single = flow_small.ndim == 3
    f = torch.from_numpy(np.asarray(flow_small[None] if single else flow_small, np.float32))
    x = torch.from_numpy(np.asarray(feats[None] if single else feats, np.float32))
    model.eval()
    with torch.no_grad():
        p = torch.sigmoid(model(f, x)).numpy()
    return p[0:1] if single else p


def train_classifier(
    samples: list[ClassifierSample], cfg: LabelerConfig, seed: int = 0
) -> tuple[MotionClassifier, dict[str, float]]:
    """Train on a shuffled split, report precision/recall/AUC on the held-out part."""
    if len(samples) < 4:
        raise ValueError(f"need at least 4 samples to train and hold out, got {len(samples)}")
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    order = np.random.default_rng(seed).permutation(len(samples))
    n_val = max(1, int(round(cfg.clf_val_fraction * len(samples))))
    val = [samples[i] for i in order[:n_val]]
    train = [samples[i] for i in order[n_val:]]
    flows, feats, labels = _tensors(train)
    model = MotionClassifier()
    opt = torch.optim.Adam(model.parameters(), lr=cfg.clf_lr)
    # class-balanced: "exactly one object moved" is the rare class in cluttered piles (about 1 in 7
    # pushes), and an unweighted loss learns to reject every pair
    n_pos = float(labels.sum())
    pos_weight = torch.tensor((len(train) - n_pos) / n_pos if n_pos > 0 else 1.0)
    loss_fn = nn.BCEWithLogitsLoss(pos_weight=pos_weight)
    for _ in range(cfg.clf_epochs):
        model.train()
        perm = torch.randperm(len(train), generator=gen)
        for start in range(0, len(train), cfg.clf_batch_size):
            idx = perm[start : start + cfg.clf_batch_size]
            loss = loss_fn(model(flows[idx], feats[idx]), labels[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    vf, vx, vy = _tensors(val)
    prob = predict_proba(model, vf.numpy(), vx.numpy())
    return model, binary_metrics(prob, vy.numpy().astype(int), cfg.classifier_threshold)


def binary_metrics(prob: np.ndarray, labels: np.ndarray, threshold: float) -> dict[str, float]:
    """Precision, recall, accuracy (at ``threshold``) and ROC AUC."""
    pred = prob >= threshold
    pos = labels == 1
    tp = float((pred & pos).sum())
    return {
        "precision": tp / max(float(pred.sum()), 1.0),
        "recall": tp / max(float(pos.sum()), 1.0),
        "accuracy": float((pred == pos).mean()),
        "auc": roc_auc(prob, labels),
        "n_val": float(len(labels)),
        # the confusion matrix at ``threshold`` (positive: exactly one object moved)
        "tp": tp,
        "fp": float((pred & ~pos).sum()),
        "tn": float((~pred & ~pos).sum()),
        "fn": float((~pred & pos).sum()),
    }


def save_classifier(model: MotionClassifier, path: str) -> None:
    """Save the weights (a plain state dict, loadable with ``weights_only=True``)."""
    torch.save({"state_dict": model.state_dict(), "n_features": N_FEATURES}, path)


def load_classifier(path: str) -> MotionClassifier:
    """Load a classifier saved by :func:`save_classifier` (``weights_only=True``)."""
    blob = torch.load(path, map_location="cpu", weights_only=True)
    model = MotionClassifier(n_features=int(blob["n_features"]))
    model.load_state_dict(blob["state_dict"])
    model.eval()
    return model
