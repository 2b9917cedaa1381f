"""Redis: the only module that imports redis.  The frame-pair stream.

Actors ``push`` encoded :class:`~sag.types.FramePair` messages onto a Redis
stream; labelers read them through a consumer group, ``ack`` each entry only
after its label is durably written, and ``claim_stale`` entries left pending
by a labeler that died.  An acknowledged entry is deleted at once (XACK + XDEL
in one transaction): the stream is trimmed only of acknowledged entries, never
with MAXLEN (which would drop unread frames).  When the stream holds
``max_len`` entries, ``push`` waits (backpressure) instead of dropping.  The
length check and the XADD run as one server-side script, so many producers
together never take the stream past ``max_len``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import redis
from redis.backoff import ExponentialBackoff
from redis.retry import Retry

from sag.config import RedisConfig

log = logging.getLogger(__name__)

ConnectionErrors = (redis.ConnectionError, redis.TimeoutError, ConnectionRefusedError, OSError)
AuthErrors = (redis.AuthenticationError, redis.ResponseError)


#: XADD only while the stream holds fewer than ARGV[1] entries (atomic: one script); nil when full
_PUSH_IF_ROOM = """
if redis.call('XLEN', KEYS[1]) >= tonumber(ARGV[1]) then return false end
return redis.call('XADD', KEYS[1], '*', 'frame_id', ARGV[2], 'data', ARGV[3])
"""


class StreamFull(RuntimeError):
    """The stream stayed at max_len for the whole wait."""


@dataclass
class Entry:
    """One stream entry: Redis id, frame id, encoded frame pair."""

    entry_id: str
    frame_id: str
    data: bytes


def connect(cfg: RedisConfig) -> redis.Redis:
    """A Redis client that retries briefly on connection errors."""
    return redis.Redis(
        host=cfg.host,
        port=cfg.port,
        password=cfg.password or None,
        username=cfg.username or None,
        socket_timeout=cfg.connect_timeout_s,
        socket_connect_timeout=cfg.connect_timeout_s,
        retry=Retry(ExponentialBackoff(cap=1.0, base=0.05), 3),
        retry_on_error=[redis.ConnectionError, redis.TimeoutError],
    )


class FrameStream:
    """The frame-pair stream of one run."""

    def __init__(self, cfg: RedisConfig, run_id: str, client: redis.Redis | None = None) -> None:
        self.cfg = cfg
        self.key = f"sag:{run_id}:{cfg.stream}"
        self.group = cfg.group
        self.r = client or connect(cfg)
        self._push_script = self.r.register_script(_PUSH_IF_ROOM)

    def ping(self) -> bool:
        try:
            return bool(self.r.ping())
        except ConnectionErrors:
            return False

    # ------------------------------------------------------------ producer
    def push(self, frame_id: str, data: bytes, wait_s: float = 30.0) -> str:
        """Append one entry; wait while the stream is full. Raises StreamFull or a connection error."""
        deadline = time.monotonic() + wait_s
        delay = 0.05
        while True:
            entry_id = self._push_script(keys=[self.key], args=[self.cfg.max_len, frame_id, data])
            if entry_id is not None:
                return entry_id.decode() if isinstance(entry_id, bytes) else str(entry_id)
            if time.monotonic() > deadline:
                raise StreamFull(f"{self.key} held {self.cfg.max_len} entries for {wait_s}s")
            time.sleep(delay)
            delay = min(delay * 2, 1.0)

    def length(self) -> int:
        return int(self.r.xlen(self.key))

    # ------------------------------------------------------------ consumers
    def ensure_group(self) -> None:
        try:
            self.r.xgroup_create(self.key, self.group, id="0", mkstream=True)
        except redis.ResponseError as exc:
            if "BUSYGROUP" not in str(exc):
                raise

    def read(self, consumer: str, count: int = 8, block_ms: int = 1000) -> list[Entry]:
        """New entries for this consumer (they become pending until acked)."""
        res = self.r.xreadgroup(self.group, consumer, {self.key: ">"}, count=count, block=block_ms)
        return [e for _, entries in (res or []) for e in map(_entry, entries) if e is not None]

    def claim_stale(self, consumer: str, min_idle_ms: int, count: int = 8) -> list[Entry]:
        """Take over entries pending on another consumer for longer than ``min_idle_ms``."""
        res = self.r.xautoclaim(self.key, self.group, consumer, min_idle_time=min_idle_ms, start_id="0-0", count=count)
        return [e for e in map(_entry, res[1]) if e is not None]

    def ack(self, entry_ids: list[str]) -> int:
        """Acknowledge and delete entries (one MULTI/EXEC)."""
        if not entry_ids:
            return 0
        pipe = self.r.pipeline(transaction=True)
        pipe.xack(self.key, self.group, *entry_ids)
        pipe.xdel(self.key, *entry_ids)
        acked, _ = pipe.execute()
        return int(acked)

    def dead_letter(self, entry: Entry, reason: str) -> None:
        """Move ``entry`` to the dead-letter stream ``<key>:dead`` with ``reason`` (its bytes
        kept for a post-mortem), then acknowledge and delete it: one MULTI/EXEC."""
        pipe = self.r.pipeline(transaction=True)
        pipe.xadd(
            self.dead_key,
            {"frame_id": entry.frame_id, "entry": entry.entry_id, "reason": reason[:500], "data": entry.data},
        )
        pipe.xack(self.key, self.group, entry.entry_id)
        pipe.xdel(self.key, entry.entry_id)
        pipe.execute()

    @property
    def dead_key(self) -> str:
        """The dead-letter stream: entries that failed to label twice."""
        return f"{self.key}:dead"

    def pending(self) -> int:
        try:
            return int(self.r.xpending(self.key, self.group)["pending"])
        except redis.ResponseError:
            return 0


def _entry(raw: tuple) -> Entry | None:
    entry_id, fields = raw
    if fields is None:  # deleted while pending
        return None
    fid = fields.get(b"frame_id", b"")
    return Entry(
        entry_id.decode() if isinstance(entry_id, bytes) else entry_id,
        fid.decode(errors="replace"),
        fields.get(b"data", b""),
    )
