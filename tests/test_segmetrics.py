"""Overlap and boundary P/R/F (Hungarian matching) and COCO mask AP on hand-made masks."""

from __future__ import annotations

import numpy as np
import pytest

from labeler.segmetrics import boundary, boundary_prf, coco_mask_ap, hungarian_match, overlap_prf


def _rect(y0: int, y1: int, x0: int, x1: int, shape=(20, 20)) -> np.ndarray:
    m = np.zeros(shape, bool)
    m[y0:y1, x0:x1] = True
    return m


def test_overlap_prf_hand_computed():
    g1, g2 = _rect(0, 10, 0, 10), _rect(12, 20, 12, 20)  # 100 and 64 px
    a1 = _rect(0, 10, 5, 15)  # 100 px, 50 on g1
    a2 = _rect(12, 20, 14, 20)  # 48 px, all on g2
    a3 = _rect(0, 2, 16, 20)  # 8 px, nothing
    prf = overlap_prf([a1, a2, a3], [g1, g2])
    assert prf.precision == pytest.approx(98 / 156)
    assert prf.recall == pytest.approx(98 / 164)
    p, r = 98 / 156, 98 / 164
    assert prf.f == pytest.approx(2 * p * r / (p + r))
    assert hungarian_match([a1, a2, a3], [g1, g2]) == [(0, 0), (1, 1)]


def test_hungarian_prefers_the_total_over_greedy():
    g1, g2 = _rect(0, 10, 0, 10), _rect(0, 10, 8, 18)
    a1 = _rect(0, 10, 4, 14)  # IoU 60/140 with g1 and with g2
    a2 = _rect(0, 10, 0, 9)  # IoU 0.9 with g1, 10/180 with g2
    pairs = dict(hungarian_match([a1, a2], [g1, g2]))
    assert pairs == {0: 1, 1: 0}
    prf = overlap_prf([a1, a2], [g1, g2])
    assert prf.precision == pytest.approx((60 + 90) / (100 + 90))
    assert prf.recall == pytest.approx((60 + 90) / 200)


def test_boundary_prf_hand_computed():
    g = _rect(5, 15, 5, 15)  # boundary: 36 px
    assert boundary(g).sum() == 36
    assert boundary_prf([g], [g], tol_px=0).f == 1.0
    shifted = _rect(5, 15, 8, 18)  # shifted 3 px right
    tight = boundary_prf([shifted], [g], tol_px=0)
    # exact hits: the top and bottom rows share columns 8..14 (2 x 7 px); the
    # vertical sides (columns 5, 14 vs 8, 17) share no pixel
    assert tight.precision == pytest.approx(14 / 36)
    assert tight.recall == pytest.approx(14 / 36)
    loose = boundary_prf([shifted], [g], tol_px=3)
    assert loose.precision == 1.0 and loose.recall == 1.0
    assert boundary_prf([], [g]).f == 0.0


def test_coco_ap_perfect_and_imperfect():
    g = [[_rect(0, 10, 0, 10), _rect(12, 20, 12, 20)]]
    assert coco_mask_ap([(g[0], [1.0, 1.0])], g) == {"AP50": 1.0, "AP75": 1.0, "AP": 1.0}
    half = _rect(0, 11, 0, 6)  # IoU 60/106 = 0.566 with g1
    ap = coco_mask_ap([([half, g[0][1]], [0.9, 0.8])], g)
    assert ap["AP50"] == pytest.approx(1.0)
    # at 0.75: FP (0.9) then TP (0.8) -> precision 0.5 up to recall 0.5, nothing beyond;
    # COCO's 101-point interpolation: 51 points of 0.5
    assert ap["AP75"] == pytest.approx(51 * 0.5 / 101)
    # a hit at IoU 0.50 and 0.55 (AP 1), a miss at the 8 higher thresholds
    assert ap["AP"] == pytest.approx((2 * 1.0 + 8 * 51 * 0.5 / 101) / 10)
    assert coco_mask_ap([([], [])], g)["AP"] == 0.0


def test_object_errors_tell_each_kind_apart() -> None:
    from labeler.segmetrics import object_errors

    def box(y0, y1, x0, x1):
        m = np.zeros((60, 60), bool)
        m[y0:y1, x0:x1] = True
        return m

    gts = [box(0, 10, 0, 10), box(0, 10, 20, 30), box(20, 30, 0, 10), box(20, 30, 20, 25), box(20, 30, 25, 30)]
    gts += [box(40, 50, 0, 10), box(40, 50, 40, 50)]
    preds = [
        box(0, 10, 0, 10),  # object 0 exactly: good
        box(0, 10, 20, 27),  # 70 % of object 1: IoU 0.7, loose
        box(20, 30, 0, 3),
        box(20, 30, 3, 6),
        box(20, 30, 6, 10),  # object 2 in three parts (IoU 0.3-0.4 each): split
        box(20, 30, 20, 35),  # objects 3 and 4 and some table in one mask (IoU 0.33 each): merged
        box(40, 42, 0, 10),  # a sliver of object 5: missed
    ]  # object 6: no mask at all, missed
    assert object_errors(preds, gts) == {"good": 1, "loose": 1, "merged": 2, "split": 1, "missed": 2}
    assert object_errors([], gts)["missed"] == len(gts)
    assert sum(object_errors(preds, []).values()) == 0
