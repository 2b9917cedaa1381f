"""Carry masks of objects that did not move to later frames (beyond the paper).

Per (actor, episode) the state holds masks valid in the *before* frame of the next pair.
For the pair at step s (frames I_s -> I_s+1): the held masks label I_s as extra
instances; those with (almost) no flow inside are still valid in I_s+1 and are kept,
those where flow appears are dropped; the masks produced at step s, transported into
I_s+1 by the caller, join them.  A gap in the steps (a lost or skipped pair) clears the
state, since nothing vouches for the frames in between.  Pure logic: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class CarriedMask:
    """A mask held for carrying forward.

    Attributes:
        mask: ``(H, W)`` bool mask, valid in the before frame of the next pair.
        origin: frame id of the pair whose labelling produced it.
        age: steps it has been carried.
    """

    mask: np.ndarray
    origin: str
    age: int = 0


@dataclass
class _Track:
    next_step: int
    masks: list[CarriedMask] = field(default_factory=list)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two bool masks (0 when both are empty)."""
    union = int(np.logical_or(a, b).sum())
    return float(np.logical_and(a, b).sum()) / union if union else 0.0


class CarryState:
    """Masks known per (actor, episode), carried while no flow appears inside them.

    Usage, once per pair in step order::

        held = state.current(key, step)          # extra labels for I_step
        state.advance(key, step, flow, new_masks_in_next_frame, frame_id)
    """

    def __init__(
        self, flow_threshold_px: float, max_moving_fraction: float, max_age: int, dedupe_iou: float = 0.5
    ) -> None:
        self.flow_threshold_px = flow_threshold_px
        self.max_moving_fraction = max_moving_fraction
        self.max_age = max_age
        self.dedupe_iou = dedupe_iou
        self._tracks: dict[tuple[str, int], _Track] = {}

    def current(self, key: tuple, step: int) -> list[CarriedMask]:
        """Masks valid in frame I_step (empty after a step gap or for a new key)."""
        track = self._tracks.get(key)
        if track is None or track.next_step != step:
            return []
        return list(track.masks)

    def is_still(self, mask: np.ndarray, flow: np.ndarray) -> bool:
        """True when at most ``max_moving_fraction`` of the mask's pixels move."""
        if not mask.any():
            return False
        mag = np.sqrt(flow[..., 0] ** 2 + flow[..., 1] ** 2)[mask]
        return float((mag > self.flow_threshold_px).mean()) <= self.max_moving_fraction

    def advance(
        self, key: tuple, step: int, flow: np.ndarray, new_masks: list[np.ndarray], frame_id: str
    ) -> tuple[int, int]:
        """Apply pair ``step``'s flow; add ``new_masks`` (valid in I_step+1).

        Returns ``(kept, dropped)`` counts of the previously held masks.
        """
        kept: list[CarriedMask] = []
        dropped = 0
        for held in self.current(key, step):
            if held.age + 1 <= self.max_age and self.is_still(held.mask, flow):
                kept.append(CarriedMask(held.mask, held.origin, held.age + 1))
            else:
                dropped += 1
        unique = [h for h in kept if all(mask_iou(h.mask, m) < self.dedupe_iou for m in new_masks)]
        dropped += len(kept) - len(unique)
        for other in [k for k in self._tracks if k[0] == key[0] and k != key]:
            del self._tracks[other]  # an actor runs one episode at a time
        fresh = [CarriedMask(np.asarray(m, bool), frame_id, 0) for m in new_masks]
        self._tracks[key] = _Track(step + 1, unique + fresh)
        return len(unique), dropped

    def end(self, key: tuple) -> None:
        """Forget an episode."""
        self._tracks.pop(key, None)
