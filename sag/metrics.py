"""Prometheus metrics: every role serves its own registry over HTTP.

Names follow the ecosystem's conventions: ``sag_<role>_<what>_total`` for
counters, ``_seconds`` histograms, ``_bytes`` sizes.  Two metrics are common
to every role: ``sag_bad_messages_total{role,reason}`` (inputs rejected by the
wire format or a handler) and ``sag_role_up{role,instance}`` (1 while running); every
role also serves the standard ``process_*`` metrics (resident memory, CPU seconds, open
file descriptors, start time) that Prometheus' client libraries export.
"""

from __future__ import annotations

import logging
import os
import threading
from typing import Iterable

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    ProcessCollector,
    generate_latest,
    start_http_server,
)

log = logging.getLogger(__name__)

DEFAULT_PORTS = {"router": 9100, "replay": 9101, "learner": 9102, "labeler": 9103, "launcher": 9104, "actor": 9110}
LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)


class Metrics:
    """One role's metrics. Create metrics with :meth:`counter`, :meth:`gauge`, :meth:`histogram`.

    Usage::

        m = Metrics("replay", instance="0")
        inserts = m.counter("inserts_total", "Items inserted", ["table"])
        inserts.labels(table="push").inc()
        m.bad_message("bad_dtype")
        m.serve("127.0.0.1", 9101)
    """

    def __init__(self, role: str, instance: str = "0") -> None:
        self.role = role
        self.instance = instance
        self.registry = CollectorRegistry()
        self._lock = threading.Lock()
        self._bad = Counter(
            "sag_bad_messages_total",
            "Messages rejected as malformed or hostile",
            ["role", "reason"],
            registry=self.registry,
        )
        self._up = Gauge("sag_role_up", "1 while the role is running", ["role", "instance"], registry=self.registry)
        self._up.labels(role=role, instance=instance).set(1)
        ProcessCollector(registry=self.registry)  # process_resident_memory_bytes, ... (Linux /proc)
        self._server = None

    def _name(self, name: str) -> str:
        return f"sag_{self.role}_{name}"

    def counter(self, name: str, doc: str, labels: Iterable[str] = ()) -> Counter:
        return Counter(self._name(name), doc, list(labels), registry=self.registry)

    def gauge(self, name: str, doc: str, labels: Iterable[str] = ()) -> Gauge:
        return Gauge(self._name(name), doc, list(labels), registry=self.registry)

    def histogram(
        self, name: str, doc: str, labels: Iterable[str] = (), buckets: tuple[float, ...] = LATENCY_BUCKETS
    ) -> Histogram:
        return Histogram(self._name(name), doc, list(labels), buckets=buckets, registry=self.registry)

    def bad_message(self, reason: str) -> None:
        """Count one rejected input; ``reason`` is a short label (WireError.reason)."""
        self._bad.labels(role=self.role, reason=reason).inc()

    def set_down(self, final_file: str = "") -> None:
        """Mark the role down; with ``final_file``, write the final metrics there (atomically)."""
        self._up.labels(role=self.role, instance=self.instance).set(0)
        if final_file:
            tmp = f"{final_file}.tmp"
            try:
                with open(tmp, "wb") as f:
                    f.write(self.text())
                os.replace(tmp, final_file)
            except OSError as exc:
                log.warning("cannot write the final metrics to %s: %s", final_file, exc)

    def serve(self, host: str, port: int) -> int:
        """Serve ``/metrics`` on host:port (port 0 = the role's default); return the port."""
        if port == 0:
            port = DEFAULT_PORTS.get(self.role, 9199)
        self._server, _ = start_http_server(port, addr=host, registry=self.registry)
        log.info("metrics on http://%s:%d/metrics", host, port)
        return port

    def text(self) -> bytes:
        return generate_latest(self.registry)


def actor_port(index: int, base: int = 0) -> int:
    """The default metrics port of actor ``index``."""
    return (base or DEFAULT_PORTS["actor"]) + index


def scrape(url: str, timeout: float = 2.0) -> dict[str, float]:
    """Read a /metrics endpoint into {'name{labels}': value} (for tests and the launcher's summary)."""
    import urllib.request

    with urllib.request.urlopen(url, timeout=timeout) as resp:  # noqa: S310 - local endpoints only
        return parse_metrics(resp.read().decode())


def parse_metrics(text: str) -> dict[str, float]:
    """Prometheus text into {'name{labels}': value}, as :func:`scrape` returns it."""
    from prometheus_client.parser import text_string_to_metric_families

    out: dict[str, float] = {}
    for fam in text_string_to_metric_families(text):
        for s in fam.samples:
            labels = ",".join(f'{k}="{v}"' for k, v in sorted(s.labels.items()))
            out[f"{s.name}{{{labels}}}" if labels else s.name] = s.value
    return out


def total(samples: dict[str, float], name: str) -> float:
    """Sum every series of ``name`` in a :func:`scrape` result."""
    return sum(v for k, v in samples.items() if k == name or k.startswith(name + "{"))
