"""A replay client shaped like Reverb's, over the bus.

Usage (the learner)::

    client = ReplayClient(bus)
    batch = client.sample("push", 32)          # list[Sample] or raises NotReadyError
    client.update_priorities("push", [s.key for s in batch], td_errors)
    client.insert(transition)                  # what actors do (a publish)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sag.bus import Bus
from sag.types import Transition
from sag.wire import (MAX_SAMPLE_PARTS, PriorityUpdate, SampleRequest, TransitionMsg, check_sampled_transition, decode,
                      decode_sample_batch_parts, encode, encode_transition, msg_to_transition, transition_to_msg)


class NotReadyError(RuntimeError):
    """Replay answered "not ready" (below min size, or the rate limiter said wait)."""


@dataclass
class SampleInfo:
    """Reverb's SampleInfo: key, probability, priority, times sampled, plus the IS weight."""

    key: int
    probability: float
    priority: float
    times_sampled: int
    weight: float


@dataclass
class Sample:
    """One sampled item: info and the raw (still compressed) transition message."""

    info: SampleInfo
    raw: bytes
    table: str = ""

    def transition(self) -> Transition:
        """Decode (and decompress) the transition and check it (replay stored it by its header
        alone); raises WireError if it is bad or belongs to another table."""
        m = decode(self.raw, TransitionMsg)
        if self.table:
            check_sampled_transition(m, self.table)
        return msg_to_transition(m)


class ReplayClient:
    """insert / sample / update_priorities / info through the bus only."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self._pubs: dict[str, object] = {}

    def insert(self, item: Transition, priority: float | None = None) -> None:
        item.priority = priority if priority is not None else item.priority
        key = self.bus.key("transitions", actor=item.actor_id)
        if key not in self._pubs:
            self._pubs[key] = self.bus.publisher(key)
        self._pubs[key](*encode_transition(transition_to_msg(item)))  # type: ignore[operator]

    def sample(self, table: str, n: int, timeout: float = 1.0) -> list[Sample]:
        req = encode(SampleRequest(table=table, n=n, timeout_s=timeout))
        batch = decode_sample_batch_parts(self.bus.request_parts(self.bus.key("sample", table=table), payload=req,
                                                                 timeout=timeout + 5.0, max_parts=MAX_SAMPLE_PARTS))
        if not batch.ready:
            raise NotReadyError(batch.reason)
        return [Sample(SampleInfo(i.key, i.probability, i.priority, i.times_sampled, i.weight), i.data, table)
                for i in batch.items]

    def update_priorities(self, table: str, keys: list[int] | np.ndarray, priorities: np.ndarray) -> None:
        key = self.bus.key("priorities", table=table)
        if key not in self._pubs:
            self._pubs[key] = self.bus.publisher(key)
        msg = PriorityUpdate(table=table, keys=np.asarray(keys, dtype=np.int64),
                             priorities=np.asarray(priorities, dtype=np.float32))
        self._pubs[key](encode(msg))  # type: ignore[operator]
