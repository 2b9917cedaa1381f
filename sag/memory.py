"""Memory growth of a process from RSS samples: the soak's and the history's one measure."""

from __future__ import annotations

import numpy as np


def rss_growth(
    samples: dict[str, list[tuple[float, int, int]]], warmup_s: float = 60.0
) -> tuple[dict[str, float | None], dict[str, float]]:
    """Per role: MB/h of its longest-lived pid (least-squares slope of RSS over time); the last RSS (MB).

    The first ``warmup_s`` of each process (imports, model, first batches) are left out: start-up is
    not growth. A slope over every sample is far less noisy than last minus first.
    """

    growth: dict[str, float | None] = {}
    last: dict[str, float] = {}
    for role, rows in samples.items():
        by_pid: dict[int, list[tuple[float, int]]] = {}
        seen: dict[int, float] = {}
        for t, pid, kb in rows:
            seen.setdefault(pid, t)
            if t - seen[pid] >= warmup_s:
                by_pid.setdefault(pid, []).append((t, kb))
        last[role] = rows[-1][2] / 1024
        if not by_pid:
            growth[role] = None
            continue
        best = max(by_pid.values(), key=lambda r: r[-1][0] - r[0][0])
        if len(best) < 3 or best[-1][0] - best[0][0] < 30:
            growth[role] = None
            continue
        t = np.array([r[0] for r in best]) / 3600.0
        mb = np.array([r[1] for r in best]) / 1024.0
        growth[role] = float(np.polyfit(t - t[0], mb, 1)[0])
    return growth, last


def growth_profile(rows: list[tuple[float, int, int]], warmup_s: float) -> dict[str, float | None]:
    """One role's memory over a run, from ``(t, life, RSS KB)`` samples (``life``: a pid, or
    any key that changes when the process restarts): of its longest life, without the first
    ``warmup_s``, the slope (``mb_per_h``), the slope over the second half (``late_mb_per_h``:
    near 0 for a process that has plateaued), the rise of the second half's peak over the
    first half's per hour (``peak_mb_per_h``: robust to a sawtooth), the mean and the peak (MB)."""
    if not rows:
        return {
            "mb_per_h": None,
            "late_mb_per_h": None,
            "peak_mb_per_h": None,
            "mean_mb": None,
            "peak_mb": None,
            "measured_s": 0.0,
            "lives": 0.0,
        }
    counts: dict[int, int] = {}
    for _, life, _ in rows:
        counts[life] = counts.get(life, 0) + 1
    best = max(counts, key=lambda k: counts[k])
    life = [r for r in rows if r[1] == best]
    measured = [r for r in life if r[0] - life[0][0] >= warmup_s]
    growth = rss_growth({"r": measured}, 0.0)[0]["r"] if measured else None  # the same life as below
    late = peak_growth = None
    if len(measured) >= 6:
        mid = (measured[0][0] + measured[-1][0]) / 2
        late = rss_growth({"r": [r for r in measured if r[0] >= mid]}, 0.0)[0]["r"]
        # a sawtooth (an allocator keeping freed blocks for a while) makes slopes noisy; its
        # peaks are not: how much higher the second half's peak is, per hour of half
        first, second = [r[2] for r in measured if r[0] < mid], [r[2] for r in measured if r[0] >= mid]
        if first and second:
            peak_growth = (max(second) - max(first)) / 1024 / ((measured[-1][0] - measured[0][0]) / 2 / 3600)
    return {
        "mb_per_h": growth,
        "late_mb_per_h": late,
        "peak_mb_per_h": peak_growth,
        "mean_mb": sum(r[2] for r in measured) / len(measured) / 1024 if measured else None,
        "peak_mb": max(r[2] for r in measured) / 1024 if measured else None,
        "measured_s": measured[-1][0] - measured[0][0] if measured else 0.0,
        "lives": float(len(counts)),
    }


def peak_pct(prof: dict[str, float | None]) -> float | None:
    """``peak_mb_per_h`` as a percentage of the peak (the memory target: under 5 % per hour)."""
    g, peak = prof.get("peak_mb_per_h"), prof.get("peak_mb")
    return None if g is None or not peak else 100.0 * g / peak
