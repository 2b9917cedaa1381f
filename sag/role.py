"""The one role runner: what every role process does around its own work.

    with role_process(cfg, "replay") as rp:       # signals, metrics server, bus
        server = ReplayServer(cfg.replay, rp.bus, ReplayMetrics(rp.metrics), ...)
        rp.stop.wait()
        ...                                      # the role's own shutdown
    # then: metrics marked down and written to metrics.final_file, bus closed

SIGTERM and SIGINT set ``rp.stop``; the metrics server listens on ``metrics.port`` (0: the
role's default port, :data:`sag.metrics.DEFAULT_PORTS`; ``port`` overrides that default);
``bus=False`` for a role that speaks only to Redis (the labeler).
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator

from sag.bus import Bus
from sag.config import Config
from sag.metrics import Metrics


@dataclass
class RoleProcess:
    stop: threading.Event
    metrics: Metrics
    bus: Bus | None


@contextmanager
def role_process(
    cfg: Config, role: str, instance: str = "", bus: bool = True, default_port: int = 0, bus_instance: str = ""
) -> Iterator[RoleProcess]:
    """``instance`` names the process in its metrics, ``bus_instance`` (default: the same) on the
    bus (its liveliness token)."""
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    m = Metrics(role, instance=instance or "0")
    if cfg.metrics.enabled:
        m.serve(cfg.metrics.host, cfg.metrics.port or default_port)
    b = Bus(cfg.bus, cfg.run.run_id, role, bus_instance or instance or "0") if bus else None
    try:
        yield RoleProcess(stop, m, b)
    finally:
        m.set_down(cfg.metrics.final_file)  # after the role's own shutdown: its last counts are in
        if b is not None:
            b.close()
