"""Clutter features on constructed layouts with hand-computed values."""

import numpy as np
import pytest

from sag.clutter import border_occupancy, clutter_features, most_cluttered_mask


def test_three_points_on_a_line():
    f = clutter_features(np.array([[0.0, 0.0], [0.03, 0.0], [0.2, 0.0]]), p=0.06)
    assert (f.n, f.edges) == (3, 1)
    assert f.density == pytest.approx(1 / 3)
    d = np.array([0.03, 0.2, 0.17])
    assert f.mean_dist == pytest.approx(d.mean())
    assert f.var_dist == pytest.approx(((d - d.mean()) ** 2).mean())
    assert f.cov_det == pytest.approx(0.0, abs=1e-15)  # collinear: singular
    assert f.most_cluttered == 0  # nodes 0 and 1 tie with one edge: lowest index


def test_square_threshold_and_covariance():
    sq = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1], [0.1, 0.1]])
    assert clutter_features(sq, 0.06).edges == 0
    f = clutter_features(sq, 0.11)  # the 4 sides, not the diagonals
    assert f.edges == 4 and f.density == pytest.approx(4 / 6)
    assert f.cov_det == pytest.approx(0.0025 * 0.0025)  # ML covariance diag(0.05^2)
    assert clutter_features(sq, 0.1).edges == 0  # strictly closer than p


def test_degree_picks_most_cluttered():
    pts = np.array([[0.3, 0.3], [0.0, 0.0], [0.04, 0.0], [0.0, 0.04]])
    assert clutter_features(pts, 0.05).most_cluttered == 1  # node 1 touches 2 and 3


def test_ties_go_to_the_lowest_index_or_to_the_closest_neighbour():
    # no pair closer than 6 cm: every degree is 0; nodes 2 and 3 are 7 cm apart, the rest 20+ cm
    pts = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.3], [0.07, 0.3]])
    assert clutter_features(pts, 0.06).most_cluttered == 0
    assert clutter_features(pts, 0.06, tie="nearest").most_cluttered == 2
    # degrees decide before distances: node 0 has two edges, nodes 3-4 one each but closer
    pts = np.array([[0.0, 0.0], [0.05, 0.0], [0.0, 0.05], [0.5, 0.5], [0.51, 0.5]])
    assert clutter_features(pts, 0.06, tie="nearest").most_cluttered == 0
    with pytest.raises(ValueError, match="tie"):
        clutter_features(pts, 0.06, tie="random")


def test_small_graphs():
    f0 = clutter_features(np.zeros((0, 2)), 0.06)
    assert (f0.n, f0.density, f0.most_cluttered) == (0, 0.0, -1)
    f1 = clutter_features(np.array([[0.1, 0.1]]), 0.06)
    assert (f1.n, f1.density, f1.mean_dist, f1.most_cluttered) == (1, 0.0, 0.0, 0)
    f2 = clutter_features(np.array([[0.0, 0.0], [0.01, 0.0]]), 0.06)
    assert f2.density == 1.0 and f2.cov_det == 0.0 and f2.var_dist == 0.0


def test_border_occupancy_ring():
    mask = np.zeros((40, 40), np.uint8)
    mask[18:22, 18:22] = 1  # 4x4; dilated 10 times by a 3x3 square: 24x24
    h = np.zeros((40, 40), np.float32)
    h[:, :18] = 0.05  # left of the mask: 24 ring rows x 10 columns occupied
    h[:, 22:] = 0.5  # right: too high to count
    assert border_occupancy(mask, h) == pytest.approx(240 / (24 * 24 - 16))
    assert border_occupancy(np.zeros_like(mask), h) == 0.0
    h[:, :18] = 0.01  # below 2 cm
    assert border_occupancy(mask, h) == 0.0


def test_most_cluttered_mask():
    labels = np.array([[0, 1, 1], [2, 2, 0], [3, 0, 0]], np.int16)
    f = clutter_features(np.array([[0.5, 0.5], [0.0, 0.0], [0.01, 0.0]]), 0.06)
    m = most_cluttered_mask(labels, f)
    assert f.most_cluttered == 1
    np.testing.assert_array_equal(m, (labels == 2).astype(np.uint8))
    empty = clutter_features(np.zeros((0, 2)), 0.06)
    assert most_cluttered_mask(labels, empty).sum() == 0
