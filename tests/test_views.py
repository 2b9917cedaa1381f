"""Test-time views of the state (lab/evaluation/views.py, ``sag eval --push-views``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from lab.evaluation.views import VIEW_SETS, restore_q, view_state

ROOT = Path(__file__).resolve().parents[1]


def _scene(seed: int = 5):
    from actors.sim.env import SagEnv
    from lab.evaluation.common import env_config
    from sag.types import PUSH, Stage

    cfg = env_config(None)
    env = SagEnv(cfg, seed=seed)
    try:
        obs = dataclasses.replace(env.reset(Stage.SINGULATION), primitive=PUSH)
    finally:
        env.close()
    return cfg, obs


def test_a_mirrored_view_maps_each_push_onto_the_same_push_of_the_original_scene():
    """The push geometry of the mirrored heightmap, mapped back by restore_q, is the original's:
    the orientation index r goes to k/2 - r and the column to W - 1 - column. Checked with the
    project's own push geometry (allowed_pushes: free start patch, stroke meets an object, ends
    inside), not with the mapping itself."""
    from actors.sim.pushes import allowed_pushes

    cfg, obs = _scene()
    depth = obs.state.depth
    original = allowed_pushes(depth, cfg, "inside")
    view = (True, 0, 0)
    mirrored = allowed_pushes(view_state(depth[None], view)[0], cfg, "inside")
    back = restore_q(mirrored.astype(np.float32), view) > 0.5
    assert original.sum() > 100
    # the strokes are rasterised on a grid, so a few pushes at the edge of an object differ
    agree = (back == original).mean()
    assert agree > 0.995, agree
    assert (back & original).sum() > 0.9 * original.sum()
    # the wrong mapping (orientation kept) disagrees far more: the test can fail
    wrong = mirrored[:, :, ::-1]
    assert (wrong & original).sum() < 0.8 * original.sum()


def test_shifted_views_move_the_state_and_the_q_map_back():
    x = np.arange(2 * 6 * 5, dtype=np.float32).reshape(2, 6, 5)
    v = view_state(x, (False, 2, 1))
    assert np.array_equal(v[:, 2:, 1:], x[:, :-2, :-1])  # moved down 2 rows, right 1 column
    assert np.array_equal(v[:, :2, 1:], np.repeat(x[:, :1, :-1], 2, axis=1))  # the edge row fills
    q = restore_q(v, (False, 2, 1))
    assert np.array_equal(q[:, :-2, :-1], x[:, :-2, :-1])
    k = 16
    qmap = np.random.default_rng(0).normal(size=(k, 40, 40)).astype(np.float32)
    for view in VIEW_SETS["flip-shift"]:
        flip = view[0]
        back = restore_q(view_state(qmap, view), view)
        if flip:  # the orientations of a map seen in the mirror come back as k/2 - r
            back = back[(k // 2 - np.arange(k)) % k]
        inner = (slice(None), slice(8, -8), slice(8, -8))  # away from the edges the fill replaces
        assert np.array_equal(back[inner], qmap[inner]), view


def test_push_views_average_the_q_maps_of_the_views_and_are_refused_off_sag():
    from actors.policy import NetworkPolicy
    from lab.evaluation.policies import PolicySpec, build, load_network
    from lab.evaluation.singulation import run_key

    a = ROOT / "results/stage1/sag.pt"
    cfg, obs = _scene()
    x = obs.state.as_network_input()
    net = NetworkPolicy(load_network(str(a))[0], "cpu")
    views = VIEW_SETS["flip"]
    expected = np.mean([restore_q(net.q_maps(view_state(x, v))[0], v) for v in views], axis=0)
    assert not np.allclose(expected, net.q_maps(x)[0], atol=1e-4)  # the mirror image is another estimate
    acted = build(PolicySpec("sag", str(a), push_mask="inside", push_views="flip"), cfg).act(
        obs, np.random.default_rng(0)
    )
    assert np.allclose(acted.push_q, expected, atol=1e-5)
    alone = PolicySpec("sag", str(a), push_mask="inside").to_dict()
    flipped = PolicySpec("sag", str(a), push_mask="inside", push_views="flip").to_dict()
    assert run_key(flipped, {}, 8) != run_key(alone, {}, 8)
    alone.pop("push_views")  # a trial logged before the field existed keeps its key
    assert run_key(alone, {}, 8) == run_key(PolicySpec("sag", str(a), push_mask="inside").to_dict(), {}, 8)
    with pytest.raises(ValueError, match="push_views must be one of"):
        PolicySpec("sag", str(a), push_views="rotate")
    with pytest.raises(ValueError, match="sag policy"):
        PolicySpec("heuristic", push_views="flip")
