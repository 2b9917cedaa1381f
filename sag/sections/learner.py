"""The learner's training hyper-parameters."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from sag.sections import check_choices, choices

Optimizer = Literal["sgd", "adam"]
Target = Literal["network", "actor"]
Stage2Trunk = Literal["train", "freeze"]
OPTIMIZERS, TARGETS, STAGE2_TRUNK = choices(Optimizer), choices(Target), choices(Stage2Trunk)
DEVICES = ("cpu", "cuda")


@dataclass(frozen=True)
class LearnerConfig:
    """How the Q-network is trained (defaults: VPG's where the paper is silent).

    Attributes:
        stage: training stage 1 (PushNet only), 2 (GraspNet only, PushNet frozen) or
            3 (both), paper section 4.2.
        gamma: discount of the future term; 0.5 as in VPG.
        huber_delta: the smooth-L1 (Huber) threshold; 1.0 as in VPG.
        target_sync_steps: copy the online network into the target network every this
            many train steps; 0 = no target network, the online network (in eval mode,
            no gradient) gives the targets, as in VPG.
        double_dqn: pick argmax_a Q(s', a) with the online network and take its value
            from the target network.
        target: where the future term's max Q(s') comes from: ``"network"`` (the target
            network, or the online one with ``target_sync_steps`` 0: 16 orientations of s'
            per sample, 32 with double DQN) or ``"actor"`` (the ``next_q`` the actor attached,
            computed when it acted on s' with the weights it had: stale by the actor's weight
            lag, like a target network synced every ``weights_every_steps``; a sample without
            one falls back to the network). ``"actor"`` makes a step cost little beyond the
            prediction (``sag bench learner --parts target``).
        no_change_zero_future: VPG's rule: when a step changed nothing
            (:func:`sag.change.scene_changed` on the height channel of s and s'), the
            target is the reward alone, the future term is zero.
        optimizer: ``"sgd"`` (VPG) or ``"adam"``.
        lr: learning rate; 1e-4 as in VPG.
        momentum: SGD momentum (0.9, VPG); Adam's beta1 when ``optimizer == "adam"``.
        weight_decay: L2 weight decay; 2e-5 as in VPG.
        batch_size: transitions per train step the learner asks the replay for.
        grasp_opposite_rotation: a grasp is symmetric, so also back-propagate it at
            rotation ``r + k/2`` (VPG).
        grad_clip_norm: clip the gradient's global L2 norm to this; 0 = no clipping.
        stage2_trunk: in stage 2, ``"train"`` the shared extractor and trunk with the
            GraspNet head, or ``"freeze"`` them so PushNet's Q-maps stay exactly as
            stage 1 left them.  PushNet's head is frozen in stage 2 either way.
        device: ``"cpu"`` or ``"cuda"``.
        seed: seed of torch's generators for the network's initialisation.
        checkpoint_every_steps: the learner saves a checkpoint every this many steps
            (0 = never).
        keep_checkpoints: how many of the latest checkpoints to keep on disk.
        checkpoint_dir: where checkpoints go; "" = ``<run_dir>/checkpoints``.
        weights_every_steps: broadcast the online network's weights every this many
            train steps.
        prefetch_batches: batches sampled and collated ahead of the training loop.
        max_steps: stop after this many train steps (0 = run until stopped); ``sag up``
            ends the run when the learner stops there.
        init_from: a checkpoint to start from when the run has none of its own (Stage II
            from a Stage I checkpoint: the network is kept, the optimiser is new); a
            restarted learner resumes from the run's latest checkpoint instead.
        torch_threads: CPU threads torch may use in the learner process.
        demo_margin_weight: lambda of DQfD's large-margin loss (Hester et al. 2018) on the
            demonstrations (``Transition.demo``: the scripted heuristic's planned actions among
            the exploratory ones): ``max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E)``, the max over the
            executed orientation's map and one other orientation's (``demo_margin_far_rotations``
            or more steps away); 0 = off (the paper and VPG).
        demo_margin: l(a_E, a) for every a but the demonstration's neighbourhood (DQfD: 0.8 with
            rewards in [-1, 1]; here Q lies in [-2, 2] with gamma 0.5).
        demo_margin_radius: pixels of the executed orientation within this many pixels of the
            demonstration's carry no margin (a push a few millimetres over is the same push).
        demo_margin_far_rotations: the other orientation is drawn among those at least this many
            steps (circularly) from the demonstration's.
        mirror_prob: each sampled transition is trained as its mirror image (the state's
            columns reversed, the action at column ``W-1-col`` and orientation ``(k/2 - r) mod k``)
            with this probability; its target is the original's (a mirrored table is another
            table of the same distribution, so r and max Q(s') are the same). 0 = off (the paper).
    """

    stage: int = 1
    gamma: float = 0.5
    huber_delta: float = 1.0
    target_sync_steps: int = 100
    double_dqn: bool = False
    no_change_zero_future: bool = True
    target: Target = "network"
    optimizer: Optimizer = "sgd"
    lr: float = 1e-4
    momentum: float = 0.9
    weight_decay: float = 2e-5
    batch_size: int = 4
    grasp_opposite_rotation: bool = True
    grad_clip_norm: float = 0.0
    stage2_trunk: Stage2Trunk = "train"
    device: str = "cpu"
    seed: int = 0
    checkpoint_every_steps: int = 500
    keep_checkpoints: int = 3
    checkpoint_dir: str = ""
    weights_every_steps: int = 10
    prefetch_batches: int = 2
    max_steps: int = 0
    init_from: str = ""
    torch_threads: int = 1
    demo_margin_weight: float = 0.0
    demo_margin: float = 0.5
    demo_margin_radius: int = 4
    demo_margin_far_rotations: int = 2
    mirror_prob: float = 0.0

    def __post_init__(self) -> None:
        check_choices(self)
        checks = [
            (self.stage in (1, 2, 3), f"stage must be 1, 2 or 3, got {self.stage!r}"),
            (0.0 <= self.gamma < 1.0, f"gamma must be in [0, 1), got {self.gamma}"),
            (self.huber_delta > 0, f"huber_delta must be > 0, got {self.huber_delta}"),
            (self.target_sync_steps >= 0, f"target_sync_steps must be >= 0, got {self.target_sync_steps}"),
            (
                not (self.double_dqn and self.target_sync_steps == 0),
                "double_dqn needs a target network: set target_sync_steps > 0",
            ),
            (self.lr > 0, f"lr must be > 0, got {self.lr}"),
            (0.0 <= self.momentum < 1.0, f"momentum must be in [0, 1), got {self.momentum}"),
            (self.weight_decay >= 0, f"weight_decay must be >= 0, got {self.weight_decay}"),
            (self.batch_size >= 1, f"batch_size must be >= 1, got {self.batch_size}"),
            (self.grad_clip_norm >= 0, f"grad_clip_norm must be >= 0, got {self.grad_clip_norm}"),
            (self.device.split(":")[0] in DEVICES, f"device must be 'cpu' or 'cuda[:n]', got {self.device!r}"),
            (
                self.checkpoint_every_steps >= 0,
                f"checkpoint_every_steps must be >= 0, got {self.checkpoint_every_steps}",
            ),
            (self.keep_checkpoints >= 1, f"keep_checkpoints must be >= 1, got {self.keep_checkpoints}"),
            (self.weights_every_steps >= 1, f"weights_every_steps must be >= 1, got {self.weights_every_steps}"),
            (self.prefetch_batches >= 1, f"prefetch_batches must be >= 1, got {self.prefetch_batches}"),
            (self.torch_threads >= 1, f"torch_threads must be >= 1, got {self.torch_threads}"),
            (self.max_steps >= 0, f"max_steps must be >= 0, got {self.max_steps}"),
            (0.0 <= self.mirror_prob <= 1.0, f"mirror_prob must be in [0, 1], got {self.mirror_prob}"),
            (self.demo_margin_weight >= 0, f"demo_margin_weight must be >= 0, got {self.demo_margin_weight}"),
            (self.demo_margin > 0, f"demo_margin must be > 0, got {self.demo_margin}"),
            (self.demo_margin_radius >= 0, f"demo_margin_radius must be >= 0, got {self.demo_margin_radius}"),
            (
                self.demo_margin_far_rotations >= 1,
                f"demo_margin_far_rotations must be >= 1, got {self.demo_margin_far_rotations}",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"LearnerConfig.{message}")
