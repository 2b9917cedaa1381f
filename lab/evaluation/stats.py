"""Binomial confidence intervals."""

from __future__ import annotations

import math

Z95 = 1.959963984540054  #: the two-sided 95 % normal quantile


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of ``k`` successes in ``n`` trials; ``(0, 1)`` when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    phat = k / n
    denom = 1.0 + z * z / n
    centre = (phat + z * z / (2 * n)) / denom
    half = z * math.sqrt(phat * (1 - phat) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exact ends: no rounding residue
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def rate(k: int, n: int) -> dict:
    """``{"k", "n", "rate", "ci95": [lo, hi]}`` for a JSON result."""
    lo, hi = wilson(k, n)
    return {"k": int(k), "n": int(n), "rate": (k / n) if n else 0.0, "ci95": [lo, hi]}


def fisher_greater(k1: int, n1: int, k2: int, n2: int) -> float:
    """One-sided Fisher exact test: P(a first group at least this much better | the margins).

    The p-value of "rate 1 > rate 2" for ``k1`` of ``n1`` against ``k2`` of ``n2``: the
    hypergeometric probability of ``k1`` or more of the ``k1 + k2`` successes falling in the
    first group (scipy.stats.fisher_exact(..., alternative="greater") gives the same).
    """
    if not (0 <= k1 <= n1 and 0 <= k2 <= n2):
        raise ValueError(f"need 0 <= k <= n, got {k1}/{n1}, {k2}/{n2}")
    total, succ = n1 + n2, k1 + k2
    denom = math.comb(total, succ)
    if denom == 0:
        return 1.0
    top = min(succ, n1)
    return min(1.0, sum(math.comb(n1, x) * math.comb(n2, succ - x) for x in range(k1, top + 1)) / denom)
