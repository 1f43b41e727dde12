"""The study end to end at a tiny size (agents.study.cli, the --quick path), the guards, merging, Ray, Pareto."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from agents import study
from agents.study import cli


def test_quick_path_end_to_end(tmp_path):
    out = tmp_path / "demo"
    res = cli.main([
        "--quick", "--episodes", "2", "--scenarios", "simvis/merge-v0", "--planners", "idm-mobil,visibility-rule",
        "--backend", "serial", "--workers", "1", "--out", str(out), "--no-progress",
    ])
    for name in ("episodes.csv", "summary.json", "summary.md", "collision_rate.png", "min_ttc.png",
                 "partner_visibility.png", "time_to_arrival.png", "pareto.png"):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    quick = ("oracle", "occluded", "calibrated")  # --quick's perceptions, column control constant only
    arms = {a.name for a in study.rule_arms("simvis/merge-v0", perceptions=quick, controls=("constant",))}
    assert {r["arm"] for r in rows} == arms and len(rows) == 2 * len(arms)
    assert {r["outcome"] for r in rows} <= {"crash", "arrival", "timeout"}
    # every arm ran on the same evaluation seeds, disjoint from training seeds
    seeds = {a: sorted(int(r["eval_seed"]) for r in rows if r["arm"] == a) for a in arms}
    assert len({tuple(v) for v in seeds.values()}) == 1 and min(next(iter(seeds.values()))) >= 10_000_000
    summ = json.loads((out / "summary.json").read_text())
    assert summ["meta"]["quick"] is True and "QUICK" in summ["meta"]["size"]
    part = summ["meta"]["parts"][-1]
    assert part["command"].startswith("scripts/compare_planners.py --quick") and part["commit"]
    assert part["seeds"] == [10_000_000, 10_000_001] and part["config"]["scenarios"] == ["simvis/merge-v0"]
    assert {a["arm"] for a in summ["arms"]} == arms and all(a["n"] == 2 for a in summ["arms"])
    for a in summ["arms"]:
        c = a["collision"]
        assert 0.0 <= c["lo"] <= c["rate"] <= c["hi"] <= 1.0 and "arrival" in a and "time_to_arrival" in a
    # (on the merge nothing is hidden: with 2 episodes the occluded arm may repeat the oracle arm's episodes, an
    # identity rather than a test)
    assert any(c["question"].startswith("cost of occluded") for c in summ["comparisons"] + summ["identities"])
    n_tests = sum(len(c["tests"]) for c in summ["comparisons"])
    assert summ["family_size"] == n_tests  # Holm over the whole rule-planner family, not per row
    md = (out / "summary.md").read_text()
    assert "idm-mobil|vis=off|oracle" in md and ("Paired comparisons" in md or "### Identities" in md)
    assert res["meta"]["timing"]["simvis/merge-v0"]["episodes"] == len(rows)
    assert all(isinstance(p, str) for p in res["paths"]["plots"])  # printed JSON shows paths as strings


def test_seeds_shared_and_jobs_cover_all():
    arms = study.rule_arms("simvis/merge-v0", ("occluded",))
    jobs = study.make_jobs(arms, 5, 2)
    per_arm = {}
    for j in jobs:
        per_arm.setdefault(j["arm"]["visibility"] + j["arm"]["planner"], []).extend(j["seeds"])
    assert all(sorted(v) == list(range(10_000_000, 10_000_005)) for v in per_arm.values())
    with pytest.raises(ValueError, match="needs at least one trained run"):
        study.Arm("simvis/merge-v0", "ppo", "on", "occluded")
    with pytest.raises(ValueError, match="backend"):
        study.run_jobs(jobs[:1], backend="cluster", progress=False)
    with pytest.raises(ValueError, match="chunk"):
        study.make_jobs(arms, 5, 0)


@pytest.mark.parametrize(("argv", "message"), [
    (["--chunk", "0"], "--chunk must be a positive integer"),
    (["--chunk", "-3"], "--chunk must be a positive integer"),
    (["--perceptions", "ocluded"], "perception 'ocluded' is not a perception mode; known: .*occluded"),
    (["--scenarios", "highway-v0"], "not a simvis env id.*use 'simvis/highway-v0'"),
    (["--planners", "idm"], "unknown planner"),
])
def test_bad_command_lines_fail_in_the_main_process(argv, message, capsys):
    with pytest.raises(SystemExit):
        cli.config_from_args(["--episodes", "1", *argv])
    assert pytest.importorskip("re").search(message, capsys.readouterr().err)


def test_worker_error_is_one_line_with_the_cause():
    arm = study.Arm("simvis/merge-v0", "idm-mobil", "off", "occluded", params=(("no_such_param", 1.0),))
    jobs = study.make_jobs([arm], 1, 1)
    with pytest.raises(study.JobError) as e:
        study.run_jobs(jobs, backend="serial", progress=False)
    msg = str(e.value)
    assert "\n" not in msg and "seeds 10000000" in msg and "ValueError" in msg and "no_such_param" in msg


def test_empty_ppo_grid_names_the_folder(tmp_path):
    with pytest.raises(ValueError, match=str(tmp_path.resolve())):
        study.ppo_arms(tmp_path, ["simvis/intersection-v0"], [("on", "occluded")], seeds=2, steps=0)


def test_ppo_run_serves_only_a_matching_arm():
    arm = study.Arm("simvis/intersection-v0", "ppo", "on", "occluded", ("r",))
    good = {"env_id": "simvis/intersection-v0", "env_config": arm.env_config()}
    assert study.run_serves_arm(good, arm) is None
    assert "env 'simvis/merge-v0'" in study.run_serves_arm({**good, "env_id": "simvis/merge-v0"}, arm)
    other = {**good, "env_config": {**arm.env_config(), "perception": "oracle"}}
    assert "perception='oracle'" in study.run_serves_arm(other, arm)
    vis = {**good, "env_config": {**arm.env_config(), "visibility_feature": "constant"}}
    assert "trained with visibility_feature='constant'" in study.run_serves_arm(vis, arm)
    extra = {**good, "env_config": {**arm.env_config(), "duration": 99}}
    assert "duration=99" in study.run_serves_arm(extra, arm)
    guarded = {**good, "ppo_config": {"lane_change_guard": "SLOWER"}}  # a ppo arm runs the bare env
    assert "lane_change_guard='SLOWER'" in study.run_serves_arm(guarded, arm)
    assert study.run_serves_arm({**good, "ppo_config": {"lane_change_guard": None}}, arm) is None
    behind = study.Arm("simvis/intersection-v0", "ppo-guard", "on", "occluded", ("r",))
    assert study.run_serves_arm(guarded, behind) is None
    assert "trained without a lane-change guard" in study.run_serves_arm(good, behind)


def test_ppo_guard_arm_finds_trains_and_evaluates_behind_the_guard(tmp_path):
    """A ppo-guard arm's runs are trained behind the guard (their -guard-<veto> directory), evaluated through
    GuardedPolicy with the run's veto, and the unguarded arm of the same folder does not pick them up."""
    from agents.lane_change_guard import GuardedPolicy

    sc = "simvis/cutout-v0"
    tiny = {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "net_arch": (8,), "eval_every": 10_000, "eval_episodes": 1,
            "checkpoint_every": 32}
    (arm,) = study.ppo_arms(tmp_path, [sc], [("on", "calibrated")], seeds=1, steps=32, progress=False,
                            overrides=tiny, guard="IDLE")
    assert arm.name == "ppo-guard|vis=on|calibrated" and arm.ppo_runs[0].endswith("cutout-v0-on-calibrated-guard-idle-s0")
    cfg = json.loads((tmp_path / "cutout-v0-on-calibrated-guard-idle-s0" / "config.json").read_text())
    assert cfg["ppo_config"]["lane_change_guard"] == "IDLE"
    env = study.make_env_for(arm)
    pol = study.planner_for(arm, env, arm.ppo_runs[0])
    assert isinstance(pol, GuardedPolicy) and pol.check.veto == "IDLE"
    env.close()
    with pytest.raises(ValueError, match="no PPO run found"):
        study.ppo_arms(tmp_path, [sc], [("on", "calibrated")], seeds=1, steps=0)
    (row,) = study.run_jobs(study.make_jobs([arm], 1, 1), backend="serial", progress=False)
    assert row["arm"] == arm.name and row["planner"] == "ppo-guard"
    pairs = study.comparisons([arm, study.Arm(sc, "idm-mobil", "off", "calibrated")])
    assert [(a, b) for _, a, b, _ in pairs] == [(arm.name, "idm-mobil|vis=off|calibrated")]


def test_ppo_run_serves_only_the_arm_of_its_policy():
    mlp_arm = study.Arm("simvis/intersection-v0", "ppo", "on", "occluded", ("r",))
    attn_arm = study.Arm("simvis/intersection-v0", "ppo-attn", "on", "occluded", ("r",))
    base = {"env_id": "simvis/intersection-v0", "env_config": mlp_arm.env_config()}
    attn = {**base, "ppo_config": {"policy": "ego-attention", "lane_change_guard": None}}
    assert study.run_serves_arm(attn, attn_arm) is None
    assert "trained with policy='ego-attention'; a ppo arm evaluates policy='mlp' runs" in study.run_serves_arm(attn, mlp_arm)
    assert "a ppo-attn arm evaluates policy='ego-attention'" in study.run_serves_arm(base, attn_arm)  # no field: MLP
    assert study.run_serves_arm(base, mlp_arm) is None


def test_ppo_attn_arm_finds_trains_and_evaluates_warm_started_attention_runs(tmp_path):
    """A ppo-attn arm's runs are ego-attention runs (their -attn directory; with a part's warm start, -attn-bc-);
    the MLP arm of the same folder does not pick them up, nor a part without the warm start."""
    from agents.ppo.attention import EgoAttentionExtractor

    sc = "simvis/cutout-v0"
    tiny = {"n_steps": 16, "batch_size": 16, "n_epochs": 1, "net_arch": (8,), "eval_every": 10_000, "eval_episodes": 1,
            "checkpoint_every": 16, "attention_dim": 8, "warm_start_episodes": 1, "warm_start_epochs": 1}
    (arm,) = study.ppo_arms(tmp_path, [sc], [("off", "calibrated")], seeds=1, steps=16, progress=False,
                            overrides=tiny, planner="ppo-attn", warm_start="idm-mobil")
    assert arm.name == "ppo-attn|vis=off|calibrated"
    assert arm.ppo_runs[0].endswith("cutout-v0-off-calibrated-attn-bc-idm-mobil-s0")
    pol = study.planner_for(arm, study.make_env_for(arm), arm.ppo_runs[0])
    assert isinstance(pol.model.policy.features_extractor, EgoAttentionExtractor)
    with pytest.raises(ValueError, match="no PPO run found"):  # the MLP arm looks for its own directories
        study.ppo_arms(tmp_path, [sc], [("off", "calibrated")], seeds=1, steps=0, warm_start="idm-mobil")
    (row,) = study.run_jobs(study.make_jobs([arm], 1, 1), backend="serial", progress=False)
    assert row["arm"] == arm.name and row["planner"] == "ppo-attn"
    pairs = study.comparisons([arm, study.Arm(sc, "idm-mobil", "off", "calibrated")])
    assert [(a, b) for _, a, b, _ in pairs] == [(arm.name, "idm-mobil|vis=off|calibrated")]
    # a run in the right directory but not warm-started as the part says is refused with the reason
    d = tmp_path / "cutout-v0-off-calibrated-attn-bc-idm-mobil-s0" / "config.json"
    cfg = json.loads(d.read_text())
    cfg["ppo_config"]["warm_start"] = None
    d.write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="warm-started from None, the part's PPO runs from 'idm-mobil'"):
        study.ppo_arms(tmp_path, [sc], [("off", "calibrated")], seeds=1, steps=0, planner="ppo-attn",
                       warm_start="idm-mobil")


@pytest.mark.slow  # starts a local Ray cluster (fast twin: the process backend in test_quick_path_end_to_end)
def test_ray_backend_matches_serial():
    ray = pytest.importorskip("ray")
    arms = [study.Arm("simvis/merge-v0", "idm-mobil", "off", "occluded")]
    jobs = study.make_jobs(arms, 2, 2)
    serial = study.run_jobs(jobs, backend="serial", progress=False)
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        remote = study.run_jobs(jobs, backend="ray", workers=1, progress=False)
    finally:
        ray.shutdown()
    key = lambda r: r["eval_seed"]  # noqa: E731
    for a, b in zip(sorted(serial, key=key), sorted(remote, key=key)):
        assert {k: v for k, v in a.items() if k != "wall_s"} == {k: v for k, v in b.items() if k != "wall_s"}


def test_add_to_merges_earlier_parts_with_their_provenance(tmp_path):
    out = tmp_path / "s"
    common = ["--episodes", "1", "--scenarios", "simvis/merge-v0", "--backend", "serial", "--workers", "1",
              "--no-progress", "--perceptions", "occluded"]
    cli.main([*common, "--planners", "idm-mobil", "--out", str(out)])
    cli.main([*common, "--planners", "visibility-rule", "--out", str(tmp_path / "t")])
    cli.main([*common, "--planners", "", "--out", str(out), "--add-to", str(out), str(tmp_path / "t")])
    rows, arms = study.read_episodes(out / "episodes.csv")
    assert {a.name for a in arms} == {"idm-mobil|vis=off|occluded", "visibility-rule|vis=on|occluded",
                                      "visibility-rule|vis=constant|occluded", "visibility-rule|vis=shuffled|occluded"}
    assert isinstance(rows[0]["collided"], bool) and isinstance(rows[0]["eval_seed"], int)
    summ = json.loads((out / "summary.json").read_text())
    assert len(summ["arms"]) == 4  # (1 merge episode: the arms may repeat each other's, identities not tests)
    assert any(c["question"] == "visibility rules vs IDM+MOBIL" for c in summ["comparisons"] + summ["identities"])
    parts = summ["meta"]["parts"]
    assert [p["config"]["planners"] for p in parts] == [["idm-mobil"], ["visibility-rule"], []]
    assert all(p["commit"] and p["command"].startswith("scripts/compare_planners.py") for p in parts)


def test_pareto_sweep_tiny_end_to_end(tmp_path):
    """A sweep of the IDM time gap (2 values) and the creep distance of idm-creep, 1 episode each, on the
    intersection: one arm per value, one family line each on pareto.png, the parameters in episodes.csv."""
    out = tmp_path / "p"
    res = cli.main(["--episodes", "1", "--scenarios", "simvis/intersection-v0", "--perceptions", "occluded",
                    "--planners", "idm-creep", "--sweep", "idm-mobil:time_gap=1/2,idm-creep:approach_distance=15",
                    "--backend", "serial", "--workers", "1", "--no-progress", "--out", str(out)])
    names = {a["arm"] for a in res["summary"]["arms"]}
    assert names == {"idm-creep|vis=off|occluded", "idm-mobil|vis=off|occluded|time_gap=1",
                     "idm-mobil|vis=off|occluded|time_gap=2", "idm-creep|vis=off|occluded|approach_distance=15"}
    fams = {a["family"] for a in res["summary"]["arms"]}
    assert fams == {"idm-creep|vis=off|occluded", "idm-mobil|vis=off|occluded"}
    assert (out / "pareto.png").stat().st_size > 0
    rows, arms = study.read_episodes(out / "episodes.csv")
    assert {a.params for a in arms} == {(), (("time_gap", 1.0),), (("time_gap", 2.0),),
                                        (("approach_distance", 15.0),)}


def synthetic_rows(arm: study.Arm, durations, crashes):
    rows = []
    for i, (d, c) in enumerate(zip(durations, crashes)):
        rows.append({"scenario": arm.scenario, "arm": arm.name, "family": arm.family, "planner": arm.planner,
                     "visibility": arm.visibility, "perception": arm.perception, "train_index": 0,
                     "eval_seed": 10_000_000 + i, "collided": c, "arrived": not c, "outcome": "crash" if c else
                     "arrival", "duration": float(d), "partner_known": True if c else None,
                     "partner_min_visibility": 0.5 if c else None, "partner_low_visibility": False if c else None,
                     "lad_status": "avoidable" if c else "no_collision", "lad_partner_hidden": c and i % 2 == 0,
                     "mean_speed": 5.0, "wall_s": 1.0, "steps": 10})
    return rows


def test_matched_progress_picks_the_nearest_sweep_point_and_holm_covers_it():
    sc, p = "simvis/intersection-v0", "calibrated"
    rule = study.Arm(sc, "visibility-rule", "on", p)
    creeps = [study.Arm(sc, "idm-creep", "off", p, params=(("approach_distance", d),)) for d in (10, 20, 30)]
    base = study.Arm(sc, "idm-creep", "off", p)
    n = 40
    rows = synthetic_rows(rule, [10.0] * n, [i < 2 for i in range(n)])
    for arm, d in zip(creeps, (8.0, 10.5, 14.0)):
        rows += synthetic_rows(arm, [d] * n, [i < 6 for i in range(n)])
    rows += synthetic_rows(base, [16.0] * n, [i < 8 for i in range(n)])
    summ = study.summarize(rows, [rule, *creeps, base])
    matched = [c for c in summ["comparisons"] if c["question"].endswith("at matched progress")]
    assert len(matched) == 1
    m = matched[0]
    # Progress over the crash-free episodes (crashes do not bend it): rule 10 s; sweep points 8, 10.5, 14 s: the
    # nearest is 10.5 (study v2's restricted mean, a crash counted as the 16 s horizon, picked the same point:
    # rule 10 + 2/40 * 6 = 10.3, sweep 9.2, 11.325, 14.3).
    assert m["progress_a"] == pytest.approx(10.0) and m["progress_b"] == pytest.approx(10.5)
    assert m["b"] == "idm-creep|vis=off|calibrated|approach_distance=20"
    col = m["tests"]["collided"]
    assert (col["a_only"], col["b_only"]) == (0, 4)
    assert col["difference"]["diff"] == pytest.approx(-0.1) and col["difference"]["lo"] < -0.1 < 0
    # The default comparison (rule vs the creep at its default) is there too, and Holm spans both.
    assert any(c["question"] == "visibility rules vs IDM+creep" for c in summ["comparisons"])
    ps = [t["p"] for c in summ["comparisons"] for t in c["tests"].values()]
    assert summ["family_size"] == len(ps) > len(m["tests"]) and summ["families"] == {"rule planners": len(ps)}
    from agents import stats

    assert [t["p_holm"] for c in summ["comparisons"] for t in c["tests"].values()] == stats.holm(ps)
    arm = next(a for a in summ["arms"] if a["arm"] == rule.name)
    assert arm["time_to_arrival"]["median"] == 10.0 and arm["collision_partner"]["collisions"] == 2
    assert arm["collision_partner"]["hidden_at_last_avoidable_decision"] == 1


def test_a_matched_pair_equal_to_the_default_pair_is_one_test_in_the_family():
    # The sweep point nearest the planner in progress is the creep's default: the default comparison and the
    # matched one are the same two arms on the same pairs, so Holm must count that test once, not twice.
    sc, p = "simvis/intersection-v0", "calibrated"
    cal, base, far = (study.Arm(sc, "visibility-calibrated", "on", p), study.Arm(sc, "idm-creep", "off", p),
                      study.Arm(sc, "idm-creep", "off", p, params=(("approach_distance", 60),)))
    # (arm, time-to-arrival of every episode, crashes among the 40): the default creep is nearest the planner
    rows = [r for arm, d, k in ((cal, 10.0, 2), (base, 10.5, 6), (far, 15.0, 1))
            for r in synthetic_rows(arm, [d] * 40, [i < k for i in range(40)])]
    summ = study.summarize(rows, [cal, base, far])
    pairs = [(c["a"], c["b"]) for c in summ["comparisons"]]
    assert len(pairs) == len(set(pairs))
    c = next(c for c in summ["comparisons"] if (c["a"], c["b"]) == (cal.name, base.name))
    assert c["question"] == "calibrated margins vs IDM+creep, at matched progress" and "progress_b" in c
    assert summ["family_size"] == sum(len(c["tests"]) for c in summ["comparisons"])
    (prim,) = [e for e in summ["primary"] if e["scenario"] == sc]
    assert prim["b"] == base.name and prim["matched"]


def test_shuffled_column_permutes_values_among_listed_rows():
    from agents.study.backends import ShuffledColumn

    seen = []
    pol = ShuffledColumn(lambda obs: seen.append(obs) or 0, ["presence", "x", "y", "vx", "vy", "visibility"])
    obs = np.zeros((6, 6))
    obs[:4, 0] = 1.0  # ego + 3 listed rows; rows 4, 5 are padding
    obs[:, -1] = [1.0, 0.1, 0.5, 0.9, 0.0, 0.0]
    for _ in range(20):
        pol(obs)
    out = np.array(seen)
    np.testing.assert_array_equal(out[:, 0, -1], 1.0)  # the ego row keeps its own value
    np.testing.assert_array_equal(out[:, 4:, -1], 0.0)  # padding stays padding
    assert all(sorted(o[1:4, -1]) == [0.1, 0.5, 0.9] for o in out)
    assert len({tuple(o[1:4, -1]) for o in out}) > 1  # really shuffled
    np.testing.assert_array_equal(out[:, :, :-1], np.broadcast_to(obs[:, :-1], out[:, :, :-1].shape))
    pol.reset()
    seen.clear()
    pol(obs)
    assert tuple(seen[0][1:4, -1]) == tuple(out[0, 1:4, -1])  # seeded from the episode's first observation
    with pytest.raises(ValueError, match="last 'visibility'"):
        ShuffledColumn(lambda obs: 0, ["presence", "x", "y"])


def test_ppo_arm_rates_get_the_hierarchical_interval_over_training_seeds():
    """Seed 0 never crashes, seed 1 always does: pooled over 40 episodes Wilson says 0.5 [0.35, 0.65], but with
    two training seeds the policy's crash rate may be anything from 0 to 1 (a resample draws seed 0 twice, or
    seed 1 twice): the interval must say so."""
    sc = "simvis/intersection-v0"
    arm = study.Arm(sc, "ppo", "on", "calibrated", ("run-s0", "run-s1"))
    rows = []
    for seed in (0, 1):
        for r in synthetic_rows(arm, [10.0] * 20, [seed == 1] * 20):
            rows.append({**r, "train_index": seed})
    a = study.summarize(rows, [arm])["arms"][0]
    col = a["collision"]
    assert col["rate"] == pytest.approx(0.5) and (col["k"], col["n"]) == (20, 40)
    assert col["wilson"][0] == pytest.approx(0.352, abs=1e-3) and col["wilson"][1] == pytest.approx(0.648, abs=1e-3)
    assert (col["lo"], col["hi"]) == (0.0, 1.0) and "2 training seeds" in col["interval"]
    assert a["arrival"]["lo"] == 0.0 and a["arrival"]["hi"] == 1.0
    one = study.summarize([r for r in rows if r["train_index"] == 1], [arm])["arms"][0]["collision"]
    assert "interval" not in one and one["rate"] == 1.0  # one seed: Wilson as for a rule arm


def test_ppo_arms_at_another_collision_penalty_are_compared_at_that_penalty():
    """The intersection grid trains at collision penalty 3: its arms are ppo|...|collision_penalty=3 and must
    still be compared with each other (not with a default-penalty arm, and not dropped)."""
    sc, p = "simvis/intersection-fast-v0", "calibrated"
    pen = (("collision_penalty", 3.0),)
    arms = [study.Arm(sc, "ppo", v, per, ("r",), params=pen) for v, per in (("on", p), ("off", p), ("off", "oracle"))]
    arms.append(study.Arm(sc, "ppo", "constant", p, ("r",)))  # default penalty: no partner at penalty 3
    pairs = {(a, b): q for _, a, b, q in study.comparisons(arms)}
    assert pairs == {
        ("ppo|vis=on|calibrated|collision_penalty=3", "ppo|vis=off|calibrated|collision_penalty=3"):
            "PPO with vs without visibility (collision_penalty=3)",
        ("ppo|vis=off|calibrated|collision_penalty=3", "ppo|vis=off|oracle|collision_penalty=3"):
            "cost of calibrated perception for PPO (collision_penalty=3)",
    }


def test_every_ppo_arm_is_compared_with_idm_mobil_under_its_perception():
    """The target of issue 11 is a PPO arm against IDM+MOBIL under the same perception: each bare PPO arm gets
    that paired test (as the guarded arms do), and none is made against IDM+MOBIL under another perception."""
    sc = "simvis/cutout-v0"
    arms = [study.Arm(sc, "ppo", v, "calibrated", ("r",)) for v in ("on", "off", "constant")]
    arms += [study.Arm(sc, "ppo", "off", "occluded", ("r",)), study.Arm(sc, "ppo", "off", "oracle", ("r",))]
    arms += [study.Arm(sc, "idm-mobil", "off", "calibrated"), study.Arm(sc, "idm-mobil", "off", "oracle")]
    pairs = {(a, b): q for _, a, b, q in study.comparisons(arms) if b.startswith("idm-mobil")}
    assert pairs == {
        ("ppo|vis=on|calibrated", "idm-mobil|vis=off|calibrated"): "PPO with visibility vs IDM+MOBIL",
        ("ppo|vis=off|calibrated", "idm-mobil|vis=off|calibrated"): "PPO without visibility vs IDM+MOBIL",
        ("ppo|vis=constant|calibrated", "idm-mobil|vis=off|calibrated"): "PPO constant column vs IDM+MOBIL",
        ("idm-mobil|vis=off|calibrated", "idm-mobil|vis=off|oracle"): "cost of calibrated perception for IDM+MOBIL",
        ("ppo|vis=off|oracle", "idm-mobil|vis=off|oracle"): "PPO vs IDM+MOBIL under oracle perception",
    }
    every = study.comparisons(arms)
    assert len(every) == len(set(every)), "a pair is listed twice (once per non-oracle perception)"


def test_ppo_against_a_rule_planner_pairs_every_training_seed_on_the_evaluation_seed():
    """Hand-worked: a PPO arm of 3 training seeds against IDM+MOBIL (one) on 4 evaluation seeds. Pairing on
    (training index, seed) used to keep only training seed 0 (0 crashes against 2: -50 points); the PPO arm's
    rates per evaluation seed are 1/3, 0, 2/3, 2/3 against 1, 0, 0, 1, so the difference is -1/12. The training
    seed is the unit of the test: per training seed 0, 3/4, 2/4 against IDM's 2/4, differences -1/2, +1/4, 0;
    of the 8 sign flips every one has |mean| >= 1/12, so the sign-flip p is 1 (floor 2/8)."""
    sc = "simvis/cutout-v0"
    ppo = study.Arm(sc, "ppo", "off", "calibrated", ("r0", "r1", "r2"))
    idm = study.Arm(sc, "idm-mobil", "off", "calibrated")
    rows = synthetic_rows(idm, [10.0] * 4, [True, False, False, True])
    for k, crashes in enumerate(([False] * 4, [True, False, True, True], [False, False, True, True])):
        for r in synthetic_rows(ppo, [10.0] * 4, crashes):
            rows.append({**r, "train_index": k})
    (c,) = [c for c in study.summarize(rows, [ppo, idm])["comparisons"] if c["b"] == idm.name]
    col = c["tests"]["collided"]
    assert c["n_pairs"] == 4 and c["pairing"] == "training-seed" and (c["n_train_a"], c["n_train_b"]) == (3, 1)
    assert col["difference"]["diff"] == pytest.approx(-1 / 12)
    assert (col["a_only"], col["b_only"]) == (1, 2)
    assert col["test"] == "sign-flip over training seeds" and col["p"] == 1.0 and col["p_floor"] == 0.25
    assert c["exploratory"] and c["family"] == f"learned planners, {sc}"
    assert "training-seed" not in str(study.summarize(rows, [ppo])["comparisons"])
    md = study.summary_markdown(study.summarize(rows, [ppo, idm]))
    assert "The training seed is the unit" in md and "| exploratory | 3 / 1 | 4 |" in md


def test_primary_endpoint_is_the_matched_comparison_once_the_sweep_ran():
    sc, p = "simvis/intersection-v0", "calibrated"
    cal = study.Arm(sc, "visibility-calibrated", "on", p)
    base = study.Arm(sc, "idm-creep", "off", p)
    near = study.Arm(sc, "idm-creep", "off", p, params=(("approach_distance", 20.0),))
    n = 40
    rows = synthetic_rows(cal, [10.0] * n, [i < 2 for i in range(n)])
    rows += synthetic_rows(base, [16.0] * n, [i < 8 for i in range(n)])
    alone = study.summarize(rows, [cal, base])["primary"]
    assert [(e["b"], e["matched"], e["a_only"], e["b_only"]) for e in alone] == [(base.name, False, 0, 6)]
    rows += synthetic_rows(near, [10.5] * n, [i < 6 for i in range(n)])
    summ = study.summarize(rows, [cal, base, near])
    (e,) = summ["primary"]
    assert e["b"] == near.name and e["matched"] and (e["a_only"], e["b_only"]) == (0, 4)
    assert e["difference"]["diff"] == pytest.approx(-0.1) and e["p_holm"] >= e["p"]
    md = study.summary_markdown(summ)
    assert "### Primary endpoints" in md and f"| {sc} | {cal.name} | {near.name} | yes | 10.00 / 10.50 | 40 | 0/4 |" in md


def test_bad_sweep_value_is_one_line_before_any_episode(capsys):
    """A negative time gap was accepted and run; now IDMParams refuses it and the CLI says so in one line."""
    with pytest.raises(SystemExit) as e:
        cli.main(["--episodes", "1", "--scenarios", "simvis/merge-v0", "--perceptions", "oracle", "--planners", "",
                  "--sweep", "idm-mobil:time_gap=-1", "--workers", "1", "--backend", "serial", "--no-progress",
                  "--out", "/nonexistent/never-written"])
    msg = str(e.value)
    assert msg.startswith("compare_planners.py: arm idm-mobil|vis=off|oracle|time_gap=-1: ") and "\n" not in msg
    assert "IDMParams.time_gap must be >= 0, got -1" in msg
    from agents.rule_based import IDMParams

    with pytest.raises(ValueError, match=r"IDMParams.a_max must be > 0, got 0"):
        IDMParams(a_max=0)
    with pytest.raises(ValueError, match=r"IDMParams.s0 must be a finite number, got nan"):
        IDMParams(s0=float("nan"))


def test_collisions_by_partner_role_and_lane_changes_in_the_summary():
    """Hand-counted: 10 episodes, 3 crashes (2 into the hazard, 1 into other traffic), lane changes in 4 episodes
    at 0.4, 0.4, 1.0 and 2.0 s. A second arm from a part written before roles existed reads "not recorded"."""
    sc = "simvis/cutout-v0"
    new, old = study.Arm(sc, "ppo", "on", "calibrated", ("run-s0",)), study.Arm(sc, "idm-mobil", "off", "calibrated")
    crashes = [i < 3 for i in range(10)]
    rows = synthetic_rows(new, [14.0] * 10, crashes)
    firsts = [0.4, None, 0.4, None, 1.0, None, None, 2.0, None, None]
    for i, r in enumerate(rows):
        r.update(partner_role=("hazard", "hazard", "other")[i] if i < 3 else None,
                 lane_changes=0 if firsts[i] is None else 1 + (i == 4), first_lane_change_time=firsts[i])
    rows += synthetic_rows(old, [14.0] * 10, crashes)  # no partner_role, no lane_changes
    a, b = study.summarize(rows, [new, old])["arms"]
    assert a["collision_partner"]["by_role"] == {"hazard": 2, "other": 1}
    assert b["collision_partner"]["by_role"] == {"not recorded": 3} and "lane_change" not in b
    assert (a["lane_change"]["k"], a["lane_change"]["n"]) == (4, 10)
    assert a["first_lane_change_time"] == {"n": 4, "median": pytest.approx(0.7), "q25": pytest.approx(0.4),
                                           "q75": pytest.approx(1.25)}
    assert a["lane_changes"]["mean"] == pytest.approx(0.5)  # 1 + 1 + 2 + 1 changes over 10 episodes
    md = study.summary_markdown(study.summarize(rows, [new, old]))
    assert "| arm | collisions | hazard | other | not recorded |" in md
    assert f"| {new.name} | 3 | 2 | 1 | 0 | 40.0 [" in md and "| 0.7 (0.4-1.2) |" in md
    assert f"| {old.name} | 3 | 0 | 0 | 3 | - | - |" in md
    # No collision anywhere: no role columns, and the rows as wide as the header.
    calm = [{**r, "collided": False, "outcome": "arrival", "partner_role": None} for r in rows if r["arm"] == new.name]
    md = study.summary_markdown(study.summarize(calm, [new]))
    table = md[md.index("| arm | collisions |"):].split("\n\n")[0].splitlines()
    assert table[0] == ("| arm | collisions | episodes with a lane change % [95% CI] | first lane change s: median "
                        "(quartiles) |")
    assert table[1] == "|---|---|---|---|"
    assert table[2].startswith(f"| {new.name} | 0 | 40.0 [") and table[2].endswith(" | 0.7 (0.4-1.2) |")


def test_ppo_warm_start_of_a_part_is_checked_and_parsed():
    from agents.study.cli import config_from_args
    from agents.study.runner import StudyConfig

    assert config_from_args(["--ppo-warm-start", "idm-mobil"]).ppo_warm_start == "idm-mobil"
    assert config_from_args([]).ppo_warm_start is None
    with pytest.raises(ValueError, match="ppo_warm_start must be None or a rule planner name, .* got 'idm'"):
        StudyConfig(ppo_warm_start="idm")


def test_a_best_model_part_evaluates_each_runs_best_zip(tmp_path):
    """--ppo-model best: the arm (named ...|model=best) evaluates each run's best.zip, refuses a run without one,
    records which model it evaluated, and is compared with IDM+MOBIL like the final-model arm."""
    from agents.ppo import BEST_MODEL, best_model_step
    from agents.study.cli import config_from_args
    from agents.study.parts import ppo_run_records
    from agents.study.runner import StudyConfig

    sc = "simvis/merge-v0"
    tiny = {"n_steps": 16, "batch_size": 16, "n_epochs": 1, "net_arch": (8,), "eval_every": 16, "eval_episodes": 1,
            "checkpoint_every": 16}
    (final,) = study.ppo_arms(tmp_path, [sc], [("on", "occluded")], seeds=1, steps=48, progress=False, overrides=tiny)
    run = final.ppo_runs[0]
    (best,) = study.ppo_arms(tmp_path, [sc], [("on", "occluded")], seeds=1, steps=0, ppo_model="best")
    assert best.name == best.family == "ppo|vis=on|occluded|model=best" and final.family == final.name
    pen = study.Arm(sc, "ppo", "on", "occluded", ("r",), params=(("collision_penalty", 3.0),), ppo_model="best")
    assert pen.name == "ppo|vis=on|occluded|model=best|collision_penalty=3" and pen.variant == "|model=best|collision_penalty=3"
    step = best_model_step(run)
    assert study.planner_for(best, study.make_env_for(best), run).model.num_timesteps == step
    assert study.planner_for(final, study.make_env_for(final), run).model.num_timesteps == 48
    (rec,) = ppo_run_records([best])
    assert rec["model"] == BEST_MODEL and rec["model_steps"] == step and rec["trained_steps"] == 48
    assert ppo_run_records([final])[0]["model"] == "model.zip"
    (row,) = study.run_jobs(study.make_jobs([best], 1, 1), backend="serial", progress=False)
    assert row["arm"] == best.name and row["ppo_model"] == "best"
    # episodes.csv keeps the model: read back (as --add-to merges parts) the arm is the best-model arm, episodes
    # included; a row whose columns do not make its arm is refused, not dropped
    from agents.study.output import read_episodes, write_csv

    write_csv([row], tmp_path / "episodes.csv")
    rows, (back,) = read_episodes(tmp_path / "episodes.csv")
    assert back == best and [r["arm"] for r in rows] == [best.name]
    (final_row,) = study.run_jobs(study.make_jobs([final], 1, 1), backend="serial", progress=False)
    old = {k: v for k, v in final_row.items() if k != "ppo_model"}  # a file from before the column
    write_csv([old], tmp_path / "old.csv")
    assert read_episodes(tmp_path / "old.csv")[1] == [final]
    write_csv([{**row, "ppo_model": "final"}], tmp_path / "bad.csv")
    with pytest.raises(ValueError, match=r"bad.csv, line 2: arm 'ppo\|vis=on\|occluded\|model=best', but its "
                                         r"columns make 'ppo\|vis=on\|occluded'"):
        read_episodes(tmp_path / "bad.csv")
    pairs = study.comparisons([best, study.Arm(sc, "idm-mobil", "off", "occluded")])
    assert [(a, b, q) for _, a, b, q in pairs] == [
        (best.name, "idm-mobil|vis=off|occluded", "PPO with visibility vs IDM+MOBIL (model=best)")]

    # a run committed with the one model its table uses (best.zip, no model.zip: results/MANIFEST.json's policy)
    # still serves the best-model arm, and is not trained again
    final_zip = Path(run) / "model.zip"
    final_zip.rename(final_zip.with_name("aside.zip"))
    assert study.ppo_arms(tmp_path, [sc], [("on", "occluded")], seeds=1, steps=48, ppo_model="best") == [best]
    assert not final_zip.exists()
    final_zip.with_name("aside.zip").rename(final_zip)

    (Path(run) / BEST_MODEL).unlink()
    with pytest.raises(ValueError, match=r"cannot serve arm .*best.zip: no such model"):
        study.ppo_arms(tmp_path, [sc], [("on", "occluded")], seeds=1, steps=0, ppo_model="best")
    with pytest.raises(ValueError, match="ppo_model='best' is for PPO arms only"):
        study.Arm(sc, "idm-mobil", "off", "occluded", ppo_model="best")
    with pytest.raises(ValueError, match=r"ppo_model must be one of \('final', 'best'\), got 'last'"):
        StudyConfig(ppo_model="last")
    assert config_from_args(["--ppo-model", "best"]).ppo_model == "best" and config_from_args([]).ppo_model == "final"
