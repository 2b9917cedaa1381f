"""VPG's change detector: did a step change the scene? One rule for the env and the learner.

A step changed the scene when more than :data:`CHANGE_PIXELS` heightmap pixels moved by more
than :data:`CHANGE_MIN_M` (and less than :data:`CHANGE_MAX_M`, which drops depth dropouts).
The env uses it for VPG's no-change reset, the 0.25 reward case and the VPG push reward; the
learner uses it for VPG's no-change rule (a step that changed nothing has no future term).

Works on numpy arrays and torch tensors alike (the same operators).
"""

from __future__ import annotations

CHANGE_PIXELS = 300  #: VPG: a step changed the scene if more height pixels changed
CHANGE_MIN_M = 0.01
CHANGE_MAX_M = 0.3


def changed_pixels(before, after):
    """Pixels whose height changed, summed over the last two axes (``(..., H, W)`` input)."""
    diff = abs(after - before)
    return ((diff > CHANGE_MIN_M) & (diff < CHANGE_MAX_M)).sum(axis=(-2, -1))


def scene_changed(before, after):
    """``changed_pixels(before, after) > CHANGE_PIXELS`` (a bool, or one per batch row)."""
    return changed_pixels(before, after) > CHANGE_PIXELS
