"""Statistical methods, free of the study: intervals, paired tests, power, Holm, Kaplan-Meier, seed-level tests.

The study's analysis that applies them to its arms is :mod:`agents.study.analysis`.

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

Trained policies, where the training seed is the unit (a PPO arm is one run per training seed):

* :func:`cluster_bootstrap_difference` -- difference of two arms' means with a two-level (cluster) bootstrap
  interval over training seeds and the shared evaluation seeds;
* :func:`seed_permutation_test` -- exact permutation test over the training seeds of two trained arms;
* :func:`sign_flip_test` -- exact sign-flip test of per-training-seed differences against a rule planner;
* :func:`permutation_floor`, :func:`sign_flip_floor` -- the smallest p-value each test can give;
* :func:`seed_mean_interval` -- mean over training seeds of one value per seed with a Student t interval (the
  learning-curve tables).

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
    n_g, n = len(arrays), int(n_resamples)
    # within[j, :, i]: for every resample, the mean of a within-group resample of group j, were j drawn in slot i
    within = np.empty((n_g, n, n_g))
    for j, a in enumerate(arrays):
        for i in range(n_g):
            within[j, :, i] = a[rng.integers(0, a.size, (n, a.size))].mean(axis=1)
    pick = rng.integers(0, n_g, (n, n_g))
    boots = within[pick, np.arange(n)[:, None], np.arange(n_g)[None, :]].mean(axis=1)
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


def _seed_matrix(name: str, x) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} cannot be read as a 2-D array: {exc}") from None
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"{name} must be 2-D (training seeds x evaluation seeds) and non-empty, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        i, j = (int(v[0]) for v in np.nonzero(~np.isfinite(a)))
        raise ValueError(f"{name}[{i}, {j}] = {a[i, j]!r} is not a finite number")
    return a


def cluster_bootstrap_difference(a, b, confidence: float = 0.95, n_resamples: int = 4000, seed: int = 0) -> dict:
    """``mean(a) - mean(b)`` of two arms with a two-level (cluster) percentile bootstrap interval.

    ``a``: (training seeds of A, evaluation seeds) values, ``b``: (training seeds of B, the same evaluation seeds);
    a rule planner is one "training seed" (one row). Each resample draws the evaluation seeds with replacement (one
    draw for both arms: they are paired on them), then each arm's training seeds with replacement, and takes the
    difference of the means of the drawn cells. So the interval carries both the spread over evaluation seeds and
    the spread over training seeds (which pooling the episodes ignores). Returns ``{"diff", "lo", "hi",
    "n_train_a", "n_train_b", "n_eval", "method"}``.

    >>> r = cluster_bootstrap_difference([[1, 0, 1, 0]], [[1, 0, 1, 0]])
    >>> r["diff"], r["lo"], r["hi"]
    (0.0, 0.0, 0.0)
    """
    x, y = _seed_matrix("a", a), _seed_matrix("b", b)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"a and b need the same evaluation seeds (columns), got {x.shape[1]} and {y.shape[1]}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    n_eval, n = x.shape[1], int(n_resamples)
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, n_eval, (n, n_eval))
    counts = np.bincount((draws + n_eval * np.arange(n)[:, None]).ravel(), minlength=n * n_eval)
    counts = counts.reshape(n, n_eval).astype(float)  # how often each evaluation seed is drawn, per resample
    cols = np.arange(n)[:, None]
    stat = np.zeros(n)
    for sign, m in ((1.0, x), (-1.0, y)):
        per_seed = m @ counts.T / n_eval  # (training seeds, resamples): each seed's mean over the drawn columns
        pick = rng.integers(0, m.shape[0], (n, m.shape[0]))
        stat += sign * per_seed[pick, cols].mean(axis=1)
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(stat, [alpha, 1 - alpha])
    d = float(x.mean() - y.mean())
    # a degenerate bootstrap (every cell equal in both arms) has exactly [d, d]; the quantiles' rounding may not
    lo, hi = (d, d) if np.ptp(stat) == 0 else (float(lo), float(hi))
    return {"diff": d, "lo": lo, "hi": hi, "n_train_a": int(x.shape[0]), "n_train_b": int(y.shape[0]),
            "n_eval": int(n_eval), "method": "two-level bootstrap (training seeds x evaluation seeds, paired on the "
            "evaluation seeds), percentile"}


def permutation_floor(n_a: int, n_b: int) -> float:
    """The smallest two-sided p-value :func:`seed_permutation_test` can give with ``n_a`` and ``n_b`` training
    seeds: 2 / C(n_a + n_b, n_a) (twice the one-sided share of the most extreme of the relabellings).

    >>> round(permutation_floor(5, 5), 4), permutation_floor(3, 3)
    (0.0079, 0.1)
    """
    from math import comb

    return min(1.0, 2 / comb(int(n_a) + int(n_b), int(n_a)))


def sign_flip_floor(n: int) -> float:
    """The smallest two-sided p-value :func:`sign_flip_test` can give with ``n`` training seeds: 2 / 2**n.

    >>> sign_flip_floor(6) == 2 / 64, sign_flip_floor(3)
    (True, 0.25)
    """
    return min(1.0, 2.0 / 2 ** int(n))


def seed_permutation_test(a: Sequence[float], b: Sequence[float]) -> dict:
    """Exact permutation test of two trained arms over their training seeds (``scipy.stats.permutation_test``).

    ``a``, ``b``: one value per training seed (e.g. its crash rate over the shared evaluation seeds). The
    statistic is ``mean(a) - mean(b)``; every relabelling of the pooled seeds into groups of the two sizes is
    enumerated; two-sided p. Pairing seed k of one arm with seed k of the other would be arbitrary: the runs are
    independent. Returns ``{"p", "floor", "n_a", "n_b", "statistic"}``; ``floor``: :func:`permutation_floor`.

    >>> r = seed_permutation_test([0.18, 0.25, 0.16], [0.38, 0.31, 0.30])
    >>> round(r["p"], 3), r["floor"]
    (0.1, 0.1)
    """
    x, y = _as_1d("a", a), _as_1d("b", b)
    if x.size == 0 or y.size == 0:
        raise ValueError(f"each arm needs at least one training seed, got {x.size} and {y.size}")
    out = {"statistic": float(x.mean() - y.mean()), "n_a": int(x.size), "n_b": int(y.size),
           "floor": permutation_floor(x.size, y.size)}
    if np.ptp(np.concatenate([x, y])) == 0:
        return {**out, "p": 1.0}
    if min(x.size, y.size) < 2:  # scipy needs two per sample; enumerate the n_a + n_b relabellings here
        from itertools import combinations

        pooled, n = np.concatenate([x, y]), x.size + y.size
        null = np.array([pooled[list(g)].mean() - np.delete(pooled, list(g)).mean()
                         for g in combinations(range(n), x.size)])
        eps = 1e-12 * max(1.0, float(np.abs(null).max()))
        p = 2 * min(np.mean(null <= out["statistic"] + eps), np.mean(null >= out["statistic"] - eps))
        return {**out, "p": float(min(1.0, p))}
    res = stats.permutation_test((x, y), lambda u, v, axis: u.mean(axis=axis) - v.mean(axis=axis),
                                 permutation_type="independent", n_resamples=np.inf, vectorized=True)
    return {**out, "p": float(min(1.0, res.pvalue))}


def sign_flip_test(d: Sequence[float]) -> dict:
    """Exact sign-flip test that per-training-seed differences ``d`` (trained arm minus a rule planner, each over
    the shared evaluation seeds) are symmetric about 0 (``scipy.stats.permutation_test``, one sample: all 2**n
    sign vectors); statistic the mean, two-sided p. Returns ``{"p", "floor", "n", "statistic"}``; ``floor``:
    :func:`sign_flip_floor`.

    >>> r = sign_flip_test([-0.11, -0.04, -0.13])
    >>> r["p"], r["floor"]
    (0.25, 0.25)
    """
    x = _as_1d("d", d)
    if x.size == 0:
        raise ValueError("d is empty: a sign-flip test needs at least one training seed")
    out = {"statistic": float(x.mean()), "n": int(x.size), "floor": sign_flip_floor(x.size)}
    if np.all(x == 0) or x.size == 1:  # one seed: its two sign vectors are equally extreme
        return {**out, "p": 1.0}
    res = stats.permutation_test((x,), lambda u, axis: u.mean(axis=axis), permutation_type="samples",
                                 n_resamples=np.inf, vectorized=True)
    return {**out, "p": float(min(1.0, res.pvalue))}


def seed_mean_interval(x: Sequence[float], confidence: float = 0.95) -> dict:
    """Mean of one value per training seed (e.g. each run's validation crash rate at one step) with a Student t
    interval over the seeds (``scipy.stats.ttest_1samp(...).confidence_interval``): the training seed is the unit,
    so the interval says how far another seed's run may land, not how well one run's rate is measured.

    Returns ``{"mean", "lo", "hi", "sd", "n"}``. At least two seeds; equal values (to float round-off) give
    ``[mean, mean]``.

    >>> r = seed_mean_interval([0.2, 0.3, 0.4])      # sd 0.1, t(0.975, 2 df) = 4.303: 0.3 +- 0.248
    >>> round(r["mean"], 3), round(r["lo"], 4), round(r["hi"], 4)
    (0.3, 0.0516, 0.5484)
    """
    a = _as_1d("x", x)
    if a.size < 2:
        raise ValueError(f"x has {a.size} value(s): an interval over training seeds needs at least two")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    m, sd = float(a.mean()), float(a.std(ddof=1))
    if np.ptp(a) <= 1e-12 * max(1.0, abs(m)):  # equal up to float round-off (e.g. differences of rates)
        return {"mean": m, "lo": m, "hi": m, "sd": 0.0, "n": int(a.size)}
    ci = stats.ttest_1samp(a, 0.0).confidence_interval(confidence)
    return {"mean": m, "lo": float(ci.low), "hi": float(ci.high), "sd": sd, "n": int(a.size)}
