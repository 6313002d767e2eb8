"""Statistics of an evaluation (pure): Wilson intervals, bootstrap intervals, McNemar.

Every interval is 95 %. The bootstrap resamples with a fixed seed, so a summary is a
function of its rows only.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import stats as sps

Z95 = 1.959963984540054


def wilson(successes: int, n: int, z: float = Z95) -> dict[str, float | int | None]:
    """A success rate with its Wilson score interval.

    Rate with its Wilson score interval (a proportion's interval that stays in [0, 1]
    and is sane for small n and rates near 0 or 1).
    """
    if n == 0:
        return {"k": 0, "n": 0, "rate": None, "lo": None, "hi": None}
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return {
        "k": successes,
        "n": n,
        "rate": p,
        "lo": max(0.0, centre - half),
        "hi": min(1.0, centre + half),
    }


def bootstrap_mean(
    values: list[float], n_boot: int = 2000, seed: int = 0
) -> dict[str, float | int | None]:
    """Mean with a percentile bootstrap interval (n_boot resamples)."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"n": 0, "mean": None, "lo": None, "hi": None}
    if x.size == 1:
        return {"n": 1, "mean": float(x[0]), "lo": float(x[0]), "hi": float(x[0])}
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(n_boot, x.size))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return {"n": int(x.size), "mean": float(x.mean()), "lo": float(lo), "hi": float(hi)}


def mcnemar(a: list[bool], b: list[bool]) -> dict[str, float | int | None]:
    """Paired comparison of two success lists with the exact McNemar test.

    Paired comparison of two success lists (same scenes, same order): the discordant
    pairs b01 (a failed, b succeeded) and b10, and the exact two-sided McNemar p-value
    (binomial test of b10 against b01 + b10 at 1/2).
    """
    if len(a) != len(b):
        raise ValueError(f"paired lists differ in length: {len(a)} and {len(b)}")
    b10 = sum(1 for x, y in zip(a, b, strict=True) if x and not y)
    b01 = sum(1 for x, y in zip(a, b, strict=True) if y and not x)
    n = b10 + b01
    p = 1.0 if n == 0 else float(sps.binomtest(b10, n, 0.5).pvalue)
    return {"pairs": len(a), "a_only": b10, "b_only": b01, "p_value": p}


def paired_difference(
    a: list[float | None], b: list[float | None], seed: int = 0
) -> dict[str, Any]:
    """Mean of a - b over the pairs where both are finite, with its bootstrap interval."""
    d = [
        float(x) - float(y)
        for x, y in zip(a, b, strict=True)
        if x is not None and y is not None and math.isfinite(x) and math.isfinite(y)
    ]
    return bootstrap_mean(d, seed=seed)
