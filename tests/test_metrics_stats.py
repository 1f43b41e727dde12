"""Aggregation and paired tests against known values."""

import numpy as np
import pytest
from scipy import stats as sps

from agents import stats


def test_wilson_known_values():
    # Newcombe (1998), Stat. Med. 17:857, table I: 81/263 -> 0.2553, 0.3662; 0/10 -> 0, 0.2775.
    lo, hi = stats.wilson_interval(81, 263)
    assert (lo, hi) == pytest.approx((0.2553, 0.3662), abs=5e-5)
    lo, hi = stats.wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=5e-5)
    lo, hi = stats.wilson_interval(5, 10)
    assert (lo, hi) == pytest.approx((0.2366, 0.7634), abs=5e-5)
    # 0 events in n: upper bound z^2 / (n + z^2), about 3.84 / n.
    assert stats.wilson_interval(0, 1000)[1] == pytest.approx(1.959964**2 / (1000 + 1.959964**2), rel=1e-6)


def test_wilson_bad_input():
    with pytest.raises(ValueError, match="successes"):
        stats.wilson_interval(11, 10)
    with pytest.raises(ValueError, match="n must"):
        stats.wilson_interval(0, 0)
    r = stats.rate([True, False, False, False])
    assert r["rate"] == 0.25 and r["k"] == 1 and r["n"] == 4


def test_bootstrap_matches_normal_theory():
    x = np.random.default_rng(1).normal(3.0, 2.0, 400)
    b = stats.bootstrap_mean(x, n_resamples=4000)
    half = 1.959964 * x.std(ddof=1) / np.sqrt(x.size)
    assert b["mean"] == pytest.approx(x.mean())
    assert b["lo"] == pytest.approx(x.mean() - half, abs=0.15 * half)
    assert b["hi"] == pytest.approx(x.mean() + half, abs=0.15 * half)


def test_bootstrap_degenerate_and_bad():
    assert stats.bootstrap_mean([2.0, 2.0, 2.0]) == {"mean": 2.0, "lo": 2.0, "hi": 2.0, "n": 3}
    with pytest.raises(ValueError, match=r"x\[1\]"):
        stats.bootstrap_mean([1.0, np.nan])
    with pytest.raises(ValueError, match="empty"):
        stats.bootstrap_mean([])


def test_hierarchical_bootstrap_group_level():
    # Constant within groups: only the group draw matters; percentile interval of means of 5 draws from 0..4.
    groups = [[float(g)] * 4 for g in range(5)]
    h = stats.hierarchical_bootstrap_mean(groups, n_resamples=4000, seed=3)
    assert h["mean"] == 2.0 and h["n_groups"] == 5 and h["n"] == 20
    sd = np.std(np.arange(5.0)) / np.sqrt(5)  # bootstrap SE of the mean of 5 values
    assert h["lo"] == pytest.approx(2.0 - 1.96 * sd, abs=0.35)
    assert h["hi"] == pytest.approx(2.0 + 1.96 * sd, abs=0.35)


def test_mcnemar_exact():
    a = [True] * 10 + [False] * 2 + [True] * 5 + [False] * 20
    b = [False] * 10 + [True] * 2 + [True] * 5 + [False] * 20
    r = stats.mcnemar(a, b)
    assert r["a_only"] == 10 and r["b_only"] == 2
    assert r["p"] == pytest.approx(2 * (1 + 12 + 66) / 4096)  # 2 P(X <= 2), X ~ Bin(12, 1/2)
    assert stats.mcnemar([True, False], [True, False])["p"] == 1.0
    with pytest.raises(ValueError, match="equal lengths"):
        stats.mcnemar([True], [True, False])


def test_wilcoxon_exact_and_ties():
    a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]
    b = [0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 7.0]  # six positive distinct differences, one zero
    r = stats.wilcoxon(a, b)
    assert r["n_nonzero"] == 6
    assert r["p"] == pytest.approx(2 / 64)  # exact: both extreme rank sums out of 2^6
    assert stats.wilcoxon([1.0, 2.0], [1.0, 2.0])["p"] == 1.0


def test_holm():
    assert stats.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert stats.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])
    with pytest.raises(ValueError, match=r"pvalues\[0\]"):
        stats.holm([1.5])


def test_scipy_reference_for_wilcoxon_sample():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=30), rng.normal(0.5, size=30)
    assert stats.wilcoxon(a, b)["p"] == pytest.approx(sps.wilcoxon(a, b).pvalue)


def test_restricted_mean_interval_against_the_sample_mean_and_the_bootstrap():
    """Without censoring the restricted mean is the mean of min(T, tau) and its standard error that of a sample
    mean (population SD / sqrt(n)); with censoring it agrees with a bootstrap of the KM fit (lifelines)."""
    rng = np.random.default_rng(0)
    t, tau = rng.exponential(10.0, size=400), 15.0
    x = np.minimum(t, tau)
    km = stats.kaplan_meier(x, t < tau, horizon=tau)
    se = (km["restricted_mean_hi"] - km["restricted_mean_lo"]) / (2 * 1.959964)
    assert km["restricted_mean"] == pytest.approx(x.mean()) and se == pytest.approx(x.std() / np.sqrt(x.size))
    c = rng.uniform(0.0, 30.0, size=400)
    obs, ev = np.minimum(np.minimum(t, c), tau), (t <= c) & (t < tau)
    km = stats.kaplan_meier(obs, ev, horizon=tau)
    se = (km["restricted_mean_hi"] - km["restricted_mean_lo"]) / (2 * 1.959964)
    idx = rng.integers(0, obs.size, size=(150, obs.size))
    boot = np.std([stats.kaplan_meier(obs[i], ev[i], horizon=tau)["restricted_mean"] for i in idx])
    assert se == pytest.approx(boot, rel=0.2)


def test_kaplan_meier_hand_computed():
    """Times 2, 3, 3+, 5, 8+ (+ = censored). By hand: S(2) = 4/5; at 3, 4 at risk, 1 event: S = 0.8 * 3/4 = 0.6;
    the censored 3 leaves; at 5, 2 at risk, 1 event: S = 0.3; 8 is censored. Median: first t with S <= 0.5: 5."""
    km = stats.kaplan_meier([2, 3, 3, 5, 8], [True, True, False, True, False])
    surv = dict(zip(km["timeline"], km["survival"]))
    assert surv == pytest.approx({0.0: 1.0, 2.0: 0.8, 3.0: 0.6, 5.0: 0.3, 8.0: 0.3})
    assert km["median"] == 5.0 and km["n"] == 5 and km["events"] == 3
    # Area under the curve to t = 8: 2 * 1 + 1 * 0.8 + 2 * 0.6 + 3 * 0.3 = 4.9.
    assert km["restricted_mean"] == pytest.approx(4.9)
    assert all(lo <= s <= hi for lo, s, hi in zip(km["lo"], km["survival"], km["hi"]))
    # Its interval by hand (Greenwood-type variance: areas from each event time to 8 are 2.9, 2.1, 0.9):
    # 2.9**2 / (5 * 4) + 2.1**2 / (4 * 3) + 0.9**2 / (2 * 1) = 1.193, half width 1.95996 * sqrt(1.193).
    half = 1.959964 * np.sqrt(2.9**2 / 20 + 2.1**2 / 12 + 0.9**2 / 2)
    assert (km["restricted_mean_lo"], km["restricted_mean_hi"]) == pytest.approx((4.9 - half, 4.9 + half))
    # Nothing ever observed: the curve stays at 1 and the median is infinite.
    assert stats.kaplan_meier([4.0, 4.0], [False, False])["median"] == np.inf
    with pytest.raises(ValueError, match=r"durations\[1\]"):
        stats.kaplan_meier([1.0, -1.0], [True, True])


def test_newcombe_paired_interval_published_value_and_exact_coverage():
    # Newcombe (1998b), Stat. Med. 17:2635, table II example (a): 36 both, 12 A only, 2 B only, 0 neither
    # -> difference 0.2000, method 10 interval 0.0569 to 0.3404.
    a = [True] * 48 + [False] * 2
    b = [True] * 36 + [False] * 12 + [True] * 2
    r = stats.paired_rate_difference(a, b)
    assert (r["diff"], r["lo"], r["hi"]) == pytest.approx((0.2, 0.0569, 0.3404), abs=5e-5)
    assert (r["a_only"], r["b_only"]) == (12, 2)
    swapped = stats.paired_rate_difference(b, a)
    assert (swapped["lo"], swapped["hi"]) == pytest.approx((-r["hi"], -r["lo"]))
    # Exact coverage by enumerating every 2x2 table of n = 25 pairs (multinomial), for two designs.
    from itertools import product

    n = 25
    for probs in ((0.02, 0.10, 0.03, 0.85), (0.30, 0.15, 0.05, 0.50)):
        truth = probs[1] - probs[2]
        cover = 0.0
        for n11, n10, n01 in product(range(n + 1), repeat=3):
            n00 = n - n11 - n10 - n01
            if n00 < 0:
                continue
            pr = sps.multinomial.pmf([n11, n10, n01, n00], n, probs)
            x = [True] * (n11 + n10) + [False] * (n01 + n00)
            y = [True] * n11 + [False] * n10 + [True] * n01 + [False] * n00
            ci = stats.paired_rate_difference(x, y)
            cover += pr * (ci["lo"] <= truth <= ci["hi"])
        assert 0.93 <= cover <= 0.995, (probs, cover)


def test_mcnemar_power_against_simulation_and_connor():
    p01, p10, n = 0.06, 0.02, 150
    exact = stats.mcnemar_power(n, p01, p10)
    rng = np.random.default_rng(7)
    sims = 4000
    hits = 0
    for _ in range(sims):
        k = rng.multinomial(n, [p01, p10, 1 - p01 - p10])
        hits += stats.mcnemar([True] * k[0] + [False] * (k[1] + k[2]),
                              [False] * k[0] + [True] * k[1] + [False] * k[2])["p"] <= 0.05
    se = np.sqrt(exact * (1 - exact) / sims)
    assert abs(hits / sims - exact) < 4 * se
    # Pairs needed: near Connor's (1987) normal approximation, and the power is reached there.
    need = stats.mcnemar_pairs_needed(p01, p10)
    psi, d = p01 + p10, p01 - p10
    connor = (1.959964 * np.sqrt(psi) + 0.841621 * np.sqrt(psi - d * d)) ** 2 / d**2
    assert 0.85 * connor <= need <= 1.2 * connor
    assert stats.mcnemar_power(need, p01, p10) >= 0.8 > stats.mcnemar_power(need // 2, p01, p10)


def test_paired_mean_difference():
    r = stats.paired_mean_difference([3.0, 4.0, 5.0, 6.0], [1.0, 2.0, 3.0, 4.0])
    assert r == {"mean": 2.0, "lo": 2.0, "hi": 2.0, "n": 4}
