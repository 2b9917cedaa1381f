"""Weight broadcast: the learner's :class:`WeightsServer` and the actors' :class:`WeightsClient`.

The learner announces each new version with a :class:`~sag.wire.WeightsAnnouncement`.
Weights of at most :data:`INLINE_BYTES` (the CPU profile's small net) ride in the
announcement itself: one publish delivers them to every actor.  Larger ones are
served in chunks from a queryable (``weights/data?version=V;chunk=I``), which an
actor queries all at once (in parallel) as soon as the announcement arrives; each reply
is the chunk's raw bytes, cut and checksummed (one CRC-32 per chunk, listed in the
announcement) once per version, so serving a chunk copies nothing in Python and an actor
checks each chunk against the announcement it trusts.  ``version=latest`` serves a
late-joining actor.  An actor's client fetches in a
background thread (Acme's VariableClient) and the actor switches between steps;
versions only go up.  One slow actor cannot delay the others.
"""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from sag.bus import Bus, BusError, Message
from sag.wire import WeightsAnnouncement, WireError, decode, decode_arrays, encode, encode_arrays

log = logging.getLogger(__name__)
CHUNK_BYTES = 4 * 1024 * 1024
#: weights up to this size are sent inside the announcement
INLINE_BYTES = 1024 * 1024


@dataclass
class Published:
    """One version as the server holds it."""

    announcement: WeightsAnnouncement
    chunks: list[bytes]


class WeightsServer:
    """Serve the latest weight versions and announce each new one."""

    def __init__(self, bus: Bus, on_bad: Callable[[str], None] = lambda r: None, keep: int = 2,
                 base_version: int = 0) -> None:
        self.bus = bus
        self._base = int(base_version)  # a restarted learner continues its numbering (actors only go up)
        self._lock = threading.Lock()
        self._versions: dict[int, Published] = {}
        self._keep = keep
        self.inline_bytes = INLINE_BYTES
        self._on_bad = on_bad
        self._announce = bus.publisher(bus.key("weights_announce"))
        bus.serve(bus.key("weights"), self._handle, workers=2)

    @property
    def version(self) -> int:
        with self._lock:
            return max(self._versions, default=self._base)

    def publish(self, arrays: dict[str, np.ndarray], stage: int, learner_step: int) -> WeightsAnnouncement:
        """Make ``arrays`` the next version and announce it; returns the announcement."""
        blob = encode_arrays(arrays, level=0)  # float weights barely compress
        size = CHUNK_BYTES
        chunks = [blob[i:i + size] for i in range(0, len(blob), size)] or [b""]
        with self._lock:
            version = max(self._versions, default=self._base) + 1
            ann = WeightsAnnouncement(version=version, stage=stage, learner_step=learner_step, nbytes=len(blob),
                                      num_chunks=len(chunks), chunk_bytes=size,
                                      crc32=[zlib.crc32(c) for c in chunks])
            self._versions[version] = Published(ann, chunks)
            for old in sorted(self._versions)[:-self._keep]:
                del self._versions[old]
        inline = len(blob) <= self.inline_bytes
        self._announce(encode(dataclasses.replace(ann, data=blob) if inline else ann))
        return ann

    def _handle(self, msg: Message) -> bytes:
        """``?version=latest`` answers the latest announcement; ``?version=V;chunk=I`` one
        chunk's raw bytes."""
        want = msg.params.get("version", "latest")
        with self._lock:
            if want == "latest":
                pub = self._versions.get(max(self._versions, default=0))
                if pub is None:
                    raise BusError("no weights published yet")
                return encode(pub.announcement)
            try:
                version, chunk = int(want), int(msg.params.get("chunk", "0"))
            except ValueError:
                self._on_bad("bad_params")
                raise BusError(f"bad parameters {msg.params}") from None
            pub = self._versions.get(version)
            served = sorted(self._versions)
        if pub is None:
            raise BusError(f"version {version} is not served (have {served})")
        if not 0 <= chunk < len(pub.chunks):
            self._on_bad("bad_params")
            raise BusError(f"chunk {chunk} out of range")
        return pub.chunks[chunk]


class WeightsClient:
    """Fetch new versions in the background; ``poll()`` between steps returns one if ready."""

    def __init__(self, bus: Bus, on_bad: Callable[[str], None] = lambda r: None,
                 on_fetch: Callable[[int, float, int], None] = lambda v, s, n: None) -> None:
        self.bus = bus
        self.version = 0          # the version the actor acts with
        self.stage = 0            # the stage the learner announced
        self.latest_announced = 0
        self._pending: WeightsAnnouncement | None = None  # the newest announcement not yet fetched
        self._ready: tuple[int, int, dict[str, np.ndarray]] | None = None
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._on_bad, self._on_fetch = on_bad, on_fetch
        bus.subscribe(bus.key("weights_announce"), self._on_announce, queue_size=16)
        self._thread = threading.Thread(target=self._run, name="weights-client", daemon=True)
        self._thread.start()
        self._wake.set()  # fetch "latest" at once: a late joiner gets the current weights

    def _on_announce(self, msg: Message) -> None:
        try:
            ann = decode(msg.payload, WeightsAnnouncement)
        except WireError as exc:
            self._on_bad(exc.reason)
            log.warning("bad weights announcement: %s", exc)
            return
        if ann.version > self.latest_announced:
            if ann.data:  # inline weights: no query at all
                try:
                    self._install(ann, [ann.data], time.monotonic())
                except WireError as exc:
                    self._on_bad(exc.reason)
                    log.warning("bad inline weights: %s", exc)
                    return
                except ValueError as exc:  # length or checksum (already counted)
                    log.warning("bad inline weights: %s", exc)
                    return
                self.latest_announced, self.stage = ann.version, ann.stage
                return
            self.latest_announced, self.stage = ann.version, ann.stage
            with self._lock:
                self._pending = ann
            self._wake.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            woke = self._wake.wait(2.0)
            self._wake.clear()
            with self._lock:
                ann, self._pending = self._pending, None
            try:
                if ann is not None:
                    self._fetch(ann)
                elif not woke or self.version == 0:
                    # nothing announced lately (a late joiner, or announcements lost): ask
                    self._fetch(None)
            except WireError as exc:  # a bad announcement or bad weights from the queryable
                self._on_bad(exc.reason)
                log.warning("bad weights: %s", exc)
            except (BusError, ValueError) as exc:  # no reply yet, or a checksum (counted)
                log.debug("weights fetch failed: %s", exc)

    def _have(self) -> int:
        with self._lock:
            return self._ready[0] if self._ready else self.version

    def _fetch(self, ann: WeightsAnnouncement | None) -> None:
        t0 = time.monotonic()
        if ann is None:
            ann = decode(self.bus.request(self.bus.key("weights"), params={"version": "latest"}),
                         WeightsAnnouncement)
            self.stage = ann.stage
        if ann.version <= self._have():
            return
        _check_layout(ann)
        parts = self.bus.request_many(self.bus.key("weights"), [
            {"version": str(ann.version), "chunk": str(i)} for i in range(ann.num_chunks)])
        self._install(ann, parts, t0)

    def _install(self, ann: WeightsAnnouncement, parts: list[bytes], t0: float) -> None:
        """Check one version's chunks against the announcement, decode them and make the
        arrays ready for :meth:`poll`."""
        if ann.version <= self._have():
            return
        _check_layout(ann)
        last = ann.nbytes - ann.chunk_bytes * (ann.num_chunks - 1)
        for i, part in enumerate(parts):
            if len(part) != (ann.chunk_bytes if i < ann.num_chunks - 1 else last) \
                    or zlib.crc32(part) != ann.crc32[i]:
                self._on_bad("bad_checksum")
                raise ValueError(f"weights version {ann.version}: chunk {i} of {ann.num_chunks} "
                                 f"fails its length or CRC-32 check")
        arrays = decode_arrays(parts[0] if len(parts) == 1 else b"".join(parts))
        with self._lock:
            self._ready = (ann.version, ann.stage, arrays)
        self._on_fetch(ann.version, time.monotonic() - t0, ann.nbytes)

    def poll(self) -> tuple[int, dict[str, np.ndarray]] | None:
        """A newer version's arrays if one was fetched since the last call (never blocks)."""
        with self._lock:
            ready, self._ready = self._ready, None
        if ready is None or ready[0] <= self.version:
            return None
        self.version = ready[0]
        return ready[0], ready[2]

    def close(self) -> None:
        self._stop.set()
        self._wake.set()


def _check_layout(ann: WeightsAnnouncement) -> None:
    """The announcement's chunk arithmetic is consistent (else a WireError, counted)."""
    n, size = ann.num_chunks, ann.chunk_bytes
    if not (1 <= n <= 4096 and size >= 1 and len(ann.crc32) == n
            and size * (n - 1) < max(ann.nbytes, 1) <= size * n):
        raise WireError("bad_params", f"weights version {ann.version}: {n} chunks of {size} bytes "
                                      f"({len(ann.crc32)} checksums) cannot hold {ann.nbytes} bytes")
