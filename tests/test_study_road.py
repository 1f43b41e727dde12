"""The road visibility arms' endpoints (issue 25 item 4, docs/study.md "Road visibility arms"): P1 against the
baseline sweep's member nearest in progress, P2 against the sweep's Pareto front, the goal against IDM+MOBIL under
oracle, P3 (3D against 2D) -- on hand-worked small tables, the front against a brute force."""

import json
from pathlib import Path

import numpy as np
import pytest

from agents import study
from agents.study import analysis, output

REPO = Path(__file__).resolve().parents[1]
MERGE = "simvis/occluded-merge-v0"


def rows_of(arm, durations, crashes):
    return [{"scenario": arm.scenario, "arm": arm.name, "family": arm.family, "planner": arm.planner,
             "visibility": arm.visibility, "perception": arm.perception, "train_index": 0,
             "eval_seed": 10_000_000 + i, "collided": bool(c), "arrived": not c, "outcome": "crash" if c else "arrival",
             "duration": float(d), "partner_known": True if c else None, "partner_min_visibility": 0.5 if c else None,
             "partner_low_visibility": False if c else None, "lad_status": "avoidable" if c else "no_collision",
             "lad_partner_hidden": False, "mean_speed": 5.0, "wall_s": 1.0, "steps": 10}
            for i, (d, c) in enumerate(zip(durations, crashes))]


def crashes_at(*seeds, n=8):
    return [int(i in seeds) for i in range(n)]


def hand_table():
    """Eight seeds at the occluded merge. Crash-free progress (mean time-to-arrival) and crash rate:
    time_gap=1 (10 s, 3/8), the default (15 s, 2/8), time_gap=2 (25 s, 1/8), time_gap=3 (30 s, 2/8: beaten by
    time_gap=2 on both, off the front); the planner 21 s, 1/8; IDM+MOBIL under oracle 12 s, 0/8."""
    W = study.Arm(MERGE, "worst-case-hidden", "on", "calibrated")
    M = {tg: study.Arm(MERGE, "idm-mobil", "off", "calibrated", params=(("time_gap", tg),) if tg else ())
         for tg in (None, 1.0, 2.0, 3.0)}
    oracle = study.Arm(MERGE, "idm-mobil", "off", "oracle")
    rows = (rows_of(W, [21] * 8, crashes_at(0)) + rows_of(M[None], [15] * 8, crashes_at(0, 1))
            + rows_of(M[1.0], [10] * 8, crashes_at(0, 1, 2)) + rows_of(M[2.0], [25] * 8, crashes_at(1))
            + rows_of(M[3.0], [30] * 8, crashes_at(1, 2)) + rows_of(oracle, [12] * 8, crashes_at()))
    return rows, [W, *M.values(), oracle]


def test_road_visibility_endpoints_on_a_hand_worked_table():
    rows, arms = hand_table()
    s = analysis.summarize(rows, arms)
    road = {e["endpoint"]: e for e in s["road_visibility"]}
    assert set(road) == {"P1", "P2", "goal"}  # no IDM+creep at the merge (no junction): one baseline
    # P1: nearest to 21 s is time_gap=2 (25 s, 4 away; the default 15 s is 6 away); crashes A-only seed 0,
    # B-only seed 1: difference 0, and the test is in the rule-planner family with every other one
    p1 = road["P1"]
    assert p1["b"] == "idm-mobil|vis=off|calibrated|time_gap=2" and p1["matched"]
    assert (p1["a_only"], p1["b_only"], p1["difference"]["diff"], p1["n_pairs"]) == (1, 1, 0.0, 8)
    assert (p1["progress_a"], p1["progress_b"]) == (21.0, 25.0) and p1["p"] == 1.0
    matched = [c for c in s["comparisons"] if c["a"] == p1["a"] and c["b"] == p1["b"]]
    assert len(matched) == 1 and matched[0]["family"] == analysis.RULE_FAMILY
    assert p1["p_holm"] == matched[0]["tests"]["collided"]["p_holm"]
    # P2: the front is time_gap=1, the default, time_gap=2; at 21 s between the default (15) and time_gap=2 (25):
    # w = 0.6. Per seed 1 - 0.4 * 1 - 0.6 * 0 = 0.6 (seed 0), 0 - 0.4 - 0.6 = -1 (seed 1), 0 else: mean -0.05
    p2 = road["P2"]
    assert [f["arm"] for f in p2["front"]] == ["idm-mobil|vis=off|calibrated|time_gap=1",
                                               "idm-mobil|vis=off|calibrated",
                                               "idm-mobil|vis=off|calibrated|time_gap=2"]
    assert p2["weights"] == pytest.approx({"idm-mobil|vis=off|calibrated": 0.4,
                                           "idm-mobil|vis=off|calibrated|time_gap=2": 0.6})
    assert p2["difference"]["mean"] == pytest.approx(-0.05)
    assert p2["difference"]["lo"] <= -0.05 <= p2["difference"]["hi"] and p2["difference"]["position"] == "on"
    # the goal: +1/8 against oracle's 0/8 (more than 3 points: not met), progress 21 / 12 = 1.75 (> 1.5: not met)
    g = road["goal"]
    assert g["difference"]["diff"] == pytest.approx(0.125) and g["progress_ratio"] == pytest.approx(1.75)
    assert g["crash_goal_met"] is False and g["progress_goal_met"] is False
    # 8 pairs of the 600 pre-registered: every entry says exploratory, and why; the table says it too
    assert all(e["exploratory"] and e["reason"] == "8 of the 600 pre-registered seeds" for e in road.values())
    md = "\n".join(output.road_visibility_markdown(s["road_visibility"]))
    assert md.count("EXPLORATORY: 8 of the 600 pre-registered seeds") == 3
    assert "0.40 x idm-mobil|vis=off|calibrated, 0.60 x idm-mobil|vis=off|calibrated|time_gap=2" in md
    assert "crash NOT met; progress 1.75x NOT met" in md


def test_the_quick_summary_of_the_endpoints_is_a_subset_of_the_full_one():
    rows, arms = hand_table()
    full, quick = analysis.summarize(rows, arms), analysis.summarize(rows, arms, intervals=False)
    for f, q in zip(full["road_visibility"], quick["road_visibility"]):
        assert {k: v for k, v in f.items() if k in q and k != "difference"} == {k: v for k, v in q.items()
                                                                               if k != "difference"}
        assert q["difference"].get("diff", q["difference"].get("mean")) == pytest.approx(
            f["difference"].get("diff", f["difference"].get("mean")))


def test_summaries_without_the_planner_get_no_road_visibility_key():
    rows, arms = hand_table()
    keep = [a for a in arms if a.planner != "worst-case-hidden"]
    s = analysis.summarize([r for r in rows if r["planner"] != "worst-case-hidden"], keep, intervals=False)
    assert "road_visibility" not in s


def test_a_2d_road_map_arm_is_labelled_not_primary():
    rows, arms = hand_table()
    w2 = study.Arm(MERGE, "worst-case-hidden", "on", "calibrated",
                   env_extra={"duration": 30, "shadow": "2d"})
    assert analysis.road_map(w2) == "2d" and analysis.road_map(arms[0]) == "3d"
    assert w2.name == "worst-case-hidden|vis=on|calibrated|map=2d"
    assert analysis.road_map(study.Arm(MERGE, "worst-case-hidden", "on", "calibrated",
                                       env_extra={"road_visibility_constant": True})) == "constant"
    rows2 = rows_of(w2, [21] * 8, crashes_at(0)) + [r for r in rows if r["planner"] != "worst-case-hidden"]
    s = analysis.summarize(rows2, [w2, *arms[1:]], intervals=False)
    assert {e["endpoint"] for e in s["road_visibility"]} == {"P2", "goal"}  # P1 is the 3D arm's (MATCHED)
    assert {e["reason"] for e in s["road_visibility"]} == {
        "2d road map (the primary endpoints are the 3D arm's); 8 of the 300 pre-registered seeds"}


def test_the_road_maps_sit_in_one_study_and_p3_is_in_the_holm_family():
    """3D, 2D and the constant map side by side (names ``|map=2d``, ``|map=constant``). Hand-worked: the 3D arm
    crashes on seed 0; the 2D arm on seeds 0, 1, 2 and times out on 3 (A-only 0, B-only 2 of 8: -2/8); the
    constant map on seed 5 only (A-only 1, B-only 1: 0)."""
    rows, arms = hand_table()
    w2 = study.Arm(MERGE, "worst-case-hidden", "on", "calibrated", env_extra={"duration": 30, "shadow": "2d"})
    wc = study.Arm(MERGE, "worst-case-hidden", "on", "calibrated",
                   env_extra={"duration": 30, "road_visibility_constant": True})
    r2 = rows_of(w2, [21] * 8, crashes_at(0, 1, 2))
    r2[3].update(arrived=False, outcome="timeout", duration=30.0)
    rows += r2 + rows_of(wc, [15] * 8, crashes_at(5))
    s = analysis.summarize(rows, [*arms, w2, wc])
    road = {(e["endpoint"], e["map"]): e for e in s["road_visibility"]}
    p3, const = road[("P3", "3d vs 2d")], road[("constant", "3d vs constant")]
    assert (p3["a_only"], p3["b_only"], p3["n_pairs"]) == (0, 2, 8)
    assert p3["difference"]["diff"] == pytest.approx(-0.25) and p3["timeouts"] == [0, 1]
    assert p3["reason"] == "8 of the 300 pre-registered seeds"  # primary: only short of its seeds
    assert (const["a_only"], const["b_only"], const["difference"]["diff"]) == (1, 1, 0.0)
    assert const["reason"].startswith("constant road map")
    tested = {(c["a"], c["b"]): c for c in s["comparisons"]}
    c3 = tested[("worst-case-hidden|vis=on|calibrated", "worst-case-hidden|vis=on|calibrated|map=2d")]
    assert c3["family"] == analysis.RULE_FAMILY and p3["p_holm"] == c3["tests"]["collided"]["p_holm"]
    assert p3["p"] == pytest.approx(0.5)  # exact McNemar, 0 vs 2 discordant
    # the other maps are not members of the 3D planner's or IDM+MOBIL's sweeps, and get their own P2 / goal
    p2 = road[("P2", "3d")]
    assert all("map=" not in f["arm"] for f in p2["front"])
    assert road[("goal", "2d")]["a"] == w2.name
    md = "\n".join(output.road_visibility_markdown(s["road_visibility"]))
    assert "| P3 | simvis/occluded-merge-v0 | 3d vs 2d |" in md and "timeouts 0 / 1" in md


def test_the_lidar_map_is_held_against_the_box_map_under_detector_perception():
    """Issue 25 item 5: the box-based map (3D) against the lidar's own, both under ``detector``; the box map
    crashes on seeds 0-3, the lidar map on 0 and 7: 3 vs 1 discordant, +2/8. No goal at the cut-out: no timeouts."""
    cut = "simvis/cutout-v0"
    boxes = study.Arm(cut, "worst-case-hidden", "on", "detector", env_extra={"shadow": "3d"})
    lidar = study.Arm(cut, "worst-case-hidden", "on", "detector", env_extra={"shadow": "lidar"})
    assert (boxes.name, lidar.name) == ("worst-case-hidden|vis=on|detector",
                                        "worst-case-hidden|vis=on|detector|map=lidar")
    rows = rows_of(boxes, [10] * 8, crashes_at(0, 1, 2, 3)) + rows_of(lidar, [10] * 8, crashes_at(0, 7))
    s = analysis.summarize(rows, [boxes, lidar], intervals=False)
    (e,) = s["road_visibility"]
    assert (e["endpoint"], e["map"], e["a"], e["b"]) == ("lidar", "3d vs lidar", boxes.name, lidar.name)
    assert (e["a_only"], e["b_only"], e["difference"]["diff"], e["timeouts"]) == (3, 1, 0.25, None)
    assert e["exploratory"] and e["reason"].startswith("lidar road map")


def test_episodes_written_before_the_road_map_entered_the_name_read_with_it(tmp_path):
    w2 = study.Arm(MERGE, "worst-case-hidden", "on", "calibrated", env_extra={"duration": 30, "shadow": "2d"})
    rows = rows_of(w2, [21] * 3, crashes_at(0, n=3))
    for r in rows:
        r.update(arm="worst-case-hidden|vis=on|calibrated", family="worst-case-hidden|vis=on|calibrated",
                 env_extra=w2.env_extra, params="", ppo_model="final", run="")
    path = output.write_csv(rows, tmp_path / "episodes.csv")
    back, arms = output.read_episodes(path)
    assert [a.name for a in arms] == [w2.name] and {r["arm"] for r in back} == {w2.name}
    assert {r["family"] for r in back} == {w2.family}
    # any other mismatch still names the file and line
    rows[1]["arm"] = "worst-case-hidden|vis=on|oracle"
    output.write_csv(rows, tmp_path / "episodes.csv")
    with pytest.raises(ValueError, match=r"episodes.csv, line 3: arm 'worst-case-hidden\|vis=on\|oracle'"):
        output.read_episodes(tmp_path / "episodes.csv")


def brute_front(points):
    """Independent reference: walk the points by progress, a point is on the front iff no faster point (strictly
    lower progress) reaches its rate, and it has the lowest rate among the points of its own progress."""
    out = []
    for p in points:
        faster = [q[2] for q in points if q[1] < p[1]]
        same = [q[2] for q in points if q[1] == p[1]]
        if (not faster or min(faster) > p[2]) and p[2] == min(same):
            out.append(p)
    return sorted(out, key=lambda p: (p[1], p[2], p[0]))


def test_pareto_front_against_a_brute_force_on_random_sweeps():
    rng = np.random.default_rng(4)
    for _trial in range(300):
        n = int(rng.integers(1, 7))
        # a coarse grid makes ties in progress and in rate frequent
        points = [(f"m{i}", float(rng.integers(0, 5)), float(rng.integers(0, 5)) / 8) for i in range(n)]
        assert analysis.pareto_front(points) == brute_front(points), points


def test_front_weights_are_the_front_interpolated_and_extended_flat():
    rng = np.random.default_rng(5)
    for _trial in range(200):
        n = int(rng.integers(1, 6))
        xs = np.sort(rng.choice(np.arange(5.0, 40.0), size=n, replace=False))
        front = [(f"m{i}", float(x), float(r)) for i, (x, r) in enumerate(zip(xs, np.sort(rng.random(n))[::-1]))]
        x = float(rng.uniform(0.0, 45.0))
        w = analysis.front_weights(front, x)
        rate = {name: r for name, _, r in front}
        assert sum(w.values()) == pytest.approx(1.0) and len(w) <= 2
        # np.interp holds the end values beyond the ends: the pre-registered flat extension
        assert sum(v * rate[k] for k, v in w.items()) == pytest.approx(np.interp(x, xs, [r for _, _, r in front]))
    with pytest.raises(ValueError, match="empty"):
        analysis.front_weights([], 1.0)


def test_front_difference_by_hand_and_its_position():
    seeds = range(10)
    planner = {s: {"collided": False} for s in seeds}
    member = {s: {"collided": True} for s in seeds}
    d = analysis.front_difference(planner, {"m": member}, {"m": 1.0})
    assert (d["mean"], d["lo"], d["hi"], d["position"]) == (-1.0, -1.0, -1.0, "below")
    d = analysis.front_difference(member, {"m": planner}, {"m": 1.0})
    assert d["position"] == "above"
    mixed = {s: {"collided": s < 5} for s in seeds}
    d = analysis.front_difference(mixed, {"m": planner, "n": member}, {"m": 0.5, "n": 0.5})
    assert d["mean"] == 0.0 and d["position"] == "on"  # seeds 0-4: 1 - 0.5, 5-9: 0 - 0.5
    with pytest.raises(ValueError, match="share no evaluation seed"):
        analysis.front_difference({99: {"collided": True}}, {"m": member}, {"m": 1.0})


def test_shadow_comparison_3d_against_2d_by_hand():
    r3 = [{"eval_seed": s, "collided": s in (0, 1), "arrived": s >= 4, "duration": 10.0 + s, "outcome": None}
          for s in range(8)]
    r2 = [{**r, "collided": r["eval_seed"] in (1, 2, 3), "duration": r["duration"] + 1.0} for r in r3]
    c = analysis.shadow_comparison(r3, r2[:6])
    assert c["n_pairs"] == 6
    assert (c["collided"]["a_only"], c["collided"]["b_only"]) == (1, 2)
    assert c["collided"]["difference"]["diff"] == pytest.approx(-1 / 6)
    assert c["duration"]["difference"]["mean"] == pytest.approx(-1.0)
    assert c["timeouts"] == [2, 1]  # seeds 2, 3 (3D), seed 0 (2D): neither crashed nor arrived


@pytest.mark.parametrize("name", ["road-visibility-intersection", "road-visibility-occluded-merge",
                                  "road-visibility-junction-oracle", "road-visibility-junction-calibrated"])
def test_the_committed_side_parts_carry_their_endpoints_labelled_exploratory(name):
    d = REPO / "results" / "study" / "side" / name
    s = json.loads((d / "summary.json").read_text())
    assert s["road_visibility"] and all(e["exploratory"] for e in s["road_visibility"])
    assert "EXPLORATORY" in (d / "summary.md").read_text()


def test_the_junction_goal_row_against_idm_mobil_under_oracle():
    """The committed merge of the 600-seed IDM+MOBIL oracle arm with the junction's exploratory part: the goal row
    pairs the planner's 204 seeds with it; the difference recounted from the committed episodes."""
    d = REPO / "results/study/side/road-visibility-junction-oracle"
    s = json.loads((d / "summary.json").read_text())
    (g,) = [e for e in s["road_visibility"] if e["endpoint"] == "goal"]
    assert g["b"] == "idm-mobil|vis=off|oracle" and g["n_pairs"] == 204 and g["exploratory"]
    rows, _ = output.read_episodes(d / "episodes.csv")
    crash = {arm: {r["eval_seed"]: r["collided"] for r in rows if r["arm"] == arm} for arm in (g["a"], g["b"])}
    seeds = sorted(set(crash[g["a"]]) & set(crash[g["b"]]))
    assert len(seeds) == 204
    assert g["difference"]["diff"] == pytest.approx(
        (sum(crash[g["a"]][x] for x in seeds) - sum(crash[g["b"]][x] for x in seeds)) / 204)
    assert g["crash_goal_met"] is False and g["progress_goal_met"] is False


def test_a_one_key_scenario_config_keeps_the_study_horizon():
    """--scenario-config '{"<left turn>": {"shadow": "2d"}}' (docs/study.md's 2D arm) runs at the study's 30 s
    horizon, paired with the 3D arm, not at highway-env's default; a key given explicitly wins."""
    from agents.study import runner
    from agents.study.cli import config_from_args

    lt = "simvis/left-turn-v0"
    cfg = config_from_args(["--episodes", "1", "--scenarios", f"{lt},simvis/cutout-v0", "--planners",
                            "worst-case-hidden", "--column-controls", "", "--scenario-config",
                            json.dumps({lt: {"shadow": "2d"}, "simvis/cutout-v0": {"duration": 12}})])
    extra = {a.scenario: json.loads(a.env_extra) for a in runner.build_arms(cfg)}
    assert extra == {lt: {"duration": 30, "shadow": "2d"}, "simvis/cutout-v0": {"duration": 12}}
    three_d = {a.scenario: json.loads(a.env_extra) for a in runner.build_arms(config_from_args(
        ["--episodes", "1", "--scenarios", lt, "--planners", "worst-case-hidden", "--column-controls", ""]))}
    assert three_d[lt] == {"duration": 30}
