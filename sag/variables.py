"""Weight broadcast: the learner's :class:`WeightsServer` and the actors' :class:`WeightsClient`.

The learner announces each new version with a :class:`~sag.wire.WeightsAnnouncement`.
Weights of at most :data:`INLINE_BYTES` (the CPU profile's small net) ride with the
announcement in one message: the raw weights are its payload, which the client reads as a
view, and the announcement its Zenoh attachment (:func:`inline_header`: magic, the announcement's
fields, its CRC-32s), so the learner sends the buffer it encoded without copying it into a frame;
one publish delivers them to every actor.  Larger ones are cut
once per version into chunks of :data:`CHUNK_BYTES`, each framed as :func:`chunk_frame`
(magic, version, index, the chunk's CRC-32, then the raw bytes).  The learner announces
such a version as soon as it is encoded and then *pushes* the chunks on the same key, each
checksummed and framed just before its put, so the first bytes leave while the rest are
still being checksummed (one put each, which the router fans out to every actor, with
DROP congestion control so a slow actor loses chunks rather than holding the learner or
the other actors back); the same frames are served by a queryable
(``weights/data?version=V;chunk=I``).  An actor assembles the pushed chunks of the
version it was announced, and queries, all at once and in parallel, whichever did not
arrive within :func:`push_wait_s`; ``version=latest`` serves a late-joining actor.  An
actor's client installs in the background (Acme's VariableClient) and the actor
switches between steps; versions only go up.  It lays a chunked version into a mapping that
it reuses for a later version of the same size once nothing refers to the old arrays (new
memory is faulted in page by page: for resnet18 that cost as much as the copy itself).
"""

from __future__ import annotations

import logging
import mmap
import struct
import threading
import time
import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from sag.bus import Bus, BusError, Message
from sag.wire import ArrayViews, WeightsAnnouncement, WireError, check_arrays, decode, encode, encode_arrays

log = logging.getLogger(__name__)
#: the size of a pushed chunk: smaller ones let an actor checksum and lay one in while the next
#: arrives, so less is left to do after the last one (BENCHMARKS.md, "Chunks checksummed as they
#: are pushed": resnet18 to 4 actors 1.53-1.63x a raw put with 4 MiB chunks, 1.50-1.56x with 2,
#: 1.27-1.57x, median 1.39, with 1; a chunk lost to DROP is queried, see bus.drop_wait_s)
CHUNK_BYTES = 1024 * 1024
#: weights up to this size are sent inside the announcement
INLINE_BYTES = 1024 * 1024
#: the largest weight version and chunk a client accepts (DenseNet-121's Q-network is ~30 MB)
MAX_WEIGHTS_BYTES = 2 << 30
MAX_CHUNK_BYTES = 256 << 20
#: the first bytes of a chunk frame (a wire message begins with b"SG" and a codec letter);
#: b"SGWC" was the frame without its own CRC-32 (the announcement listed them)
CHUNK_MAGIC = b"SGWF"
#: the first bytes of an inline version's attachment (its announcement; the payload is the
#: version). b"SGWI" was a frame of both in the payload
INLINE_MAGIC = b"SGWA"
#: an inline announcement's fields after the magic: version, stage, learner step, bytes, chunks,
#: chunk size (little-endian), then one CRC-32 per chunk
_INLINE_HEAD = struct.Struct("<QIQQII")
#: a client that has heard no announcement for this long asks for the latest version
QUIET_S = 2.0
_HEAD = 20  # magic, version (8 bytes), index (4 bytes), CRC-32 (4 bytes), little-endian
#: spare mappings a client keeps for later versions of a chunked network (an actor copies a
#: version into its model and lets the arrays go, so one is enough to reuse every time)
SPARE_MAPPINGS = 1


def _frame_crc(version: int, index: int, data: bytes | memoryview) -> int:
    """The CRC-32 of a chunk frame: its magic, version and index, then its data (so a chunk
    cannot pass for another slot or version)."""
    return zlib.crc32(data, zlib.crc32(CHUNK_MAGIC + version.to_bytes(8, "little") + index.to_bytes(4, "little")))


def chunk_frame(version: int, index: int, data: bytes | memoryview) -> bytes:
    """One chunk as it is pushed and served: 20 bytes of header (magic, version, index, the
    CRC-32 of them and the data), then the raw bytes."""
    return b"".join(
        (
            CHUNK_MAGIC,
            version.to_bytes(8, "little"),
            index.to_bytes(4, "little"),
            _frame_crc(version, index, data).to_bytes(4, "little"),
            data,
        )
    )


def inline_header(ann: WeightsAnnouncement) -> bytes:
    """The attachment of an inline version: magic, then the announcement as fixed fields
    (:data:`_INLINE_HEAD`) and its CRC-32s, 4 bytes each (the payload is the version's bytes).
    Fixed fields, as a chunk frame's: an actor reads them with one ``unpack``."""
    return (
        INLINE_MAGIC
        + _INLINE_HEAD.pack(ann.version, ann.stage, ann.learner_step, ann.nbytes, ann.num_chunks, ann.chunk_bytes)
        + struct.pack(f"<{len(ann.crc32)}I", *ann.crc32)
    )


def _parse_inline(header: bytes, payload: bytes) -> tuple[WeightsAnnouncement, memoryview]:
    """``(announcement, weights view)`` of an inline version's attachment and payload;
    WireError if they are not a good pair."""
    head = memoryview(header)
    start = len(INLINE_MAGIC) + _INLINE_HEAD.size
    if len(head) < start:
        raise WireError("bad_frame", f"inline weights: an attachment of {len(head)} bytes")
    version, stage, step, nbytes, n, size = _INLINE_HEAD.unpack_from(head, len(INLINE_MAGIC))
    if not 1 <= n <= 4096 or len(head) != start + 4 * n:
        raise WireError("bad_shape", f"inline weights: {n} checksums in an attachment of {len(head)} bytes")
    ann = WeightsAnnouncement(
        version=version,
        stage=stage,
        learner_step=step,
        nbytes=nbytes,
        num_chunks=n,
        chunk_bytes=size,
        crc32=list(struct.unpack_from(f"<{n}I", head, start)),
    )
    _check_layout(ann)
    data = memoryview(payload)
    if len(data) != ann.nbytes:
        raise WireError("bad_shape", f"inline weights: {len(data)} bytes after an announcement of {ann.nbytes}")
    return ann, data


def push_wait_s(nbytes: int) -> float:
    """How long an actor waits for pushed chunks before querying the missing ones."""
    return min(5.0, 0.25 + nbytes / 200e6)


@dataclass
class Published:
    """One version as the server holds it."""

    announcement: WeightsAnnouncement
    chunks: list[bytes]  # the chunk frames made so far; none for an inline version
    blob: bytes | bytearray = b""  # the version's bytes until every chunk is framed (queries frame from it)


class WeightsServer:
    """Serve the latest weight versions and announce each new one."""

    def __init__(
        self, bus: Bus, on_bad: Callable[[str], None] = lambda r: None, keep: int = 2, base_version: int = 0
    ) -> None:
        self.bus = bus
        self._base = int(base_version)  # a restarted learner continues its numbering (actors only go up)
        self._lock = threading.Lock()
        self._versions: dict[int, Published] = {}
        self._next_version = self._base
        self._keep = keep
        self.inline_bytes = INLINE_BYTES
        self.chunk_bytes = CHUNK_BYTES
        self._on_bad = on_bad
        self._announce = bus.publisher(bus.key("weights_announce"))
        self._push = bus.publisher(bus.key("weights_announce"), reliable=False)  # DROP, never blocks
        self.push_chunks = True
        bus.serve(bus.key("weights"), self._handle, workers=2)

    @property
    def version(self) -> int:
        with self._lock:
            return max(self._versions, default=self._base)

    def publish(
        self, arrays: dict[str, np.ndarray] | bytes | bytearray, stage: int, learner_step: int
    ) -> WeightsAnnouncement:
        """Make ``arrays`` the next version and announce it; returns the announcement.

        ``arrays``: ``{name: array}``, or those arrays already encoded (``encode_arrays(...,
        level=0)``; :func:`sag.weights.encode_state` writes them from the network), which are
        then sent as they are. The server keeps the buffer: the caller must not change it."""
        # float weights barely compress
        blob = arrays if isinstance(arrays, (bytes, bytearray)) else encode_arrays(arrays, level=0)
        size, view = self.chunk_bytes, memoryview(blob)
        pieces = [view[i : i + size] for i in range(0, len(blob), size)] or [view[:0]]
        inline = len(blob) <= self.inline_bytes
        with self._lock:
            version = self._next_version = max(self._next_version, self._base) + 1
        # an inline version's CRC-32s ride in its announcement; a chunked one's in each frame,
        # so it is announced before any is computed
        ann = WeightsAnnouncement(
            version=version,
            stage=stage,
            learner_step=learner_step,
            nbytes=len(blob),
            num_chunks=len(pieces),
            chunk_bytes=size,
            crc32=[zlib.crc32(c) for c in pieces] if inline else [],
        )
        pub = Published(ann, [], blob)  # served to queries meanwhile (a late joiner asks for "latest")
        with self._lock:  # chunk queries are answered meanwhile: the lock is held for the swap only
            self._versions[version] = pub
            for old in sorted(self._versions)[: -self._keep]:
                del self._versions[old]
        if inline:
            self._announce(blob, inline_header(ann))
            return ann
        self._announce(encode(ann))
        for i, piece in enumerate(pieces):  # checksum and frame each chunk just before its put
            frame = chunk_frame(version, i, piece)
            with self._lock:
                pub.chunks.append(frame)
            if self.push_chunks:
                self._push(frame)
        with self._lock:
            pub.blob = b""  # every chunk is framed: one copy of the version is kept
        return ann

    def _handle(self, msg: Message) -> bytes:
        """``?version=latest`` answers the latest announcement; ``?version=V;chunk=I`` one
        chunk's frame."""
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
        n = pub.announcement.num_chunks
        if not 0 <= chunk < n:
            self._on_bad("bad_params")
            raise BusError(f"chunk {chunk} out of range")
        with self._lock:
            if chunk < len(pub.chunks):
                return pub.chunks[chunk]
            blob = pub.blob  # an inline version, or a chunk the publish has not framed yet
        size = pub.announcement.chunk_bytes
        return chunk_frame(version, chunk, memoryview(blob)[chunk * size : (chunk + 1) * size])


class BackgroundPublisher:
    """Publish weight versions on a thread so the training loop only pays for the snapshot.

    ``submit(arrays, stage, step)`` (arrays as :meth:`WeightsServer.publish` takes them)
    returns at once; the thread publishes the newest
    submission (one that waited while an older one was being published and was replaced by a
    newer one is dropped and counted in ``superseded``: actors only ever want the latest).
    ``on_published(announcement, seconds)`` runs on the thread after each publish.
    """

    def __init__(
        self, server: WeightsServer, on_published: Callable[[WeightsAnnouncement, float], None] = lambda a, s: None
    ) -> None:
        self.server = server
        self.superseded = 0
        self._on_published = on_published
        self._slot: tuple[dict[str, np.ndarray] | bytes | bytearray, int, int] | None = None
        self._cond = threading.Condition()
        self._busy = False
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="weights-publisher", daemon=True)
        self._thread.start()

    def submit(self, arrays: dict[str, np.ndarray] | bytes | bytearray, stage: int, learner_step: int) -> None:
        """Queue a snapshot (the caller must not modify ``arrays`` afterwards)."""
        with self._cond:
            if self._slot is not None:
                self.superseded += 1
            self._slot = (arrays, stage, learner_step)
            self._cond.notify()

    def flush(self, timeout: float = 30.0) -> bool:
        """Wait until every submission is published (or dropped as superseded)."""
        with self._cond:
            return self._cond.wait_for(lambda: self._slot is None and not self._busy, timeout)

    def close(self, timeout: float = 30.0) -> None:
        """Publish what is queued, then stop the thread."""
        self.flush(timeout)
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._slot is not None or self._closed)
                if self._slot is None:
                    return
                (arrays, stage, step), self._slot, self._busy = self._slot, None, True
            t0 = time.perf_counter()
            try:
                ann = self.server.publish(arrays, stage=stage, learner_step=step)
                self._on_published(ann, time.perf_counter() - t0)
            except Exception:  # never let the thread die: the actors would keep old weights for good
                log.exception("weights publisher: publish failed")
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()


class _Assembly:
    """One version's chunks (each already checked), laid into place as they arrive: the copy
    of a pushed chunk overlaps the transfer of the next, so no join is left for the end."""

    def __init__(self, ann: WeightsAnnouncement, arrived: float, mapping: Callable[[int], mmap.mmap]) -> None:
        self.ann = ann
        self.arrived = arrived  # time.monotonic() when the announcement arrived
        self._mapping = mapping
        self.have: set[int] = set()
        self.closed = False  # the fetch stopped waiting for pushed chunks
        self.done = threading.Event()
        # the version's bytes, mapped with the first chunk (an announcement alone costs no
        # memory, nor does a chunk that never comes): a spare mapping of a version the client
        # is done with, or anonymous pages the kernel fills in as chunks are written
        self._buf: mmap.mmap | None = None
        self._single: memoryview | None = None

    def put(self, index: int, data: memoryview) -> None:
        if index in self.have:
            return
        if self.ann.num_chunks == 1:
            self._single = data  # the whole version: kept as the view it arrived as
        else:
            if self._buf is None:
                self._buf = self._mapping(self.ann.nbytes)
            at = index * self.ann.chunk_bytes
            self._buf[at : at + len(data)] = data
        self.have.add(index)
        if len(self.have) == self.ann.num_chunks:
            self.done.set()

    def data(self) -> memoryview:
        """The whole version; ValueError if a chunk is missing."""
        if len(self.have) != self.ann.num_chunks:
            raise ValueError(
                f"weights version {self.ann.version}: {len(self.have)} of " f"{self.ann.num_chunks} chunks"
            )
        return self._single if self._single is not None else memoryview(self._buf)  # type: ignore[arg-type]

    @property
    def mapping(self) -> mmap.mmap | None:
        return self._buf


def _unreferenced(buf: mmap.mmap) -> bool:
    """Whether no buffer (a memoryview, a numpy array of a decoded version) still refers to
    ``buf``: an mmap refuses to resize while one does, and resizing to its own size changes
    nothing otherwise."""
    try:
        buf.resize(len(buf))
    except BufferError:
        return False
    except (OSError, SystemError, TypeError, ValueError):  # a platform that cannot resize: never reuse
        return False
    return True


class WeightsClient:
    """Fetch new versions in the background; ``poll()`` between steps returns one if ready.

    ``on_fetch(version, seconds, nbytes)`` is called when a version is ready: ``seconds`` from
    the arrival of its announcement (or the start of a "latest" query) to ready.
    """

    def __init__(
        self,
        bus: Bus,
        on_bad: Callable[[str], None] = lambda r: None,
        on_fetch: Callable[[int, float, int], None] = lambda v, s, n: None,
    ) -> None:
        self.bus = bus
        self.version = 0  # the version the actor acts with
        self.stage = 0  # the stage the learner announced
        self.learner_step = 0  # the learner's step when it published the version last polled
        self.latest_announced = 0
        self.queried_chunks = 0  # chunks that had to be queried (not pushed, or lost)
        self._pending: WeightsAnnouncement | None = None  # the newest announcement not yet fetched
        self._assembly: _Assembly | None = None
        self._ready: tuple[int, int, ArrayViews] | None = None
        self._installed_map: mmap.mmap | None = None  # the mapping of the newest installed version
        self._spares: list[mmap.mmap] = []  # mappings of versions installed before it
        self._spare_lock = threading.Lock()  # taken inside self._lock (a chunk is laid in under it)
        self.reused_mappings = 0
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._on_bad, self._on_fetch = on_bad, on_fetch
        self._heard = 0.0  # time.monotonic() of the last new version announced (inline ones included)
        # announcements and the chunks pushed after them share one key, so one subscriber
        # thread sees a version's announcement before its chunks
        bus.subscribe(bus.key("weights_announce"), self._on_message, queue_size=32)
        self._thread = threading.Thread(target=self._run, name="weights-client", daemon=True)
        self._thread.start()
        self._wake.set()  # fetch "latest" at once: a late joiner gets the current weights

    def _on_message(self, msg: Message) -> None:
        if msg.attachment is None and bytes(msg.payload[: len(CHUNK_MAGIC)]) == CHUNK_MAGIC:
            self._on_chunk(msg.payload)
        else:
            self._on_announce(msg, time.monotonic())

    def _on_announce(self, msg: Message, arrived: float | None = None) -> None:
        """An announcement, alone or as the attachment of an inline version's weights."""
        arrived = time.monotonic() if arrived is None else arrived
        inline = None
        try:
            if msg.attachment is not None:
                if bytes(msg.attachment[: len(INLINE_MAGIC)]) != INLINE_MAGIC:
                    raise WireError("bad_frame", "weights: an attachment that is no inline announcement")
                ann, inline = _parse_inline(msg.attachment, msg.payload)
            else:
                ann = decode(msg.payload, WeightsAnnouncement)
                _check_layout(ann)
                inline = memoryview(ann.data) if ann.data else None  # an older learner's inline form
        except WireError as exc:
            self._on_bad(exc.reason)
            log.warning("bad weights announcement: %s", exc)
            return
        with self._lock:
            pending = self._pending.version if self._pending else 0
        if ann.version <= max(self._have(), pending):
            return  # older than what this client has or is fetching
        if inline is not None:  # inline weights: no query at all
            try:
                for i, piece in enumerate(_pieces(ann, inline)):
                    self._verified(ann, i, piece)
                self._install(ann, inline, arrived)
            except WireError as exc:
                self._on_bad(exc.reason)
                log.warning("bad inline weights: %s", exc)
                return
            except ValueError as exc:  # length or checksum (already counted)
                log.warning("bad inline weights: %s", exc)
                return
            self.latest_announced = max(self.latest_announced, ann.version)
            self._heard = arrived  # a new version installed: no need to ask for the latest
            return
        self.latest_announced = max(self.latest_announced, ann.version)
        self._heard = arrived
        with self._lock:
            if self._assembly is not None:
                self._assembly.done.set()  # a waiting fetch of an older version stops waiting
            self._pending = ann
            self._assembly = _Assembly(ann, arrived, self._mapping)
        self._wake.set()

    def _on_chunk(self, payload: bytes) -> None:
        """A pushed chunk: kept if it belongs to the version being assembled and passes its
        checks (else counted and left to the query path)."""
        parsed = _parse_frame(payload)
        with self._lock:
            asm = self._assembly
        if parsed is None:
            self._on_bad("bad_frame")
            return
        version, index, crc, data = parsed
        if asm is None or version != asm.ann.version:
            return  # a version this client has skipped or not been announced: not an error
        try:
            self._verified(asm.ann, index, data, crc)
        except ValueError as exc:  # counted; the chunk is queried instead
            log.warning("bad pushed weights chunk: %s", exc)
            return
        with self._lock:  # (the fetch takes over the assembly once it stops waiting)
            if not asm.closed:
                asm.put(index, data)

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(QUIET_S)
            self._wake.clear()
            with self._lock:
                ann, self._pending = self._pending, None
            try:
                if ann is not None:
                    self._fetch(ann)
                elif self.version == 0 or time.monotonic() - self._heard >= QUIET_S:
                    # nothing announced lately (a late joiner, or announcements lost): ask
                    self._fetch(None)
            except WireError as exc:  # a bad announcement or bad weights from the queryable
                self._on_bad(exc.reason)
                log.warning("bad weights: %s", exc)
            except (BusError, ValueError) as exc:  # no reply yet, or a checksum (counted)
                log.debug("weights fetch failed: %s", exc)
                if ann is not None and ann.version == self.latest_announced:
                    self.latest_announced = self._have()  # never fetched: not a version to lag behind
            except Exception:  # never let the thread die: the actor would keep old weights for good
                self._on_bad("handler_error")
                log.exception("weights client: unexpected error")

    def _have(self) -> int:
        with self._lock:
            return self._ready[0] if self._ready else self.version

    def _fetch(self, ann: WeightsAnnouncement | None) -> None:
        t0 = time.monotonic()
        asm = None
        if ann is None:
            ann = decode(self.bus.request(self.bus.key("weights"), params={"version": "latest"}), WeightsAnnouncement)
            _check_layout(ann)  # (an announced one was checked on arrival)
        else:
            with self._lock:
                asm = self._assembly if self._assembly and self._assembly.ann.version == ann.version else None
            if asm is not None:  # the chunks pushed after the announcement
                t0 = asm.arrived
                asm.done.wait(push_wait_s(ann.nbytes))
                with self._lock:
                    asm.closed = True
                    if self._assembly is asm:
                        self._assembly = None
        if ann.version <= self._have():
            return
        asm = asm or _Assembly(ann, t0, self._mapping)
        missing = [i for i in range(ann.num_chunks) if i not in asm.have]
        if missing:
            self.queried_chunks += len(missing)
            replies = self.bus.request_many(
                self.bus.key("weights"), [{"version": str(ann.version), "chunk": str(i)} for i in missing]
            )
            for i, raw in zip(missing, replies):
                parsed = _parse_frame(raw)
                if parsed is None or parsed[0] != ann.version or parsed[1] != i:
                    self._on_bad("bad_frame")
                    raise ValueError(f"weights version {ann.version}: the reply for chunk {i} is not its frame")
                asm.put(i, self._verified(ann, i, parsed[3], parsed[2]))
        try:
            data = asm.data()
        except ValueError:
            self._on_bad("bad_checksum")
            raise
        self._install(ann, data, t0, asm.mapping)

    def _mapping(self, nbytes: int) -> mmap.mmap:
        """A mapping of ``nbytes`` for a chunked version: a spare one nothing refers to any
        more (its pages are already in memory), else a new one."""
        with self._spare_lock:
            for i, buf in enumerate(self._spares):
                if len(buf) == nbytes and _unreferenced(buf):
                    self.reused_mappings += 1
                    return self._spares.pop(i)
        return mmap.mmap(-1, nbytes)

    def _verified(self, ann: WeightsAnnouncement, index: int, data: memoryview, crc: int | None = None) -> memoryview:
        """``data`` if it is chunk ``index`` of ``ann`` by range, length and CRC-32 (``crc``,
        from its frame, and the announcement's if it lists one); else the failure is counted
        and raised as ValueError."""
        try:
            _check_chunk(ann, index, data, crc)
        except ValueError:
            self._on_bad("bad_checksum")
            raise
        return data

    def _install(self, ann: WeightsAnnouncement, data: memoryview, t0: float, mapping: mmap.mmap | None = None) -> None:
        """Decode one version (its chunks each already checked, and the announcement's layout)
        and make the arrays ready for :meth:`poll`; ``mapping`` holds ``data`` (a chunked
        version), kept for reuse once a newer version is installed."""
        if ann.version <= self._have():
            return
        arrays = check_arrays(data)  # every check; the views are made as the actor copies them in
        with self._lock:  # the other thread may have installed a newer version meanwhile
            if ann.version <= (self._ready[0] if self._ready else self.version):
                return
            self._ready = (ann.version, ann.stage, arrays, ann.learner_step)
            self.stage = ann.stage
            with self._spare_lock:
                if self._installed_map is not None:  # reused once the actor lets go of its arrays
                    self._spares = (self._spares + [self._installed_map])[-SPARE_MAPPINGS:]
                self._installed_map = mapping
        self._on_fetch(ann.version, time.monotonic() - t0, ann.nbytes)

    def poll(self) -> tuple[int, ArrayViews] | None:
        """A newer version's arrays if one was fetched since the last call (never blocks)."""
        with self._lock:
            ready, self._ready = self._ready, None
        if ready is None or ready[0] <= self.version:
            return None
        self.version, self.learner_step = ready[0], ready[3]
        return ready[0], ready[2]

    def close(self) -> None:
        self._stop.set()
        self._wake.set()


def _pieces(ann: WeightsAnnouncement, view: memoryview) -> list[memoryview]:
    """Inline weights cut as their chunks were checksummed."""
    return [view[i * ann.chunk_bytes : (i + 1) * ann.chunk_bytes] for i in range(ann.num_chunks)]


def _parse_frame(payload: bytes) -> tuple[int, int, int, memoryview] | None:
    """``(version, index, crc32, data)`` of a chunk frame (data a view, not a copy), None if it
    is not one."""
    if len(payload) < _HEAD or bytes(payload[: len(CHUNK_MAGIC)]) != CHUNK_MAGIC:
        return None
    view = memoryview(payload)
    return (
        int.from_bytes(view[4:12], "little"),
        int.from_bytes(view[12:16], "little"),
        int.from_bytes(view[16:20], "little"),
        view[_HEAD:],
    )


def _check_chunk(ann: WeightsAnnouncement, index: int, data: bytes | memoryview, crc: int | None = None) -> None:
    """Chunk ``index`` of ``ann``: in range, of the right length, with the CRC-32 of its frame
    (``crc``: over the frame's version, index and data) and the one the announcement lists
    for it (over the data; inline versions), whichever it has; at least one is needed."""
    last = ann.nbytes - ann.chunk_bytes * (ann.num_chunks - 1)
    ok = (
        0 <= index < ann.num_chunks
        and len(data) == (ann.chunk_bytes if index < ann.num_chunks - 1 else last)
        and (crc is not None or bool(ann.crc32))
    )
    if ok and crc is not None:
        ok = _frame_crc(ann.version, index, data) == crc
    if ok and ann.crc32:
        ok = index < len(ann.crc32) and zlib.crc32(data) == ann.crc32[index]
    if not ok:
        raise ValueError(
            f"weights version {ann.version}: chunk {index} of {ann.num_chunks} "
            f"fails its range, length or CRC-32 check"
        )


def _check_layout(ann: WeightsAnnouncement) -> None:
    """The announcement's numbers are sane and its chunk arithmetic consistent (else a
    WireError, counted): a forged one can neither stall a client nor make it hold much."""
    n, size, nbytes = ann.num_chunks, ann.chunk_bytes, ann.nbytes
    if not (
        0 < ann.version < 2**62
        and 0 <= nbytes <= MAX_WEIGHTS_BYTES
        and 1 <= size <= MAX_CHUNK_BYTES
        and 1 <= n <= 4096
        and len(ann.crc32) in (0, n)
        and size * (n - 1) < max(nbytes, 1) <= size * n
        and all(0 <= c < 2**32 for c in ann.crc32)
    ):
        raise WireError(
            "bad_params",
            f"weights version {ann.version}: {n} chunks of {size} bytes "
            f"({len(ann.crc32)} checksums) cannot hold {nbytes} bytes",
        )
