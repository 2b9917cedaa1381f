"""The learner's optimisation step: online and target Q-networks, per-stage freezing."""

from __future__ import annotations

import copy
import statistics
import time
from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from sag.sections.learner import LearnerConfig
from learner.loss import GRASP_ID, PUSH_ID, Batch, dqn_loss
from sag.qnet import NetConfig, SagQNet
from sag.types import GRASP, PUSH, Action, Transition

_PRIMITIVE_IDS = {PUSH: PUSH_ID, GRASP: GRASP_ID}
#: NetConfig fields that change the parameters' shapes: a checkpoint must agree on them.
_ARCH_FIELDS = ("trunk", "num_rotations", "use_mask_h", "use_mask_m", "resnet_layers", "stem_width")


@dataclass
class StepStats:
    """What one train step did.

    Attributes:
        step: the trainer's step count after this step.
        stage: the stage trained.
        loss: the weighted Huber loss.
        td_errors: ``(B,)`` |y - Q(s, a)|, the new priorities, in batch order.
        q_mean, q_max: mean and max of Q(s, a) at the executed actions.
        target_mean: mean of the targets y.
        grad_norm: global L2 norm of the gradient (before clipping).
        target_synced: whether the target network was refreshed after this step.
        margin: the large-margin term on the batch's demonstrations (0 without any).
        demos: how many of the batch's samples are demonstrations.
    """

    step: int
    stage: int
    loss: float
    td_errors: np.ndarray
    q_mean: float
    q_max: float
    target_mean: float
    grad_norm: float
    target_synced: bool
    margin: float = 0.0
    demos: int = 0


def _as_tensor(x: Any, device: torch.device, dtype: torch.dtype) -> Tensor:
    return torch.as_tensor(np.asarray(x) if not isinstance(x, Tensor) else x, dtype=dtype).to(device)


def actions_to_tensor(actions: Sequence[Action] | Tensor | np.ndarray) -> Tensor:
    """``(B, 4)`` long: primitive id (0 push, 1 grasp), row, col, rotation."""
    if isinstance(actions, (Tensor, np.ndarray)):
        out = torch.as_tensor(actions).long()
        if out.ndim != 2 or out.shape[1] != 4:
            raise ValueError(f"actions tensor must be (B, 4), got {tuple(out.shape)}")
        return out
    for a in actions:
        if a.primitive not in _PRIMITIVE_IDS:
            raise ValueError(f"unknown primitive {a.primitive!r}; expected 'push' or 'grasp'")
    return torch.tensor([[_PRIMITIVE_IDS[a.primitive], a.row, a.col, a.rotation] for a in actions], dtype=torch.long)


def make_batch(
    states: Any,
    actions: Any,
    rewards: Any,
    next_states: Any,
    dones: Any,
    weights: Any = None,
    device: str | torch.device = "cpu",
    next_q: Any = None,
    demo: Any = None,
) -> Batch:
    """Build a :class:`Batch` from arrays, tensors or lists."""
    dev = torch.device(device)
    act = actions_to_tensor(actions).to(dev)
    b = act.shape[0]
    w = torch.ones(b) if weights is None else weights
    return Batch(
        states=_as_tensor(states, dev, torch.float32),
        next_states=_as_tensor(next_states, dev, torch.float32),
        primitive=act[:, 0],
        row=act[:, 1],
        col=act[:, 2],
        rotation=act[:, 3],
        rewards=_as_tensor(rewards, dev, torch.float32),
        dones=_as_tensor(dones, dev, torch.float32),
        weights=_as_tensor(w, dev, torch.float32),
        next_q=None if next_q is None else _as_tensor(next_q, dev, torch.float32),
        demo=None if demo is None else _as_tensor(demo, dev, torch.bool),
    )


def collate(
    transitions: Sequence[Transition], device: str | torch.device = "cpu", weights: Sequence[float] | None = None
) -> Batch:
    """Stack transitions into a :class:`Batch` (importance weights default to 1)."""
    if not transitions:
        raise ValueError("collate needs at least one transition")
    return make_batch(
        states=np.stack([t.state.as_network_input() for t in transitions]),
        actions=[t.action for t in transitions],
        rewards=[float(t.reward) for t in transitions],
        next_states=np.stack([t.next_state.as_network_input() for t in transitions]),
        dones=[float(t.done) for t in transitions],
        weights=weights,
        device=device,
        next_q=[float("nan") if t.next_q is None else float(t.next_q) for t in transitions],
        demo=[bool(t.demo) for t in transitions],
    )


class Trainer:
    """Online network, target network and optimiser for one training stage.

    Stage 1 trains the shared extractor/trunk and PushNet; stage 2 GraspNet (and the
    shared part unless ``stage2_trunk == "freeze"``) with PushNet frozen; stage 3 all.
    Frozen parameters have ``requires_grad = False``, are not in the optimiser, and their
    BatchNorm layers stay in eval mode so their running statistics do not move either.
    """

    def __init__(self, net_cfg: NetConfig, learner_cfg: LearnerConfig) -> None:
        self.net_cfg, self.cfg = net_cfg, learner_cfg
        self.device = torch.device(learner_cfg.device)
        torch.manual_seed(learner_cfg.seed)
        self.net = SagQNet(net_cfg).to(self.device)
        self.target_net = self.net
        if learner_cfg.target_sync_steps > 0:
            self.target_net = copy.deepcopy(self.net).eval().requires_grad_(False)
        self.step = 0
        self.extra: dict[str, Any] = {}
        self.stage = learner_cfg.stage
        self.optimizer = self._build_optimizer([])
        self.set_stage(learner_cfg.stage)

    def _groups(self) -> dict[str, list[nn.Module]]:
        return {
            "push": [self.net.push_head],
            "grasp": [self.net.grasp_head],
            "shared": [self.net.extractor, self.net.trunk],
        }

    def _trainable_groups(self, stage: int) -> set[str]:
        if stage == 1:
            return {"push", "shared"}
        if stage == 2:
            return {"grasp"} | ({"shared"} if self.cfg.stage2_trunk == "train" else set())
        return {"push", "grasp", "shared"}

    def _build_optimizer(self, params: list[nn.Parameter]) -> torch.optim.Optimizer:
        if not params:
            params = [nn.Parameter(torch.zeros(1, device=self.device))]
        if self.cfg.optimizer == "sgd":
            return torch.optim.SGD(
                params, lr=self.cfg.lr, momentum=self.cfg.momentum, weight_decay=self.cfg.weight_decay
            )
        return torch.optim.Adam(
            params, lr=self.cfg.lr, betas=(self.cfg.momentum, 0.999), weight_decay=self.cfg.weight_decay
        )

    def set_stage(self, stage: int) -> None:
        """Switch stage: (un)freeze the heads and rebuild the optimiser over what trains."""
        if stage not in (1, 2, 3):
            raise ValueError(f"stage must be 1, 2 or 3, got {stage!r}")
        self.stage = stage
        trainable = self._trainable_groups(stage)
        params: list[nn.Parameter] = []
        for name, modules in self._groups().items():
            for module in modules:
                module.requires_grad_(name in trainable)
                if name in trainable:
                    params.extend(module.parameters())
        self.optimizer = self._build_optimizer(params)

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters the optimiser updates in the current stage."""
        return [p for p in self.net.parameters() if p.requires_grad]

    def _set_modes(self) -> None:
        self.net.train()
        trainable = self._trainable_groups(self.stage)
        for name, modules in self._groups().items():
            if name not in trainable:
                for module in modules:
                    module.eval()

    def sync_target(self) -> None:
        """Copy the online network's weights into the target network."""
        if self.target_net is not self.net:
            self.target_net.load_state_dict(self.net.state_dict())

    def train_step(
        self, states: Any, actions: Any, rewards: Any, next_states: Any, dones: Any, weights: Any = None
    ) -> StepStats:
        """One gradient step on a batch given as tensors/arrays (see :func:`make_batch`)."""
        return self.train_batch(make_batch(states, actions, rewards, next_states, dones, weights, self.device))

    def train_batch(self, batch: Batch) -> StepStats:
        """One gradient step on a :class:`Batch`."""
        self._set_modes()
        out = dqn_loss(self.net, self.target_net, batch, self.cfg, self.stage)
        self.optimizer.zero_grad(set_to_none=True)
        out.loss.backward()
        params = self.trainable_parameters()
        max_norm = self.cfg.grad_clip_norm if self.cfg.grad_clip_norm > 0 else float("inf")
        grad_norm = torch.nn.utils.clip_grad_norm_(params, max_norm) if params else torch.zeros(())
        self.optimizer.step()
        self.step += 1
        sync = self.cfg.target_sync_steps
        synced = sync > 0 and self.step % sync == 0
        if synced:
            self.sync_target()
        return StepStats(
            step=self.step,
            stage=self.stage,
            loss=float(out.loss.detach()),
            td_errors=out.td_abs.cpu().numpy(),
            q_mean=float(out.q_pred.mean()),
            q_max=float(out.q_pred.max()),
            target_mean=float(out.targets.mean()),
            grad_norm=float(grad_norm),
            target_synced=synced,
            margin=float(out.margin),
            demos=0 if batch.demo is None else int(batch.demo.sum()),
        )

    def state_dict(self) -> dict[str, Any]:
        """Everything to resume: model, target, optimiser, stage, step, configs, extra."""
        return {
            "model": self.net.state_dict(),
            "target": self.target_net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "stage": int(self.stage),
            "step": int(self.step),
            "extra": dict(self.extra),
            "net_config": asdict(self.net_cfg),
            "learner_config": asdict(self.cfg),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`; the network architecture must agree."""
        saved = state.get("net_config", {})
        for name in _ARCH_FIELDS:
            if name in saved and saved[name] != getattr(self.net_cfg, name):
                raise ValueError(
                    f"checkpoint has NetConfig.{name}={saved[name]!r}, this trainer " f"{getattr(self.net_cfg, name)!r}"
                )
        self.net.load_state_dict(state["model"])
        if self.target_net is not self.net:
            self.target_net.load_state_dict(state["target"])
        self.set_stage(int(state["stage"]))
        self.optimizer.load_state_dict(state["optimizer"])
        self.step = int(state["step"])
        self.extra = dict(state.get("extra", {}))


def _timed_ms(fn: Any, repeats: int, device: torch.device) -> float:
    fn()  # warm-up (allocator, cuDNN autotune)
    times = []
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t0 = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        times.append((time.perf_counter() - t0) * 1000.0)
    return statistics.median(times)


def bench_net(
    trunk: str, device: str = "cpu", size: int = 224, repeats: int = 3, pad_for_rotation: bool = True
) -> dict[str, float]:
    """Median milliseconds of: a no-grad forward of one state at all 16 orientations
    (``forward_16_ms``, what an actor pays per action); a full stage-3 train step on one
    grasp transition (``train_step_ms``: target max over 16 orientations of s' plus the
    forward/backward of 2 orientations); and ``update_1_ms``, forward + backward +
    optimiser step of one orientation without the target."""
    net_cfg = NetConfig(trunk=trunk, heightmap_size=size, pad_for_rotation=pad_for_rotation)
    trainer = Trainer(net_cfg, LearnerConfig(stage=3, device=device, batch_size=1, target_sync_steps=100))
    dev = trainer.device
    gen = torch.Generator().manual_seed(0)
    s = torch.rand(1, 6, size, size, generator=gen).to(dev)
    s2 = torch.rand(1, 6, size, size, generator=gen).to(dev)
    act = torch.tensor([[GRASP_ID, size // 2, size // 3, 5]])

    def forward() -> None:
        with torch.no_grad():
            trainer.net.eval()
            trainer.net(s)

    def update() -> None:
        trainer.net.train()
        trainer.optimizer.zero_grad()
        push, grasp = trainer.net(s, torch.tensor([5], device=dev))
        grasp[0, 0, size // 2, size // 3].backward()
        trainer.optimizer.step()

    return {
        "forward_16_ms": _timed_ms(forward, repeats, dev),
        "train_step_ms": _timed_ms(lambda: trainer.train_step(s, act, [1.0], s2, [0.0]), repeats, dev),
        "update_1_ms": _timed_ms(update, repeats, dev),
        "parameters_m": sum(p.numel() for p in trainer.net.parameters()) / 1e6,
    }
