"""The policies an evaluation can run: ``random``, ``heuristic``, ``oracle`` (the
ground-truth lookahead planner, :mod:`actors.sim.oracle`) or ``sag`` (a checkpoint).

A :class:`PolicySpec` is plain data (it travels to spawned workers); :func:`build`
turns it into an :class:`EvalPolicy` whose ``act(obs, rng)`` returns the action and,
for the network, the push and grasp Q-maps it chose from.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

POLICIES = ("random", "heuristic", "oracle", "sag")
Q_FILTERS = ("none", "mask_all", "mask_one")
from actors.sim.pushes import EXPLORED_MASKS, PUSH_MASKS  # noqa: E402  (re-exported)


@dataclass(frozen=True)
class PolicySpec:
    """What to act with.

    Attributes:
        name: ``random``, ``heuristic``, ``oracle`` or ``sag``.
        checkpoint: learner checkpoint (``sag`` only).
        q_filter: ``none`` (SaG), ``mask_all`` (SaG-maskall: Q kept on h_t) or
            ``mask_one`` (SaG-maskone: Q kept on m_t); with a ``push_mask``, the pushes whose
            stroke meets that mask (``actor.q_filter``).
        zero_mask: feed h_t = 0 (VPG without masks) to the network.
        push_mask: ``none``, ``movable`` (the greedy push among those that can move
            something) or ``inside`` (movable, and the stroke ends 5 cm inside the edge): as
            ``actor.push_mask``, the network's own training setting; ``contact`` (inside, and
            the finger meets an object within 3 cm). ``random`` with ``inside`` or ``contact``
            draws uniformly from the same set (already movable without it).
        candidates: pushes the oracle simulates before each push.
        device: torch device of the network.
        grasp_checkpoint: ``sag`` only: a second learner checkpoint whose GraspNet chooses the
            grasps, while ``checkpoint``'s PushNet chooses the pushes (VPG's separate push and
            grasp networks: Stage III from a Stage II run that trained its own copy of the trunk,
            with Stage I's PushNet untouched). Both must read the same state channels.
        push_ensemble: ``sag`` only: more learner checkpoints (other runs of the recipe) whose
            PushNet Q-maps are averaged with ``checkpoint``'s before the greedy push is taken
            (an ensemble of independent Q estimates; the grasp map stays ``checkpoint``'s). All
            must read the same state channels.
        push_views: ``sag`` only: the test-time views of the state whose push Q-maps (of every
            network above) are averaged too (:data:`lab.evaluation.views.VIEW_SETS`: ``none``,
            ``flip``: the mirror image, ``shift``: moves of half a Q cell, ``flip-shift``: both).
    """

    name: str
    checkpoint: str = ""
    q_filter: str = "none"
    zero_mask: bool = False
    device: str = "cpu"
    push_mask: str = "none"
    candidates: int = 16
    grasp_checkpoint: str = ""
    push_ensemble: tuple[str, ...] = ()
    push_views: str = "none"

    def __post_init__(self) -> None:
        if self.name not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {self.name!r}")
        if self.name == "sag" and not self.checkpoint:
            raise ValueError("policy 'sag' needs --checkpoint PATH")
        if self.q_filter not in Q_FILTERS:
            raise ValueError(f"q_filter must be one of {Q_FILTERS}, got {self.q_filter!r}")
        if self.push_mask not in PUSH_MASKS:
            raise ValueError(f"push_mask must be one of {PUSH_MASKS}, got {self.push_mask!r}")
        if self.push_mask != "none" and self.name not in ("sag", "random"):
            raise ValueError(f"push_mask applies to the sag and random policies, not {self.name!r} (its own pushes)")
        if self.name == "random" and self.push_mask == "movable":
            raise ValueError("the random policy's pushes are always movable ones: push_mask none, inside or contact")
        if self.candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {self.candidates}")
        if self.grasp_checkpoint and self.name != "sag":
            raise ValueError(f"grasp_checkpoint applies to the sag policy, not {self.name!r}")
        if self.push_ensemble and self.name != "sag":
            raise ValueError(f"push_ensemble applies to the sag policy, not {self.name!r}")
        from lab.evaluation.views import VIEW_SETS

        if self.push_views not in VIEW_SETS:
            raise ValueError(f"push_views must be one of {tuple(VIEW_SETS)}, got {self.push_views!r}")
        if self.push_views != "none" and self.name != "sag":
            raise ValueError(f"push_views applies to the sag policy, not {self.name!r}")
        if self.checkpoint in self.push_ensemble or len(set(self.push_ensemble)) < len(self.push_ensemble):
            raise ValueError("push_ensemble: each checkpoint once, and not --checkpoint itself")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def label(self) -> str:
        if self.name != "sag":
            return self.name
        return "sag" if self.q_filter == "none" else f"sag-{self.q_filter.replace('_', '')}"


def load_network(path: str, device: str = "cpu"):
    """``(SagQNet, NetConfig, state)`` from a learner checkpoint (weights_only load)."""
    from learner.checkpoint import load
    from sag.qnet import NetConfig, SagQNet

    state = load(path, map_location=device)
    saved = dict(state.get("net_config") or {})
    known = set(NetConfig.__dataclass_fields__)
    saved.pop("trunk_weights", None)  # the weights come from the checkpoint itself
    cfg = NetConfig(**{k: v for k, v in saved.items() if k in known})
    net = SagQNet(cfg).to(device)
    net.load_state_dict(state["model"])
    net.eval()
    net.requires_grad_(False)  # evaluation only (NetworkPolicy.q_maps runs under no_grad); no global grad switch
    return net, cfg, state


def pair_problem(push_cfg, other_cfg, what: str = "grasp checkpoint") -> str:
    """Why two checkpoints' networks cannot act together on one state ("" when they can): the
    push network and the other (``what``: the grasp network of ``PolicySpec.grasp_checkpoint``,
    a member of ``PolicySpec.push_ensemble``) must read the same channels."""
    a, b = (push_cfg.use_mask_h, push_cfg.use_mask_m), (other_cfg.use_mask_h, other_cfg.use_mask_m)
    if a != b:
        return (
            f"the {what} reads h_t, m_t = {b[0]}, {b[1]} but the push checkpoint {a[0]}, {a[1]}: "
            "they must read the same state"
        )
    return ""


@dataclass
class Acted:
    """One decision: the action and, for the network, its Q-maps ``(k, H, W)``."""

    action: Any
    push_q: np.ndarray | None = None
    grasp_q: np.ndarray | None = None


@dataclass
class EvalPolicy:
    """A built policy; ``info`` goes into the result JSON."""

    spec: PolicySpec
    scripted: Any = None
    network: Any = None
    grasp_network: Any = None  #: chooses the grasps when set (``PolicySpec.grasp_checkpoint``)
    push_networks: tuple = ()  #: ``PolicySpec.push_ensemble``: their push Q-maps are averaged in
    info: dict = field(default_factory=dict)
    env_cfg: Any = None  #: the scene's EnvConfig (push_mask: movable reads the push geometry off it)

    def _mean_push_q(self, x: np.ndarray, push_q: np.ndarray) -> np.ndarray:
        """The mean push Q-map over the network, ``push_networks`` and the views of
        ``spec.push_views`` (:mod:`lab.evaluation.views`); ``push_q`` is the network's own map
        of the original state, not computed again."""
        from lab.evaluation.views import VIEW_SETS, restore_q, view_state

        nets = (self.network, *self.push_networks)
        total, count = push_q.astype(np.float64), 1
        for view in VIEW_SETS[self.spec.push_views]:
            xv = view_state(x, view)
            for i, net in enumerate(nets):
                if i == 0 and view == (False, 0, 0):
                    continue  # push_q
                total += restore_q(net.q_maps(xv)[0], view)
                count += 1
        return (total / count).astype(push_q.dtype)

    def act(self, obs, rng: np.random.Generator, env=None) -> Acted:
        """Decide on ``obs``; the oracle also needs the ``env`` to simulate in."""
        from sag.types import ANY, GRASP, PUSH, Stage

        if self.spec.name == "oracle":
            return Acted(self.scripted.act(obs, Stage.SINGULATION, rng, env))
        if self.spec.name == "random" and self.spec.push_mask in EXPLORED_MASKS and obs.primitive in (PUSH, ANY):
            # uniform over the pushes an `inside` / `contact` policy may take (the floor at the same mask)
            from actors.sim.pushes import allowed_pushes

            allowed = allowed_pushes(obs.state.depth, self.env_cfg, self.spec.push_mask)
            return Acted(self.scripted.act(obs, Stage.SINGULATION, rng, allowed=allowed))
        if self.network is None:
            return Acted(self.scripted.act(obs, Stage.SINGULATION, rng))
        state = obs.state
        x = state.as_network_input()
        if self.spec.zero_mask:
            x[4] = 0.0
        # with a grasp network, a grasp reads that network alone (one forward; its push map is not used)
        paired = self.grasp_network is not None
        push_q, grasp_q = (self.grasp_network if paired and obs.primitive == GRASP else self.network).q_maps(x)
        if paired and obs.primitive == ANY:
            _, grasp_q = self.grasp_network.q_maps(x)
        if (self.push_networks or self.spec.push_views != "none") and obs.primitive in (PUSH, ANY):
            push_q = self._mean_push_q(x, push_q)
        from actors.policy import filter_mask

        mask = filter_mask(state, self.spec.q_filter)
        if self.spec.zero_mask and self.spec.q_filter == "mask_all":
            mask = np.zeros_like(state.mask)
        movable = None
        if obs.primitive in (PUSH, ANY):
            from actors.sim.pushes import allowed_pushes, filter_pushes

            allowed = allowed_pushes(state.depth, self.env_cfg, self.spec.push_mask)
            movable = filter_pushes(allowed, mask, self.spec.q_filter, self.env_cfg)
        # the actors' own greedy choice (the movable pushes with the Q filter folded in)
        action = self.network.choose(push_q, grasp_q, obs.primitive, mask, self.spec.q_filter, movable)
        return Acted(action, push_q, grasp_q)


def build(spec: PolicySpec, env_cfg=None) -> EvalPolicy:
    """Instantiate ``spec`` (loads the checkpoint for ``sag``; greedy, epsilon 0).

    ``env_cfg`` (an :class:`~sag.sections.env.EnvConfig`) shapes the scripted policies'
    pushes; its defaults otherwise.
    """
    from sag.sections.env import EnvConfig
    from actors.sim.oracle import OraclePolicy
    from actors.sim.policies import HeuristicPolicy, RandomPolicy

    cfg = cfg_env = env_cfg or EnvConfig()
    if spec.name == "random":
        return EvalPolicy(spec, scripted=RandomPolicy(cfg), env_cfg=cfg_env)
    if spec.name == "heuristic":
        return EvalPolicy(spec, scripted=HeuristicPolicy(cfg))
    if spec.name == "oracle":
        return EvalPolicy(spec, scripted=OraclePolicy(cfg, spec.candidates), info={"candidates": spec.candidates})
    import torch

    from actors.policy import NetworkPolicy

    torch.set_num_threads(1)
    net, cfg, state = load_network(spec.checkpoint, spec.device)
    info = {
        "checkpoint_step": int(state["step"]),
        "checkpoint_stage": int(state["stage"]),
        "net_config": dict(state.get("net_config") or {}),
        "use_mask_h": cfg.use_mask_h,
        "use_mask_m": cfg.use_mask_m,
    }
    grasp_network = None
    if spec.grasp_checkpoint:
        gnet, gcfg, gstate = load_network(spec.grasp_checkpoint, spec.device)
        problem = pair_problem(cfg, gcfg)
        if problem:
            raise ValueError(problem)
        grasp_network = NetworkPolicy(gnet, spec.device)
        info.update(grasp_checkpoint_step=int(gstate["step"]), grasp_checkpoint_stage=int(gstate["stage"]))
    push_networks = []
    for path in spec.push_ensemble:
        enet, ecfg, estate = load_network(path, spec.device)
        problem = pair_problem(cfg, ecfg, "ensemble checkpoint")
        if problem:
            raise ValueError(f"push_ensemble {path}: {problem}")
        push_networks.append(NetworkPolicy(enet, spec.device))
        info.setdefault("push_ensemble_steps", []).append(int(estate["step"]))
    return EvalPolicy(
        spec,
        network=NetworkPolicy(net, spec.device),
        grasp_network=grasp_network,
        push_networks=tuple(push_networks),
        info=info,
        env_cfg=cfg_env,
    )
