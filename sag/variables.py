"""Weight broadcast: the learner's :class:`WeightsServer` and the actors' :class:`WeightsClient`.

The learner announces each new version with a small
:class:`~sag.wire.WeightsAnnouncement` and serves the weights, in chunks, from a
queryable (``weights/data?version=V;chunk=I``; ``version=latest`` for a
late-joining actor).  An actor's client fetches in a background thread
(Acme's VariableClient) and the actor switches between steps; versions only go
up.  One slow actor cannot delay the others: each pulls at its own pace.
"""
from __future__ import annotations

import hashlib
import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from sag.bus import Bus, BusError, Message
from sag.wire import WeightsAnnouncement, WeightsChunk, WireError, decode, decode_arrays, encode, encode_arrays

log = logging.getLogger(__name__)
CHUNK_BYTES = 4 * 1024 * 1024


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
        self._on_bad = on_bad
        self._announce = bus.publisher(bus.key("weights_announce"))
        bus.serve(bus.key("weights"), self._handle, workers=2)

    @property
    def version(self) -> int:
        with self._lock:
            return max(self._versions, default=self._base)

    def publish(self, arrays: dict[str, np.ndarray], stage: int, learner_step: int) -> WeightsAnnouncement:
        """Make ``arrays`` the next version and announce it; returns the announcement."""
        blob = encode_arrays(arrays)
        chunks = [blob[i:i + CHUNK_BYTES] for i in range(0, len(blob), CHUNK_BYTES)] or [b""]
        with self._lock:
            version = max(self._versions, default=self._base) + 1
            ann = WeightsAnnouncement(version=version, stage=stage, learner_step=learner_step, nbytes=len(blob),
                                      sha256=hashlib.sha256(blob).hexdigest(), num_chunks=len(chunks))
            self._versions[version] = Published(ann, chunks)
            for old in sorted(self._versions)[:-self._keep]:
                del self._versions[old]
        self._announce(encode(ann))
        return ann

    def _handle(self, msg: Message) -> bytes:
        """``?version=latest`` answers the latest announcement; ``?version=V;chunk=I`` one chunk."""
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
        return encode(WeightsChunk(version=version, index=chunk, num_chunks=len(pub.chunks), data=pub.chunks[chunk]))


class WeightsClient:
    """Fetch new versions in the background; ``poll()`` between steps returns one if ready."""

    def __init__(self, bus: Bus, on_bad: Callable[[str], None] = lambda r: None,
                 on_fetch: Callable[[int, float, int], None] = lambda v, s, n: None) -> None:
        self.bus = bus
        self.version = 0          # the version the actor acts with
        self.stage = 0            # the stage the learner announced
        self.latest_announced = 0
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
            self.latest_announced = ann.version
            self.stage = ann.stage
            self._wake.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(2.0)
            self._wake.clear()
            try:
                self._fetch("latest")
            except (BusError, WireError, ValueError) as exc:
                log.debug("weights fetch failed: %s", exc)

    def _fetch(self, want: str) -> None:
        t0 = time.monotonic()
        ann = decode(self.bus.request(self.bus.key("weights"), params={"version": want}), WeightsAnnouncement)
        with self._lock:
            have = self._ready[0] if self._ready else self.version
        self.stage = ann.stage
        if ann.version <= have:
            return
        parts = []
        for i in range(ann.num_chunks):
            c = decode(self.bus.request(self.bus.key("weights"), params={"version": str(ann.version),
                                                                          "chunk": str(i)}), WeightsChunk)
            parts.append(c.data)
        blob = b"".join(parts)
        if hashlib.sha256(blob).hexdigest() != ann.sha256:
            self._on_bad("bad_checksum")
            raise ValueError(f"weights version {ann.version}: sha256 mismatch")
        arrays = decode_arrays(blob)
        with self._lock:
            self._ready = (ann.version, ann.stage, arrays)
        self._on_fetch(ann.version, time.monotonic() - t0, len(blob))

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
