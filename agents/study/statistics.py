"""The study's statistics: per-arm summaries with intervals, paired comparisons, Holm over the whole family.

Per arm: outcome shares (crash / arrival / timeout) with Wilson intervals (PPO arms with several training seeds:
a hierarchical bootstrap over seeds, then episodes); collisions by what the partner was (hidden at the last
avoidable decision, poorly visible in the 2 s before, unknown partner) and by the partner's role in the scenario
(the cut-out's ``hazard`` and ``lead``, or ``other``); the share of episodes with a lane change and when the first
one happened; Kaplan-Meier time-to-arrival where the scenario has a goal (timeouts censored at their end; crashes never arrive, so they are
censored at the scenario's horizon); bootstrap means of the continuous metrics (hierarchical over PPO seeds).

Per comparison (same evaluation seeds): McNemar on collisions and arrivals with the paired difference and
Newcombe's interval, the measured discordance and the pairs it needs for 80 % power; Wilcoxon on the continuous
metrics with the mean paired difference and its bootstrap interval. One Holm adjustment over *every* test of
the summary (``p_holm``), the size of that family in ``summary["family_size"]``.
"""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np

from agents import stats

from .grid import Arm, comparisons, has_goal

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


def arm_summary(arm: Arm, rs: list[dict], horizon: float) -> dict:
    """The summary of one arm's episodes ``rs``; ``horizon``: the scenario's longest episode [s]."""
    ent = {"scenario": arm.scenario, "arm": arm.name, "family": arm.family, "planner": arm.planner,
           "visibility": arm.visibility, "perception": arm.perception, "params": dict(arm.params), "n": len(rs),
           "n_train_seeds": len({r["train_index"] for r in rs})}
    outcomes = [r["outcome"] for r in rs]  # the env's reading of each episode (agents.metrics.outcome)
    groups = defaultdict(list)
    for r, o in zip(rs, outcomes):
        groups[r["train_index"]].append((r, o))

    def rate(flag) -> dict:
        """Wilson over the episodes; for an arm with several training seeds (PPO) the interval is the
        hierarchical bootstrap over seeds, then episodes: the seeds are a level of variation Wilson ignores."""
        out = stats.rate([flag(r, o) for r, o in zip(rs, outcomes)])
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
    if has_goal(arm.scenario):
        ent["arrival"] = rate(lambda r, o: o == "arrival")
        durations = [float(r["duration"]) if o != "crash" else float(horizon) for r, o in zip(rs, outcomes)]
        ent["time_to_arrival"] = stats.kaplan_meier(durations, [o == "arrival" for o in outcomes],
                                                    horizon=float(horizon))
    for m in MEAN_METRICS:
        if any(r.get(m) is None for r in rs):  # not measured for this arm (e.g. rule shares of IDM)
            continue
        if len(groups) > 1:
            ent[m] = stats.hierarchical_bootstrap_mean([[float(r[m]) for r, _ in g] for g in groups.values()])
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


def _seed_means(rows: dict, m: str, seeds: list) -> np.ndarray | None:
    """Per evaluation seed, the mean of metric ``m`` over an arm's training seeds (None if any value is None)."""
    by_seed = defaultdict(list)
    for (_, seed), r in rows.items():
        by_seed[seed].append(r.get(m))
    if any(v is None for s in seeds for v in by_seed[s]):
        return None
    return np.array([np.mean([float(v) for v in by_seed[s]]) for s in seeds])


def compare_seed_means(ra: dict, rb: dict) -> dict:
    """The paired tests of two arms with different training seeds (a PPO arm of 3 training seeds against a rule
    planner of one): paired on the evaluation seed, each arm's outcome averaged over its training seeds.

    Pairing on (training index, evaluation seed) would pair only the PPO arm's first training seed with the rule
    planner, and repeating the rule planner's episode for every training seed would count it as 3 independent
    pairs. Every test is Wilcoxon's signed-rank test on the per-seed differences (for the rates too: a PPO arm's
    per-seed crash rate is 0, 1/3, 2/3 or 1), every difference the mean of them with a BCa bootstrap interval over
    the evaluation seeds; ``a_only`` / ``b_only`` count the seeds where A's / B's rate is the higher. The interval
    does not include the spread over training seeds (the arm rows' hierarchical intervals do).
    """
    seeds = sorted({s for _, s in ra} & {s for _, s in rb})
    tests = {}
    for m in (*TESTED_RATES, *TESTED_METRICS):
        a, b = _seed_means(ra, m, seeds), _seed_means(rb, m, seeds)
        if a is None or b is None:
            continue
        d = stats.paired_mean_difference(a, b)
        # rounded: 1/3 - 1 and 2/3 - 0 are a tie of the signed-rank test, not two ranks apart in the last bit
        diff = np.round(a - b, 12)
        t = {**stats.wilcoxon(diff, np.zeros_like(diff)), "test": "wilcoxon-seed-means",
             "difference": {**d, "diff": d["mean"]}}
        if m in TESTED_RATES:
            t.update(a_only=int(np.sum(a > b)), b_only=int(np.sum(a < b)), pairs_for_80pct_power=None)
        tests[m] = t
    return {"n_pairs": len(seeds), "pairing": "seed-means", "tests": tests}


def compare(ra: dict, rb: dict) -> dict:
    """The paired tests of two arms' episodes keyed by (training index, evaluation seed); p before Holm.

    Arms of different training seeds are compared by :func:`compare_seed_means`."""
    if {k for k, _ in ra} != {k for k, _ in rb}:
        return compare_seed_means(ra, rb)
    keys = sorted(set(ra) & set(rb))
    tests = {}
    for m in TESTED_RATES:
        a = [bool(ra[k][m]) for k in keys]
        b = [bool(rb[k][m]) for k in keys]
        t = {**stats.mcnemar(a, b), "test": "mcnemar"}
        t["difference"] = stats.paired_rate_difference(a, b)
        n = len(keys)
        t["pairs_for_80pct_power"] = pairs_for_power(t["a_only"], t["b_only"], n)
        tests[m] = t
    for m in TESTED_METRICS:
        if any(ra[k].get(m) is None or rb[k].get(m) is None for k in keys):
            continue
        a = [float(ra[k][m]) for k in keys]
        b = [float(rb[k][m]) for k in keys]
        tests[m] = {**stats.wilcoxon(a, b), "test": "wilcoxon", "difference": stats.paired_mean_difference(a, b)}
    return {"n_pairs": len(keys), "tests": tests}


def summarize(rows: list[dict], arms: list[Arm]) -> dict:
    """Per-arm summaries, the paired comparisons, and Holm over the whole family of tests."""
    by_arm: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        by_arm[_key(r)].append(r)
    horizon = defaultdict(float)
    for r in rows:
        horizon[r["scenario"]] = max(horizon[r["scenario"]], float(r["duration"]))
    summary: dict = {"arms": [], "comparisons": []}
    for arm in arms:
        rs = sorted(by_arm.get((arm.scenario, arm.name), []), key=lambda r: (r["train_index"], r["eval_seed"]))
        if rs:
            summary["arms"].append(arm_summary(arm, rs, horizon[arm.scenario]))
    for sc, a, b, question in comparisons(arms):
        ra = {(r["train_index"], r["eval_seed"]): r for r in by_arm.get((sc, a), [])}
        rb = {(r["train_index"], r["eval_seed"]): r for r in by_arm.get((sc, b), [])}
        if not {s for _, s in ra} & {s for _, s in rb}:
            continue
        summary["comparisons"].append({"scenario": sc, "a": a, "b": b, "question": question, **compare(ra, rb)})
    summary["comparisons"] += matched_progress(summary["arms"], by_arm, summary["comparisons"])
    family = [t for c in summary["comparisons"] for t in c["tests"].values()]
    for t, p in zip(family, stats.holm([t["p"] for t in family])):
        t["p_holm"] = p
    summary["family_size"] = len(family)
    summary["primary"] = primary_endpoints(summary["comparisons"])
    return summary


#: The primary endpoint of each scenario, fixed in docs/study.md before the powered run: collision rate of arm A
#: against family B under ``calibrated`` perception, at matched progress (B's sweep point nearest A's progress).
PRIMARY = {
    "simvis/intersection-v0": ("visibility-calibrated|vis=on|calibrated", "idm-creep|vis=off|calibrated"),
    "simvis/cutout-v0": ("visibility-calibrated|vis=on|calibrated", "idm-mobil|vis=off|calibrated"),
    "simvis/occluded-merge-v0": ("visibility-calibrated|vis=on|calibrated", "idm-mobil|vis=off|calibrated"),
    "simvis/left-turn-v0": ("visibility-calibrated|vis=on|calibrated", "idm-mobil|vis=off|calibrated"),
}


def primary_endpoints(comparisons_: list[dict]) -> list[dict]:
    """Each scenario's primary comparison among ``comparisons_`` (:data:`PRIMARY`): the one at matched progress
    where B's sweep ran, else the one at B's default parameters, marked ``matched: False`` (not yet the
    pre-registered comparison). Holm-adjusted p is over the whole family, as everywhere."""
    out = []
    for sc, (a, b) in PRIMARY.items():
        cands = [c for c in comparisons_ if c["scenario"] == sc and c["a"] == a
                 and (c["b"] == b or c["b"].startswith(b + "|"))]
        matched = [c for c in cands if "progress_b" in c]
        pick = matched[0] if matched else next((c for c in cands if c["b"] == b), None)
        if pick is None:
            continue
        col = pick["tests"]["collided"]
        out.append({"scenario": sc, "a": a, "b": pick["b"], "matched": bool(matched), "n_pairs": pick["n_pairs"],
                    "a_only": col["a_only"], "b_only": col["b_only"], "difference": col["difference"],
                    "p": col["p"], "p_holm": col["p_holm"], "progress_a": pick.get("progress_a"),
                    "progress_b": pick.get("progress_b")})
    return out


#: (arm A, family B) pairs compared at matched progress when B's family was swept; ``{p}``: the perception.
MATCHED = (
    ("visibility-rule|vis=on|{p}", "idm-creep|vis=off|{p}", "visibility rules vs IDM+creep at matched progress"),
    ("visibility-rule|vis=on|{p}", "idm-mobil|vis=off|{p}", "visibility rules vs IDM+MOBIL at matched progress"),
    ("visibility-calibrated|vis=on|{p}", "idm-creep|vis=off|{p}", "calibrated margins vs IDM+creep at matched progress"),
    ("visibility-calibrated|vis=on|{p}", "idm-mobil|vis=off|{p}",
     "calibrated margins vs IDM+MOBIL at matched progress"),
)


def progress(arm_summary_: dict) -> float:
    """An arm's progress, lower = faster: the restricted mean time-to-arrival (KM, up to the scenario's horizon;
    finite even where fewer than half arrive) where the scenario has a goal, else minus the mean speed."""
    if "time_to_arrival" in arm_summary_:
        return float(arm_summary_["time_to_arrival"]["restricted_mean"])
    return -float(arm_summary_["mean_speed"]["mean"])


def matched_progress(arm_summaries: list[dict], by_arm: dict, existing: list[dict] = ()) -> list[dict]:
    """Comparisons at matched progress: arm A against the member of B's swept family whose progress
    (:func:`progress`) is nearest to A's. Only where B's family has more than one member (a sweep ran).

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
            twin = by_pair.get((a["scenario"], a["arm"], b["arm"]))
            if twin is not None:
                twin.update(question=f"{twin['question']}, at matched progress", progress_a=progress(a),
                            progress_b=progress(b))
                continue
            ra = {(r["train_index"], r["eval_seed"]): r for r in by_arm.get((a["scenario"], a["arm"]), [])}
            rb = {(r["train_index"], r["eval_seed"]): r for r in by_arm.get((b["scenario"], b["arm"]), [])}
            if set(ra) & set(rb):
                out.append({"scenario": a["scenario"], "a": a["arm"], "b": b["arm"], "question": question,
                            "progress_a": progress(a), "progress_b": progress(b), **compare(ra, rb)})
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
