"""Test-time views of a state for the greedy push (``sag eval --push-views``).

A view is a mirror image and / or a translation of the state tensor that the table's
geometry leaves as likely as the original: a packed pile mirrored left to right, or moved a
few pixels, is another pile of the same distribution. The network reads each view, its push
Q-map is mapped back onto the original pixels and orientations, and the maps are averaged:
independent estimates of one Q without training another network (the push ensemble's
``--ensemble`` averages other runs the same way).

Why these views and not rotations: the network already resamples the state at each of its
``k`` orientations (:mod:`sag.qnet`), so a state turned by a multiple of ``2 pi / k`` reaches
the trunk as the same image at another orientation index (the same estimate again). A
mirror image is not among them, and a shift by half a Q cell (the ``small`` trunk at
``input_downsample`` 2 reads 16-pixel cells) moves every push to another place in its cell.

Orientation convention (:mod:`sag.qnet`): index ``r`` pushes along ``(cos t, sin t)`` in
(x = column, y = row), ``t = 2 pi r / k``. Mirroring the columns maps ``(cos t, sin t)`` to
``(-cos t, sin t)``, the direction ``pi - t``: index ``(k / 2 - r) mod k``.
"""

from __future__ import annotations

import numpy as np

#: (mirror the columns, row shift, column shift) of each view, by set name
SHIFT = 8  # pixels: half a 16-pixel Q cell of the small trunk at input_downsample 2
VIEW_SETS: dict[str, tuple[tuple[bool, int, int], ...]] = {
    "none": ((False, 0, 0),),
    "flip": ((False, 0, 0), (True, 0, 0)),
    "shift": ((False, 0, 0), (False, 0, SHIFT), (False, SHIFT, 0), (False, SHIFT, SHIFT)),
}
VIEW_SETS["flip-shift"] = VIEW_SETS["shift"] + tuple((True, dy, dx) for _, dy, dx in VIEW_SETS["shift"])


def _shift(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """``a`` (..., H, W) moved by (dy, dx) pixels; the edge rows / columns fill what enters."""
    if dy == 0 and dx == 0:
        return a
    h, w = a.shape[-2:]
    pad = [(0, 0)] * (a.ndim - 2) + [(max(dy, 0), max(-dy, 0)), (max(dx, 0), max(-dx, 0))]
    p = np.pad(a, pad, mode="edge")
    y0, x0 = max(-dy, 0), max(-dx, 0)
    return p[..., y0 : y0 + h, x0 : x0 + w]


def view_state(x: np.ndarray, view: tuple[bool, int, int]) -> np.ndarray:
    """The state tensor ``x`` (C, H, W) as the view sees it."""
    flip, dy, dx = view
    out = x[..., ::-1] if flip else x
    return np.ascontiguousarray(_shift(out, dy, dx))


def restore_q(q: np.ndarray, view: tuple[bool, int, int]) -> np.ndarray:
    """The view's push Q-map ``q`` (k, H, W) on the original state's pixels and orientations."""
    flip, dy, dx = view
    out = _shift(q, -dy, -dx)
    if flip:
        k = out.shape[0]
        out = out[(k // 2 - np.arange(k)) % k, :, ::-1]
    return np.ascontiguousarray(out)
