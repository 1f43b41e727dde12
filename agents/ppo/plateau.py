"""Has an arm's learning curve flattened? An equivalence check on its latest held-out evaluations.

Issue 11 asks for training "until the curves flatten", with the budget set by evidence. Twenty evaluation
episodes say little on their own (a 95 % interval of about +-0.15 on a collision rate of 0.2), so the check pools
an arm's seeds: per run the newest ``window`` evaluations form the *last* window and the ``window`` before them
the *previous* one. The arm's curve counts as flat when the 95 % interval of the difference in collision rate,
last minus previous (Newcombe's hybrid score interval, ``statsmodels``), lies inside ``+-margin``. It is
equivalence, not merely "no significant change": few episodes give a wide interval and so "not flat".

The evaluations reuse the same held-out seeds, so two windows are not independent samples of episodes. Treating
them as independent widens the interval, which errs towards "not flat".

Examples
--------
Three seeds, each evaluated six times on 20 episodes at a steady collision rate of 0.10:

>>> steady = [{"step": 10240 * i, "episodes": 20, "collision_rate": 0.10, "mean_speed": 11.0} for i in range(1, 7)]
>>> r = plateau_check([steady, steady, steady], window=3, margin=0.10)
>>> r["flat"], r["last"], r["previous"], r["n_last"]
(True, 0.1, 0.1, 180)

A seed that jumps from stopping to flooring it is not flat:

>>> jump = steady[:3] + [{**row, "collision_rate": 0.9} for row in steady[3:]]
>>> plateau_check([steady, steady, jump], window=3)["flat"]
False
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from statsmodels.stats.proportion import confint_proportions_2indep

__all__ = ["PLATEAU_MARGIN", "PLATEAU_WINDOW", "plateau_check"]

#: Evaluations per window (per run).
PLATEAU_WINDOW = 3
#: The largest change in collision rate between the two windows that still counts as flat.
PLATEAU_MARGIN = 0.10


def _window_counts(rows: Sequence[Mapping]) -> tuple[int, int, float]:
    crashes = int(sum(round(float(r["collision_rate"]) * int(r["episodes"])) for r in rows))
    episodes = int(sum(int(r["episodes"]) for r in rows))
    speed = float(np.mean([float(r["mean_speed"]) for r in rows]))
    return crashes, episodes, speed


def plateau_check(curves: Sequence[Sequence[Mapping]], window: int = PLATEAU_WINDOW,
                  margin: float = PLATEAU_MARGIN, alpha: float = 0.05) -> dict:
    """Pool the runs' newest ``window`` evaluations and the ``window`` before them; compare collision rates.

    Parameters
    ----------
    curves : sequence of learning curves
        One per run of the arm (its seeds): ``curve.csv`` rows (``agents.ppo.read_curve``) with ``step``,
        ``episodes``, ``collision_rate`` and ``mean_speed``. The step-0 evaluation (the untrained policy) is
        never used.
    window : int
        Evaluations per window and run.
    margin : float
        The equivalence margin on the collision rate (absolute).
    alpha : float
        One minus the interval's coverage.

    Returns
    -------
    dict
        ``flat`` (bool, or None where a run has fewer than ``2 * window`` trained evaluations), ``last`` and
        ``previous`` (pooled collision rates), ``diff``, ``lo``, ``hi`` (its interval), ``n_last``,
        ``n_previous`` (episodes), ``speed_last``, ``speed_previous`` (mean of the evaluations' mean speeds),
        ``steps_last`` (the lowest and highest step in the last windows) and ``runs``.
    """
    if window < 1:
        raise ValueError(f"plateau_check: window {window} must be >= 1")
    if not 0 < margin < 1:
        raise ValueError(f"plateau_check: margin {margin} must be in (0, 1)")
    if not curves:
        raise ValueError("plateau_check: no curves")
    last, prev = [], []
    for i, curve in enumerate(curves):
        rows = sorted((r for r in curve if int(r["step"]) > 0), key=lambda r: int(r["step"]))
        if len(rows) < 2 * window:
            return {"flat": None, "runs": len(curves),
                    "reason": f"run {i} has {len(rows)} trained evaluations, fewer than 2 x {window}"}
        last += rows[-window:]
        prev += rows[-2 * window:-window]
    c1, n1, v1 = _window_counts(last)
    c0, n0, v0 = _window_counts(prev)
    lo, hi = confint_proportions_2indep(c1, n1, c0, n0, method="newcomb", compare="diff", alpha=alpha)
    return {
        "flat": bool(-margin < lo and hi < margin), "last": c1 / n1, "previous": c0 / n0, "diff": c1 / n1 - c0 / n0,
        "lo": float(lo), "hi": float(hi), "n_last": n1, "n_previous": n0, "speed_last": v1, "speed_previous": v0,
        "steps_last": [min(int(r["step"]) for r in last), max(int(r["step"]) for r in last)], "runs": len(curves),
        "margin": margin, "window": window,
    }
