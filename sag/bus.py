"""The transport: the only module that imports zenoh.

Roles get a :class:`Bus` and use ``publisher``/``publish``, ``subscribe``,
``serve``, ``request`` and liveliness (``declare_alive``/``alive``); they never
see a zenoh session.  Every key lives under ``sag/<run_id>/`` (see
:data:`KEYS`).  Data is published with BLOCK congestion control (a slow
subscriber slows the publisher instead of losing messages).  Handlers run on
the bus's own threads, never on zenoh's callback thread, so a handler may
block or call the bus again.

``run_router`` runs a Zenoh router from Python (no zenohd needed).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterable

import zenoh

from sag.config import BusConfig

log = logging.getLogger(__name__)

#: key expressions, relative to ``sag/<run_id>/``
KEYS = {
    "transitions": "transitions/{actor}",  # actors publish TransitionMsg
    "sample": "replay/sample/{table}",  # replay answers SampleRequest with SampleBatch
    "priorities": "replay/priorities/{table}",  # learner publishes PriorityUpdate
    "replay_info": "replay/info",  # replay answers with a Heartbeat of its counters
    "flow": "replay/flow",  # replay publishes FlowControl (tables refusing inserts)
    "weights_announce": "weights/announce",  # learner publishes WeightsAnnouncement, then its chunk frames
    "weights": "weights/data",  # learner answers ?version=V&chunk=I with a chunk frame
    "heartbeat": "heartbeat/{role}/{instance}",  # every role publishes Heartbeat
    "alive": "alive/{role}/{instance}",  # liveliness tokens
    "control": "control/{role}",  # launcher -> role commands (JSON)
}


class BusError(RuntimeError):
    """A request failed: timeout, no responder, or an error reply."""


@dataclass
class Message:
    """What a subscriber or a queryable handler receives."""

    key: str
    payload: bytes
    params: dict[str, str]
    attachment: bytes | None = None  # a sample's attachment (None for a query's message)


def _session_config(cfg: BusConfig, mode: str, endpoints: Iterable[str], listen: bool) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(bool(cfg.shared_memory)))
    # DROP publishers (the pushed weight chunks) of multi-MB messages over TCP: a fragmented
    # message waits this long for queue room before it is dropped (Zenoh's default, 50 ms, lost
    # most pushed 4 MiB chunks on the way to 4 actors; the client then queried them)
    conf.insert_json5(
        "transport/link/tx/queue/congestion_control/drop/max_wait_before_drop_fragments",
        json.dumps(int(cfg.drop_fragments_wait_s * 1e6)),
    )
    # ... and a message's first fragment (or a whole small one) this long (Zenoh's 1 ms lost a
    # pushed 1 MiB chunk now and then)
    conf.insert_json5(
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop", json.dumps(int(cfg.drop_wait_s * 1e6))
    )
    conf.insert_json5("transport/link/tx/queue/size/data", "16")  # batches of 64 KB (Zenoh's default: 2)
    conf.insert_json5("listen/endpoints" if listen else "connect/endpoints", json.dumps(list(endpoints)))
    if not listen:
        # keep trying to reach the router forever once connected (router restarts)
        conf.insert_json5("connect/timeout_ms", json.dumps(-1 if mode == "peer" else 0))
    if cfg.user and not listen:
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": cfg.user, "password": cfg.password}))
    return conf


def open_session(cfg: BusConfig, retry_s: float | None = None) -> zenoh.Session:
    """Open a client/peer session, retrying for ``retry_s`` while the router is not up."""
    deadline = time.monotonic() + (cfg.connect_retry_s if retry_s is None else retry_s)
    delay = 0.2
    while True:
        try:
            return zenoh.open(_session_config(cfg, cfg.mode, cfg.connect, listen=False))
        except Exception as exc:  # zenoh raises ZError
            if time.monotonic() > deadline:
                raise BusError(f"cannot reach the Zenoh router at {list(cfg.connect)}: {exc}") from exc
            log.warning("router %s not reachable (%s); retrying in %.1fs", list(cfg.connect), exc, delay)
            time.sleep(delay)
            delay = min(delay * 2, 5.0)


def _selector(key: str, params: dict[str, str] | None) -> str:
    """``key?k1=v1;k2=v2``: a Zenoh selector."""
    return key + ("?" + ";".join(f"{k}={v}" for k, v in params.items()) if params else "")


def _message(sample: object) -> Message:
    """A Zenoh sample as a Message: its bytes copied out, its attachment too."""
    att = sample.attachment
    return Message(str(sample.key_expr), sample.payload.to_bytes(), {}, None if att is None else att.to_bytes())


class Subscription:
    """A subscriber whose handler runs on its own thread."""

    def __init__(
        self,
        sub: object,
        handler: Callable,
        name: str,
        raw: bool = False,
        batch: int = 0,
        on_start: Callable[[], object] | None = None,
    ) -> None:
        self._sub = sub
        self._on_start = on_start
        self._raw = raw
        self._batch = batch
        self._handler = handler
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._stopped = threading.Event()
        self._thread.start()

    def _run(self) -> None:
        if self._on_start is not None:
            try:
                self._on_start()
            except Exception:
                log.exception("subscriber start hook failed on %s", self._thread.name)
        while not self._stopped.is_set():
            try:
                sample = self._sub.recv()
            except Exception:  # the channel is closed when the subscriber is undeclared
                return
            try:
                if self._batch:
                    self._handler(self._drain(sample))
                elif self._raw:
                    self._handler(sample)
                else:
                    self._handler(_message(sample))
            except Exception:
                log.exception("subscriber handler failed on %s", self._thread.name)

    def _drain(self, first: object) -> list[Message]:
        """``first`` and the samples already queued behind it (at most ``batch``), as Messages
        with their attachments."""
        samples = [first]
        while len(samples) < self._batch:
            try:
                s = self._sub.try_recv()
            except Exception:
                break
            if s is None:
                break
            samples.append(s)
        return [_message(s) for s in samples]

    def close(self) -> None:
        self._stopped.set()
        try:
            self._sub.undeclare()
        except Exception:
            pass


class Put:
    """``put(data, attachment=None)`` on one declared publisher; ``matching()`` says whether a
    subscriber is reachable (False while the router is down or no one subscribes)."""

    def __init__(self, pub: object) -> None:
        self._pub = pub

    def __call__(self, data: bytes, attachment: bytes | None = None) -> None:
        self._pub.put(data, attachment=attachment)

    def matching(self) -> bool:
        try:
            return bool(self._pub.matching_status.matching)
        except Exception:  # unknown (closed session): do not hold anyone back
            return True


class Service:
    """A queryable whose handler returns the reply bytes, or a list of them (one reply each,
    read with :meth:`Bus.request_parts`), or raises BusError to reply an error."""

    def __init__(
        self, qable: object, handler: Callable[[Message], bytes | list[bytes] | None], name: str, workers: int = 1
    ) -> None:
        self._q = qable
        self._handler = handler
        self._threads = [threading.Thread(target=self._run, name=f"{name}-{i}", daemon=True) for i in range(workers)]
        for t in self._threads:
            t.start()

    def _run(self) -> None:
        while True:
            try:
                query = self._q.recv()
            except Exception:
                return
            with query:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                msg = Message(str(query.key_expr), payload, dict(query.parameters))
                try:
                    out = self._handler(msg)
                    for part in [] if out is None else out if isinstance(out, list) else [out]:
                        query.reply(query.key_expr, part)
                except BusError as exc:
                    query.reply_err(str(exc).encode())
                except Exception as exc:
                    log.exception("service handler failed on %s", msg.key)
                    query.reply_err(f"internal error: {type(exc).__name__}".encode())

    def close(self) -> None:
        try:
            self._q.undeclare()
        except Exception:
            pass


class Bus:
    """A role's handle on the transport.

    Usage::

        bus = Bus(cfg.bus, run_id="demo", role="actor", instance="0")
        pub = bus.publisher(bus.key("transitions", actor="0"))
        pub(encode(msg))
        bus.subscribe(bus.key("weights_announce"), on_announce)
        reply = bus.request(bus.key("weights"), params={"version": "3", "chunk": "0"})
        bus.close()
    """

    def __init__(
        self, cfg: BusConfig, run_id: str, role: str, instance: str = "0", session: zenoh.Session | None = None
    ) -> None:
        self.cfg = cfg
        self.run_id = run_id
        self.role = role
        self.instance = instance
        self._session = session or open_session(cfg)
        self._closables: list[object] = []
        self._token = self._session.liveliness().declare_token(self.key("alive", role=role, instance=instance))

    # ------------------------------------------------------------ keys
    def key(self, name: str, **parts: str) -> str:
        """The full key expression ``sag/<run_id>/...`` of one of :data:`KEYS`."""
        return f"sag/{self.run_id}/" + KEYS[name].format(**parts)

    # ------------------------------------------------------------ pub/sub
    def publisher(self, key: str, reliable: bool = True) -> "Put":
        """Return ``put(bytes, attachment=None)`` for one key (BLOCK congestion control when
        reliable); the attachment (small bytes) travels beside the payload."""
        cc = zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
        pub = self._session.declare_publisher(key, congestion_control=cc)
        self._closables.append(pub)
        return Put(pub)

    def publish(self, key: str, data: bytes, reliable: bool = True) -> None:
        cc = zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
        self._session.put(key, data, congestion_control=cc)

    def subscribe(
        self,
        key: str,
        handler: Callable,
        queue_size: int = 256,
        batch: int = 0,
        on_start: Callable[[], object] | None = None,
    ) -> Subscription:
        """Call ``handler(Message)`` on a bus thread for every sample on ``key`` (a key expression).

        ``batch`` > 0: call ``handler(list[Message])`` with every sample already waiting (at most
        ``batch``): a busy subscriber pays its per-call costs once per batch. Messages carry the
        samples' attachments either way.
        ``on_start()`` runs first on that thread (samples queue meanwhile, up to ``queue_size``).
        """
        sub = self._session.declare_subscriber(key, zenoh.handlers.FifoChannel(queue_size))
        s = Subscription(sub, handler, f"sub:{key}", batch=batch, on_start=on_start)
        self._closables.append(s)
        return s

    # ------------------------------------------------------------ query/reply
    def serve(
        self, key: str, handler: Callable[[Message], bytes | list[bytes] | None], workers: int = 1, queue_size: int = 64
    ) -> Service:
        """Answer queries on ``key``; ``handler`` returns the reply payload."""
        q = self._session.declare_queryable(key, zenoh.handlers.FifoChannel(queue_size))
        s = Service(q, handler, f"srv:{key}", workers)
        self._closables.append(s)
        return s

    def request(
        self, key: str, payload: bytes | None = None, params: dict[str, str] | None = None, timeout: float | None = None
    ) -> bytes:
        """Send a query and return the first successful reply's payload."""
        return self.request_many(key, [params or {}], payload=payload, timeout=timeout)[0]

    def request_many(
        self, key: str, params_list: list[dict[str, str]], payload: bytes | None = None, timeout: float | None = None
    ) -> list[bytes]:
        """Send one query per ``params`` at once (they travel in parallel); replies in order.

        Raises BusError if any of them gets no successful reply.
        """
        timeout = self.cfg.request_timeout_s if timeout is None else timeout
        selectors = [_selector(key, params) for params in params_list]
        try:
            pending = [
                self._session.get(sel, payload=payload, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE)
                for sel in selectors
            ]
        except zenoh.ZError as exc:  # e.g. "session closed" while the role stops
            raise BusError(f"request {selectors[0]}: {exc}") from exc
        return [self._first_ok(sel, replies, timeout) for sel, replies in zip(selectors, pending)]

    def request_parts(
        self,
        key: str,
        payload: bytes | None = None,
        params: dict[str, str] | None = None,
        timeout: float | None = None,
        max_parts: int = 1024,
    ) -> list[bytes]:
        """Send one query and return the payloads of all its replies, in arrival order (a
        service that answers in parts). Raises BusError on an error reply, on no reply, or on
        more than ``max_parts`` replies."""
        timeout = self.cfg.request_timeout_s if timeout is None else timeout
        sel = _selector(key, params)
        parts: list[bytes] = []
        try:
            for reply in self._session.get(
                sel, payload=payload, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE
            ):
                if reply.ok is None:
                    raise BusError(f"request {sel}: " + reply.err.payload.to_bytes().decode(errors="replace"))
                parts.append(reply.ok.payload.to_bytes())
                if len(parts) > max_parts:
                    raise BusError(f"request {sel}: more than {max_parts} replies")
        except zenoh.ZError as exc:
            raise BusError(f"request {sel}: {exc}") from exc
        if not parts:
            raise BusError(f"request {sel}: no reply in {timeout}s")
        return parts

    @staticmethod
    def _first_ok(selector: str, replies: Iterable, timeout: float) -> bytes:
        errors = []
        try:
            for reply in replies:
                if reply.ok is not None:
                    return reply.ok.payload.to_bytes()
                errors.append(reply.err.payload.to_bytes().decode(errors="replace"))
        except zenoh.ZError as exc:
            raise BusError(f"request {selector}: {exc}") from exc
        raise BusError(f"request {selector}: " + ("; ".join(errors) if errors else f"no reply in {timeout}s"))

    # ------------------------------------------------------------ liveliness
    def alive(self, role: str = "*", timeout: float = 1.0) -> set[tuple[str, str]]:
        """Who holds a liveliness token now, as (role, instance) pairs."""
        out = set()
        for reply in self._session.liveliness().get(self.key("alive", role=role, instance="*"), timeout=timeout):
            if reply.ok is not None:
                parts = str(reply.ok.key_expr).split("/")
                out.add((parts[-2], parts[-1]))
        return out

    def watch_alive(self, handler: Callable[[str, str, bool], None]) -> Subscription:
        """Call ``handler(role, instance, alive)`` on joins and leaves (with history)."""
        sub = self._session.liveliness().declare_subscriber(
            self.key("alive", role="*", instance="*"), zenoh.handlers.FifoChannel(256), history=True
        )

        def on_sample(sample: object) -> None:
            parts = str(sample.key_expr).split("/")
            handler(parts[-2], parts[-1], sample.kind == zenoh.SampleKind.PUT)

        s = Subscription(sub, on_sample, "alive-watch", raw=True)
        self._closables.append(s)
        return s

    def close(self) -> None:
        for c in reversed(self._closables):
            try:
                (getattr(c, "close", None) or c.undeclare)()
            except Exception:
                pass
        try:
            self._token.undeclare()
        except Exception:
            pass
        self._session.close()


def run_router(cfg: BusConfig, stop: threading.Event, auth_file: str = "", acl_file: str = "") -> None:
    """Run a Zenoh router on ``cfg.listen`` until ``stop`` is set.

    ``auth_file``: a user:password dictionary (``transport/auth/usrpwd/dictionary_file``);
    ``acl_file``: a JSON5 file holding an ``access_control`` section (see deploy/zenoh/).
    """
    conf = _session_config(cfg, "router", cfg.listen, listen=True)
    if auth_file:
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(auth_file))
    if acl_file:
        with open(acl_file) as fh:
            conf.insert_json5("access_control", fh.read())
    session = zenoh.open(conf)
    log.info("zenoh router listening on %s", list(cfg.listen))
    try:
        while not stop.wait(0.5):
            pass
    finally:
        session.close()


def channel() -> "queue.Queue[object]":
    """A bounded hand-off queue for moving work off bus threads."""
    return queue.Queue(maxsize=1024)
