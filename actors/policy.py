"""Acting with the Q-network: which primitive, and epsilon-greedy over its Q-maps."""

from __future__ import annotations

import numpy as np
import torch

from sag.sections.actor import ActorConfig
from sag.types import ANY, GRASP, PUSH, Action


def epsilon(cfg: ActorConfig, step: int) -> float:
    """VPG's schedule: max(start * decay^step, min)."""
    return max(cfg.epsilon_start * cfg.epsilon_decay**step, cfg.epsilon_min)


def filter_mask(state: object, mode: str) -> np.ndarray:
    """The Q filter's mask on ``state`` (a :class:`~sag.types.State`): h_t for ``mask_all``, m_t otherwise."""
    return state.mask if mode == "mask_all" else state.cluttered


def filter_q(q: np.ndarray, mask: np.ndarray, mode: str) -> np.ndarray:
    """Apply the paper's SaG-maskall / SaG-maskone Q filters (``q``: (k, H, W))."""
    if mode == "none" or not mask.any():
        return q
    return np.where(mask[None] > 0, q, -np.inf)


def keep_movable(q: np.ndarray, movable: np.ndarray | None) -> np.ndarray:
    """Push Q-maps ``(k, H, W)`` with every push that cannot move anything at -inf; unchanged
    when ``movable`` is None or empty (no candidate: the argmax stays the network's)."""
    if movable is None or not movable.any():
        return q
    out = np.where(movable, q, -np.inf)
    return q if not np.isfinite(out).any() else out


class NetworkPolicy:
    """Greedy on the chosen head's Q-maps; the caller adds epsilon exploration."""

    def __init__(self, net: torch.nn.Module, device: str) -> None:
        self.net = net
        self.device = device
        self.last_q: np.ndarray | None = None

    @torch.no_grad()
    def q_maps(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(push_q, grasp_q), each (k, H, W), for one state tensor (6, H, W)."""
        t = torch.from_numpy(x).unsqueeze(0).to(self.device)
        push_q, grasp_q = self.net(t)
        return push_q[0].float().cpu().numpy(), grasp_q[0].float().cpu().numpy()

    def act(
        self,
        x: np.ndarray,
        primitive: str,
        filter_mask: np.ndarray,
        filter_mode: str,
        movable: np.ndarray | None = None,
    ) -> Action:
        return self.choose(*self.q_maps(x), primitive, filter_mask, filter_mode, movable)

    def choose(
        self,
        push_q: np.ndarray,
        grasp_q: np.ndarray,
        primitive: str,
        filter_mask: np.ndarray,
        filter_mode: str,
        movable: np.ndarray | None = None,
    ) -> Action:
        """The greedy action on Q-maps already computed; ``movable`` (k, H, W) keeps a push's
        argmax among the pushes that can move something (``actor.push_mask``). The Q filter
        (``filter_mode``) is then the caller's, folded into ``movable`` by
        :func:`actors.sim.pushes.filter_pushes` (a free-table start is never on h_t or m_t);
        without ``movable`` it keeps Q on the pixels of ``filter_mask``. ``any`` (the policy
        picks, VPG): the primitive whose best action has the higher Q."""
        if primitive == ANY:
            push = self.choose(push_q, grasp_q, PUSH, filter_mask, filter_mode, movable)
            push_map = self.last_q  # the filtered push Q, kept rather than computed again
            grasp = self.choose(push_q, grasp_q, GRASP, filter_mask, filter_mode, movable)
            if float(push_map[push.rotation, push.row, push.col]) > float(
                self.last_q[grasp.rotation, grasp.row, grasp.col]
            ):
                self.last_q = push_map
                return push
            return grasp
        if primitive == PUSH and movable is not None:
            q = keep_movable(push_q, movable)
        else:
            q = filter_q(push_q if primitive == PUSH else grasp_q, filter_mask, filter_mode)
        self.last_q = q
        r, row, col = np.unravel_index(int(np.argmax(q)), q.shape)
        return Action(primitive, int(row), int(col), int(r))
