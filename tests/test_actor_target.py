"""The actor-side target (``learner.target: actor``): the actor attaches max Q(s') to each
transition, the wire carries it, the learner bootstraps from it and runs no network on s'."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from actors.main import Actor
from learner.loss import td_targets
from learner.trainer import make_batch
from sag.qnet import NetConfig, SagQNet
from sag.types import Action
from sag.wire import TransitionMsg, WireError, decode, encode, validate_transition_header


def _batch(next_q):
    b = len(next_q)
    g = torch.Generator().manual_seed(0)
    s = torch.rand(b, 6, 64, 64, generator=g)
    s2 = torch.rand(b, 6, 64, 64, generator=g)
    return make_batch(s, [Action("push", 3, 4, 1)] * b, torch.ones(b), s2, torch.zeros(b), next_q=next_q)


class CountingNet(SagQNet):
    def __init__(self):
        super().__init__(NetConfig(trunk="small", heightmap_size=64, num_rotations=4))
        self.rows = 0

    def forward(self, x, rotations=None):
        self.rows += x.shape[0]
        return super().forward(x, rotations)


def test_the_actors_max_q_replaces_the_target_network():
    net = CountingNet().eval()
    batch = _batch([0.4, 0.8])
    y = td_targets(net, batch, 1, 0.5, use_actor_q=True)
    torch.testing.assert_close(y, torch.tensor([1.2, 1.4]))
    assert net.rows == 0  # no forward of s' at all
    y_net = td_targets(net, batch, 1, 0.5)
    assert net.rows == 2 and not torch.allclose(y_net, y)


def test_a_sample_without_next_q_falls_back_to_the_network():
    net = CountingNet().eval()
    batch = _batch([0.4, math.nan, 0.2])
    y = td_targets(net, batch, 1, 0.5, use_actor_q=True)
    full = td_targets(net, batch, 1, 0.5)
    assert net.rows == 1 + 3  # the fallback ran on the one sample without
    assert y[0].item() == pytest.approx(1.2) and y[2].item() == pytest.approx(1.1)
    assert y[1].item() == pytest.approx(full[1].item(), abs=1e-5)


def test_a_terminal_sample_without_next_q_runs_no_network():
    """The actors attach nothing to a terminal step: its future term is 0, so nothing is
    computed for it (it used to cost 16 orientations of s' in most batches)."""
    net = CountingNet().eval()
    batch = _batch([0.4, math.nan, math.nan])
    batch = type(batch)(**{**batch.__dict__, "dones": torch.tensor([0.0, 1.0, 0.0])})
    y = td_targets(net, batch, 1, 0.5, use_actor_q=True)
    assert net.rows == 1  # only the non-terminal sample without next_q
    assert y[1].item() == pytest.approx(1.0)  # r alone
    assert y[0].item() == pytest.approx(1.2)


def test_next_q_travels_and_must_be_finite():
    from lab.bench.common import sized_transition_bytes

    m = decode(sized_transition_bytes(5_000, seed=2, primitive="push"), TransitionMsg)
    m.next_q = 0.75
    assert decode(encode(m), TransitionMsg).next_q == 0.75
    m.next_q = math.inf
    with pytest.raises(WireError):
        validate_transition_header(m)


def test_stage_max_takes_the_heads_the_stage_trains():
    push = np.zeros((4, 8, 8), np.float32)
    grasp = np.zeros((4, 8, 8), np.float32)
    push[1, 2, 3], grasp[0, 0, 0] = 0.5, 0.9
    assert Actor.stage_max((push, grasp), 1) == pytest.approx(0.5)
    assert Actor.stage_max((push, grasp), 2) == pytest.approx(0.9)
    assert Actor.stage_max((push, grasp), 3) == pytest.approx(0.9)
    assert Actor.stage_max(None, 1) is None
