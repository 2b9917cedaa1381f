"""Shared helpers of the benchmarks: argument parsing, an in-process router, tables, JSON.

Every benchmark measures its baseline in the same run (the machines are shared and
noisy) and reports the ratio; nothing here asserts on time.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import threading
import time
import uuid
from contextlib import contextmanager
from typing import Any, Iterator, Sequence

from sag.config import BusConfig
from sag.ports import free_port, wait_port

#: the CPU profile the benches run with (deploy/configs/cpu.yaml)
CPU_PROFILE = os.path.join(os.path.dirname(__file__), "..", "..", "deploy", "configs", "cpu.yaml")


def parser(name: str, description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"sag bench {name}", description=description)
    p.add_argument("--json", metavar="FILE", default="", help="also write the figures to FILE as JSON")
    p.add_argument("--quick", action="store_true", help="small sizes (the smoke test)")
    return p


def machine() -> dict[str, Any]:
    """nproc, CPU model and the date, for the record."""
    model = platform.processor() or ""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=5).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                model = line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "nproc": os.cpu_count() or 0,
        "cpu_model": model,
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "note": "shared machine, other jobs running: timings are noisy; compare ratios",
    }


@contextmanager
def router(process: bool = False) -> Iterator[BusConfig]:
    """Run a Zenoh router (sag.bus.run_router) on a free port; yield the BusConfig. In a thread
    of this process, or with ``process`` in a process of its own, as ``sag up`` runs it (then
    its Zenoh runtime shares no thread with the sessions of this process)."""
    from sag.bus import run_router

    port = free_port()
    ep = (f"tcp/127.0.0.1:{port}",)
    cfg = BusConfig(connect=ep, listen=ep, connect_retry_s=20.0, request_timeout_s=30.0)
    if process:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # zenoh's runtime does not survive fork
        stop: Any = ctx.Event()
        t: Any = ctx.Process(target=run_router, args=(cfg, stop), name="bench-router", daemon=True)
    else:
        stop = threading.Event()
        t = threading.Thread(target=run_router, args=(cfg, stop), name="bench-router", daemon=True)
    t.start()
    wait_port(port, 30)
    try:
        yield cfg
    finally:
        stop.set()
        t.join(timeout=5)
        if process and t.is_alive():
            t.kill()


def run_id() -> str:
    return "bench-" + uuid.uuid4().hex[:8]


def percentile(values: Sequence[float], q: float) -> float:
    """Nearest-rank percentile (q in [0, 100])."""
    if not values:
        return float("nan")
    s = sorted(values)
    k = max(0, min(len(s) - 1, int(round(q / 100.0 * len(s) + 0.5)) - 1))
    return float(s[k])


def median(values: Sequence[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def wait_until(pred, timeout: float, poll: float = 0.0005) -> bool:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(poll)
    return True


def fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v != v:
            return "n/a"
        a = abs(v)
        if a >= 1e5:
            return f"{v:,.0f}"
        if a >= 100:
            return f"{v:.1f}"
        if a >= 1:
            return f"{v:.2f}"
        return f"{v:.4f}"
    return str(v)


def print_table(title: str, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """Print (and return) a Markdown-style table."""
    cells = [[fmt(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(header)]
    lines = [
        f"\n## {title}",
        "| " + " | ".join(h.ljust(w) for h, w in zip(header, widths)) + " |",
        "| " + " | ".join("-" * w for w in widths) + " |",
    ]
    lines += ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |" for r in cells]
    text = "\n".join(lines)
    print(text, flush=True)
    return text


def target_row(name: str, measured: float, target: str, ok: bool, unit: str = "") -> list[Any]:
    return [name, measured, unit, target, "met" if ok else "MISSED"]


TARGET_HEADER = ("figure", "measured", "unit", "target", "status")


def finish(name: str, args: argparse.Namespace, result: dict[str, Any], argv: Sequence[str]) -> int:
    result = {
        "bench": name,
        "command": "sag bench " + name + (" " + " ".join(argv) if argv else ""),
        "quick": bool(args.quick),
        "machine": machine(),
        **result,
    }
    m = result["machine"]
    print(f"\nmachine: {m['nproc']} cores, {m['cpu_model']}, {m['date']} ({m['note']})")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2, sort_keys=True, default=float)
        print(f"figures written to {args.json}")
    return 0


def sized_transition_bytes(nbytes: int, seed: int = 0, primitive: str = "push", size: int = 224) -> bytes:
    """A real encoded TransitionMsg (sag.wire) of about ``nbytes`` bytes.

    The two states are real-shaped heightmaps; a fraction of their rows is random
    (incompressible colour, height and label noise), chosen so that the zstd-packed message is ``nbytes`` +- 3 %.
    """
    import numpy as np

    from sag.types import Action, State, Transition
    from sag.wire import encode, transition_to_msg

    rng = np.random.default_rng(seed)

    def state(frac: float) -> State:
        n = int(frac * size)
        color = np.zeros((size, size, 3), np.uint8)
        depth = np.zeros((size, size), np.float32)
        labels = np.zeros((size, size), np.int16)
        color[:n] = rng.integers(0, 256, (n, size, 3), dtype=np.uint8)
        depth[:n] = rng.random((n, size), dtype=np.float32) * 0.1
        labels[:n] = rng.integers(0, 2**15, (n, size), dtype=np.int16)
        mask = (labels > 0).astype(np.uint8)
        return State(color, depth, mask, mask.copy(), labels, rng.random((6, 2), dtype=np.float32))

    def build(frac: float) -> bytes:
        t = Transition(
            state(frac),
            Action(primitive, int(rng.integers(size)), int(rng.integers(size)), int(rng.integers(16))),
            0.5,
            state(frac),
            False,
            1,
            1,
            "bench",
            0,
            0,
        )
        return encode(transition_to_msg(t))

    frac = 0.5
    blob = build(frac)
    for _ in range(8):
        if abs(len(blob) - nbytes) <= 0.03 * nbytes:
            break
        frac = min(1.0, max(1.0 / size, frac * nbytes / max(len(blob), 1)))
        blob = build(frac)
    return blob
