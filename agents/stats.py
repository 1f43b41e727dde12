"""Aggregation over episodes and paired comparisons between arms.

* :func:`wilson_interval` -- collision (or arrival) rate with a Wilson score interval.
* :func:`bootstrap_mean` -- mean with a bootstrap interval (``scipy.stats.bootstrap``, BCa).
* :func:`hierarchical_bootstrap_mean` -- for PPO arms: resample training seeds, then episodes within each seed.
* :func:`mcnemar` -- exact McNemar test on paired binary outcomes (same evaluation seeds in both arms).
* :func:`wilcoxon` -- Wilcoxon signed-rank test on paired continuous outcomes.
* :func:`holm` -- Holm-Bonferroni adjustment of a family of p-values (``statsmodels``).
* :func:`paired_rate_difference` -- difference of two paired proportions with Newcombe's hybrid score interval.
* :func:`paired_mean_difference` -- mean of paired differences with a bootstrap interval.
* :func:`mcnemar_power`, :func:`mcnemar_pairs_needed` -- exact power of McNemar's test for a discordance.
* :func:`kaplan_meier` -- survival curve and median time with timeouts censored (``lifelines``).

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
    """Holm-Bonferroni adjusted p-values, in the input order (``statsmodels.stats.multitest``).

    >>> [round(p, 3) for p in holm([0.01, 0.04, 0.03])]
    [0.03, 0.06, 0.06]
    """
    from statsmodels.stats.multitest import multipletests

    p = _as_1d("pvalues", pvalues)
    if np.any((p < 0) | (p > 1)):
        i = int(np.flatnonzero((p < 0) | (p > 1))[0])
        raise ValueError(f"pvalues[{i}] = {p[i]} is not a probability")
    if p.size == 0:
        return []
    return [float(x) for x in multipletests(p, method="holm")[1]]


def paired_rate_difference(a: Sequence[bool], b: Sequence[bool], confidence: float = 0.95) -> dict:
    """Difference ``rate(a) - rate(b)`` of paired binary outcomes with Newcombe's hybrid score interval.

    Newcombe (1998), Stat. Med. 17:2635, method 10: the Wilson intervals of both rates combined with the
    correlation ``phi`` of the pairs (``ad - bc`` shrunk by ``n / 2`` towards 0 when positive). Returns
    ``{"diff", "lo", "hi", "n", "a_only", "b_only"}``.

    >>> r = paired_rate_difference([True] * 48 + [False] * 2, [True] * 36 + [False] * 12 + [True] * 2)
    >>> round(r["diff"], 4), round(r["lo"], 4), round(r["hi"], 4)
    (0.2, 0.0569, 0.3404)
    """
    x = _as_1d("a", a, dtype=bool)
    y = _as_1d("b", b, dtype=bool)
    if x.shape != y.shape:
        raise ValueError(f"paired outcomes need equal lengths, got {x.size} and {y.size}")
    if x.size == 0:
        raise ValueError("paired outcomes are empty")
    n = x.size
    both, a_only, b_only = int(np.sum(x & y)), int(np.sum(x & ~y)), int(np.sum(~x & y))
    neither = n - both - a_only - b_only
    p1, p2 = (both + a_only) / n, (both + b_only) / n
    l1, u1 = wilson_interval(both + a_only, n, confidence)
    l2, u2 = wilson_interval(both + b_only, n, confidence)
    den = float(np.sqrt(float(both + a_only) * (b_only + neither) * (both + b_only) * (a_only + neither)))
    num = float(both * neither - a_only * b_only)
    if num > 0:
        num = max(num - n / 2, 0.0)
    phi = num / den if den > 0 else 0.0
    d = p1 - p2
    dl = np.sqrt(max((p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2, 0.0))
    du = np.sqrt(max((u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2, 0.0))
    return {"diff": float(d), "lo": float(max(-1.0, d - dl)), "hi": float(min(1.0, d + du)), "n": int(n),
            "a_only": a_only, "b_only": b_only}


def paired_mean_difference(a: Sequence[float], b: Sequence[float], confidence: float = 0.95) -> dict:
    """Mean of the paired differences ``a[i] - b[i]`` with a BCa bootstrap interval: ``{"mean", "lo", "hi", "n"}``."""
    x = _as_1d("a", a)
    y = _as_1d("b", b)
    if x.shape != y.shape:
        raise ValueError(f"paired values need equal lengths, got {x.size} and {y.size}")
    return bootstrap_mean(x - y, confidence)


def _mcnemar_reject(d: np.ndarray, alpha: float) -> np.ndarray:
    """(D, D_max + 1) bool: the exact two-sided McNemar test rejects with x of d discordant pairs favouring A."""
    x = np.arange(int(d.max(initial=0)) + 1)[None, :]
    dd = d[:, None]
    p = np.minimum(1.0, 2 * np.minimum(stats.binom.cdf(x, dd, 0.5), stats.binom.sf(x - 1, dd, 0.5)))
    return (x <= dd) & (p <= alpha) & (dd > 0)


def mcnemar_power(n: int, p_a_only: float, p_b_only: float, alpha: float = 0.05) -> float:
    """Exact power of the two-sided exact McNemar test (:func:`mcnemar`) with ``n`` pairs.

    ``p_a_only``, ``p_b_only``: probabilities that a pair is discordant with only A (only B) having the event --
    the measured discordance. Sums over the number of discordant pairs ``D ~ Bin(n, p_a_only + p_b_only)`` and,
    given ``D``, ``X ~ Bin(D, p_a_only / (p_a_only + p_b_only))``.
    """
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    for name, v in (("p_a_only", p_a_only), ("p_b_only", p_b_only)):
        if not 0 <= v <= 1:
            raise ValueError(f"{name} must be a probability, got {v!r}")
    psi = p_a_only + p_b_only
    if not 0 < psi <= 1:
        raise ValueError(f"p_a_only + p_b_only must be in (0, 1], got {psi!r}")
    d = np.arange(int(n) + 1)
    pd = stats.binom.pmf(d, int(n), psi)
    keep = pd > 1e-14
    d, pd = d[keep], pd[keep]
    rej = _mcnemar_reject(d, alpha)
    x = np.arange(rej.shape[1])[None, :]
    px = stats.binom.pmf(x, d[:, None], p_a_only / psi)
    return float(np.sum(pd * np.sum(px * rej, axis=1)))


def mcnemar_pairs_needed(p_a_only: float, p_b_only: float, power: float = 0.8, alpha: float = 0.05,
                         n_max: int = 100_000) -> int:
    """Smallest number of pairs from which on the exact McNemar test reaches ``power`` (:func:`mcnemar_power`).

    The exact test's power is not monotone in ``n``; the answer is the first ``n`` of a run of 10 consecutive
    sizes that all reach ``power``, found by doubling then bisection on the normal approximation's neighbourhood.
    """
    psi, delta = p_a_only + p_b_only, p_a_only - p_b_only
    if delta == 0:
        raise ValueError("equal discordant probabilities: no difference to detect")
    za, zb = stats.norm.ppf(1 - alpha / 2), stats.norm.ppf(power)
    approx = (za * np.sqrt(psi) + zb * np.sqrt(psi - delta**2)) ** 2 / delta**2  # Connor (1987)
    n = max(1, int(0.7 * approx))
    while n <= n_max:
        if all(mcnemar_power(n + k, p_a_only, p_b_only, alpha) >= power for k in range(10)):
            return n
        n += max(1, n // 100)
    raise ValueError(f"more than n_max = {n_max} pairs needed")


def _rmst_variance(km, tau: float) -> float:
    """Variance of the Kaplan-Meier restricted mean up to ``tau`` (the Greenwood-type estimator of Klein &
    Moeschberger, eq. 4.5.2): sum over event times t_j <= tau of A_j**2 d_j / (n_j (n_j - d_j)), A_j the area under
    the curve from t_j to tau. lifelines' ``return_variance`` is the variance of min(T, tau) itself, not of its
    estimate, so it cannot give the interval."""
    sf = km.survival_function_.iloc[:, 0]
    t = sf.index.to_numpy(float)
    widths = np.clip(np.minimum(np.append(t[1:], np.inf), tau) - np.minimum(t, tau), 0.0, None)
    area_from = np.cumsum((sf.to_numpy(float) * widths)[::-1])[::-1]  # area from t[k] to tau
    table = km.event_table.reindex(sf.index, fill_value=0)
    d, n = table["observed"].to_numpy(float), table["at_risk"].to_numpy(float)
    ok = (t <= tau) & (d > 0) & (n > d)
    return float(np.sum(area_from[ok] ** 2 * d[ok] / (n[ok] * (n[ok] - d[ok]))))


def kaplan_meier(durations: Sequence[float], observed: Sequence[bool], confidence: float = 0.95,
                 horizon: float | None = None) -> dict:
    """Kaplan-Meier estimate of the time to an event with censoring (``lifelines.KaplanMeierFitter``).

    ``durations[i]``: time of the event, or of censoring where ``observed[i]`` is False. Returns
    ``{"timeline", "survival", "lo", "hi"}`` (lists: P(no event yet) at each time, with lifelines'
    exponential Greenwood interval), ``"median"``, ``"median_lo"``, ``"median_hi"`` (``inf`` where the curve never
    falls to 0.5), ``"restricted_mean"`` (the area under the curve up to ``horizon``, default the longest
    duration: the mean time to the event counting "not by the horizon" as the horizon -- finite even when the
    median is not) with ``"restricted_mean_lo"`` / ``"_hi"`` (normal interval from its Greenwood-type variance),
    ``"n"`` and ``"events"``.
    """
    from lifelines import KaplanMeierFitter
    from lifelines.utils import median_survival_times, restricted_mean_survival_time

    t = _as_1d("durations", durations)
    e = _as_1d("observed", observed, dtype=bool)
    if t.shape != e.shape:
        raise ValueError(f"durations and observed need equal lengths, got {t.size} and {e.size}")
    if t.size == 0:
        raise ValueError("durations is empty")
    if np.any(t < 0):
        i = int(np.flatnonzero(t < 0)[0])
        raise ValueError(f"durations[{i}] = {t[i]} is negative")
    km = KaplanMeierFitter(alpha=1 - confidence).fit(t, e)
    ci = km.confidence_interval_
    med_ci = median_survival_times(ci)
    tau = float(t.max() if horizon is None else horizon)
    rmst = float(restricted_mean_survival_time(km, t=tau))
    half = float(stats.norm.ppf(0.5 + confidence / 2)) * float(np.sqrt(_rmst_variance(km, tau)))
    return {
        "timeline": [float(v) for v in km.survival_function_.index],
        "survival": [float(v) for v in km.survival_function_.iloc[:, 0]],
        "lo": [float(v) for v in ci.iloc[:, 0]],
        "hi": [float(v) for v in ci.iloc[:, 1]],
        "median": float(km.median_survival_time_),
        "median_lo": float(med_ci.iloc[0, 0]),
        "median_hi": float(med_ci.iloc[0, 1]),
        "restricted_mean": rmst,
        "restricted_mean_lo": rmst - half,
        "restricted_mean_hi": rmst + half,
        "n": int(t.size),
        "events": int(e.sum()),
    }
