"""Paired statistics of closed-loop success: two methods evaluated on the same episodes.

Each episode is a pair ``(a_i, b_i)`` of outcomes (success or not) of method A and method B
started from the same initial state (same episode seed, same training seed). The tests here
use only those pairs:

* :func:`paired_bootstrap`: a percentile interval of ``mean(a) - mean(b)`` from resampling
  whole pairs with replacement (seeded, so a report is reproducible);
* :func:`mcnemar_exact`: McNemar's exact test. Only discordant pairs carry information: under
  the null hypothesis (equal success probability) a discordant pair is A-only or B-only with
  probability 1/2 each, so the count of A-only pairs among the ``n`` discordant ones is
  Binomial(n, 1/2); the two-sided p is twice the smaller tail, capped at 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from lpsdata.errors import LpsError


def _pairs(a: Sequence[bool], b: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if a.shape != b.shape or a.ndim != 1:
        raise LpsError(f"paired outcomes must be two 1-D sequences of the same length, got {a.shape} and {b.shape}")
    if len(a) == 0:
        raise LpsError("paired outcomes: no episodes")
    return a, b


def binom_cdf_half(k: int, n: int) -> float:
    """P(X <= k) for X ~ Binomial(n, 1/2), exact (integer arithmetic)."""
    if k < 0:
        return 0.0
    if k >= n:
        return 1.0
    return sum(math.comb(n, i) for i in range(k + 1)) / 2**n


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> dict[str, Any]:
    """McNemar's exact two-sided test on paired outcomes.

    Returns ``{"a_only", "b_only", "both", "neither", "p"}``; ``p`` is 1 when no pair is discordant."""
    a, b = _pairs(a, b)
    a_only, b_only = int((a & ~b).sum()), int((~a & b).sum())
    n = a_only + b_only
    p = 1.0 if n == 0 else min(1.0, 2 * binom_cdf_half(min(a_only, b_only), n))
    return {"a_only": a_only, "b_only": b_only, "both": int((a & b).sum()), "neither": int((~a & ~b).sum()), "p": p}


def bootstrap_mean(d: Sequence[float], resamples: int = 10000, level: float = 0.95, seed: int = 0) -> dict[str, Any]:
    """Percentile bootstrap interval of the mean of paired differences ``d`` (one per pair),
    resampling the pairs with replacement. Returns ``{"diff", "low", "high", "level",
    "resamples", "seed"}``."""
    d = np.asarray(d, dtype=np.float64)
    if d.ndim != 1 or len(d) == 0:
        raise LpsError(f"bootstrap: paired differences must be a non-empty 1-D sequence, got shape {d.shape}")
    if resamples < 1:
        raise LpsError(f"bootstrap resamples must be >= 1, got {resamples}")
    if not 0 < level < 1:
        raise LpsError(f"bootstrap level must be in (0, 1), got {level}")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(d), size=(resamples, len(d)))
    means = d[idx].mean(axis=1)
    tail = (1 - level) / 2
    low, high = np.quantile(means, [tail, 1 - tail])
    return {"diff": float(d.mean()), "low": float(low), "high": float(high), "level": level,
            "resamples": resamples, "seed": seed}


def paired_bootstrap(a: Sequence[bool], b: Sequence[bool], resamples: int = 10000, level: float = 0.95,
                     seed: int = 0) -> dict[str, Any]:
    """Percentile bootstrap interval of the success difference ``mean(a) - mean(b)``,
    resampling the pairs with replacement (:func:`bootstrap_mean` of the per-pair differences)."""
    a, b = _pairs(a, b)
    return bootstrap_mean(a.astype(np.float64) - b.astype(np.float64), resamples, level, seed)


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and population standard deviation (ddof 0, as the paper's ± over seeds)."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        raise LpsError("mean_std of no values")
    return float(v.mean()), float(v.std())


def steps_to_success(successes: Sequence[bool], lengths: Sequence[int]) -> dict[str, Any]:
    """Mean and median episode length over the successful episodes (``None`` when none succeeded)."""
    s = np.asarray(successes, dtype=bool)
    n = np.asarray(lengths, dtype=np.float64)
    if s.shape != n.shape:
        raise LpsError(f"successes and lengths differ in length: {s.shape} vs {n.shape}")
    if not s.any():
        return {"mean": None, "median": None, "n": 0}
    return {"mean": float(n[s].mean()), "median": float(np.median(n[s])), "n": int(s.sum())}
