"""The SaG Q-learning loss: Huber at the executed pixel and orientation only.

For a batch of transitions (s, a, r, s', done) with a = (primitive, row, col, rotation):

* target ``y = r + gamma * max_a' Q_target(s', a')`` (``y = r`` when done, and, with
  ``no_change_zero_future`` as in VPG, when the step changed nothing: more than
  ``sag.change.CHANGE_PIXELS`` height pixels of s' differ from s, or the future is 0), the
  max taken over every pixel and orientation of the heads the stage uses: PushNet in
  stage 1, GraspNet in stage 2, both in stage 3.  With double DQN the argmax comes from
  the online network and the value from the target network;
* prediction ``Q(s, a)``: the executed primitive's Q-map at (rotation, row, col); every
  other pixel has weight 0.  A grasp also counts at rotation ``r + k/2`` (VPG);
* loss: the mean over the batch of ``w_i * huber(Q_i - y_i)`` with the replay's
  importance weights ``w_i``; ``|y_i - Q_i|`` (executed orientation) are the new priorities;
* with ``mirror_prob`` > 0, a random subset of the samples is read as its mirror image
  (:func:`mirror_batch`) once the targets are computed: data augmentation at no extra cost;
* with ``demo_margin_weight`` > 0, plus DQfD's large-margin loss on the demonstrations
  (:func:`margin_loss`), which reads the executed orientation's map and one more orientation
  per demonstration, in the same forward.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Iterator

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sag.sections.learner import LearnerConfig
from sag.change import scene_changed

PUSH_ID, GRASP_ID = 0, 1
HEIGHT_CHANNEL = 3  #: the height map's channel in State.as_network_input
STAGE_PRIMITIVES = {1: (PUSH_ID,), 2: (GRASP_ID,), 3: (PUSH_ID, GRASP_ID)}
_NAMES = {PUSH_ID: "push", GRASP_ID: "grasp"}


@dataclass(frozen=True)
class Batch:
    """A batch of transitions as tensors on one device.

    Attributes:
        states, next_states: ``(B, 6, H, W)`` float32 (State.as_network_input).
        primitive: ``(B,)`` long, 0 = push, 1 = grasp.
        row, col, rotation: ``(B,)`` long, the executed pixel and orientation.
        rewards: ``(B,)`` float32.
        dones: ``(B,)`` float32 in {0, 1}.
        weights: ``(B,)`` float32 importance weights from the replay.
        next_q: ``(B,)`` float32 the actor's max Q(s') (NaN where it attached none).
        demo: ``(B,)`` bool, the scripted heuristic's planned actions (None: none are).
    """

    states: Tensor
    next_states: Tensor
    primitive: Tensor
    row: Tensor
    col: Tensor
    rotation: Tensor
    rewards: Tensor
    dones: Tensor
    weights: Tensor
    next_q: Tensor | None = None
    demo: Tensor | None = None


@dataclass(frozen=True)
class Rows:
    """The (sample, orientation) pairs the loss reads: one per sample, plus the opposite
    orientation of each grasp when enabled.

    Attributes:
        sample: ``(N,)`` long, index of the sample in the batch.
        rotation: ``(N,)`` long, the orientation of this row.
        primary: ``(N,)`` bool, True for the executed orientation.
    """

    sample: Tensor
    rotation: Tensor
    primary: Tensor


@dataclass
class LossOutput:
    """Result of :func:`dqn_loss`.

    Attributes:
        loss: scalar, differentiable.
        td_abs: ``(B,)`` |y - Q(s, a)| at the executed orientation (new priorities).
        q_pred: ``(B,)`` Q(s, a), detached.
        targets: ``(B,)`` y, detached.
        push_maps, grasp_maps: the ``(N, 1, H, W)`` Q-maps of the rows (in the graph).
        rows: which sample and orientation each map row is.
        margin: the large-margin term (detached; 0 without demonstrations), already in ``loss``.
    """

    loss: Tensor
    td_abs: Tensor
    q_pred: Tensor
    targets: Tensor
    push_maps: Tensor
    grasp_maps: Tensor
    rows: Rows
    margin: Tensor


@contextmanager
def eval_mode(net: nn.Module) -> Iterator[nn.Module]:
    """Put ``net`` in eval mode (BatchNorm running statistics) and restore it after."""
    was_training = net.training
    net.eval()
    try:
        yield net
    finally:
        net.train(was_training)


def check_primitives(primitive: Tensor, stage: int) -> None:
    """Refuse actions whose primitive the stage does not train."""
    allowed = STAGE_PRIMITIVES[stage]
    bad = [i for i, p in enumerate(primitive.tolist()) if p not in allowed]
    if bad:
        names = [_NAMES.get(p, str(p)) for p in allowed]
        raise ValueError(
            f"stage {stage} trains only {names} transitions; batch indices {bad} " f"hold other primitives"
        )


def changed_mask(batch: Batch) -> Tensor:
    """``(B,)`` float32: 1 where the step changed the scene (VPG's detector on the heights)."""
    return scene_changed(batch.states[:, HEIGHT_CHANNEL], batch.next_states[:, HEIGHT_CHANNEL]).to(torch.float32)


@torch.no_grad()
def td_targets(
    target_net: nn.Module,
    batch: Batch,
    stage: int,
    gamma: float,
    online_net: nn.Module | None = None,
    no_change_zero_future: bool = False,
    use_actor_q: bool = False,
) -> Tensor:
    """``y = r + gamma * (1 - done) * changed * max Q_target(s')`` over the stage's heads.

    With ``online_net`` given (double DQN) the argmax is the online network's;
    ``changed`` is :func:`changed_mask` with ``no_change_zero_future``, else 1. With
    ``use_actor_q`` the max comes from ``batch.next_q`` wherever the actor attached one, and
    the networks run only on the samples without one whose future term counts (not on a
    terminal step, nor on one that changed nothing with ``no_change_zero_future``: the actors
    attach nothing to a terminal step, and 16 orientations of its s' cost as much as the rest
    of the learner step together).
    """
    heads = STAGE_PRIMITIVES[stage]

    def flat_q(net: nn.Module, states: Tensor) -> Tensor:
        with eval_mode(net):
            push, grasp = net(states)
        maps = [m for m, pid in ((push, PUSH_ID), (grasp, GRASP_ID)) if pid in heads]
        return torch.cat(maps, dim=1).flatten(1)

    def network_future(states: Tensor) -> Tensor:
        q_target = flat_q(target_net, states)
        if online_net is None:
            return q_target.max(dim=1).values
        best = flat_q(online_net, states).argmax(dim=1, keepdim=True)
        return q_target.gather(1, best).squeeze(1)

    keep = 1.0 - batch.dones
    if no_change_zero_future:
        keep = keep * changed_mask(batch)
    if use_actor_q and batch.next_q is not None:
        future = batch.next_q.clone()
        missing = torch.isnan(future)
        future[missing & (keep == 0)] = 0.0  # no future term: nothing to compute
        missing &= keep != 0
        if missing.any():
            future[missing] = network_future(batch.next_states[missing])
    else:
        future = network_future(batch.next_states)
    return batch.rewards + gamma * keep * future


def mirror_batch(batch: Batch, flip: Tensor, num_rotations: int) -> Batch:
    """The samples where ``flip`` (``(B,)`` bool) is True as their mirror images: the state's
    columns reversed, the action at column ``W-1-col`` and orientation ``(k/2 - r) mod k``.

    Orientation ``r`` pushes (and closes) along ``(cos t, sin t)`` in (x = column, y = row),
    ``t = 2 pi r / k`` (:mod:`sag.qnet`); reversing the columns turns it into ``pi - t``.
    ``next_states`` stay as they are: only the targets read them, and they come first."""
    if not bool(flip.any()):
        return batch
    w = batch.states.shape[-1]
    states = torch.where(flip.view(-1, 1, 1, 1), batch.states.flip(-1), batch.states)
    col = torch.where(flip, w - 1 - batch.col, batch.col)
    rotation = torch.where(flip, (num_rotations // 2 - batch.rotation) % num_rotations, batch.rotation)
    return replace(batch, states=states, col=col, rotation=rotation)


def expand_rows(batch: Batch, num_rotations: int, opposite: bool) -> Rows:
    """One row per sample, then one per grasp at ``rotation + k/2`` if ``opposite``."""
    b = batch.primitive.shape[0]
    sample = torch.arange(b, device=batch.primitive.device)
    rotation = batch.rotation % num_rotations
    primary = torch.ones(b, dtype=torch.bool, device=sample.device)
    if opposite and num_rotations % 2 == 0:
        grasps = torch.nonzero(batch.primitive == GRASP_ID).flatten()
        sample = torch.cat([sample, grasps])
        rotation = torch.cat([rotation, (rotation[grasps] + num_rotations // 2) % num_rotations])
        primary = torch.cat([primary, torch.zeros_like(grasps, dtype=torch.bool)])
    return Rows(sample, rotation, primary)


def pixel_q(
    push_q: Tensor, grasp_q: Tensor, map_index: Tensor, channel: Tensor, row: Tensor, col: Tensor, is_grasp: Tensor
) -> Tensor:
    """Q of each row read at ``[map_index, channel, row, col]`` of its primitive's map."""
    q_push = push_q[map_index, channel, row, col]
    q_grasp = grasp_q[map_index, channel, row, col]
    return torch.where(is_grasp, q_grasp, q_push)


def weighted_huber(pred: Tensor, target: Tensor, weights: Tensor, delta: float, batch_size: int) -> Tensor:
    """``sum_i w_i huber(pred_i - target_i) / batch_size``."""
    per_row = F.huber_loss(pred, target, reduction="none", delta=delta)
    return (weights * per_row).sum() / batch_size


def demo_rows(batch: Batch, num_rotations: int, far: int, generator: torch.Generator | None = None) -> Rows:
    """One extra row per demonstration: an orientation drawn uniformly among those at least
    ``far`` steps (circularly) from the executed one, and for a grasp also from its opposite
    (the same grasp, VPG). Empty without demonstrations."""
    dev = batch.primitive.device
    if batch.demo is None or not bool(batch.demo.any()):
        empty = torch.zeros(0, dtype=torch.long, device=dev)
        return Rows(empty, empty, torch.zeros(0, dtype=torch.bool, device=dev))
    sample = torch.nonzero(batch.demo).flatten()
    k, half = num_rotations, num_rotations // 2

    def circ(a: int, b: int) -> int:
        return min((a - b) % k, (b - a) % k)

    rotation = []
    for i in sample.tolist():
        grasp = int(batch.primitive[i]) == GRASP_ID and k % 2 == 0
        offsets = [o for o in range(k) if circ(o, 0) >= far and not (grasp and circ(o, half) < far)]
        if not offsets:  # too few orientations for the distance: any other one
            offsets = list(range(1, k)) or [0]
        pick = offsets[int(torch.randint(len(offsets), (1,), generator=generator))]
        rotation.append((int(batch.rotation[i]) + pick) % k)
    return Rows(
        sample, torch.tensor(rotation, dtype=torch.long, device=dev), torch.zeros_like(sample, dtype=torch.bool)
    )


def margin_loss(
    own: Tensor, other: Tensor, row: Tensor, col: Tensor, weights: Tensor, margin: float, radius: int, batch_size: int
) -> Tensor:
    """DQfD's supervised large-margin loss, ``sum_d w_d (max_a [Q(s_d, a) + l(a_E, a)] - Q(s_d, a_E)) / B``.

    ``own``: ``(D, H, W)`` each demonstration's executed-orientation Q-map, ``other``: ``(D, H, W)``
    another orientation's; ``l`` is 0 within ``radius`` pixels of ``(row, col)`` on ``own`` and
    ``margin`` everywhere else (every pixel of ``other``). Never negative: ``a_E`` itself is in the max."""
    d, h, w = own.shape
    if d == 0:
        return own.sum() * 0.0
    ys = torch.arange(h, device=own.device).view(1, h, 1)
    xs = torch.arange(w, device=own.device).view(1, 1, w)
    near = (ys - row.view(d, 1, 1)) ** 2 + (xs - col.view(d, 1, 1)) ** 2 <= radius**2
    q_e = own[torch.arange(d, device=own.device), row, col]
    best = torch.where(near, own, own + margin).flatten(1).amax(1)
    best = torch.maximum(best, (other + margin).flatten(1).amax(1))
    return (weights * (best - q_e)).sum() / batch_size


def dqn_loss(net: nn.Module, target_net: nn.Module, batch: Batch, cfg: LearnerConfig, stage: int) -> LossOutput:
    """Forward the executed orientations, compute targets and the weighted Huber loss (plus the
    large-margin loss on the demonstrations with ``cfg.demo_margin_weight`` > 0)."""
    check_primitives(batch.primitive, stage)
    k = net.cfg.num_rotations
    online = net if cfg.double_dqn else None
    targets = td_targets(
        target_net,
        batch,
        stage,
        cfg.gamma,
        online_net=online,
        no_change_zero_future=cfg.no_change_zero_future,
        use_actor_q=cfg.target == "actor",
    )
    if cfg.mirror_prob > 0:
        flip = torch.rand(batch.primitive.shape[0], device=batch.primitive.device) < cfg.mirror_prob
        batch = mirror_batch(batch, flip, k)
    rows = expand_rows(batch, k, cfg.grasp_opposite_rotation)
    s = rows.sample
    extra = demo_rows(batch, k, cfg.demo_margin_far_rotations) if cfg.demo_margin_weight > 0 else None
    n = len(s)
    if extra is not None and len(extra.sample):
        all_push, all_grasp = net(
            batch.states.index_select(0, torch.cat([s, extra.sample])), torch.cat([rows.rotation, extra.rotation])
        )
        push_maps, grasp_maps = all_push[:n], all_grasp[:n]
    else:
        all_push = all_grasp = None
        push_maps, grasp_maps = net(batch.states.index_select(0, s), rows.rotation)
    zeros = torch.zeros_like(s)
    pred = pixel_q(
        push_maps,
        grasp_maps,
        torch.arange(len(s), device=s.device),
        zeros,
        batch.row[s],
        batch.col[s],
        batch.primitive[s] == GRASP_ID,
    )
    b = batch.primitive.shape[0]
    loss = weighted_huber(pred, targets[s], batch.weights[s], cfg.huber_delta, b)
    margin = torch.zeros((), device=loss.device)
    if all_push is not None:
        d = extra.sample  # the first b rows are the samples in order (expand_rows)
        grasp = (batch.primitive[d] == GRASP_ID).view(-1, 1, 1)
        own = torch.where(grasp, all_grasp[d, 0], all_push[d, 0])
        other = torch.where(grasp, all_grasp[n:, 0], all_push[n:, 0])
        term = margin_loss(
            own, other, batch.row[d], batch.col[d], batch.weights[d], cfg.demo_margin, cfg.demo_margin_radius, b
        )
        loss = loss + cfg.demo_margin_weight * term
        margin = term.detach()
    q_pred = pred[rows.primary].detach()
    return LossOutput(
        loss=loss,
        td_abs=(targets - q_pred).abs(),
        q_pred=q_pred,
        targets=targets,
        push_maps=push_maps,
        grasp_maps=grasp_maps,
        rows=rows,
        margin=margin,
    )
