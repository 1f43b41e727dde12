"""The study's analysis (the methods it applies are :mod:`agents.stats`): per-arm summaries with intervals, paired comparisons, Holm over the whole family.

Per arm: outcome shares (crash / arrival / timeout) with Wilson intervals (PPO arms with several training seeds:
a hierarchical bootstrap over seeds, then episodes); collisions by what the partner was (hidden at the last
avoidable decision, poorly visible in the 2 s before, unknown partner) and by the partner's role in the scenario
(the cut-out's ``hazard`` and ``lead``, or ``other``); the share of episodes with a lane change and when the first
one happened; Kaplan-Meier time-to-arrival where the scenario has a goal (timeouts censored at their end; crashes never arrive, so they are
censored at the scenario's horizon); bootstrap means of the continuous metrics (hierarchical over PPO seeds).

Per comparison of two rule planners (same evaluation seeds): McNemar on collisions and arrivals with the paired
difference and Newcombe's interval, the measured discordance and the pairs it needs for 80 % power; Wilcoxon on
the continuous metrics with the mean paired difference and its bootstrap interval.

Per comparison with a trained policy (a learned planner's arm: one run per training seed), the training seed is
the unit (:func:`compare_trained`): the difference with a two-level (cluster) bootstrap interval over training
seeds and evaluation seeds, and beside it an exact permutation test over training seeds (trained arm against
trained arm) or an exact sign-flip test of the per-training-seed differences (against a rule planner), with the
smallest p it can give (its floor). Fewer than :data:`MIN_TRAIN_SEEDS` training seeds in an arm: exploratory.

Holm families (``p_holm`` within each, ``summary["families"]``): every rule-planner test of the summary is one
family (``summary["family_size"]``); the tests with a trained policy form a family of their own per scenario.
Tests that are not tests are left out and listed in ``summary["identities"]``: the comparisons of an arm that is
episode-identical to another (a constant column that makes the planner IDM+MOBIL) and arrival in scenarios
without a goal.

Progress (for matching a planner with a point of a baseline's sweep) is measured without the crashed episodes'
fate (:func:`progress`): a crash ends an episode early, and counting it as "not arrived by the horizon" makes a
planner that crashes more look slower.
"""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np

from agents import stats

from .grid import Arm, comparisons, has_goal, is_learned

#: Training seeds per trained arm below which its comparisons are labelled exploratory (issue 27: no claim from
#: fewer than 5).
MIN_TRAIN_SEEDS = 5
#: The Holm family of every rule-planner test of a summary.
RULE_FAMILY = "rule planners"


def learned_family(scenario: str) -> str:
    """The Holm family of the tests with a trained policy in ``scenario``."""
    return f"learned planners, {scenario}"

#: Continuous metrics summarised with bootstrap intervals.
MEAN_METRICS = (
    "min_ttc_long", "min_ttc_leader", "min_ttc_follower", "min_ttc_2d", "min_ttc_path", "min_pet",
    "share_ttc_below_1.5", "share_ttc2d_below_1.5", "share_headway_below_1", "hard_brake_events", "mean_speed",
    "duration", "return", "wall_s", "lane_changes", "rule_V1", "rule_V2a", "rule_V2b", "rule_V3a", "rule_V3b", "rule_V4",
)
#: Continuous metrics compared pairwise with Wilcoxon.
TESTED_METRICS = ("min_ttc_2d", "min_ttc_path", "share_headway_below_1", "mean_speed", "duration")
#: Binary outcomes compared pairwise with McNemar.
TESTED_RATES = ("collided", "arrived")


def _key(r: dict) -> tuple:
    return (r["scenario"], r["arm"])


def _flag(r: dict, key: str) -> bool:
    return bool(r.get(key)) if r.get(key) is not None else False


def _mean_only(groups: list[list[float]]) -> dict:
    """The mean of :func:`agents.stats.bootstrap_mean` (one group) or :func:`agents.stats.
    hierarchical_bootstrap_mean` (several: the mean of the group means), computed the same way, without the
    interval."""
    if len(groups) > 1:
        return {"mean": float(np.mean([np.asarray(g, float).mean() for g in groups]))}
    return {"mean": float(np.asarray(groups[0], float).mean())}


def arm_summary(arm: Arm, rs: list[dict], horizon: float, intervals: bool = True) -> dict:
    """The summary of one arm's episodes ``rs``; ``horizon``: the scenario's longest episode [s].
    ``intervals=False``: the cheap part only (counts, Kaplan-Meier, means without intervals, progress)."""
    ent = {"scenario": arm.scenario, "arm": arm.name, "family": arm.family, "planner": arm.planner,
           "visibility": arm.visibility, "perception": arm.perception, "params": dict(arm.params), "n": len(rs),
           "n_train_seeds": len({r["train_index"] for r in rs})}
    outcomes = [r.get("outcome") or ("crash" if r["collided"] else "arrival" if r["arrived"] else "timeout")
                for r in rs]
    groups = defaultdict(list)
    for r, o in zip(rs, outcomes):
        groups[r["train_index"]].append((r, o))

    def rate(flag) -> dict:
        """Wilson over the episodes; for an arm with several training seeds (PPO) the interval is the
        hierarchical bootstrap over seeds, then episodes: the seeds are a level of variation Wilson ignores."""
        flags = [flag(r, o) for r, o in zip(rs, outcomes)]
        if not intervals:
            return {"k": int(sum(flags)), "n": len(flags)}
        out = stats.rate(flags)
        if len(groups) > 1:
            h = stats.hierarchical_bootstrap_mean([[float(flag(r, o)) for r, o in g] for g in groups.values()])
            out = {**out, "rate": h["mean"], "lo": h["lo"], "hi": h["hi"], "wilson": [out["lo"], out["hi"]],
                   "interval": f"hierarchical bootstrap over {len(groups)} training seeds"}
        return out

    ent["collision"] = rate(lambda r, o: o == "crash")
    ent["timeout"] = rate(lambda r, o: o == "timeout")
    crashed = [r for r in rs if r["collided"]]
    ent["collision_partner"] = {
        "hidden_at_last_avoidable_decision": sum(_flag(r, "lad_partner_hidden") for r in crashed),
        "visible_at_last_avoidable_decision": sum(r.get("lad_status") == "avoidable"
                                                  and not _flag(r, "lad_partner_hidden") for r in crashed),
        "unavoidable": sum(r.get("lad_status") == "unavoidable" for r in crashed),
        "low_visibility_in_window": sum(_flag(r, "partner_low_visibility") for r in crashed),
        "unknown_partner": sum(r.get("partner_known") is False for r in crashed),
        "collisions": len(crashed),
        # Parts recorded before partner roles existed have none: "not recorded", never guessed from the id.
        "by_role": dict(Counter(r.get("partner_role") or "not recorded" for r in crashed)),
    }
    ent["collision_hidden_at_lad"] = rate(lambda r, o: _flag(r, "lad_partner_hidden"))
    goal = has_goal(arm.scenario)
    if goal:
        ent["arrival"] = rate(lambda r, o: o == "arrival")
        durations = [float(r["duration"]) if o != "crash" else float(horizon) for r, o in zip(rs, outcomes)]
        km = stats.kaplan_meier(durations, [o == "arrival" for o in outcomes], horizon=float(horizon))
        ent["time_to_arrival"] = km if intervals else {k: km[k] for k in ("median", "restricted_mean", "n",
                                                                             "events")}
    ent["progress"] = crash_free_progress(rs, goal, float(horizon))
    for m in MEAN_METRICS:
        if any(r.get(m) is None for r in rs):  # not measured for this arm (e.g. rule shares of IDM)
            continue
        values = [[float(r[m]) for r, _ in g] for g in groups.values()]
        if not intervals:
            ent[m] = _mean_only(values)
        elif len(groups) > 1:
            ent[m] = stats.hierarchical_bootstrap_mean(values)
        else:
            ent[m] = stats.bootstrap_mean([float(r[m]) for r in rs])
    if all(r.get("lane_changes") is not None for r in rs):
        ent["lane_change"] = rate(lambda r, o: r["lane_changes"] > 0)
        times = [float(r["first_lane_change_time"]) for r in rs if r.get("first_lane_change_time") is not None]
        ent["first_lane_change_time"] = ({"n": len(times), "median": float(np.median(times)),
                                          "q25": float(np.quantile(times, 0.25)), "q75": float(np.quantile(times, 0.75))}
                                         if times else {"n": 0, "median": None, "q25": None, "q75": None})
    ent["partner_visibility"] = [float(r["partner_min_visibility"]) for r in crashed
                                 if r["partner_min_visibility"] is not None]
    return ent


def pairs_for_power(a_only: int, b_only: int, n: int, power: float = 0.8, n_max: int = 20_000) -> int | None:
    """Pairs the exact McNemar test needs for ``power`` at the discordance measured in ``n`` pairs.

    None without a measured difference (``a_only == b_only``) or when more than ``n_max`` pairs would be needed.
    A zero count is taken as 0.5 (a measured 0 is not a zero probability).
    """
    if a_only == b_only or n < 1:
        return None
    try:
        return stats.mcnemar_pairs_needed(max(a_only, 0.5) / n, max(b_only, 0.5) / n, power=power, n_max=n_max)
    except ValueError:
        return None



def _seed_matrix(rows: dict, m: str, seeds: list) -> np.ndarray | None:
    """(training seeds, evaluation ``seeds``) values of metric ``m`` of one arm's rows keyed by (training index,
    evaluation seed); None where a value is missing (not measured for this arm)."""
    ks = sorted({k for k, _ in rows})
    out = np.empty((len(ks), len(seeds)))
    for i, k in enumerate(ks):
        for j, s in enumerate(seeds):
            v = rows[(k, s)].get(m)
            if v is None:
                return None
            out[i, j] = float(v)
    return out


def compare_trained(ra: dict, rb: dict, trained_a: bool, trained_b: bool, intervals: bool = True) -> dict:
    """The comparison of two arms of which at least one is a trained policy: the training seed is the unit.

    ``ra``, ``rb``: each arm's episodes keyed by (training index, evaluation seed); a rule planner has one
    training index. Over the evaluation seeds every training seed of both arms ran, per metric:

    * ``difference``: mean of A minus mean of B with the two-level bootstrap interval
      (:func:`agents.stats.cluster_bootstrap_difference`: evaluation seeds drawn once for both arms, then each
      arm's training seeds);
    * ``p``: trained against trained, the exact permutation test over the training seeds of each arm's per-seed
      mean (:func:`agents.stats.seed_permutation_test`); against a rule planner, the exact sign-flip test of the
      per-training-seed differences from it (:func:`agents.stats.sign_flip_test`); ``p_floor``: the smallest p
      that test can give with these seeds (3 vs 3: 0.10; 5 vs 5: 0.0079; 3 seeds against a rule planner: 0.25);
    * ``t_p``: beside it, Welch's t on the per-seed means (one-sample t on the differences against a rule planner),
      for reference only (it assumes normal seed means; not in the Holm family).

    Pairing training seed k of one arm with seed k of another would be arbitrary (independent runs), and counting
    episodes as independent pairs ignores the spread between training seeds. ``a_only`` / ``b_only`` (rates): the
    evaluation seeds where A's / B's mean over its training seeds is the higher. ``exploratory``: an arm of the
    comparison that is a trained policy has fewer than :data:`MIN_TRAIN_SEEDS` training seeds.
    """
    from scipy import stats as sps

    seeds = sorted({s for _, s in ra} & {s for _, s in rb})
    seeds = [s for s in seeds if all((k, s) in ra for k in {k for k, _ in ra})
             and all((k, s) in rb for k in {k for k, _ in rb})]
    ka, kb = len({k for k, _ in ra}), len({k for k, _ in rb})
    tests = {}
    for m in (*TESTED_RATES, *TESTED_METRICS):
        a, b = _seed_matrix(ra, m, seeds), _seed_matrix(rb, m, seeds)
        if a is None or b is None or not seeds:
            continue
        ma, mb = a.mean(axis=1), b.mean(axis=1)
        if trained_a and trained_b:
            t = {**stats.seed_permutation_test(ma, mb), "test": "permutation over training seeds"}
            t_p = (float(sps.ttest_ind(ma, mb, equal_var=False).pvalue)
                   if min(ka, kb) > 1 and np.ptp(np.concatenate([ma, mb])) > 0 else None)
        else:
            d = ma - mb.mean() if trained_a else ma.mean() - mb
            # rounded: per-seed rates k/100 minus a rule rate differ in the last bit where they are equal
            d = np.round(d, 12)
            t = {**stats.sign_flip_test(d), "test": "sign-flip over training seeds"}
            t_p = float(sps.ttest_1samp(d, 0.0).pvalue) if d.size > 1 and np.ptp(d) > 0 else None
        t["p_floor"] = t.pop("floor")
        t["t_p"] = t_p if t_p is None or np.isfinite(t_p) else None
        t["difference"] = ({**stats.cluster_bootstrap_difference(a, b)} if intervals
                           else {"diff": float(a.mean() - b.mean())})
        t["difference"]["mean"] = t["difference"]["diff"]
        if m in TESTED_RATES:
            sa, sb = a.mean(axis=0), b.mean(axis=0)
            t.update(a_only=int(np.sum(sa > sb)), b_only=int(np.sum(sa < sb)), pairs_for_80pct_power=None)
        tests[m] = t
    shown = [k for k, tr in ((ka, trained_a), (kb, trained_b)) if tr]
    return {"n_pairs": len(seeds), "pairing": "training-seed", "n_train_a": ka, "n_train_b": kb,
            "exploratory": bool(shown) and min(shown) < MIN_TRAIN_SEEDS, "tests": tests}


def compare(ra: dict, rb: dict, trained: tuple[bool, bool] = (False, False), intervals: bool = True) -> dict:
    """The paired tests of two arms' episodes keyed by (training index, evaluation seed); p before Holm.

    ``trained``: whether arm A / B is a trained policy; a comparison with one is :func:`compare_trained`'s, as is
    one of two arms of different training seeds. ``intervals=False`` leaves out the bootstrap intervals and the
    power (the quick check of a committed summary, :mod:`agents.study.rebuild`)."""
    if any(trained) or {k for k, _ in ra} != {k for k, _ in rb}:
        return compare_trained(ra, rb, *trained, intervals=intervals)
    keys = sorted(set(ra) & set(rb))
    tests = {}
    for m in TESTED_RATES:
        a = [bool(ra[k][m]) for k in keys]
        b = [bool(rb[k][m]) for k in keys]
        t = {**stats.mcnemar(a, b), "test": "mcnemar"}
        t["difference"] = stats.paired_rate_difference(a, b)
        if intervals:
            t["pairs_for_80pct_power"] = pairs_for_power(t["a_only"], t["b_only"], len(keys))
        tests[m] = t
    for m in TESTED_METRICS:
        if any(ra[k].get(m) is None or rb[k].get(m) is None for k in keys):
            continue
        a = [float(ra[k][m]) for k in keys]
        b = [float(rb[k][m]) for k in keys]
        tests[m] = {**stats.wilcoxon(a, b), "test": "wilcoxon"}
        if intervals:
            tests[m]["difference"] = stats.paired_mean_difference(a, b)
    return {"n_pairs": len(keys), "tests": tests}


#: What makes two arms' episodes the same episodes (per training index and evaluation seed).
IDENTITY_COLUMNS = ("outcome", "collided", "arrived", "duration", "mean_speed", "min_ttc_2d", "min_ttc_path",
                    "share_headway_below_1", "lane_changes")


def identical_arms(by_arm: dict, arms: list[Arm]) -> dict:
    """``{(scenario, arm name): (scenario, name of the first arm of ``arms`` whose episodes it repeats)}``: arms
    whose every episode (same training indices and evaluation seeds) has the same :data:`IDENTITY_COLUMNS`."""
    first: dict = {}
    rep = {}
    for arm in arms:
        key = (arm.scenario, arm.name)
        rs = sorted(by_arm.get(key, []), key=lambda r: (r["train_index"], r["eval_seed"]))
        if not rs:
            continue
        sig = (arm.scenario, tuple((r["train_index"], r["eval_seed"], *(r.get(c) for c in IDENTITY_COLUMNS))
                                   for r in rs))
        rep[key] = first.setdefault(sig, key)
    return rep


def _identities(summary_comparisons: list[dict], rep: dict) -> tuple[list[dict], list[dict]]:
    """Split comparisons into tests and identities: a comparison of two episode-identical arms, or one that
    repeats an earlier comparison on the same episodes (an arm episode-identical to the other's arm), is no test;
    nor is an arrival test where the scenario has no goal (nobody ever arrives). Returns (kept, identities)."""
    kept, out, seen = [], [], {}
    for c in summary_comparisons:
        sc = c["scenario"]
        ra, rb = rep.get((sc, c["a"]), (sc, c["a"])), rep.get((sc, c["b"]), (sc, c["b"]))
        base = {"scenario": sc, "a": c["a"], "b": c["b"], "question": c["question"], "n_pairs": c["n_pairs"]}
        if ra == rb:
            out.append({**base, "tests": "all", "reason": f"{c['a']} and {c['b']} are episode-identical: every "
                        "difference is 0"})
            continue
        twin = seen.get((sc, ra[1], rb[1])) or seen.get((sc, rb[1], ra[1]))
        if twin is not None:
            who = [f"{x} is episode-identical to {r[1]}" for x, r in ((c["a"], ra), (c["b"], rb)) if x != r[1]]
            out.append({**base, "tests": "all", "same_as": [twin["a"], twin["b"]],
                        "reason": f"the same episodes as {twin['a']} vs {twin['b']} ({'; '.join(who)})"})
            continue
        seen[(sc, ra[1], rb[1])] = c
        if not has_goal(sc) and "arrived" in c["tests"]:
            c = {**c, "tests": {m: t for m, t in c["tests"].items() if m != "arrived"}}
            out.append({**base, "tests": "arrived", "reason": f"{sc} has no goal: no episode arrives"})
        kept.append(c)
    return kept, out


def summarize(rows: list[dict], arms: list[Arm], intervals: bool = True) -> dict:
    """Per-arm summaries, the paired comparisons, the identities left out, and Holm within each family.

    ``intervals=False``: without the bootstrap intervals, the power and the Kaplan-Meier curves' intervals'
    costly parts -- every key it returns has the value the full summary has (the quick check of a committed
    summary against its episodes, :func:`agents.study.rebuild.check_summary`)."""
    by_arm: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        by_arm[_key(r)].append(r)
    horizon = defaultdict(float)
    for r in rows:
        horizon[r["scenario"]] = max(horizon[r["scenario"]], float(r["duration"]))
    summary: dict = {"arms": [], "comparisons": []}
    arm_of = {(a.scenario, a.name): a for a in arms}
    for arm in arms:
        rs = sorted(by_arm.get((arm.scenario, arm.name), []), key=lambda r: (r["train_index"], r["eval_seed"]))
        if rs:
            summary["arms"].append(arm_summary(arm, rs, horizon[arm.scenario], intervals))
    comps = []
    for sc, a, b, question in comparisons(arms):
        ra = {(r["train_index"], r["eval_seed"]): r for r in by_arm.get((sc, a), [])}
        rb = {(r["train_index"], r["eval_seed"]): r for r in by_arm.get((sc, b), [])}
        if not {s for _, s in ra} & {s for _, s in rb}:
            continue
        trained = (is_learned(arm_of[(sc, a)].planner), is_learned(arm_of[(sc, b)].planner))
        comps.append({"scenario": sc, "a": a, "b": b, "question": question,
                      **compare(ra, rb, trained, intervals)})
    comps += matched_progress(summary["arms"], by_arm, comps, intervals)
    summary["comparisons"], summary["identities"] = _identities(comps, identical_arms(by_arm, arms))
    families: dict[str, list[dict]] = defaultdict(list)
    for c in summary["comparisons"]:
        fam = learned_family(c["scenario"]) if c.get("pairing") == "training-seed" else RULE_FAMILY
        c["family"] = fam
        families[fam] += list(c["tests"].values())
    for tests in families.values():
        for t, p in zip(tests, stats.holm([t["p"] for t in tests])):
            t["p_holm"] = p
    summary["families"] = {fam: len(tests) for fam, tests in sorted(families.items())}
    summary["family_size"] = len(families.get(RULE_FAMILY, []))
    summary["primary"] = primary_endpoints(summary["comparisons"], summary["arms"], by_arm)
    road = road_visibility_endpoints(summary["comparisons"], summary["arms"], by_arm, arms, intervals)
    if road:  # only where the worst-case-hidden planner ran: every other summary keeps its keys
        summary["road_visibility"] = road
    return summary


#: The primary endpoint of each scenario, fixed in docs/study.md before the powered run: collision rate of arm A
#: against family B under ``calibrated`` perception, at matched progress (B's sweep point nearest A's progress).
PRIMARY = {
    "simvis/intersection-v0": ("visibility-calibrated|vis=on|calibrated", "idm-creep|vis=off|calibrated"),
    "simvis/cutout-v0": ("visibility-calibrated|vis=on|calibrated", "idm-mobil|vis=off|calibrated"),
    "simvis/occluded-merge-v0": ("visibility-calibrated|vis=on|calibrated", "idm-mobil|vis=off|calibrated"),
    "simvis/left-turn-v0": ("visibility-calibrated|vis=on|calibrated", "idm-mobil|vis=off|calibrated"),
}


def primary_endpoints(comparisons_: list[dict], arm_summaries: list[dict] = (), by_arm: dict | None = None) -> list[dict]:
    """Each scenario's primary comparison among ``comparisons_`` (:data:`PRIMARY`): the one at matched progress
    where B's sweep ran, else the one at B's default parameters, marked ``matched: False`` (not yet the
    pre-registered comparison). Holm-adjusted p is within the rule-planner family.

    ``old_matching``: where B's sweep ran, the sweep point the matching of study v2 picked (the restricted mean
    time-to-arrival with a crash counted as the horizon, or mean speed over every episode, :func:`progress_v2`)
    and, where it is another point, its collision difference and raw McNemar p (reported only: not a test of
    the family)."""
    out = []
    for sc, (a, b) in PRIMARY.items():
        cands = [c for c in comparisons_ if c["scenario"] == sc and c["a"] == a
                 and (c["b"] == b or c["b"].startswith(b + "|"))]
        matched = [c for c in cands if "progress_b" in c]
        pick = matched[0] if matched else next((c for c in cands if c["b"] == b), None)
        if pick is None:
            continue
        col = pick["tests"]["collided"]
        e = {"scenario": sc, "a": a, "b": pick["b"], "matched": bool(matched), "n_pairs": pick["n_pairs"],
             "a_only": col["a_only"], "b_only": col["b_only"], "difference": col["difference"],
             "p": col["p"], "p_holm": col["p_holm"], "progress_a": pick.get("progress_a"),
             "progress_b": pick.get("progress_b"), "progress_measure": pick.get("progress_measure")}
        if matched and by_arm is not None:
            e["old_matching"] = _old_matching(sc, a, b, pick["b"], arm_summaries, by_arm)
        out.append(e)
    return out


def _old_matching(sc: str, a: str, b_family: str, new_b: str, arm_summaries, by_arm: dict) -> dict | None:
    arm_a = next((x for x in arm_summaries if x["scenario"] == sc and x["arm"] == a), None)
    members = [x for x in arm_summaries if x["scenario"] == sc and x["family"] == b_family]
    finite = [x for x in members if np.isfinite(progress_v2(x))]
    if arm_a is None or not finite:
        return None
    b = min(finite, key=lambda m: abs(progress_v2(m) - progress_v2(arm_a)))
    out = {"b": b["arm"], "measure": progress_v2_measure(arm_a), "progress_a": progress_v2(arm_a),
           "progress_b": progress_v2(b), "same_as_new": b["arm"] == new_b}
    ra = {(r["train_index"], r["eval_seed"]): r for r in by_arm.get((sc, a), [])}
    rb = {(r["train_index"], r["eval_seed"]): r for r in by_arm.get((sc, b["arm"]), [])}
    keys = sorted(set(ra) & set(rb))
    if keys:
        x, y = [bool(ra[k]["collided"]) for k in keys], [bool(rb[k]["collided"]) for k in keys]
        out.update(n_pairs=len(keys), **stats.mcnemar(x, y), difference=stats.paired_rate_difference(x, y))
    return out


#: (arm A, family B) pairs compared at matched progress when B's family was swept; ``{p}``: the perception.
MATCHED = (
    ("visibility-rule|vis=on|{p}", "idm-creep|vis=off|{p}", "visibility rules vs IDM+creep at matched progress"),
    ("visibility-rule|vis=on|{p}", "idm-mobil|vis=off|{p}", "visibility rules vs IDM+MOBIL at matched progress"),
    ("visibility-calibrated|vis=on|{p}", "idm-creep|vis=off|{p}", "calibrated margins vs IDM+creep at matched progress"),
    ("visibility-calibrated|vis=on|{p}", "idm-mobil|vis=off|{p}",
     "calibrated margins vs IDM+MOBIL at matched progress"),
    ("worst-case-hidden|vis=on|{p}", "idm-creep|vis=off|{p}",
     "worst-case hidden road user vs IDM+creep at matched progress"),
    ("worst-case-hidden|vis=on|{p}", "idm-mobil|vis=off|{p}",
     "worst-case hidden road user vs IDM+MOBIL at matched progress"),
)


def crash_free_progress(rs: list[dict], goal: bool, horizon: float) -> dict:
    """An arm's progress over its crash-free episodes only, so that crashes do not bend it.

    With a goal: the mean time-to-arrival over the crash-free episodes, a timeout counting as the horizon (the
    restricted mean of the crash-free episodes: nothing is censored before the horizon), with the share of them
    that arrived beside it. Without one: the mean (pre-crash) speed over the crash-free episodes. ``value`` is
    None where every episode crashed.

    >>> rs = [{"collided": False, "arrived": True, "duration": 10.0, "mean_speed": 5.0},
    ...       {"collided": False, "arrived": False, "duration": 40.0, "mean_speed": 2.0},
    ...       {"collided": True, "arrived": False, "duration": 3.0, "mean_speed": 9.0}]
    >>> crash_free_progress(rs, True, 40.0)["value"], crash_free_progress(rs, False, 40.0)["value"]
    (25.0, 3.5)
    """
    free = [r for r in rs if not r["collided"]]
    if goal:
        out = {"measure": "mean time-to-arrival over crash-free episodes (a timeout counts as the horizon), s",
               "value": float(np.mean([min(float(r["duration"]), horizon) for r in free])) if free else None,
               "arrival_share": float(np.mean([bool(r["arrived"]) for r in free])) if free else None}
    else:
        speeds = [float(r["mean_speed"]) for r in free if r.get("mean_speed") is not None]
        out = {"measure": "mean speed over crash-free episodes, m/s",
               "value": float(np.mean(speeds)) if speeds else None}
    return {**out, "n_crash_free": len(free)}


def progress(arm_summary_: dict) -> float:
    """An arm's progress for matching, lower = faster, without the crashed episodes' fate
    (:func:`crash_free_progress`): the crash-free mean time-to-arrival where the scenario has a goal, else minus
    the crash-free mean speed; ``inf`` where every episode crashed."""
    p = arm_summary_.get("progress") or {}
    if p.get("value") is None:
        return float("inf")
    return float(p["value"]) if "arrival_share" in p else -float(p["value"])


def progress_v2(arm_summary_: dict) -> float:
    """Study v2's matching measure, kept to report the old matching beside the new: the Kaplan-Meier restricted
    mean time-to-arrival (a crash counted as not arrived by the horizon) where the scenario has a goal, else minus
    the mean speed over every episode. A planner that crashes more looks slower by it."""
    if "time_to_arrival" in arm_summary_:
        return float(arm_summary_["time_to_arrival"]["restricted_mean"])
    return -float(arm_summary_["mean_speed"]["mean"])


def progress_v2_measure(arm_summary_: dict) -> str:
    return ("Kaplan-Meier restricted mean time-to-arrival, a crash counted as the horizon, s"
            if "time_to_arrival" in arm_summary_ else "mean speed over every episode, m/s")


def matched_progress(arm_summaries: list[dict], by_arm: dict, existing: list[dict] = (),
                     intervals: bool = True) -> list[dict]:
    """Comparisons at matched progress: arm A against the member of B's swept family whose progress
    (:func:`progress`, crash-free) is nearest to A's. Only where B's family has more than one member (a sweep ran).

    Where that member is B's default, the pair is already among ``existing`` (the default comparisons): that
    comparison is marked matched in place (question, ``progress_a`` / ``progress_b``) instead of testing the same
    hypothesis on the same pairs a second time, so the Holm family counts it once. Returns the new comparisons."""
    by_pair = {(c["scenario"], c["a"], c["b"]): c for c in existing}
    out = []
    for a in arm_summaries:
        for a_name, b_family, question in MATCHED:
            if a["arm"] != a_name.format(p=a["perception"]):
                continue
            members = [b for b in arm_summaries if b["scenario"] == a["scenario"]
                       and b["family"] == b_family.format(p=a["perception"])]
            finite = [b for b in members if np.isfinite(progress(b))]
            if len(members) < 2 or not finite or not np.isfinite(progress(a)):
                continue
            b = min(finite, key=lambda m: abs(progress(m) - progress(a)))
            where = {"progress_a": progress(a), "progress_b": progress(b),
                     "progress_measure": a["progress"]["measure"]}
            twin = by_pair.get((a["scenario"], a["arm"], b["arm"]))
            if twin is not None:
                twin.update(question=f"{twin['question']}, at matched progress", **where)
                continue
            ra = {(r["train_index"], r["eval_seed"]): r for r in by_arm.get((a["scenario"], a["arm"]), [])}
            rb = {(r["train_index"], r["eval_seed"]): r for r in by_arm.get((b["scenario"], b["arm"]), [])}
            if set(ra) & set(rb):
                out.append({"scenario": a["scenario"], "a": a["arm"], "b": b["arm"], "question": question,
                            **where, **compare(ra, rb, intervals=intervals)})
    return out


# Road visibility arms (issue 25): the endpoints pre-registered in docs/study.md, "Road visibility arms".

#: The road-visibility planner's arm family (``{p}``: the perception).
ROAD_PLANNER = "worst-case-hidden|vis=on|{p}"
#: The baselines whose sweeps it is held against (P1 nearest in progress, P2 the front): IDM+MOBIL's ``time_gap``
#: sweep in every scenario, IDM+creep's ``approach_distance`` sweep where it acts (a junction).
ROAD_BASELINES = (("idm-mobil|vis=off|{p}", "IDM+MOBIL"), ("idm-creep|vis=off|{p}", "IDM+creep"))
#: The primary endpoints are under this perception.
ROAD_PERCEPTION = "calibrated"
#: Evaluation seeds pre-registered per road map: the 3D arm on 600, the 2D and constant-map arms on the first 300.
#: An endpoint on fewer pairs is labelled exploratory.
ROAD_PLANNED_SEEDS = {"3d": 600, "2d": 300, "constant": 300, "lidar": 300}
#: The goals (point estimates decide): crash rate at most IDM+MOBIL-under-oracle's plus this, progress (a time)
#: at most this times its.
GOAL_CRASH_MARGIN = 0.03
GOAL_PROGRESS_RATIO = 1.5


def road_map(arm: Arm) -> str:
    """The road visibility map an arm's env gives its planner: :attr:`Arm.road_map` (``"3d"``, ``"2d"``,
    ``"lidar"`` or ``"constant"``).

    >>> road_map(Arm("simvis/cutout-v0", "idm-mobil", "off", "calibrated"))
    '3d'
    """
    return arm.road_map


#: The comparisons of the planner's road maps (in the rule-planner Holm family, :func:`agents.study.comparisons`):
#: (endpoint, the other map, perception). P3 is primary; the constant map (does the map carry the gain, or caution
#: alone?) and the lidar's own map under detector perception (issue 25 item 5) are secondary.
ROAD_MAP_ENDPOINTS = (("P3", "2d", ROAD_PERCEPTION), ("constant", "constant", ROAD_PERCEPTION),
                      ("lidar", "lidar", "detector"))


def pareto_front(points: list[tuple[str, float, float]]) -> list[tuple[str, float, float]]:
    """The members of a sweep that no other member beats on both: ``points`` are (name, progress, crash rate),
    lower is better on both (progress a time, or minus a speed, :func:`progress`). A member is off the front when
    another is at most as slow and at most as crash-prone and better on one of them. Sorted by progress.

    >>> pareto_front([("a", 10.0, 0.3), ("b", 12.0, 0.2), ("c", 12.0, 0.25), ("d", 15.0, 0.2)])
    [('a', 10.0, 0.3), ('b', 12.0, 0.2)]
    """
    def beaten(p) -> bool:
        return any(q[1] <= p[1] and q[2] <= p[2] and (q[1] < p[1] or q[2] < p[2]) for q in points)

    return sorted((p for p in points if not beaten(p)), key=lambda p: (p[1], p[2], p[0]))


def front_weights(front: list[tuple[str, float, float]], x: float) -> dict[str, float]:
    """The front's members and weights whose mix is the front at progress ``x``: the two members bracketing ``x``
    with linear weights (``(1 - w)`` on the faster, ``w`` on the slower), or the fastest / slowest member alone
    beyond the front's ends (extended flat, never extrapolated).

    >>> front_weights([("a", 10.0, 0.3), ("b", 14.0, 0.1)], 11.0)
    {'a': 0.75, 'b': 0.25}
    >>> front_weights([("a", 10.0, 0.3), ("b", 14.0, 0.1)], 20.0)
    {'b': 1.0}
    """
    if not front:
        raise ValueError("front_weights: the front is empty")
    if x <= front[0][1]:
        return {front[0][0]: 1.0}
    if x >= front[-1][1]:
        return {front[-1][0]: 1.0}
    for (na, xa, _), (nb, xb, _) in zip(front, front[1:]):
        if xa <= x <= xb:
            if xb == xa:
                return {na: 1.0}
            w = (x - xa) / (xb - xa)
            return {na: 1.0 - w, nb: w} if 0.0 < w < 1.0 else {na if w <= 0 else nb: 1.0}
    raise AssertionError("unreachable: x lies inside the front")


def front_difference(planner: dict, members: dict[str, dict], weights: dict[str, float],
                     intervals: bool = True) -> dict:
    """P2's statistic: the mean over the shared evaluation seeds of ``crash_planner(seed) - sum_i w_i
    crash_i(seed)`` (``weights`` from :func:`front_weights`), with a BCa bootstrap 95 % interval over the seeds
    (:func:`agents.stats.bootstrap_mean` of the per-seed differences: the paired bootstrap). ``planner`` and each
    of ``members``: episodes keyed by evaluation seed. ``position``: ``"below"`` the front where the interval's
    upper end is below 0, ``"above"`` where its lower end is above 0, else ``"on"``.

    >>> a = {s: {"collided": s < 2} for s in range(4)}
    >>> b = {s: {"collided": s < 3} for s in range(4)}
    >>> front_difference(a, {"b": b}, {"b": 1.0}, intervals=False)["mean"]
    -0.25
    """
    seeds = sorted(set(planner).intersection(*(members[n] for n in weights)))
    if not seeds:
        raise ValueError("front_difference: the planner and the front's members share no evaluation seed")
    d = [float(bool(planner[s]["collided"])) - sum(w * float(bool(members[n][s]["collided"]))
                                                    for n, w in weights.items()) for s in seeds]
    d = np.round(d, 12)  # a mix of 0/1 rates: exact zeros stay zeros
    if not intervals:
        return {"mean": float(np.mean(d)), "n": len(d)}
    out = stats.bootstrap_mean(d)
    out["position"] = "below" if out["hi"] < 0 else "above" if out["lo"] > 0 else "on"
    return out


def _by_seed(rows: list[dict]) -> dict:
    return {r["eval_seed"]: r for r in rows}


def shadow_comparison(rows_3d: list[dict], rows_2d: list[dict], intervals: bool = True) -> dict:
    """P3: the planner with 3D against 2D road visibility, paired on the evaluation seeds both have: collision
    rate (exact McNemar, Newcombe's interval), and beside it progress (Wilcoxon signed-rank on the episodes'
    durations, the study's paired test) and each arm's timeouts. The two arms run as separate parts (the same
    arm name, another env config), so their rows come in separately.

    >>> r3 = [{"eval_seed": s, "collided": s == 0, "arrived": s != 0, "duration": 10.0 + s, "outcome": None}
    ...       for s in range(4)]
    >>> r2 = [{**r, "collided": s < 2, "arrived": s >= 2} for s, r in enumerate(r3)]
    >>> c = shadow_comparison(r3, r2, intervals=False)
    >>> c["n_pairs"], c["collided"]["a_only"], c["collided"]["b_only"], c["timeouts"]
    (4, 0, 1, [0, 0])
    """
    a, b = _by_seed(rows_3d), _by_seed(rows_2d)
    seeds = sorted(set(a) & set(b))
    if not seeds:
        raise ValueError("shadow_comparison: the 3D and 2D arms share no evaluation seed")
    ca, cb = [bool(a[s]["collided"]) for s in seeds], [bool(b[s]["collided"]) for s in seeds]
    col = {**stats.mcnemar(ca, cb), "test": "mcnemar", "difference": stats.paired_rate_difference(ca, cb)}
    da, db = [float(a[s]["duration"]) for s in seeds], [float(b[s]["duration"]) for s in seeds]
    dur = {**stats.wilcoxon(da, db), "test": "wilcoxon"}
    if intervals:
        dur["difference"] = stats.paired_mean_difference(da, db)

    def timeouts(rs) -> int:
        return sum((r.get("outcome") or ("crash" if r["collided"] else "arrival" if r["arrived"] else "timeout"))
                   == "timeout" for r in rs)

    return {"n_pairs": len(seeds), "collided": col, "duration": dur,
            "timeouts": [timeouts([a[s] for s in seeds]), timeouts([b[s] for s in seeds])]}


def _road_label(entry: dict, rmap: str, planned: int | None = None) -> dict:
    """``entry`` with its road ``map`` and ``exploratory`` (with the ``reason``) where it rests on fewer pairs than
    :data:`ROAD_PLANNED_SEEDS` pre-registered for that map (or ``planned``), or on another map than 3D."""
    planned = planned or ROAD_PLANNED_SEEDS.get(rmap, ROAD_PLANNED_SEEDS["3d"])
    why = []
    if rmap != "3d":
        why.append(f"{rmap} road map (the primary endpoints are the 3D arm's)")
    if entry["n_pairs"] < planned:
        why.append(f"{entry['n_pairs']} of the {planned} pre-registered seeds")
    return {**entry, "map": rmap, "exploratory": bool(why), "reason": "; ".join(why) or None}


def road_visibility_endpoints(comparisons_: list[dict], arm_summaries: list[dict], by_arm: dict,
                              arms: list[Arm] = (), intervals: bool = True) -> list[dict]:
    """The road visibility arms' endpoints (docs/study.md, "Road visibility arms"), per scenario where the
    ``worst-case-hidden`` planner ran under ``calibrated``:

    * ``P1``, per baseline of :data:`ROAD_BASELINES` whose sweep ran: the comparison against the sweep member
      nearest in progress (:func:`matched_progress`; a test of the rule-planner Holm family), else the one at the
      baseline's defaults marked ``matched: False``;
    * ``P2``, per swept baseline: :func:`front_difference` against its Pareto front (:func:`pareto_front` of the
      members' crash-free progress and crash rate, :func:`front_weights` at the planner's progress); an estimate,
      not a test;
    * ``goal``, where IDM+MOBIL under ``oracle`` ran in the scenario: the paired crash difference against it with
      Newcombe's interval, and the progress ratio, against :data:`GOAL_CRASH_MARGIN` / :data:`GOAL_PROGRESS_RATIO`.

    Every entry carries ``map`` (:func:`road_map`) and ``exploratory`` with its ``reason`` where it rests on fewer
    pairs than :data:`ROAD_PLANNED_SEEDS` pre-registered, or on another map than 3D. The planner's arms on the
    other maps (``|map=2d``, ``|map=constant``, ``|map=lidar``: :attr:`Arm.road_map`) get P2 and the goal too,
    labelled exploratory, and each is held against the 3D arm (:data:`ROAD_MAP_ENDPOINTS`; ``P3`` against 2D, the
    pre-registered endpoint): the comparison of the summary (exact McNemar, Newcombe, Holm), with each arm's
    timeouts beside it (:func:`shadow_comparison` is the same test on two separate parts' rows)"""
    arm_of = {(a.scenario, a.name): a for a in arms}
    p = ROAD_PERCEPTION
    planner = ROAD_PLANNER.format(p=p)
    summ = {(x["scenario"], x["arm"]): x for x in arm_summaries}
    out = []
    variants = [planner] + [f"{planner}|map={m}" for _, m, q in ROAD_MAP_ENDPOINTS if q == p]
    for sc, name in sorted({(x["scenario"], x["arm"]) for x in arm_summaries if x["arm"] in variants},
                           key=lambda k: (k[0], variants.index(k[1]))):
        out += _road_endpoints_of(sc, name, comparisons_, arm_summaries, summ, by_arm, arm_of.get((sc, name)),
                                  intervals)
    for sc in sorted({x["scenario"] for x in arm_summaries if x["planner"] == "worst-case-hidden"}):
        for endpoint, m, q in ROAD_MAP_ENDPOINTS:
            a_name = ROAD_PLANNER.format(p=q)
            other = f"{a_name}|map={m}"
            c = next((c for c in comparisons_ if c["scenario"] == sc and c["a"] == a_name and c["b"] == other), None)
            if c is None:
                continue
            col = c["tests"]["collided"]
            ra, rb = _by_seed(by_arm.get((sc, a_name), [])), _by_seed(by_arm.get((sc, other), []))
            seeds = sorted(set(ra) & set(rb))
            # without a goal (the cut-out) every episode runs to the horizon: no timeouts to count
            timeouts = ([sum(_outcome(r[s]) == "timeout" for s in seeds) for r in (ra, rb)] if has_goal(sc)
                        else None)
            entry = {"endpoint": endpoint, "scenario": sc, "a": a_name, "b": other, "n_pairs": c["n_pairs"],
                     "a_only": col["a_only"], "b_only": col["b_only"], "difference": col["difference"],
                     "p": col["p"], "p_holm": col.get("p_holm"), "timeouts": timeouts,
                     "progress_a": progress(summ[(sc, a_name)]), "progress_b": progress(summ[(sc, other)])}
            # P3 is pre-registered on the 2D arm's 300 seeds: primary, not a secondary map's endpoint
            label = (_road_label(entry, "3d", planned=ROAD_PLANNED_SEEDS["2d"]) if endpoint == "P3"
                     else _road_label(entry, m, planned=ROAD_PLANNED_SEEDS.get(m, ROAD_PLANNED_SEEDS["2d"])))
            out.append({**label, "map": f"3d vs {m}"})
    return out


def _outcome(r: dict) -> str:
    return r.get("outcome") or ("crash" if r["collided"] else "arrival" if r["arrived"] else "timeout")


def _road_endpoints_of(sc: str, planner: str, comparisons_: list[dict], arm_summaries: list[dict], summ: dict,
                       by_arm: dict, arm: Arm | None, intervals: bool) -> list[dict]:
    """P1 (where matched), P2 and the goal of one road-map arm of the planner in scenario ``sc`` (``summ``: the arm
    summaries keyed by scenario and arm)."""
    p = ROAD_PERCEPTION
    out = []
    a = summ[(sc, planner)]
    rmap = road_map(arm) if arm is not None else "3d"

    rows_a = _by_seed(by_arm.get((sc, planner), []))
    for fam_t, who in ROAD_BASELINES:
        fam = fam_t.format(p=p)
        members = [x for x in arm_summaries if x["scenario"] == sc and x["family"] == fam]
        if not members:
            continue
        cands = [c for c in comparisons_ if c["scenario"] == sc and c["a"] == planner
                 and (c["b"] == fam or c["b"].startswith(fam + "|"))]
        matched = [c for c in cands if "progress_b" in c]
        pick = matched[0] if matched else next((c for c in cands if c["b"] == fam), None)
        if pick is not None:
            col = pick["tests"]["collided"]
            out.append(_road_label({"endpoint": "P1", "scenario": sc, "a": planner, "b": pick["b"], "baseline": who,
                                    "matched": bool(matched), "n_pairs": pick["n_pairs"], "a_only": col["a_only"],
                                    "b_only": col["b_only"], "difference": col["difference"], "p": col["p"],
                                    "p_holm": col.get("p_holm"), "progress_a": pick.get("progress_a"),
                                    "progress_b": pick.get("progress_b")}, rmap))
        finite = [m for m in members if np.isfinite(progress(m))]
        if len(members) < 2 or not finite or not np.isfinite(progress(a)) or not rows_a:
            continue
        rows = {m["arm"]: _by_seed(by_arm.get((sc, m["arm"]), [])) for m in finite}
        points = [(m["arm"], progress(m), float(np.mean([bool(r["collided"]) for r in rows[m["arm"]].values()])))
                  for m in finite]
        front = pareto_front(points)
        w = front_weights(front, progress(a))
        d = front_difference(rows_a, rows, w, intervals)
        out.append(_road_label({"endpoint": "P2", "scenario": sc, "a": planner, "baseline": who, "family": fam,
                                "front": [{"arm": n, "progress": x, "crash_rate": r} for n, x, r in front],
                                "weights": w, "progress_a": progress(a), "n_pairs": d.pop("n"), "difference": d},
                               rmap))
    oracle = by_arm.get((sc, "idm-mobil|vis=off|oracle"))
    if oracle and rows_a:
        rb = _by_seed(oracle)
        seeds = sorted(set(rows_a) & set(rb))
        if seeds:
            x, y = [bool(rows_a[s]["collided"]) for s in seeds], [bool(rb[s]["collided"]) for s in seeds]
            diff = stats.paired_rate_difference(x, y)
            ob = summ[(sc, "idm-mobil|vis=off|oracle")]
            ratio = (progress(a) / progress(ob) if has_goal(sc) and np.isfinite(progress(a))
                     and np.isfinite(progress(ob)) and progress(ob) > 0 else None)
            out.append(_road_label({
                "endpoint": "goal", "scenario": sc, "a": planner, "b": "idm-mobil|vis=off|oracle",
                "n_pairs": len(seeds), "difference": diff, "progress_a": progress(a), "progress_b": progress(ob),
                "progress_ratio": ratio,
                "crash_goal_met": bool(diff["diff"] <= GOAL_CRASH_MARGIN),
                "progress_goal_met": None if ratio is None else bool(ratio <= GOAL_PROGRESS_RATIO)}, rmap))
    return out


def timing(rows: list[dict]) -> dict:
    """Median seconds per evaluation episode and per policy step, per scenario."""
    out = {}
    for sc in sorted({r["scenario"] for r in rows}):
        w = np.array([r["wall_s"] for r in rows if r["scenario"] == sc], float)
        st = np.array([r["steps"] for r in rows if r["scenario"] == sc], float)
        out[sc] = {"median_s_per_episode": float(np.median(w)),
                   "median_s_per_step": float(np.median(w / np.maximum(st, 1))), "episodes": int(w.size)}
    return out
