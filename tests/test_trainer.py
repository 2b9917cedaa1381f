"""Trainer: learning happens, per-stage freezing, target sync, collate."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sag.sections.learner import LearnerConfig
from learner.trainer import Trainer, collate
from sag.qnet import NetConfig
from sag.types import Action, State, Transition

torch.set_num_threads(1)
SIZE = 32
NET = NetConfig(trunk="small", heightmap_size=SIZE)


def _inputs(seed: int = 0, primitives: tuple[str, ...] = ("push", "grasp", "grasp", "push")):
    g = torch.Generator().manual_seed(seed)
    b = len(primitives)
    states = torch.rand(b, 6, SIZE, SIZE, generator=g)
    next_states = torch.rand(b, 6, SIZE, SIZE, generator=g)
    actions = [
        Action(p, int(torch.randint(0, SIZE, (1,), generator=g)), int(torch.randint(0, SIZE, (1,), generator=g)), i * 3)
        for i, p in enumerate(primitives)
    ]
    rewards = torch.tensor([1.0, 1.5, 0.0, 0.5][:b])
    return states, actions, rewards, next_states


def _snapshot(modules) -> list[torch.Tensor]:
    return [t.detach().clone() for m in modules for t in m.state_dict().values()]


def _same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b))


def test_loss_decreases_on_fixed_batch() -> None:
    cfg = LearnerConfig(stage=3, optimizer="adam", lr=1e-3, target_sync_steps=10, seed=1)
    trainer = Trainer(NET, cfg)
    states, actions, rewards, next_states = _inputs()
    dones = [0.0, 1.0, 0.0, 1.0]
    losses, tds = [], []
    for _ in range(40):
        st = trainer.train_step(states, actions, rewards, next_states, dones)
        losses.append(st.loss)
        tds.append(st.td_errors.mean())
    assert trainer.step == 40
    assert np.mean(losses[-5:]) < 0.3 * np.mean(losses[:5]), losses
    assert np.mean(tds[-5:]) < 0.5 * np.mean(tds[:5])
    assert st.td_errors.shape == (4,) and np.all(np.isfinite(st.td_errors))


def test_sgd_vpg_defaults_also_learn() -> None:
    trainer = Trainer(NET, LearnerConfig(stage=1, lr=1e-2, target_sync_steps=0, seed=2))
    states, actions, rewards, next_states = _inputs(primitives=("push", "push"))
    losses = [trainer.train_step(states, actions, rewards, next_states, [1.0, 1.0]).loss for _ in range(30)]
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5]), losses


@pytest.mark.parametrize("stage,stage2_trunk", [(1, "train"), (2, "train"), (2, "freeze"), (3, "train")])
def test_stage_freezing(stage: int, stage2_trunk: str) -> None:
    trainer = Trainer(NET, LearnerConfig(stage=stage, lr=1e-2, stage2_trunk=stage2_trunk))
    net = trainer.net
    prims = {1: ("push", "push"), 2: ("grasp", "grasp"), 3: ("push", "grasp")}[stage]
    groups = {"push": [net.push_head], "grasp": [net.grasp_head], "shared": [net.extractor, net.trunk]}
    before = {k: _snapshot(v) for k, v in groups.items()}
    states, actions, rewards, next_states = _inputs(primitives=prims)
    for _ in range(2):
        trainer.train_step(states, actions, rewards, next_states, [0.0, 0.0])
    stage2 = {"grasp"} | ({"shared"} if stage2_trunk == "train" else set())
    trains = {1: {"push", "shared"}, 2: stage2, 3: {"push", "grasp", "shared"}}[stage]
    in_opt = {id(p) for g in trainer.optimizer.param_groups for p in g["params"]}
    for name, modules in groups.items():
        params = [p for m in modules for p in m.parameters()]
        assert _same(before[name], _snapshot(modules)) == (name not in trains), name
        assert all(p.requires_grad == (name in trains) for p in params), name
        assert all((id(p) in in_opt) == (name in trains) for p in params), name


def test_target_sync_every_n_steps() -> None:
    trainer = Trainer(NET, LearnerConfig(stage=1, lr=1e-2, target_sync_steps=3))
    states, actions, rewards, next_states = _inputs(primitives=("push",))
    target0 = _snapshot([trainer.target_net])
    synced = [trainer.train_step(states, actions, rewards[:1], next_states, [0.0]).target_synced for _ in range(3)]
    assert synced == [False, False, True]
    assert not _same(target0, _snapshot([trainer.target_net]))
    assert _same(_snapshot([trainer.net]), _snapshot([trainer.target_net]))
    trainer.train_step(states, actions, rewards[:1], next_states, [0.0])
    assert not _same(_snapshot([trainer.net]), _snapshot([trainer.target_net]))


def test_stage_mismatch_refused() -> None:
    trainer = Trainer(NET, LearnerConfig(stage=1))
    states, actions, rewards, next_states = _inputs(primitives=("grasp",))
    with pytest.raises(ValueError, match="stage 1 trains only"):
        trainer.train_step(states, actions, rewards[:1], next_states, [0.0])


def _state(rng: np.random.Generator) -> State:
    return State(
        color=rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8),
        depth=rng.random((SIZE, SIZE), dtype=np.float32) * 0.1,
        mask=rng.integers(0, 2, (SIZE, SIZE), dtype=np.uint8),
        cluttered=np.ones((SIZE, SIZE), np.uint8),
        labels=np.zeros((SIZE, SIZE), np.int16),
        centers=np.zeros((0, 2), np.float32),
    )


def test_collate_transitions_and_train() -> None:
    rng = np.random.default_rng(0)
    ts = [
        Transition(_state(rng), Action(p, 3 + i, 5 + i, i), r, _state(rng), d, 3, 0, "a", 0, i)
        for i, (p, r, d) in enumerate([("push", 0.5, False), ("grasp", 1.5, True)])
    ]
    batch = collate(ts, "cpu", weights=[0.5, 2.0])
    assert batch.states.shape == (2, 6, SIZE, SIZE) and batch.states.dtype == torch.float32
    torch.testing.assert_close(batch.states[1], torch.from_numpy(ts[1].state.as_network_input()))
    assert batch.primitive.tolist() == [0, 1] and batch.row.tolist() == [3, 4]
    assert batch.col.tolist() == [5, 6] and batch.rotation.tolist() == [0, 1]
    assert batch.dones.tolist() == [0.0, 1.0] and batch.weights.tolist() == [0.5, 2.0]
    stats = Trainer(NET, LearnerConfig(stage=3)).train_batch(batch)
    assert stats.step == 1 and stats.td_errors.shape == (2,)
    assert np.all(np.isfinite(stats.td_errors)) and stats.loss > 0


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="LearnerConfig.stage"):
        LearnerConfig(stage=4)
    with pytest.raises(ValueError, match="LearnerConfig.optimizer"):
        LearnerConfig(optimizer="rmsprop")
    with pytest.raises(ValueError, match="LearnerConfig.gamma"):
        LearnerConfig(gamma=1.0)
    with pytest.raises(ValueError, match="double_dqn"):
        LearnerConfig(double_dqn=True, target_sync_steps=0)
