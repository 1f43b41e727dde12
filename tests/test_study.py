"""The study end to end at a tiny size: the --quick path of scripts/compare_planners.py, and the Ray backend."""

import csv
import importlib.util
import json
from pathlib import Path

import pytest

from agents import study

ROOT = Path(__file__).resolve().parents[1]


def load_script():
    spec = importlib.util.spec_from_file_location("compare_planners", ROOT / "scripts" / "compare_planners.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_quick_path_end_to_end(tmp_path):
    out = tmp_path / "demo"
    res = load_script().main([
        "--quick", "--episodes", "2", "--scenarios", "simvis/merge-v0", "--planners", "idm-mobil,visibility-rule",
        "--backend", "serial", "--workers", "1", "--out", str(out), "--no-progress",
    ])
    for name in ("episodes.csv", "summary.json", "summary.md", "collision_rate.png", "min_ttc.png",
                 "partner_visibility.png"):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader(open(out / "episodes.csv")))
    arms = {a.name for a in study.rule_arms("simvis/merge-v0")}
    assert {r["arm"] for r in rows} == arms and len(rows) == 2 * len(arms)
    # every arm ran on the same evaluation seeds, disjoint from training seeds
    seeds = {r["arm"]: sorted(int(r["eval_seed"]) for r in rows if r["arm"] == a) for a in arms for r in rows}
    assert len({tuple(v) for v in seeds.values()}) == 1 and min(seeds.popitem()[1]) >= 10_000_000
    summ = json.loads((out / "summary.json").read_text())
    assert summ["meta"]["quick"] is True and "QUICK" in summ["meta"]["size"]
    assert {a["arm"] for a in summ["arms"]} == arms and all(a["n"] == 2 for a in summ["arms"])
    for a in summ["arms"]:
        c = a["collision"]
        assert 0.0 <= c["lo"] <= c["rate"] <= c["hi"] <= 1.0 and "arrival" in a
    assert any(c["question"].startswith("cost of occluded") for c in summ["comparisons"])
    md = (out / "summary.md").read_text()
    assert "idm-mobil|vis=off|oracle" in md and "Paired tests" in md
    assert res["meta"]["timing"]["simvis/merge-v0"]["episodes"] == len(rows)


def test_seeds_shared_and_jobs_cover_all(tmp_path):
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


def test_add_to_merges_earlier_arms(tmp_path):
    script = load_script()
    out = tmp_path / "s"
    common = ["--episodes", "1", "--scenarios", "simvis/merge-v0", "--backend", "serial", "--workers", "1",
              "--no-progress", "--perceptions", "occluded"]
    script.main([*common, "--planners", "idm-mobil", "--out", str(out)])
    script.main([*common, "--planners", "visibility-rule", "--out", str(tmp_path / "t")])
    script.main([*common, "--planners", "", "--out", str(out), "--add-to", str(out), str(tmp_path / "t")])
    rows, arms = study.read_episodes(out / "episodes.csv")
    assert {a.name for a in arms} == {"idm-mobil|vis=off|occluded", "visibility-rule|vis=on|occluded",
                                      "visibility-rule|vis=constant|occluded"}
    assert isinstance(rows[0]["collided"], bool) and isinstance(rows[0]["eval_seed"], int)
    summ = json.loads((out / "summary.json").read_text())
    assert len(summ["arms"]) == 3 and any(c["question"] == "visibility rules vs IDM+MOBIL" for c in summ["comparisons"])
