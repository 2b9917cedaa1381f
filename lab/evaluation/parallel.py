"""Run trials in spawned worker processes, in order of completion, with a progress bar."""

from __future__ import annotations

import multiprocessing as mp
import sys
import time
from typing import Any, Callable, Iterable


class Progress:
    """A one-line text progress bar on stderr (no dependency)."""

    def __init__(self, total: int, label: str, stream=None, width: int = 30) -> None:
        self.total, self.label, self.width = total, label, width
        self.stream = stream or sys.stderr
        self.done = 0
        self.t0 = time.monotonic()

    def update(self, n: int = 1, note: str = "") -> None:
        self.done += n
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(frac * self.width)
        el = time.monotonic() - self.t0
        eta = el / self.done * (self.total - self.done) if self.done else 0.0
        self.stream.write(
            f"\r{self.label} [{bar:<{self.width}}] {self.done}/{self.total} " f"{el:5.0f}s eta {eta:4.0f}s {note}"
        )
        if self.done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def run_parallel(
    fn: Callable[[Any], Any],
    jobs: Iterable[Any],
    workers: int,
    label: str,
    initializer: Callable | None = None,
    initargs: tuple = (),
    note: Callable[[list], str] | None = None,
    on_result: Callable[[Any], None] | None = None,
) -> list:
    """``[fn(job) for job in jobs]`` (in job order), over ``workers`` spawned processes.

    ``workers <= 1`` runs in this process (after calling ``initializer``).
    ``on_result`` sees each result as it arrives (e.g. to append it to a log file).
    """
    jobs = list(jobs)
    bar = Progress(len(jobs), label)
    results: list = []
    if workers <= 1:
        if initializer is not None:
            initializer(*initargs)
        for job in jobs:
            results.append(fn(job))
            if on_result is not None:
                on_result(results[-1])
            bar.update(note=note(results) if note else "")
        return results
    if initializer is not None:
        # fail here, with its error: a Pool whose initializer raises respawns its workers forever
        initializer(*initargs)
    ctx = mp.get_context("spawn")
    indexed: dict[int, Any] = {}
    with ctx.Pool(workers, initializer=initializer, initargs=initargs) as pool:
        for i, res in pool.imap_unordered(_Indexed(fn), list(enumerate(jobs))):
            indexed[i] = res
            if on_result is not None:
                on_result(res)
            bar.update(note=note(list(indexed.values())) if note else "")
    return [indexed[i] for i in range(len(jobs))]


class _Indexed:
    """Picklable wrapper: (i, job) -> (i, fn(job))."""

    def __init__(self, fn: Callable[[Any], Any]) -> None:
        self.fn = fn

    def __call__(self, item: tuple[int, Any]) -> tuple[int, Any]:
        i, job = item
        return i, self.fn(job)
