"""Reverb's rate limiter: MinSize plus SampleToInsertRatio, with bounded waits.

Let ``inserts`` and ``samples`` count items inserted and sampled so far, ``deletes``
the items evicted, ``size = inserts - deletes``, ``spi = samples_per_insert``,
``offset = min_size_to_sample * spi``, ``min_diff = offset - error_buffer`` and
``max_diff = offset + error_buffer``. With ``diff = inserts * spi - samples``:

* inserting ``k`` items may proceed iff
  ``size + k <= min_size_to_sample``  (always allowed while filling up), or
  ``(inserts + k) * spi - samples <= max_diff``;
* sampling ``n`` items may proceed iff
  ``size >= min_size_to_sample`` and ``inserts * spi - (samples + n) >= min_diff``.

With ``samples_per_insert=None`` inserts never block and sampling only needs
``size >= min_size_to_sample``. These are Reverb's ``CanInsert`` / ``CanSample``.

The limiter shares the table's :class:`threading.Condition`: the ``await_*`` methods
must be called with that condition's lock held; they wait on it (releasing the lock)
until the inequality holds, the timeout passes (:class:`RateLimited` or
:class:`NotReady`) or :meth:`RateLimiter.close` is called. Whoever changes the counters
(``on_insert`` / ``on_sample`` / ``on_delete``) notifies the condition.
"""

from __future__ import annotations

import threading
import time
from typing import Any


class NotReady(Exception):
    """A blocked insert or sample gave up.

    Attributes:
        reason: why, in words (``"below min size"``, ``"ratio"``, ``"closed"`` ...).
        side: ``"insert"`` or ``"sample"``.
        waited_s: how long the call waited before giving up.
    """

    def __init__(self, reason: str, side: str, waited_s: float) -> None:
        super().__init__(f"{side} not ready after {waited_s:.3f} s: {reason}")
        self.reason = reason
        self.side = side
        self.waited_s = waited_s


class RateLimited(NotReady):
    """A :class:`NotReady` caused by the samples-per-insert ratio (not by the min size)."""


_COUNTERS = ("inserts", "samples", "deletes", "insert_waits", "sample_waits", "insert_timeouts", "sample_timeouts")


class RateLimiter:
    """Blocks the side that runs ahead (see the module docstring for the inequalities).

    Usage (inside the table, lock held)::

        with cond:
            limiter.await_can_insert(timeout=1.0)   # may raise NotReady / RateLimited
            ...store the item...
            limiter.on_insert(1)
    """

    def __init__(
        self,
        min_size_to_sample: int,
        samples_per_insert: float | None,
        error_buffer: float,
        condition: threading.Condition | None = None,
    ) -> None:
        if min_size_to_sample < 1:
            raise ValueError(f"min_size_to_sample must be >= 1, got {min_size_to_sample}")
        if samples_per_insert is not None:
            if not samples_per_insert > 0:
                raise ValueError(f"samples_per_insert must be > 0, got {samples_per_insert}")
            if error_buffer < max(1.0, samples_per_insert):
                raise ValueError(f"error_buffer must be >= max(1, samples_per_insert), " f"got {error_buffer}")
        self.min_size_to_sample = int(min_size_to_sample)
        self.samples_per_insert = samples_per_insert
        self.error_buffer = float(error_buffer)
        offset = self.min_size_to_sample * (samples_per_insert or 0.0)
        self.min_diff = offset - self.error_buffer
        self.max_diff = offset + self.error_buffer
        self.cond = condition if condition is not None else threading.Condition()
        self.closed = False
        self.waiting = 0  # threads in cond.wait(): the counters' updates notify only when some are
        self.inserts = self.samples = self.deletes = 0
        self.insert_waits = self.sample_waits = 0
        self.insert_timeouts = self.sample_timeouts = 0
        self.wait_s = 0.0

    @property
    def size(self) -> int:
        return self.inserts - self.deletes

    def can_insert(self, k: int = 1) -> bool:
        if self.samples_per_insert is None or self.size + k <= self.min_size_to_sample:
            return True
        return (self.inserts + k) * self.samples_per_insert - self.samples <= self.max_diff

    def can_sample(self, n: int = 1) -> bool:
        if self.size < self.min_size_to_sample:
            return False
        if self.samples_per_insert is None:
            return True
        return self.inserts * self.samples_per_insert - (self.samples + n) >= self.min_diff

    def check_sample_size(self, n: int) -> None:
        """Refuse a batch that no number of inserts could ever allow (ValueError)."""
        if self.samples_per_insert is not None and n > 2 * self.error_buffer:
            raise ValueError(
                f"a batch of {n} can never be sampled with error_buffer="
                f"{self.error_buffer} (at most 2 * error_buffer per request)"
            )

    def _sample_reason(self, n: int) -> tuple[str, bool]:
        if self.size < self.min_size_to_sample:
            return f"below min size ({self.size} < {self.min_size_to_sample})", False
        return (
            f"ratio: sampling {n} would take inserts*spi - samples below "
            f"{self.min_diff:g} (inserts={self.inserts}, samples={self.samples})"
        ), True

    def _insert_reason(self, k: int) -> tuple[str, bool]:
        return (
            f"ratio: inserting {k} would take inserts*spi - samples above "
            f"{self.max_diff:g} (inserts={self.inserts}, samples={self.samples})"
        ), True

    def await_can_insert(self, timeout: float | None, k: int = 1) -> None:
        """Wait (lock held) until ``k`` inserts may proceed; None waits without bound."""
        self._await("insert", lambda: self.can_insert(k), lambda: self._insert_reason(k), timeout)

    def await_can_sample(self, timeout: float | None, n: int = 1) -> None:
        """Wait (lock held) until ``n`` samples may proceed; None waits without bound."""
        self.check_sample_size(n)
        self._await("sample", lambda: self.can_sample(n), lambda: self._sample_reason(n), timeout)

    def _await(self, side: str, ready: Any, reason: Any, timeout: float | None) -> None:
        if self.closed:
            raise NotReady("closed", side, 0.0)
        if ready():
            return
        setattr(self, f"{side}_waits", getattr(self, f"{side}_waits") + 1)
        start = time.monotonic()
        deadline = None if timeout is None else start + max(0.0, timeout)
        self.waiting += 1
        try:
            while not ready():
                if self.closed:
                    raise NotReady("closed", side, time.monotonic() - start)
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    setattr(self, f"{side}_timeouts", getattr(self, f"{side}_timeouts") + 1)
                    text, is_ratio = reason()
                    cls = RateLimited if is_ratio else NotReady
                    raise cls(text, side, time.monotonic() - start)
                self.cond.wait(remaining)
        finally:
            self.waiting -= 1
            self.wait_s += time.monotonic() - start

    def on_insert(self, k: int = 1) -> None:
        self.inserts += k
        if self.waiting:
            self.cond.notify_all()

    def on_sample(self, n: int = 1) -> None:
        self.samples += n
        if self.waiting:
            self.cond.notify_all()

    def on_delete(self, k: int = 1) -> None:
        self.deletes += k
        if self.waiting:
            self.cond.notify_all()

    def close(self) -> None:
        """Wake every waiter with ``NotReady("closed")``; later waits fail at once."""
        with self.cond:
            self.closed = True
            self.cond.notify_all()

    def state(self) -> dict[str, Any]:
        """The counters (for checkpoints and ``info()``)."""
        out: dict[str, Any] = {name: int(getattr(self, name)) for name in _COUNTERS}
        out["wait_s"] = float(self.wait_s)
        return out

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore counters saved by :meth:`state`."""
        for name in _COUNTERS:
            value = state[name]
            if not isinstance(value, int) or value < 0:
                raise ValueError(f"rate-limiter state {name} must be an int >= 0, got {value!r}")
            setattr(self, name, value)
        self.wait_s = float(state.get("wait_s", 0.0))
        if self.deletes > self.inserts:
            raise ValueError(f"rate-limiter state: deletes {self.deletes} > inserts {self.inserts}")
