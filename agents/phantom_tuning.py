"""Tune :class:`agents.phantom.WorstCaseHiddenPlanner` on training seeds, in the form of
:mod:`agents.planner_tuning` (the same seeds, files and summary), against IDM + MOBIL under the same perception.

A point is a set of :class:`agents.phantom.HiddenRoadUserParams` fields, named ``field=value|field=value`` (short
names below); ``idm-mobil`` is the baseline. Seeds: ``agents.planner_tuning.tuning_seeds`` (training seeds only,
below ``TRAIN_SEED_LIMIT`` and the study's evaluation seeds). Every point of a scenario runs the same seeds, so
the discordant counts against IDM + MOBIL are paired. Resumable: ``<out>/episodes.csv`` is rewritten atomically
after each (scenario, point); a rerun skips the rows already there. ``tuning.csv`` / ``tuning.md`` summarize them
(:func:`agents.planner_tuning.summarize`).

``python -m agents.phantom_tuning --out results/planner_tuning/worst-case-hidden/tuning --episodes 20
--point margin=2,decel=0 --point margin=-2,decel=4``
"""

from __future__ import annotations

import functools
import os
from dataclasses import fields
from pathlib import Path

import envs

from .phantom import HiddenRoadUserParams, make_worst_case_planner
from .planner_tuning import SCENARIO_CONFIG as TUNING_CONFIG
from .planner_tuning import commit, episode_rows, parse_tuning_args, tune, tuning_parser, tuning_seeds
from .rule_based import make_planner
from .study.grid import SCENARIO_CONFIG as STUDY_SCENARIO_CONFIG

#: The scenarios tuned on by default: the junction at 5 Hz (the study's junction's cheap twin) and the three
#: occlusion scenarios, each with the study's env config (horizons).
SCENARIOS = ("simvis/intersection-fast-v0", "simvis/left-turn-v0", "simvis/occluded-merge-v0", "simvis/cutout-v0")

#: Short names of the tuned fields in a point's name.
SHORT = {"margin": "phantom_speed_margin", "decel": "phantom_decel", "reaction": "reaction_time",
         "comfort": "comfort_decel", "threshold": "visibility_threshold", "creep": "creep_speed"}


def parse_point(text: str) -> dict:
    """``"margin=-2,decel=4"`` -> ``{"phantom_speed_margin": -2.0, "phantom_decel": 4.0}`` (checked).

    >>> parse_point("margin=-2,decel=4")
    {'phantom_speed_margin': -2.0, 'phantom_decel': 4.0}
    """
    known = {f.name for f in fields(HiddenRoadUserParams)}
    out = {}
    for item in filter(None, (x.strip() for x in text.split(","))):
        key, sep, value = item.partition("=")
        name = SHORT.get(key.strip(), key.strip())
        if not sep or name not in known:
            raise ValueError(f"point {text!r}: {item!r} is not <field>=<number> with a field of "
                             f"{sorted(SHORT) + sorted(known)}")
        try:
            out[name] = float(value)
        except ValueError:
            raise ValueError(f"point {text!r}: {item!r}: {value!r} is not a number") from None
    HiddenRoadUserParams(**out)  # the parameters' own checks, by name
    return out


def point_name(params: dict | None) -> str:
    """``"idm-mobil"`` for the baseline (None), else the fields in short names.

    >>> point_name({"phantom_speed_margin": -2.0, "phantom_decel": 4.0}), point_name(None)
    ('margin=-2|decel=4', 'idm-mobil')
    """
    if params is None:
        return "idm-mobil"
    if not params:
        raise ValueError("a point names its fields (the defaults change between commits; a name must not)")
    long_to_short = {v: k for k, v in SHORT.items()}
    return "|".join(f"{long_to_short.get(k, k)}={v:g}" for k, v in params.items())


def scenario_config(scenario: str, perception: str) -> dict:
    return dict(STUDY_SCENARIO_CONFIG.get(scenario, TUNING_CONFIG.get(scenario, {})), perception=perception)


def run_point(scenario: str, perception: str, params: dict | None, seeds: list[int]) -> list[dict]:
    """Episodes of one point (None: IDM + MOBIL) on ``seeds``, as rows of ``agents.planner_tuning``'s episodes."""
    env = envs.make(scenario, scenario_config(scenario, perception))
    planner = make_planner("idm-mobil", env) if params is None else make_worst_case_planner(env, **params)
    return episode_rows(env, planner, seeds, scenario, perception, point_name(params))


def run(out: str | os.PathLike, scenarios, perception: str, points: list[dict], n_episodes: int,
        seed_base: int = 0, progress=print) -> list[dict]:
    """The baseline and every point on every scenario; resumable (module docstring)."""
    out = Path(out)
    seeds = tuning_seeds(n_episodes, seed_base)
    meta = (f"Tuning of worst-case-hidden vs idm-mobil, perception={perception!r}, training seeds "
            f"{seeds[0]}..{seeds[-1]} ({len(seeds)} per point, the same for every point). Commit {commit()}; "
            f"command: `python -m agents.phantom_tuning --out {out} --episodes {n_episodes} --seed-base {seed_base} "
            f"--perception {perception} --scenarios {' '.join(scenarios)} "
            + " ".join(f"--point {point_name(p).replace('|', ',')}" for p in points)
            + "`. Fields not named are the defaults of that commit: " + repr(HiddenRoadUserParams()) + "\n")
    return tune(out, scenarios, perception, [None, *points], seeds, meta, point_name,
                lambda scen, params, todo: run_point(scen, perception, params, todo), progress)


def main(argv: list[str] | None = None) -> None:
    ap = tuning_parser("python -m agents.phantom_tuning", __doc__.split("\n\n")[0],
                       "results/planner_tuning/worst-case-hidden/tuning", SCENARIOS, 20)
    ap.add_argument("--point", action="append", default=None,
                    help="a point: comma-separated <field>=<value> (short names: " + ", ".join(SHORT) + "); "
                         "repeat for more", required=True)
    a = parse_tuning_args(ap, argv)
    try:
        points = [parse_point(p) for p in a.point]
        for p in points:
            point_name(p)
    except ValueError as e:
        ap.error(str(e))
    run(a.out, a.scenarios, a.perception, points, a.episodes, a.seed_base, progress=functools.partial(print, flush=True))


if __name__ == "__main__":
    main()
