"""The actor loop's configuration (the scene's is :class:`sag.sections.env.EnvConfig`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from sag.sections import check_choices


@dataclass(frozen=True)
class ActorConfig:
    """How one actor acts and what it publishes.

    Attributes:
        actor_id: unique name; "" = ``<hostname>-<pid>`` (so scaled containers need no setting).
        index: this actor's number (seed offset, default metrics port 9110 + index).
        policy: ``network`` (epsilon-greedy on the Q-maps), ``random`` or ``heuristic``.
        stage: training stage 1-3; 0 = follow the learner's weight announcements.
        epsilon_start: VPG's exploration: epsilon = max(start * decay^step, min).
        epsilon_decay: per-step multiplicative decay of epsilon.
        epsilon_min: the floor of epsilon.
        epsilon_clock: what ``step`` in the schedule counts: ``actor`` (this actor's primitives,
            VPG's; a restarted actor explores from the start again) or ``learner`` (the learner
            step of the weights it acts with: the schedule resumes with the learner's checkpoint
            across runs, and every actor follows the same one).
        explore_heuristic: the fraction of exploratory (epsilon) actions that the scripted
            heuristic takes instead of a uniformly random one. 0 is VPG's and the paper's
            exploration; Q-learning is off-policy, so the scripted pushes are valid training
            data that reach informative (rewarded) states far more often on a short CPU budget.
        push_mask: ``none`` (the paper's and VPG's: the greedy push is the argmax of the whole
            Q-map) or ``movable``: the argmax among the pushes that can move something (start patch
            on free table, stroke meeting an object: ``actors.sim.pushes.movable_pushes``, read
            off the heightmap d_t), the set exploration draws from; the attached ``next_q`` is
            then the max over the same set. A greedy push from elsewhere changes nothing.
            ``inside``: the movable pushes whose stroke also ends ``env.push_edge_margin`` (5 cm)
            inside the workspace's edge (``actors.sim.pushes.allowed_pushes``); the uniform
            exploration draws from the same set. A stroke that ends at the edge drives the
            block ahead of it out, and a lost block fails the trial. ``contact``: the inside
            pushes whose finger meets an object within ``CONTACT_M`` (3 cm) of its start, so
            that most of the stroke drives it; a tenth to a third as many candidates for the
            argmax and the bootstrap max (``actors.sim.pushes.contact_pushes``).
        continuing: Stage I as a continuing task: an episode that the env resets because the
            pile is singulated (``env.singulation_done_p``) or the push budget is spent
            (``env.max_pushes``) does not end the return: its last transition goes out with
            ``done`` false and the max Q over its final observation (one more forward per
            episode). Off (the default), both end the return, so with the paper's R_p a
            singulating push is worth less than one more rewarded push. A lost object stays
            terminal.
        attach_next_q: publish each transition once the actor has acted on its next state,
            with max Q(s') over the stage's heads attached (``Transition.next_q``; the
            learner's ``target: actor`` uses it). Exploratory steps then also run the
            network's forward. Off: transitions go out at once, without it.
        q_filter: ``none``; ``mask_all`` keeps Q only on h_t (the paper's SaG-maskall);
            ``mask_one`` keeps Q only on m_t (SaG-maskone). With a ``push_mask`` (pushes start
            on free table, never on h_t) a push is kept when its stroke meets h_t / m_t
            (``actors.sim.pushes.filter_pushes``), in the greedy push, its bootstrap and the
            uniform exploration alike; grasps keep Q on the mask's pixels.
        max_steps: stop after this many primitives (0 = run until stopped).
        frame_pairs: push a frame pair per primitive to Redis for the labeler.
        outage_buffer: how many frame pairs to hold while Redis is away; when full the
            oldest are dropped, counted (a Redis outage never stops training), while a full
            stream (labelers behind) makes the actor wait.
        resend_mb: how many MB of transitions the actor keeps until replay's checkpoint holds
            them, to send again when replay or the router comes back (the oldest beyond are
            forgotten, counted); 64 MB hold about 7,000 cpu-profile transitions (9 KB each).
        flow_stale_s: a pause in replay's FlowControl older than this is ignored (replay gone
            or restarting: the actor goes on publishing, and replay counts what it lost).
        unreachable_wait_s: once a subscriber (replay) has been seen, the actor holds its next
            transition while none is reachable (the router or replay down), for at most this
            long; then it publishes anyway and replay counts what was lost.
        device: torch device for the forward pass (``cpu`` or ``cuda``).
        torch_threads: CPU threads for torch in this process.
        heartbeat_s: seconds between heartbeats.
        weights_wait_s: at start, how long to wait for the learner's first weights before
            acting with the initial (seeded) network; fetches never block a step after that.
    """

    actor_id: str = ""
    index: int = 0
    policy: Literal["network", "random", "heuristic"] = "network"
    stage: int = 0
    epsilon_start: float = 0.5
    epsilon_decay: float = 0.9998
    epsilon_min: float = 0.1
    epsilon_clock: Literal["actor", "learner"] = "actor"
    explore_heuristic: float = 0.0
    q_filter: Literal["none", "mask_all", "mask_one"] = "none"
    push_mask: Literal["none", "movable", "inside", "contact"] = "none"
    continuing: bool = False
    attach_next_q: bool = True
    max_steps: int = 0
    frame_pairs: bool = True
    outage_buffer: int = 64
    resend_mb: float = 64.0
    flow_stale_s: float = 3.0
    unreachable_wait_s: float = 120.0
    device: str = "cpu"
    torch_threads: int = 1
    heartbeat_s: float = 2.0
    weights_wait_s: float = 10.0

    def __post_init__(self) -> None:
        check_choices(self)
        if self.stage not in (0, 1, 2, 3):
            raise ValueError(f"actor.stage must be 0 (follow the learner) or 1-3, got {self.stage}")
        if not 0 <= self.epsilon_min <= self.epsilon_start <= 1:
            raise ValueError("actor.epsilon_min <= actor.epsilon_start must hold, both in [0, 1]")
        if not self.unreachable_wait_s >= 0:
            raise ValueError(f"actor.unreachable_wait_s must be >= 0, got {self.unreachable_wait_s}")
        if not self.resend_mb >= 0:
            raise ValueError(f"actor.resend_mb must be >= 0, got {self.resend_mb}")
        if not self.flow_stale_s > 0:
            raise ValueError("actor.flow_stale_s must be > 0")
        if not 0.0 <= self.explore_heuristic <= 1.0:
            raise ValueError(f"actor.explore_heuristic must be in [0, 1], got {self.explore_heuristic}")
        if self.outage_buffer < 1:
            raise ValueError("actor.outage_buffer must be >= 1")
