"""Fault in the ingest thread's heap before the first transition arrives.

Every item a filling table stores is new memory: the bytes Zenoh's sample is copied into
come from glibc's malloc, which takes fresh pages from the kernel, and the kernel faults each
4 KiB page in (and zeroes it) on the copy's first write. A 100 KB item costs its copy about
four times over that way (``sag bench replay`` shows the filling table's ingest behind the
full table's, whose evicted items' memory is reused).

:func:`reserve` does what the JVM's ``-XX:+AlwaysPreTouch`` does for its heap: it tunes glibc
so that freed memory stays in the heap (no trimming, no deleting a thread's heaps, items below
32 MiB from the heap rather than their own mapping), then allocates, touches and frees
``nbytes`` in the calling thread. glibc usually gives a thread an arena of its own (up to 8 per
core; a new thread may take over an exited one's), so the thread that will copy the items out
of Zenoh (the transitions subscription's) calls it, and restores the tables there first. The cost: the
process's resident memory is ``nbytes`` from the start and is never given back, which is what a
service with a byte budget holds anyway once its tables are full. :func:`tune` alone (which
``sag replay`` always applies) keeps what was freed without faulting anything in ahead.
"""

from __future__ import annotations

import ctypes
import functools
import logging
import threading
import time
from dataclasses import dataclass

log = logging.getLogger("sag.replay")

# mallopt parameters (malloc.h)
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
MMAP_THRESHOLD = 32 << 20  # glibc's largest (DEFAULT_MMAP_THRESHOLD_MAX on 64-bit)
TOP_PAD = 64 << 20  # >= a thread heap's size (HEAP_MAX_SIZE): glibc then never deletes one
TRIM_THRESHOLD = 2**31 - 1  # mallopt takes an int: the largest, so the heap top is kept
BLOCK = 1 << 20  # allocate in blocks below the mmap threshold, so they come from the heap


@dataclass(frozen=True)
class Reservation:
    """What :func:`reserve` did: ``nbytes`` faulted in (0 when skipped) in ``seconds`` on the
    thread called ``thread``; ``reason`` says why it was skipped or cut ("" when it reserved
    what was asked)."""

    nbytes: int
    seconds: float
    reason: str = ""
    thread: str = ""


@functools.lru_cache(maxsize=1)
def _libc() -> ctypes.CDLL | None:
    """This process's C library if it is glibc, else None (musl, macOS: mallopt's parameters
    differ). Found once, without ``ctypes.util.find_library`` (which runs ldconfig)."""
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version.restype = ctypes.c_char_p
        libc.gnu_get_libc_version()
    except (OSError, AttributeError):
        return None
    libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
    libc.free.restype, libc.free.argtypes = None, [ctypes.c_void_p]
    libc.memset.restype, libc.memset.argtypes = ctypes.c_void_p, [ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t]
    libc.mallopt.restype, libc.mallopt.argtypes = ctypes.c_int, [ctypes.c_int, ctypes.c_int]
    return libc


def available_bytes() -> int | None:
    """The memory this process can still take: MemAvailable of /proc/meminfo, or less where
    its cgroup (a container's limit) leaves less; None where neither says."""
    out = []
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    out.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    for limit, usage in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),  # cgroup v2
        ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes"),
    ):  # v1
        try:
            with open(limit) as f:
                cap = f.read().strip()
            with open(usage) as f:
                used = int(f.read().strip())
        except (OSError, ValueError):
            continue
        if cap.isdigit() and int(cap) < 1 << 60:  # "max" (v2) or a huge number (v1): no limit
            out.append(max(0, int(cap) - used))
        break
    return min(out) if out else None


def tune() -> bool:
    """Tell glibc's malloc to keep freed memory (no trimming, no deleting a thread's heaps)
    and to take blocks below 32 MiB from the heap: a 100 KB item freed (evicted, or a batch
    of samples dropped) then leaves pages the next one reuses, rather than pages handed back to
    the kernel and faulted in again. Process-wide; ``sag replay`` calls it at start. False
    (logged) where malloc is not glibc's or refuses."""
    global _tuned
    with _tune_lock:
        if _tuned:  # once: mallopt is not safe to call while other threads allocate
            return True
        libc = _libc()
        if libc is None:
            log.warning("malloc is not glibc's here: replay's heap is not tuned")
            return False
        for param, value in (
            (M_MMAP_THRESHOLD, MMAP_THRESHOLD),
            (M_TOP_PAD, TOP_PAD),
            (M_TRIM_THRESHOLD, TRIM_THRESHOLD),
        ):
            if libc.mallopt(param, value) != 1:
                log.warning("mallopt(%d, %d) refused: replay's heap is not tuned", param, value)
                return False
        _tuned = True
        return True


_tuned = False
_tune_lock = threading.Lock()


def reserve(nbytes: int, max_fraction: float = 0.5) -> Reservation:
    """Tune glibc's malloc to keep freed memory and fault in ``nbytes`` of the calling thread's
    heap (at most ``max_fraction`` of the memory available now). Never raises: where it cannot
    (not glibc, mallopt refused, no memory) it logs why and returns what it did."""
    if nbytes <= 0:
        return Reservation(0, 0.0, "nothing asked")
    libc = _libc()
    if libc is None:
        log.warning("replay.reserve_bytes: malloc is not glibc's here; nothing reserved")
        return Reservation(0, 0.0, "not glibc")
    reason = ""
    avail = available_bytes()
    if avail is not None and nbytes > max_fraction * avail:
        reason = f"cut to {max_fraction:.0%} of the {avail >> 20} MiB available"
        nbytes = int(max_fraction * avail)
    if not tune():
        return Reservation(0, 0.0, "mallopt refused")
    t0 = time.perf_counter()
    blocks, total = [], 0
    try:
        while total < nbytes:
            p = libc.malloc(BLOCK)
            if not p:
                reason = reason or f"malloc failed after {total >> 20} MiB"
                break
            blocks.append(p)
            libc.memset(p, 0, BLOCK)  # touch every page: the kernel faults them in now
            total += BLOCK
    finally:
        for p in blocks:
            libc.free(p)  # back to this thread's arena, which keeps them
    dt = time.perf_counter() - t0
    if reason:
        log.warning("replay.reserve_bytes: reserved %d MiB (%s)", total >> 20, reason)
    return Reservation(total, dt, reason, threading.current_thread().name)
