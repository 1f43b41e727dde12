"""Aggregation over episodes and paired comparisons between arms.

* :func:`wilson_interval` -- collision (or arrival) rate with a Wilson score interval.
* :func:`bootstrap_mean` -- mean with a bootstrap interval (``scipy.stats.bootstrap``, BCa).
* :func:`hierarchical_bootstrap_mean` -- for PPO arms: resample training seeds, then episodes within each seed.
* :func:`mcnemar` -- exact McNemar test on paired binary outcomes (same evaluation seeds in both arms).
* :func:`wilcoxon` -- Wilcoxon signed-rank test on paired continuous outcomes.
* :func:`holm` -- Holm-Bonferroni adjustment of a family of p-values.

All take plain sequences and return plain Python floats / dicts; bad input raises ``ValueError``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import stats


def _as_1d(name: str, x, dtype=float) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} cannot be read as a 1-D array: {exc}") from None
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {a.shape}")
    if dtype is float and not np.all(np.isfinite(a)):
        i = int(np.flatnonzero(~np.isfinite(a))[0])
        raise ValueError(f"{name}[{i}] = {a[i]!r} is not a finite number")
    return a


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion ``successes / n``.

    With 0 successes the upper bound is ``z^2 / (n + z^2)`` (about 3.8 / n at 95 %).
    """
    if int(n) != n or n <= 0:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if int(successes) != successes or not 0 <= successes <= n:
        raise ValueError(f"successes must be an integer in [0, n={n}], got {successes!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    z = stats.norm.ppf(0.5 + confidence / 2)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def rate(outcomes: Sequence[bool], confidence: float = 0.95) -> dict:
    """Rate of True outcomes with its Wilson interval: ``{"rate", "lo", "hi", "k", "n"}``."""
    a = _as_1d("outcomes", outcomes, dtype=bool)
    if a.size == 0:
        raise ValueError("outcomes is empty: a rate needs at least one episode")
    k = int(a.sum())
    lo, hi = wilson_interval(k, a.size, confidence)
    return {"rate": k / a.size, "lo": lo, "hi": hi, "k": k, "n": int(a.size)}


def bootstrap_mean(
    x: Sequence[float], confidence: float = 0.95, n_resamples: int = 2000, seed: int = 0
) -> dict:
    """Mean of ``x`` with a BCa bootstrap interval (``scipy.stats.bootstrap``): ``{"mean", "lo", "hi", "n"}``.

    A constant sample (or a single value) has the degenerate interval ``[mean, mean]``.
    """
    a = _as_1d("x", x)
    if a.size == 0:
        raise ValueError("x is empty: a mean needs at least one value")
    m = float(a.mean())
    if a.size < 2 or np.all(a == a[0]):
        return {"mean": m, "lo": m, "hi": m, "n": int(a.size)}
    res = stats.bootstrap(
        (a,), np.mean, confidence_level=confidence, n_resamples=n_resamples, method="BCa",
        rng=np.random.default_rng(seed),
    )
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not (np.isfinite(lo) and np.isfinite(hi)):  # BCa can fail on near-degenerate samples
        res = stats.bootstrap(
            (a,), np.mean, confidence_level=confidence, n_resamples=n_resamples, method="percentile",
            rng=np.random.default_rng(seed),
        )
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return {"mean": m, "lo": lo, "hi": hi, "n": int(a.size)}


def hierarchical_bootstrap_mean(
    groups: Sequence[Sequence[float]], confidence: float = 0.95, n_resamples: int = 2000, seed: int = 0
) -> dict:
    """Mean over groups (e.g. PPO training seeds) of the per-group means, with a two-level percentile bootstrap.

    Each resample draws the groups with replacement, then the values within each drawn group with replacement.
    Returns ``{"mean", "lo", "hi", "n_groups", "n"}``.
    """
    arrays = [_as_1d(f"groups[{i}]", g) for i, g in enumerate(groups)]
    if not arrays:
        raise ValueError("groups is empty")
    for i, a in enumerate(arrays):
        if a.size == 0:
            raise ValueError(f"groups[{i}] is empty")
    rng = np.random.default_rng(seed)
    mean = float(np.mean([a.mean() for a in arrays]))
    n_g = len(arrays)
    boots = np.empty(n_resamples)
    for r in range(n_resamples):
        pick = rng.integers(0, n_g, n_g)
        boots[r] = np.mean([arrays[g][rng.integers(0, arrays[g].size, arrays[g].size)].mean() for g in pick])
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(boots, [alpha, 1 - alpha])
    return {"mean": mean, "lo": float(lo), "hi": float(hi), "n_groups": n_g, "n": int(sum(a.size for a in arrays))}


def mcnemar(a: Sequence[bool], b: Sequence[bool]) -> dict:
    """Exact McNemar test for paired binary outcomes ``a[i]``, ``b[i]`` (same evaluation seed ``i``).

    Returns ``{"a_only", "b_only", "p"}``: discordant counts and the two-sided exact binomial p-value
    (1.0 when there is no discordant pair).
    """
    x = _as_1d("a", a, dtype=bool)
    y = _as_1d("b", b, dtype=bool)
    if x.shape != y.shape:
        raise ValueError(f"paired outcomes need equal lengths, got {x.size} and {y.size}")
    n01 = int(np.sum(x & ~y))
    n10 = int(np.sum(~x & y))
    p = 1.0 if n01 + n10 == 0 else float(stats.binomtest(n01, n01 + n10, 0.5).pvalue)
    return {"a_only": n01, "b_only": n10, "p": min(1.0, p)}


def wilcoxon(a: Sequence[float], b: Sequence[float]) -> dict:
    """Wilcoxon signed-rank test on paired values ``a[i] - b[i]``: ``{"median_diff", "n_nonzero", "p"}``.

    Zero differences are dropped (``zero_method="wilcox"``); with no non-zero difference p is 1.0.
    """
    x = _as_1d("a", a)
    y = _as_1d("b", b)
    if x.shape != y.shape:
        raise ValueError(f"paired values need equal lengths, got {x.size} and {y.size}")
    d = x - y
    nz = int(np.sum(d != 0))
    med = float(np.median(d)) if d.size else 0.0
    if nz == 0:
        return {"median_diff": med, "n_nonzero": 0, "p": 1.0}
    p = float(stats.wilcoxon(x, y, zero_method="wilcox").pvalue)
    return {"median_diff": med, "n_nonzero": nz, "p": p}


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values, in the input order."""
    p = _as_1d("pvalues", pvalues)
    if np.any((p < 0) | (p > 1)):
        i = int(np.flatnonzero((p < 0) | (p > 1))[0])
        raise ValueError(f"pvalues[{i}] = {p[i]} is not a probability")
    m = p.size
    order = np.argsort(p, kind="stable")
    adj = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, (m - rank) * p[i])
        adj[i] = min(1.0, running)
    return adj.tolist()
