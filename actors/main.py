"""``sag actor``: one PyBullet actor.

Acts epsilon-greedily with the latest weights it has (fetched in the
background, switched between steps), publishes each transition over Zenoh,
pushes each frame pair to Redis, and keeps going through outages: transitions
and frame pairs wait in a bounded buffer, and the actor slows down when it is
full instead of dropping anything.
"""

from __future__ import annotations

import logging
import os
import secrets
import socket
import threading
import time
from collections import deque
from typing import Sequence

import numpy as np
import torch

from actors.policy import NetworkPolicy, epsilon, filter_mask, keep_movable
from actors.sim.pushes import EXPLORED_MASKS, allowed_pushes, filter_pushes
from sag.bus import Bus
from sag.cli_common import check_and_exit, resolve, role_parser
from sag.config import Config
from sag.metrics import Metrics, actor_port
from sag.role import role_process
from sag.store import ConnectionErrors, FrameStream, StreamFull
from sag.types import ANY, GRASP, PUSH, Stage, Transition
from sag.variables import WeightsClient
from sag.replay_client import TransitionWriter
from sag.weights import load_arrays
from sag.wire import Heartbeat, encode

log = logging.getLogger("sag.actor")


class ActorMetrics:
    """The actor's Prometheus metrics."""

    def __init__(self, m: Metrics) -> None:
        self.m = m
        self.transitions = m.counter("transitions_total", "Transitions published", ["primitive"])
        self.frame_pairs = m.counter("frame_pairs_total", "Frame pairs pushed to Redis")
        self.frames_dropped = m.counter(
            "frame_pairs_dropped_total", "Frame pairs dropped: Redis away and the outage buffer full"
        )
        self.episodes = m.counter("episodes_total", "Episodes finished")
        self.singulated = m.counter("singulated_total", "Episodes that ended singulated (Stage I criterion)")
        self.objects_lost = m.counter("episodes_object_lost_total", "Episodes ended by an object leaving the workspace")
        self.reward = m.counter("reward_total", "Sum of rewards", ["primitive"])
        self.grasp_success = m.counter("grasp_success_total", "Successful grasps")
        self.grasp_attempts = m.counter("grasp_attempts_total", "Grasps executed (exploration included)")
        self.version = m.gauge("weight_version", "Weight version the actor acts with")
        self.lag = m.gauge("weight_version_lag", "Latest announced version minus the version in use")
        self.fetch_seconds = m.histogram("weights_fetch_seconds", "Time to fetch one weight version")
        self.step_seconds = m.histogram("step_seconds", "Wall time of one primitive", ["part"])
        self.buffered = m.gauge("buffered_items", "Items waiting for Zenoh or Redis", ["sink"])
        self.flow_waits = m.counter(
            "flow_waits_total", "Transitions held because replay paused their table or was unreachable"
        )
        self.flow_wait_seconds = m.counter("flow_wait_seconds_total", "Seconds spent holding for replay's pause")
        self.outages = m.counter("outages_total", "Times a sink was unreachable", ["sink"])
        self.epsilon = m.gauge("epsilon", "Exploration rate")
        self.resent = m.counter(
            "transitions_resent_total",
            "Transitions sent again after replay or the router " "came back (replay drops the duplicates)",
        )
        self.forgotten = m.counter(
            "transitions_forgotten_total",
            "Unacknowledged transitions dropped beyond " "actor.resend_mb (a replay crash could lose them)",
        )
        self.unacked = m.gauge("transitions_unacked", "Transitions kept until a replay checkpoint holds them")
        self.explore = m.counter("exploratory_actions_total", "Epsilon actions, by who chose them", ["by"])
        self.density = m.gauge("graph_density", "d(G) of the current state")


class Actor:
    """The actor loop: env + policy + publishing."""

    def __init__(self, cfg: Config, bus: Bus, stream: FrameStream | None, metrics: ActorMetrics) -> None:
        from actors.sim.env import SagEnv
        from actors.sim.policies import HeuristicPolicy, RandomPolicy
        from sag.qnet import SagQNet

        self.cfg, self.acfg = cfg, cfg.actor
        self.actor_id = self.acfg.actor_id or f"{socket.gethostname()}-{os.getpid()}"
        seed = cfg.run.seed + 1000 * self.acfg.index + (os.getpid() if not self.acfg.actor_id else 0)
        self.rng = np.random.default_rng(seed)
        torch.manual_seed(seed)
        #: fresh at every start of the process: frame ids never repeat across restarts
        self.incarnation = secrets.token_hex(4)
        self.env = SagEnv(cfg.env, seed=seed, actor_id=self.actor_id, incarnation=self.incarnation)
        self.random, self.heuristic = RandomPolicy(cfg.env), HeuristicPolicy(cfg.env)
        self.demo = False  #: the last choose() was the heuristic's plan (Transition.demo)
        self.net = SagQNet(cfg.net).to(self.acfg.device).eval()
        self.policy = NetworkPolicy(self.net, self.acfg.device)
        self.bus, self.stream, self.mx = bus, stream, metrics
        self.writer = TransitionWriter(
            bus,
            self.actor_id,
            self.acfg.flow_stale_s,
            self.acfg.unreachable_wait_s,
            on_bad=metrics.m.bad_message,
            resend_bytes=int(self.acfg.resend_mb * 2**20),
        )
        self.heartbeat = bus.publisher(bus.key("heartbeat", role="actor", instance=self.actor_id), reliable=False)
        self.weights = WeightsClient(
            bus, on_bad=metrics.m.bad_message, on_fetch=lambda v, s, n: metrics.fetch_seconds.observe(s)
        )
        self.frames: deque[tuple[str, bytes]] = deque()
        self.acting_version = 0  #: the weight version in the network (0: its initial weights)
        self.acting_step = 0  #: the learner step those weights were published at (epsilon_clock: learner)
        self.steps = 0
        self.episode = 0
        self._stop: threading.Event | None = None
        self._last_hb = 0.0

    def _idle(self) -> None:
        """While the writer holds a transition: switch weights, keep the heartbeat."""
        self._maybe_switch_weights()
        if time.monotonic() - self._last_hb > self.acfg.heartbeat_s:
            self._heartbeat()

    # ------------------------------------------------------------ weights and stage
    def _maybe_switch_weights(self) -> None:
        got = self.weights.poll()
        if got is not None:
            version, arrays = got
            try:  # names, shapes and dtypes checked against this network before any copy
                load_arrays(self.net, arrays)  # straight from the received message into the network
            except ValueError as exc:  # well-formed weights of another network: refused, counted
                self.mx.m.bad_message("weights_mismatch")
                log.warning("refused weight version %d (keeping version %d): %s", version, self.acting_version, exc)
            else:
                self.acting_version, self.acting_step = version, self.weights.learner_step
                self.mx.version.set(version)
                log.info("acting with weight version %d", version)
        self.mx.lag.set(max(0, self.weights.latest_announced - self.acting_version))

    def stage(self) -> int:
        return self.acfg.stage or self.weights.stage or int(Stage.SINGULATION)

    def wait_for_first_weights(self) -> None:
        if self.acfg.policy != "network":
            return
        deadline = time.monotonic() + self.acfg.weights_wait_s
        while self.acting_version == 0 and time.monotonic() < deadline:
            self._maybe_switch_weights()
            time.sleep(0.1)

    # ------------------------------------------------------------ acting
    def _q_maps(self, obs: object) -> tuple[np.ndarray, np.ndarray]:
        t0 = time.perf_counter()
        q = self.policy.q_maps(obs.state.as_network_input())
        self.mx.step_seconds.labels(part="forward").observe(time.perf_counter() - t0)
        return q

    @staticmethod
    def stage_max(
        q: tuple[np.ndarray, np.ndarray] | None, stage: int, movable: np.ndarray | None = None
    ) -> float | None:
        """max Q over the heads ``stage`` trains (the learner's target takes the same max); over
        the pushes in ``movable`` only, when given (``actor.push_mask``)."""
        if q is None:
            return None
        push_q, grasp_q = q
        push_q = keep_movable(push_q, movable)
        heads = {1: (push_q,), 2: (grasp_q,)}.get(int(stage), (push_q, grasp_q))
        return float(max(float(np.max(h)) for h in heads))

    def movable(self, obs: object) -> np.ndarray | None:
        """The pushes ``actor.push_mask`` allows on ``obs`` (None: every push), with the Q filter
        folded in (``filter_pushes``): the greedy push, its bootstrap and the exploration's
        uniform push all come from this set."""
        allowed = allowed_pushes(obs.state.depth, self.cfg.env, self.acfg.push_mask)
        return filter_pushes(allowed, filter_mask(obs.state, self.acfg.q_filter), self.acfg.q_filter, self.cfg.env)

    def choose(
        self, obs: object, stage: int, q: tuple[np.ndarray, np.ndarray] | None = None, movable: np.ndarray | None = None
    ) -> object:
        """The env says which primitive the stage calls for (``obs.primitive``); pick where
        (greedy on ``q``, the Q-maps of ``obs`` when already computed)."""
        self.demo = False
        if self.acfg.policy == "random":
            return self.random.act(obs, Stage(stage), self.rng)
        if self.acfg.policy == "heuristic":
            return self._heuristic(obs, stage)
        clock = self.acting_step if self.acfg.epsilon_clock == "learner" else self.steps
        eps = epsilon(self.acfg, clock)
        self.mx.epsilon.set(eps)
        if self.rng.random() < eps:
            scripted = self.acfg.explore_heuristic > 0 and self.rng.random() < self.acfg.explore_heuristic
            self.mx.explore.labels(by="heuristic" if scripted else "random").inc()
            if scripted:
                return self._heuristic(obs, stage)
            inside = obs.primitive in (PUSH, ANY) and self.acfg.push_mask in EXPLORED_MASKS
            allowed = (movable if movable is not None else self.movable(obs)) if inside else None
            return self.random.act(obs, Stage(stage), self.rng, allowed=allowed)
        mask = filter_mask(obs.state, self.acfg.q_filter)
        push_q, grasp_q = q if q is not None else self._q_maps(obs)
        if movable is None and obs.primitive in (PUSH, ANY):
            movable = self.movable(obs)
        return self.policy.choose(push_q, grasp_q, obs.primitive, mask, self.acfg.q_filter, movable)

    def _heuristic(self, obs: object, stage: int) -> object:
        """The scripted heuristic's action; a demonstration (:attr:`demo`) when it came from a plan."""
        action = self.heuristic.act(obs, Stage(stage), self.rng)
        self.demo = bool(self.heuristic.planned)
        return action

    def run(self, stop: threading.Event) -> None:
        self._stop = stop
        self.wait_for_first_weights()
        while not stop.is_set() and (self.acfg.max_steps == 0 or self.steps < self.acfg.max_steps):
            stage = self.stage()
            obs = self.env.reset(Stage(stage))
            done, step = False, 0
            pending = None  # the last step, waiting for max Q(s') before it is published
            attach = self.acfg.attach_next_q and self.acfg.policy == "network"
            while not done and not stop.is_set():
                self._maybe_switch_weights()
                q = self._q_maps(obs) if attach else None
                movable = self.movable(obs) if attach and obs.primitive in (PUSH, ANY) else None
                if pending is not None:
                    self._emit(*pending, next_q=self.stage_max(q, stage, movable))
                    pending = None
                action = self.choose(obs, stage, q, movable)
                demo = self.demo
                t0 = time.perf_counter()
                result = self.env.step(action)
                self.mx.step_seconds.labels(part="env").observe(time.perf_counter() - t0)
                done = result.done
                if done and self.resets_continue(result, stage):
                    # a reset, not an end: the return goes on from the final observation
                    final = result.observation
                    fq = self._q_maps(final) if attach else None
                    fm = self.movable(final) if attach and final.primitive in (PUSH, ANY) else None
                    self._emit(
                        obs, action, result, stage, step, next_q=self.stage_max(fq, stage, fm), done=False, demo=demo
                    )
                elif done or not attach:
                    self._emit(obs, action, result, stage, step, demo=demo)  # terminal: no future term
                else:
                    pending = (obs, action, result, stage, step, demo)
                obs = result.observation
                step += 1
                self.steps += 1
                if time.monotonic() - self._last_hb > self.acfg.heartbeat_s:
                    self._heartbeat()
                if self.acfg.max_steps and self.steps >= self.acfg.max_steps:
                    break
            if pending is not None:  # stopped mid-episode: out without next_q (the learner's network fills in)
                self._emit(*pending)
            self.episode += 1
            self.mx.episodes.inc()
        self._flush_frames(final=True)

    #: the Stage I resets ``actor.continuing`` bootstraps across
    CONTINUING_RESETS = ("singulated", "max-pushes")

    def resets_continue(self, result: object, stage: int) -> bool:
        """``actor.continuing``: this episode end is a Stage I reset the return goes on across."""
        return (
            self.acfg.continuing
            and int(stage) == int(Stage.SINGULATION)
            and result.info.get("done_reason") in self.CONTINUING_RESETS
        )

    def _emit(
        self,
        obs: object,
        action: object,
        result: object,
        stage: int,
        step: int,
        demo: bool = False,
        next_q: float | None = None,
        done: bool | None = None,
    ) -> None:
        t = Transition(
            state=obs.state,
            action=action,
            reward=float(result.reward),
            next_state=result.observation.state,
            done=bool(result.done) if done is None else done,
            stage=stage,
            weight_version=self.acting_version if self.acfg.policy == "network" else -1,
            actor_id=self.actor_id,
            episode=self.episode,
            step=step,
            next_q=next_q,
            demo=demo,
        )
        resent, forgotten = self.writer.resent, self.writer.forgotten
        w = self.writer.write(t, self._stop, self._idle)
        self.mx.resent.inc(self.writer.resent - resent)
        self.mx.forgotten.inc(self.writer.forgotten - forgotten)
        self.mx.unacked.set(self.writer.unacked)
        self.mx.step_seconds.labels(part="encode").observe(w.encode_s)
        self.mx.step_seconds.labels(part="publish").observe(w.held_s + w.publish_s)
        if w.held:
            self.mx.flow_waits.inc()
            self.mx.flow_wait_seconds.inc(w.held_s)
        self.mx.transitions.labels(primitive=action.primitive).inc()
        self.mx.reward.labels(primitive=action.primitive).inc(max(t.reward, 0.0))
        self.mx.grasp_success.inc(int(bool(result.success)))
        self.mx.grasp_attempts.inc(int(action.primitive == GRASP))
        if result.done and result.info.get("done_reason") == "singulated":
            self.mx.singulated.inc()
        if result.done and result.info.get("done_reason") == "object-lost":
            self.mx.objects_lost.inc()
        self.mx.density.set(result.observation.features.density)
        if self.acfg.frame_pairs and self.stream is not None:
            fp = result.frame_pair
            fp.meta.update({"stage": stage, "weight_version": t.weight_version, "reward": t.reward})
            self.frames.append((fp.frame_id, encode(fp, compress=True)))
            self._flush_frames()

    def _flush_frames(self, final: bool = False) -> None:
        """Send buffered frame pairs. While the stream is full (labelers behind) hold them and,
        with the buffer full, wait: backpressure. While Redis is away hold up to
        ``actor.outage_buffer`` of them and then drop the oldest, counted
        (``sag_actor_frame_pairs_dropped_total``): a Redis outage never stops training."""
        while self.frames:
            fid, blob = self.frames[0]
            try:
                self.stream.push(fid, blob, wait_s=5.0)
                self.frames.popleft()
                self.mx.frame_pairs.inc()
            except (StreamFull, *ConnectionErrors) as exc:
                self.mx.outages.labels(sink="redis").inc()
                outage = not isinstance(exc, StreamFull)
                if final:
                    if outage:
                        self.mx.frames_dropped.inc(len(self.frames))
                        log.warning("redis unavailable at exit: %d frame pairs dropped", len(self.frames))
                    return
                if len(self.frames) < self.acfg.outage_buffer:
                    log.warning("redis unavailable (%s); %d frame pairs buffered", exc, len(self.frames))
                    break
                if outage:
                    while len(self.frames) >= self.acfg.outage_buffer:
                        self.frames.popleft()
                        self.mx.frames_dropped.inc()
                    log.warning("redis unavailable and %d frame pairs buffered: dropping the oldest", len(self.frames))
                    break
                log.warning("frame buffer full (%d): waiting for the labelers", len(self.frames))
                time.sleep(1.0)
            finally:
                self.mx.buffered.labels(sink="redis").set(len(self.frames))

    def _heartbeat(self) -> None:
        hb = Heartbeat(
            role="actor",
            instance=self.actor_id,
            time=time.time(),
            counters={"steps": float(self.steps), "version": float(self.acting_version)},
        )
        self.heartbeat(encode(hb))
        self._last_hb = time.monotonic()

    def close(self) -> None:
        self.weights.close()
        self.env.close()


def main(argv: Sequence[str] | None = None) -> int:
    p = role_parser(
        "sag actor",
        "Run one PyBullet actor: act with the latest Q-network weights, publish "
        "transitions over Zenoh and frame pairs to Redis.",
    )
    p.add_argument("--policy", choices=["network", "random", "heuristic"], help="override actor.policy")
    p.add_argument("--stage", type=int, choices=[0, 1, 2, 3], help="override actor.stage (0: follow the learner)")
    p.add_argument("--max-steps", type=int, help="override actor.max_steps")
    args = p.parse_args(argv)
    extra = [
        f"actor.{k}={v}"
        for k, v in (("policy", args.policy), ("stage", args.stage), ("max_steps", args.max_steps))
        if v is not None
    ]
    cfg = resolve(args, extra)
    check_and_exit(args, "actor")
    torch.set_num_threads(cfg.actor.torch_threads)
    with role_process(
        cfg,
        "actor",
        cfg.actor.actor_id or str(cfg.actor.index),
        default_port=actor_port(cfg.actor.index),
        bus_instance=cfg.actor.actor_id or f"{socket.gethostname()}-{os.getpid()}",
    ) as rp:
        stream = FrameStream(cfg.redis, cfg.run.run_id) if cfg.actor.frame_pairs else None
        actor = Actor(cfg, rp.bus, stream, ActorMetrics(rp.metrics))
        log.info(
            "actor %s: policy %s, segmenter %s, stage %s",
            actor.actor_id,
            cfg.actor.policy,
            cfg.env.segmenter,
            cfg.actor.stage or "from learner",
        )
        try:
            actor.run(rp.stop)
        finally:
            actor.close()  # before the metrics are written: its last frame pairs are counted
    log.info("actor %s stopped after %d steps", actor.actor_id, actor.steps)
    return 0
