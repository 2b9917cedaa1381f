"""The SaG Q-learning loss: executed-pixel Huber, targets from the target network."""

from __future__ import annotations

import copy

import pytest
import torch

from sag.sections.learner import LearnerConfig
from learner.loss import GRASP_ID, PUSH_ID, Batch, dqn_loss, expand_rows, pixel_q, td_targets, weighted_huber
from sag.qnet import NetConfig, SagQNet

torch.set_num_threads(1)
SIZE, K = 32, 16


def _nets() -> tuple[SagQNet, SagQNet]:
    torch.manual_seed(0)
    net = SagQNet(NetConfig(trunk="small", heightmap_size=SIZE, num_rotations=K))
    target = copy.deepcopy(net)
    with torch.no_grad():  # make the two networks differ
        for p in target.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return net, target


def _batch(primitives: list[int], dones: list[float] | None = None, seed: int = 3) -> Batch:
    g = torch.Generator().manual_seed(seed)
    b = len(primitives)
    return Batch(
        states=torch.rand(b, 6, SIZE, SIZE, generator=g),
        next_states=torch.rand(b, 6, SIZE, SIZE, generator=g),
        primitive=torch.tensor(primitives),
        row=torch.randint(0, SIZE, (b,), generator=g),
        col=torch.randint(0, SIZE, (b,), generator=g),
        rotation=torch.randint(0, K, (b,), generator=g),
        rewards=torch.rand(b, generator=g),
        dones=torch.tensor(dones if dones is not None else [0.0] * b),
        weights=torch.rand(b, generator=g) + 0.5,
    )


@pytest.mark.parametrize("opposite", [True, False])
def test_gradient_only_at_executed_pixels_of_full_maps(opposite: bool) -> None:
    batch = _batch([PUSH_ID, GRASP_ID, GRASP_ID])
    push = torch.randn(3, K, SIZE, SIZE, requires_grad=True)
    grasp = torch.randn(3, K, SIZE, SIZE, requires_grad=True)
    rows = expand_rows(batch, K, opposite)
    s = rows.sample
    pred = pixel_q(push, grasp, s, rows.rotation, batch.row[s], batch.col[s], batch.primitive[s] == GRASP_ID)
    loss = weighted_huber(pred, torch.zeros_like(pred) + 5.0, batch.weights[s], 1.0, 3)
    loss.backward()
    expect_push = torch.zeros_like(push, dtype=torch.bool)
    expect_grasp = torch.zeros_like(grasp, dtype=torch.bool)
    for i in range(3):
        r, c, rot = int(batch.row[i]), int(batch.col[i]), int(batch.rotation[i])
        if batch.primitive[i] == PUSH_ID:
            expect_push[i, rot, r, c] = True
        else:
            expect_grasp[i, rot, r, c] = True
            if opposite:
                expect_grasp[i, (rot + K // 2) % K, r, c] = True
    assert torch.equal(push.grad != 0, expect_push)
    assert torch.equal(grasp.grad != 0, expect_grasp)


def test_gradient_of_network_maps_only_at_executed_pixel() -> None:
    net, target = _nets()
    batch = _batch([PUSH_ID, GRASP_ID])
    out = dqn_loss(net, target, batch, LearnerConfig(stage=3), stage=3)
    out.push_maps.retain_grad()
    out.grasp_maps.retain_grad()
    out.loss.backward()
    # rows: push sample, grasp sample, grasp sample at the opposite orientation
    assert out.rows.sample.tolist() == [0, 1, 1]
    rot = int(batch.rotation[1])
    assert out.rows.rotation.tolist()[1:] == [rot, (rot + K // 2) % K]
    for n, s in enumerate(out.rows.sample.tolist()):
        own = out.push_maps.grad if batch.primitive[s] == PUSH_ID else out.grasp_maps.grad
        other = out.grasp_maps.grad if batch.primitive[s] == PUSH_ID else out.push_maps.grad
        nz = torch.nonzero(own[n, 0]).tolist()
        assert nz == [[int(batch.row[s]), int(batch.col[s])]]
        assert not other[n].any()


def test_target_comes_from_target_network() -> None:
    net, target = _nets()
    batch = _batch([PUSH_ID, PUSH_ID])
    y0 = td_targets(target, batch, stage=1, gamma=0.5)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(3.0)
    torch.testing.assert_close(td_targets(target, batch, stage=1, gamma=0.5), y0)
    with torch.no_grad():
        target.push_head.body[-1].bias.add_(1.0)
    y1 = td_targets(target, batch, stage=1, gamma=0.5)
    torch.testing.assert_close(y1, y0 + 0.5, atol=1e-5, rtol=0)


@pytest.mark.parametrize("stage", [1, 2, 3])
def test_target_is_reward_plus_discounted_max_of_stage_heads(stage: int) -> None:
    net, target = _nets()
    batch = _batch([PUSH_ID, GRASP_ID], dones=[0.0, 1.0])
    target.eval()
    with torch.no_grad():
        push, grasp = target(batch.next_states)
    maps = {1: [push], 2: [grasp], 3: [push, grasp]}[stage]
    best = torch.cat(maps, 1).flatten(1).max(1).values
    y = td_targets(target, batch, stage=stage, gamma=0.5)
    torch.testing.assert_close(y[0], batch.rewards[0] + 0.5 * best[0])
    assert float(y[1]) == float(batch.rewards[1])  # done: no future term


def test_double_dqn_takes_online_argmax_and_target_value() -> None:
    net, target = _nets()
    batch = _batch([GRASP_ID, GRASP_ID])
    net.eval(), target.eval()
    with torch.no_grad():
        q_online = net(batch.next_states)[1].flatten(1)
        q_target = target(batch.next_states)[1].flatten(1)
    idx = q_online.argmax(1)
    expected = batch.rewards + 0.5 * q_target[torch.arange(2), idx]
    y = td_targets(target, batch, stage=2, gamma=0.5, online_net=net)
    torch.testing.assert_close(y, expected)
    assert not torch.allclose(y, td_targets(target, batch, stage=2, gamma=0.5))


def test_huber_weights_and_td_errors() -> None:
    pred = torch.tensor([0.5, 3.0])
    target = torch.tensor([0.0, 0.0])
    w = torch.tensor([1.0, 2.0])
    # 0.5 * 0.5^2 = 0.125 ; delta (|3| - delta / 2) = 2.5, weighted by 2 -> 5
    assert float(weighted_huber(pred, target, w, 1.0, 2)) == pytest.approx((0.125 + 5.0) / 2)
    net, target_net = _nets()
    batch = _batch([PUSH_ID, PUSH_ID], dones=[1.0, 1.0])
    out = dqn_loss(net, target_net, batch, LearnerConfig(stage=1), stage=1)
    torch.testing.assert_close(out.targets, batch.rewards)
    torch.testing.assert_close(out.td_abs, (batch.rewards - out.q_pred).abs())


def test_stage_refuses_wrong_primitive() -> None:
    net, target = _nets()
    with pytest.raises(ValueError, match="stage 1 trains only"):
        dqn_loss(net, target, _batch([PUSH_ID, GRASP_ID]), LearnerConfig(stage=1), stage=1)
    with pytest.raises(ValueError, match="stage 2 trains only"):
        dqn_loss(net, target, _batch([PUSH_ID]), LearnerConfig(stage=2), stage=2)


def test_margin_loss_is_zero_only_when_the_demonstration_leads_by_the_margin() -> None:
    """DQfD's large margin: 0 when Q(a_E) beats every pixel outside its neighbourhood (and the
    other orientation) by the margin; otherwise the gap, pulling Q(a_E) up and the max down."""
    from learner.loss import margin_loss

    own = torch.zeros(1, 8, 8)
    own[0, 4, 4] = 1.0
    own[0, 4, 5] = 0.99  # within the radius: no margin, never the max
    other = torch.full((1, 8, 8), 0.4)
    args = (torch.tensor([4]), torch.tensor([4]), torch.ones(1), 0.5, 1, 1)
    assert float(margin_loss(own, other, *args)) == 0.0
    other[0, 2, 2] = 0.7  # 0.7 + 0.5 beats Q(a_E) = 1.0 by 0.2
    own.requires_grad_(True)
    other.requires_grad_(True)
    term = margin_loss(own, other, *args)
    assert abs(float(term.detach()) - 0.2) < 1e-6
    term.backward()
    assert float(own.grad[0, 4, 4]) == -1.0 and float(other.grad[0, 2, 2]) == 1.0
    assert int((own.grad != 0).sum()) == 1 and int((other.grad != 0).sum()) == 1
    far = own.detach().clone()
    far[0, 0, 0] = 0.8  # outside the radius on the own map: 0.8 + 0.5 - 1.0
    assert abs(float(margin_loss(far, other.detach() * 0, *args)) - 0.3) < 1e-6


def test_demo_rows_draw_far_orientations_and_skip_a_grasps_opposite() -> None:
    from learner.loss import demo_rows

    batch = _batch([PUSH_ID, GRASP_ID, PUSH_ID])
    batch = Batch(**{**batch.__dict__, "demo": torch.tensor([True, True, False])})
    g = torch.Generator().manual_seed(0)

    def circ(a: int, b: int) -> int:
        return min((a - b) % K, (b - a) % K)

    seen = set()
    for _ in range(200):
        rows = demo_rows(batch, K, 2, generator=g)
        assert rows.sample.tolist() == [0, 1] and not rows.primary.any()
        push_rot, grasp_rot = rows.rotation.tolist()
        assert circ(push_rot, int(batch.rotation[0])) >= 2
        assert circ(grasp_rot, int(batch.rotation[1])) >= 2
        assert circ(grasp_rot, (int(batch.rotation[1]) + K // 2) % K) >= 2
        seen.add(push_rot)
    assert len(seen) == K - 3  # every orientation but the executed one and its two neighbours
    none = Batch(**{**batch.__dict__, "demo": torch.tensor([False] * 3)})
    assert len(demo_rows(none, K, 2).sample) == 0


def test_dqn_loss_adds_the_weighted_margin_on_demonstrations_only() -> None:
    """The margin term enters the loss with its weight on top of the Huber part, and only
    demonstrations pay it (the extra orientation shares the forward, so BatchNorm's batch
    statistics see it: the Huber part is recomputed from the same outputs)."""
    net, target = _nets()
    base = _batch([PUSH_ID, PUSH_ID, PUSH_ID])
    demo = Batch(**{**base.__dict__, "demo": torch.tensor([False, True, False])})
    off = dqn_loss(net, target, demo, LearnerConfig(stage=1), stage=1)
    assert float(off.margin) == 0.0
    on = dqn_loss(net, target, demo, LearnerConfig(stage=1, demo_margin_weight=2.0), stage=1)
    assert float(on.margin) > 0.0
    huber = weighted_huber(on.q_pred, on.targets, demo.weights, 1.0, 3)
    assert torch.allclose(on.loss, huber + 2.0 * on.margin, atol=1e-5)
    assert torch.allclose(on.td_abs, off.td_abs, atol=0.05)  # the same executed pixels
    no_demo = Batch(**{**base.__dict__, "demo": torch.tensor([False] * 3)})
    plain = dqn_loss(net, target, no_demo, LearnerConfig(stage=1, demo_margin_weight=2.0), stage=1)
    assert float(plain.margin) == 0.0 and torch.allclose(plain.loss, off.loss)


def test_mirror_batch_is_the_test_time_mirror_view_and_an_involution() -> None:
    """The learner's mirrored action indexes the same Q value as the evaluation's mirror view
    (lab/evaluation/views.py, whose mapping tests/test_views.py checks against the push geometry)."""
    import numpy as np

    from lab.evaluation.views import restore_q
    from learner.loss import mirror_batch

    batch = _batch([PUSH_ID, GRASP_ID, PUSH_ID, GRASP_ID], seed=7)
    flip = torch.tensor([True, True, False, True])
    m = mirror_batch(batch, flip, K)
    assert torch.equal(m.states[0], batch.states[0].flip(-1)) and torch.equal(m.states[2], batch.states[2])
    assert torch.equal(m.next_states, batch.next_states) and torch.equal(m.row, batch.row)
    assert int(m.col[2]) == int(batch.col[2]) and int(m.rotation[2]) == int(batch.rotation[2])
    q_view = np.random.default_rng(0).normal(size=(K, SIZE, SIZE)).astype(np.float32)  # a map seen in the mirror
    back = restore_q(q_view, (True, 0, 0))  # the same map on the original's pixels and orientations
    for i in (0, 1, 3):
        r, y, x = int(batch.rotation[i]), int(batch.row[i]), int(batch.col[i])
        assert back[r, y, x] == q_view[int(m.rotation[i]), int(m.row[i]), int(m.col[i])]
    twice = mirror_batch(m, flip, K)
    for f in ("states", "col", "rotation"):
        assert torch.equal(getattr(twice, f), getattr(batch, f)), f
    assert mirror_batch(batch, torch.zeros(4, dtype=torch.bool), K) is batch


def test_mirror_prob_trains_the_mirror_image_with_the_originals_target() -> None:
    from learner.loss import mirror_batch

    net, target = _nets()
    batch = _batch([PUSH_ID, PUSH_ID, PUSH_ID], seed=11)
    cfg = LearnerConfig(target_sync_steps=100, mirror_prob=1.0)
    out = dqn_loss(net, target, batch, cfg, stage=1)
    plain = dqn_loss(net, target, batch, LearnerConfig(target_sync_steps=100), stage=1)
    manual = dqn_loss(net, target, mirror_batch(batch, torch.ones(3, dtype=torch.bool), K), LearnerConfig(), stage=1)
    assert torch.allclose(out.targets, plain.targets)  # the target is the original's
    assert torch.allclose(out.q_pred, manual.q_pred) and torch.allclose(out.loss, manual.loss)
    assert not torch.allclose(out.q_pred, plain.q_pred)  # the prediction reads the mirror image
    with pytest.raises(ValueError, match="mirror_prob"):
        LearnerConfig(mirror_prob=1.5)
