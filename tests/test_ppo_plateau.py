"""agents.ppo.plateau: the equivalence check that says whether an arm's learning curve has flattened, against a
hand-computed Newcombe interval (Wilson score intervals of each window, combined by Newcombe's rule)."""

import math

import pytest

from agents.ppo.plateau import plateau_check


def _curve(rates, episodes=20, speed=11.0, every=10240, start=None):
    rows = [] if start is None else [{"step": 0, "episodes": episodes, "collision_rate": start, "mean_speed": 0.0}]
    return rows + [{"step": every * (i + 1), "episodes": episodes, "collision_rate": r, "mean_speed": speed}
                   for i, r in enumerate(rates)]


def _wilson(c, n, z=1.959963984540054):
    p = c / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def _newcombe(c1, n1, c0, n0):
    p1, p0 = c1 / n1, c0 / n0
    l1, u1 = _wilson(c1, n1)
    l0, u0 = _wilson(c0, n0)
    d = p1 - p0
    return d - math.sqrt((p1 - l1) ** 2 + (u0 - p0) ** 2), d + math.sqrt((u1 - p1) ** 2 + (p0 - l0) ** 2)


def test_interval_is_newcombes_on_the_pooled_windows():
    # two seeds; previous window 2+3+2 and 4+2+3 crashes of 60 each, last 1+2+1 and 2+1+2
    a = _curve([0.10, 0.15, 0.10, 0.05, 0.10, 0.05], start=1.0)  # the step-0 row must be ignored
    b = _curve([0.20, 0.10, 0.15, 0.10, 0.05, 0.10])
    r = plateau_check([a, b], window=3, margin=0.10)
    c0, c1 = 2 + 3 + 2 + 4 + 2 + 3, 1 + 2 + 1 + 2 + 1 + 2
    lo, hi = _newcombe(c1, 120, c0, 120)
    assert (r["n_last"], r["n_previous"]) == (120, 120)
    assert r["last"] == pytest.approx(c1 / 120) and r["previous"] == pytest.approx(c0 / 120)
    assert r["lo"] == pytest.approx(lo, abs=1e-9) and r["hi"] == pytest.approx(hi, abs=1e-9)
    assert r["flat"] == (-0.10 < lo and hi < 0.10)
    assert r["steps_last"] == [40960, 61440]


def test_flat_needs_the_interval_inside_the_margin_not_just_no_significant_change():
    # no change at all, but 20 episodes per window: the interval is wider than +-0.10, so "not flat"
    few = plateau_check([_curve([0.2, 0.2])], window=1)
    assert few["diff"] == 0.0 and few["lo"] < -0.10 and few["flat"] is False
    # the same rates on 3 seeds x 6 evaluations: flat
    many = plateau_check([_curve([0.2] * 6)] * 3, window=3)
    assert many["flat"] is True and -0.10 < many["lo"] < 0 < many["hi"] < 0.10


def test_a_jump_is_not_flat_and_speed_is_reported():
    r = plateau_check([_curve([0.0, 0.0, 0.0, 1.0, 1.0, 1.0], speed=24.0)] * 3)
    assert r["flat"] is False and r["diff"] == pytest.approx(1.0) and r["speed_last"] == pytest.approx(24.0)


def test_too_few_evaluations_say_why():
    r = plateau_check([_curve([0.1] * 6), _curve([0.1] * 5)], window=3)
    assert r["flat"] is None and "run 1 has 5 trained evaluations, fewer than 2 x 3" in r["reason"]


@pytest.mark.parametrize("kwargs, match", [({"window": 0}, "window 0"), ({"margin": 1.5}, "margin 1.5"),
                                           ({"margin": 0}, "margin 0")])
def test_bad_arguments_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        plateau_check([_curve([0.1] * 6)], **kwargs)


def test_no_curves_is_refused():
    with pytest.raises(ValueError, match="no curves"):
        plateau_check([])
