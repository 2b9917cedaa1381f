"""Shared fixtures: a real redis-server and a real Zenoh router, each on a free port."""

from __future__ import annotations

import os
import signal
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest

from sag.ports import free_port, wait_port as _wait_port

os.environ.setdefault("OMP_NUM_THREADS", "1")


def wait_port(port: int, timeout: float = 10.0) -> None:
    if not _wait_port(port, timeout):
        raise TimeoutError(f"nothing listens on {port}")


class RedisProc:
    """A redis-server started by a test (free port, password, AOF in a temp dir)."""

    def __init__(self, workdir: Path, password: str = "test-secret") -> None:
        exe = shutil.which("redis-server")
        if exe is None:
            pytest.fail("redis-server is not installed (make installs it: apt-get install redis-server)")
        self.workdir, self.password, self.exe = workdir, password, exe
        self.port = free_port()
        self.proc: subprocess.Popen | None = None
        self.start()

    def start(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(
            [
                self.exe,
                "--port",
                str(self.port),
                "--bind",
                "127.0.0.1",
                "--dir",
                str(self.workdir),
                "--appendonly",
                "yes",
                "--save",
                "",
                "--requirepass",
                self.password,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        wait_port(self.port)

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(10)

    def config(self, **kw):
        from sag.config import RedisConfig

        return RedisConfig(host="127.0.0.1", port=self.port, password=self.password, **kw)


@pytest.fixture
def redis_server(tmp_path):
    r = RedisProc(tmp_path / "redis")
    yield r
    r.stop()


class Router:
    """A Zenoh router (the project's own, run from Python) on a free port."""

    def __init__(self) -> None:
        from sag.bus import run_router
        from sag.config import BusConfig

        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.cfg = BusConfig(connect=(self.endpoint,), listen=(self.endpoint,), connect_retry_s=10)
        self.stop_event = threading.Event()
        self.thread = threading.Thread(target=run_router, args=(self.cfg, self.stop_event), daemon=True)
        self.thread.start()
        wait_port(self.port)

    def close(self) -> None:
        self.stop_event.set()
        self.thread.join(10)


@pytest.fixture
def router():
    r = Router()
    yield r
    r.close()


@pytest.fixture
def make_bus(router):
    from sag.bus import Bus

    buses = []

    def make(role: str = "test", instance: str = "0", run_id: str = "t"):
        b = Bus(router.cfg, run_id, role, instance)
        buses.append(b)
        return b

    yield make
    for b in buses:
        b.close()


def wait_for(pred, timeout: float = 10.0, interval: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(interval)
    return pred()


def stop_cluster(up: subprocess.Popen, doc) -> None:
    """After a failure too: stop ``sag up`` gracefully, then kill what is left of every role
    (each runs in its own session, so the launcher's death alone would leave them running)."""
    if up.poll() is None:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(60)
            return  # a clean stop stops every role
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait()
    for pid in doc().get("pids", {}).values():
        try:
            os.killpg(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
