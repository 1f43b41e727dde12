"""Study v3 (issue 27): the training seed as the unit of learned planners' comparisons, progress matching without
the crashed episodes' fate, identities out of the Holm families, registered planners in the grid, the dirty-tree
guard of parts."""

import subprocess
from itertools import combinations
from pathlib import Path

import numpy as np
import pytest

from agents import stats, study
from agents.study import analysis, parts

REPO = Path(__file__).resolve().parents[1]
ATTN = REPO / "results/study/side/intersection-attn-best"


def synthetic_rows(arm, durations, crashes, train_index=0, speed=5.0):
    return [{"scenario": arm.scenario, "arm": arm.name, "family": arm.family, "planner": arm.planner,
             "visibility": arm.visibility, "perception": arm.perception, "train_index": train_index,
             "eval_seed": 10_000_000 + i, "collided": c, "arrived": not c, "outcome": "crash" if c else "arrival",
             "duration": float(d), "partner_known": True if c else None, "partner_min_visibility": 0.5 if c else None,
             "partner_low_visibility": False if c else None, "lad_status": "avoidable" if c else "no_collision",
             "lad_partner_hidden": False, "mean_speed": speed, "wall_s": 1.0, "steps": 10}
            for i, (d, c) in enumerate(zip(durations, crashes))]


# --- the tests with the training seed as the unit, against hand-worked answers ---------------------------------

def test_seed_permutation_test_enumerates_the_relabellings_by_hand():
    a, b = [0.1, 0.4], [0.2, 0.5, 0.6]
    obs = np.mean(a) - np.mean(b)
    pooled = a + b
    diffs = [np.mean([pooled[i] for i in g]) - np.mean([pooled[i] for i in range(5) if i not in g])
             for g in combinations(range(5), 2)]  # the 10 relabellings
    lower = sum(d <= obs + 1e-12 for d in diffs) / 10
    upper = sum(d >= obs - 1e-12 for d in diffs) / 10
    r = stats.seed_permutation_test(a, b)
    assert r["p"] == pytest.approx(min(1.0, 2 * min(lower, upper)))
    assert r["floor"] == 0.2 and r["statistic"] == pytest.approx(obs)  # 2 of the 10 relabellings
    assert stats.permutation_floor(5, 5) == pytest.approx(2 / 252) and round(stats.permutation_floor(5, 5), 4) == 0.0079
    assert stats.seed_permutation_test([0.3, 0.3], [0.3])["p"] == 1.0


def test_sign_flip_test_and_its_floor_by_hand():
    d = [0.05, 0.02, -0.01, 0.04]
    means = [np.mean(np.array(s) * d) for s in np.array(np.meshgrid(*[[1, -1]] * 4)).T.reshape(-1, 4)]
    obs = np.mean(d)
    two_sided = 2 * min(np.mean([m >= obs - 1e-12 for m in means]), np.mean([m <= obs + 1e-12 for m in means]))
    r = stats.sign_flip_test(d)
    assert r["p"] == pytest.approx(min(1.0, two_sided)) and r["p"] == pytest.approx(4 / 16)
    assert stats.sign_flip_floor(6) == 2 / 64 and stats.sign_flip_test([0.1] * 6)["p"] == pytest.approx(2 / 64)
    assert stats.sign_flip_test([0.0, 0.0])["p"] == 1.0


def test_seed_mean_interval_is_the_t_interval_by_hand():
    # 5 seeds: mean 0.25, sd by hand, t quantile of 4 df (2.7764) from the table
    x = [0.39, 0.295, 0.27, 0.185, 0.21]
    m = sum(x) / 5
    sd = (sum((v - m) ** 2 for v in x) / 4) ** 0.5
    r = stats.seed_mean_interval(x)
    assert r["mean"] == pytest.approx(m) and r["sd"] == pytest.approx(sd) and r["n"] == 5
    assert r["lo"] == pytest.approx(m - 2.7764 * sd / 5 ** 0.5, abs=1e-4)
    assert r["hi"] == pytest.approx(m + 2.7764 * sd / 5 ** 0.5, abs=1e-4)
    flat = stats.seed_mean_interval([0.2, 0.2, 0.2])
    assert flat["lo"] == flat["mean"] == flat["hi"] == pytest.approx(0.2) and flat["sd"] == 0.0
    rounded = stats.seed_mean_interval([0.09 - 0.04, 0.08 - 0.03])  # 0.05 twice, up to round-off: no scipy warning
    assert rounded["lo"] == rounded["hi"] == pytest.approx(0.05) and rounded["sd"] == 0.0
    with pytest.raises(ValueError, match="at least two"):
        stats.seed_mean_interval([0.3])
    with pytest.raises(ValueError, match=r"x\[1\]"):
        stats.seed_mean_interval([0.3, float("nan")])


def test_learning_curve_per_arm_takes_the_training_seed_as_the_unit():
    from agents.ppo.report import seed_level_curve

    curves = {2: [{"step": 0, "collision_rate": 0.30}, {"step": 5, "collision_rate": 0.20},
                  {"step": 10, "collision_rate": 0.10}],
              0: [{"step": 0, "collision_rate": 0.40}, {"step": 5, "collision_rate": 0.30}],  # cut at step 5
              1: [{"step": 0, "collision_rate": 0.35}, {"step": 5, "collision_rate": 0.35}]}
    rows = seed_level_curve(curves)
    assert [q["step"] for q in rows] == [0, 5]  # only the steps every run has evaluated
    q = rows[1]
    assert q["seeds"] == [0, 1, 2] and q["values"] == [0.30, 0.35, 0.20]
    assert q["mean"] == pytest.approx(0.85 / 3)
    changes = [0.30 - 0.40, 0.35 - 0.35, 0.20 - 0.30]  # paired by run: each run's step 5 minus its own step 0
    ci = stats.seed_mean_interval(changes)
    assert q["change"] == pytest.approx(-0.2 / 3) and (q["change_lo"], q["change_hi"]) == pytest.approx((ci["lo"], ci["hi"]))
    assert seed_level_curve({0: curves[0]}) == []


def test_cluster_bootstrap_carries_the_training_seed_spread():
    # Constant over evaluation seeds within each training seed: only the training-seed draw matters, so the
    # interval is the bootstrap of the mean of 5 seed values 0..4 (normal approximation +-1.96 sd / sqrt(5)).
    a = np.repeat(np.arange(5.0)[:, None], 30, axis=1)
    b = np.zeros((1, 30))
    r = stats.cluster_bootstrap_difference(a, b, n_resamples=4000, seed=3)
    sd = np.std(np.arange(5.0)) / np.sqrt(5)
    assert r["diff"] == 2.0 and (r["n_train_a"], r["n_train_b"], r["n_eval"]) == (5, 1, 30)
    assert r["lo"] == pytest.approx(2.0 - 1.96 * sd, abs=0.35) and r["hi"] == pytest.approx(2.0 + 1.96 * sd, abs=0.35)
    # One training seed each and the same per-seed differences: only the evaluation-seed draw, paired, matters:
    # b = a - 1 exactly gives [1, 1] whatever the draw.
    x = np.random.default_rng(0).random((1, 40))
    r = stats.cluster_bootstrap_difference(x, x - 1.0)
    assert r["lo"] == pytest.approx(1.0) and r["hi"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="same evaluation seeds"):
        stats.cluster_bootstrap_difference(np.zeros((2, 3)), np.zeros((1, 4)))


def _collided(rows, arm):
    return {(r["train_index"], r["eval_seed"]): r for r in rows if r["arm"] == arm}


def test_issue_27_recomputation_of_the_attention_part_from_its_committed_episodes():
    """The issue's independent recomputation of results/study/side/intersection-attn-best (100 evaluation seeds,
    3 training seeds per PPO arm): Welch p 0.023 (on vs off), one-sample t 0.076 (on vs IDM+MOBIL), exact
    permutation p 0.10 = its floor, sign-flip floor 0.25, two-level bootstrap [-23.0, -3.3] / [-19.3, +1.0] points.
    The bootstrap endpoints move by the Monte Carlo error of another random stream: each is a quantile of
    differences on a 1/300 grid, so they are checked to within 2 grid steps."""
    rows, _ = study.read_episodes(ATTN / "episodes.csv")
    on = _collided(rows, "ppo-attn|vis=on|calibrated|model=best|collision_penalty=3")
    off = _collided(rows, "ppo-attn|vis=off|calibrated|model=best|collision_penalty=3")
    idm = _collided(rows, "idm-mobil|vis=off|calibrated")
    c = analysis.compare_trained(on, off, True, True)
    t = c["tests"]["collided"]
    assert (c["n_train_a"], c["n_train_b"], c["n_pairs"]) == (3, 3, 100) and c["exploratory"]
    assert t["difference"]["diff"] == pytest.approx(-0.1333333, abs=1e-6)
    assert t["test"] == "permutation over training seeds" and t["p"] == pytest.approx(0.10) and t["p_floor"] == 0.1
    assert round(t["t_p"], 3) == 0.023
    assert t["difference"]["lo"] == pytest.approx(-0.230, abs=2 / 300)
    assert t["difference"]["hi"] == pytest.approx(-0.033, abs=2 / 300)
    c = analysis.compare_trained(on, idm, True, False)
    t = c["tests"]["collided"]
    assert t["test"] == "sign-flip over training seeds" and t["p"] == 0.25 and t["p_floor"] == 0.25
    assert round(t["t_p"], 3) == 0.076 and t["difference"]["diff"] == pytest.approx(-0.0933333, abs=1e-6)
    assert t["difference"]["lo"] == pytest.approx(-0.193, abs=2 / 300)
    assert t["difference"]["hi"] == pytest.approx(0.010, abs=2 / 300)


# --- Holm families and identities ----------------------------------------------------------------------------

def test_learned_planner_tests_form_their_own_holm_family_per_scenario():
    sc = "simvis/cutout-v0"
    on, off = (study.Arm(sc, "ppo", v, "calibrated", ("r0", "r1", "r2", "r3", "r4")) for v in ("on", "off"))
    idm = study.Arm(sc, "idm-mobil", "off", "calibrated")
    occ = study.Arm(sc, "idm-mobil", "off", "oracle")
    rng = np.random.default_rng(1)
    rows = synthetic_rows(idm, [10.0] * 20, rng.random(20) < 0.2)
    rows += synthetic_rows(occ, [10.0] * 20, rng.random(20) < 0.5)
    for arm, p in ((on, 0.1), (off, 0.4)):
        for k in range(5):
            rows += synthetic_rows(arm, [10.0] * 20, rng.random(20) < p, train_index=k)
    summ = study.summarize(rows, [idm, occ, on, off], intervals=False)
    fam = f"learned planners, {sc}"
    learned = [c for c in summ["comparisons"] if c["family"] == fam]
    ruled = [c for c in summ["comparisons"] if c["family"] == "rule planners"]
    assert {(c["a"], c["b"]) for c in learned} == {(on.name, off.name), (on.name, idm.name), (off.name, idm.name)}
    assert [(c["a"], c["b"]) for c in ruled] == [(idm.name, occ.name)]
    for group in (learned, ruled):
        tests = [t for c in group for t in c["tests"].values()]
        assert [t["p_holm"] for t in tests] == stats.holm([t["p"] for t in tests])
    n_rule = len(ruled[0]["tests"])  # crash, mean speed, duration: arrival has no goal here
    assert summ["families"] == {fam: sum(len(c["tests"]) for c in learned), "rule planners": n_rule}
    assert summ["family_size"] == n_rule == 3
    (c,) = [c for c in learned if c["b"] == off.name]
    assert not c["exploratory"] and c["tests"]["collided"]["p_floor"] == pytest.approx(2 / 252)
    # no goal on the cut-out: its arrival tests are identities, in no family
    assert all("arrived" not in c["tests"] for c in summ["comparisons"])
    assert {(i["a"], i["b"], i["tests"]) for i in summ["identities"]} >= {(on.name, off.name, "arrived")}


def test_an_arm_episode_identical_to_idm_mobil_is_an_identity_not_a_test():
    sc = "simvis/left-turn-v0"
    idm, cal, const = (study.Arm(sc, "idm-mobil", "off", "calibrated"),
                       study.Arm(sc, "visibility-calibrated", "on", "calibrated"),
                       study.Arm(sc, "visibility-calibrated", "constant", "calibrated"))
    crashes = [i % 5 == 0 for i in range(30)]
    rows = synthetic_rows(idm, [10.0] * 30, crashes) + synthetic_rows(const, [10.0] * 30, crashes)
    rows += synthetic_rows(cal, [9.0] * 30, [i % 7 == 0 for i in range(30)])
    summ = study.summarize(rows, [idm, cal, const], intervals=False)
    pairs = [(c["a"], c["b"]) for c in summ["comparisons"]]
    assert (cal.name, idm.name) in pairs and (cal.name, const.name) not in pairs
    (ident,) = [i for i in summ["identities"] if i["b"] == const.name]
    assert ident["tests"] == "all" and ident["same_as"] == [cal.name, idm.name]
    assert "episode-identical to idm-mobil|vis=off|calibrated" in ident["reason"]
    assert summ["family_size"] == sum(len(c["tests"]) for c in summ["comparisons"])


# --- progress that crashes do not bend -------------------------------------------------------------------------

def test_matching_ignores_the_crashed_episodes_and_reports_the_old_matching_beside():
    """The planner crashes in half of its 40 episodes, all others arrive at 10 s; horizon 16 s. Study v2's
    restricted mean counts its crashes as 16 s: 0.5 * 10 + 0.5 * 16 = 13 s, which 'matches' the slow creep point
    (13 s, no crash); over its crash-free episodes it takes 10 s, which matches the fast point (10 s)."""
    sc, p = "simvis/intersection-v0", "calibrated"
    cal = study.Arm(sc, "visibility-calibrated", "on", p)
    fast, slow = (study.Arm(sc, "idm-creep", "off", p, params=(("approach_distance", d),)) for d in (10.0, 40.0))
    n = 40
    rows = synthetic_rows(cal, [10.0] * n, [i < 20 for i in range(n)])
    rows += synthetic_rows(fast, [10.0] * n, [False] * n) + synthetic_rows(slow, [13.0] * n, [False] * n)
    rows += synthetic_rows(study.Arm(sc, "idm-creep", "off", p), [16.0] * n, [False] * n)
    summ = study.summarize(rows, [cal, fast, slow, study.Arm(sc, "idm-creep", "off", p)], intervals=False)
    (e,) = summ["primary"]
    assert e["b"] == fast.name and e["progress_a"] == 10.0 and e["progress_b"] == 10.0
    old = e["old_matching"]
    assert old["b"] == slow.name and not old["same_as_new"]
    assert old["progress_a"] == pytest.approx(13.0) and old["progress_b"] == pytest.approx(13.0)
    assert (old["a_only"], old["b_only"]) == (20, 0)
    arm = next(a for a in summ["arms"] if a["arm"] == cal.name)
    assert arm["progress"]["n_crash_free"] == 20 and arm["progress"]["arrival_share"] == 1.0


# --- registered planners, dirty trees ----------------------------------------------------------------------------

def test_a_registered_planner_gets_arms_and_comparisons_against_the_baselines():
    from agents.rule_based import make_planner, register_planner

    register_planner("test-user-planner", lambda env, **kw: make_planner("idm-mobil", env), overwrite=True)
    sc = "simvis/intersection-v0"
    arms = study.rule_arms(sc, ("calibrated",), ("idm-mobil", "idm-creep", "test-user-planner"))
    names = {a.name for a in arms}
    assert "test-user-planner|vis=on|calibrated" in names
    pairs = {(a, b) for _, a, b, _ in study.comparisons(arms)}
    assert {("test-user-planner|vis=on|calibrated", "idm-mobil|vis=off|calibrated"),
            ("test-user-planner|vis=on|calibrated", "idm-creep|vis=off|calibrated")} <= pairs
    with pytest.raises(ValueError, match="not registered"):
        study.rule_arms(sc, ("calibrated",), ("no-such-planner",))


def test_a_part_into_results_is_refused_from_a_dirty_tree(tmp_path):
    repo = tmp_path / "repo"
    (repo / "results").mkdir(parents=True)
    run = lambda *a: subprocess.run(["git", "-C", str(repo), *a], check=True, capture_output=True)  # noqa: E731
    run("init", "-q")
    (repo / "code.py").write_text("x = 1\n")
    run("add", "code.py")
    run("-c", "user.email=t@t", "-c", "user.name=t", "commit", "-q", "-m", "c")
    kw = {"root": repo, "results_root": repo / "results"}
    parts.check_clean_tree(repo / "results/part", **kw)  # clean: fine
    (repo / "code.py").write_text("x = 2\n")
    with pytest.raises(ValueError, match=r"code\.py have uncommitted changes.*--allow-dirty"):
        parts.check_clean_tree(repo / "results/part", **kw)
    parts.check_clean_tree(repo / "results/part", allow_dirty=True, **kw)
    parts.check_clean_tree(tmp_path / "elsewhere", **kw)  # not a part of the committed results


def test_every_part_records_the_behaviour_digest_of_its_arms():
    import hashlib

    from simvis.data import calibration_path, detector_path

    sc = "simvis/left-turn-v0"
    cal = study.Arm(sc, "idm-mobil", "off", "calibrated")
    det = study.Arm(sc, "idm-mobil", "off", "detector")
    rec = parts.part_record({}, [cal, det], [10_000_000], 2, command=["x"])["behaviour"]
    items = rec[f"{sc} {cal.name}"]["items"]
    assert items["calibration_sha256"] == hashlib.sha256(calibration_path().read_bytes()).hexdigest()
    assert rec[f"{sc} {det.name}"]["items"]["detector_sha256"] == hashlib.sha256(detector_path().read_bytes()).hexdigest()
    assert rec[f"{sc} {cal.name}"]["digest"] == parts.behaviour_digest(items)
    # the visibility column is the planner's choice, the horizon is not
    on = study.Arm(sc, "visibility-calibrated", "on", "calibrated")
    assert parts.arm_behaviour(on)["digest"] == parts.arm_behaviour(cal)["digest"]
    longer = study.Arm(sc, "idm-mobil", "off", "calibrated", env_extra='{"duration": 45}')
    assert parts.arm_behaviour(longer)["digest"] != parts.arm_behaviour(cal)["digest"]
