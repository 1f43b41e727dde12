"""The benchmark of a user's own planner (agents.study.bench): digests that refuse incomparable baselines, the
planner loaded from a file outside the repository, the leaderboard, and the command end to end at tiny size."""

import json
from pathlib import Path

import pytest

from agents.study import bench, grid, output, parts

REPO = Path(__file__).resolve().parents[1]
PLANNER = '''
class KeepGap:
    """Brake (0) while a listed road user is within 12 m of the ego, else keep the speed (1)."""

    reads_visibility = False

    def __init__(self, env, gap=12.0):
        from agents.observation import kinematics_settings

        self.env, self.gap, self.settings = env, gap, kinematics_settings(env)

    def reset(self):
        self.calls = 0

    def __call__(self, obs):
        import numpy as np

        from agents.observation import decode

        ego = self.env.unwrapped.vehicle
        seen = decode(obs, self.settings, ego.position, ego.velocity)
        return 0 if len(seen) and np.min(np.hypot(*(seen.xy - ego.position).T)) < self.gap else 1
'''


def test_the_committed_baseline_digests_are_todays():
    """Every baseline arm of the benchmark has a recorded digest, and it is what today's env config, calibration
    and highway-env give: otherwise `bench` refuses (and the benchmark's version must move)."""
    recorded = json.loads(bench.DIGESTS.read_text())
    assert recorded["benchmark"] == f"{bench.NAME} v{bench.VERSION}"
    for key, rec in recorded["arms"].items():
        sc = key.split(" ")[0]
        assert sc in bench.SCENARIOS.values()
        # the first records were backfilled with fast_traffic in the env config, before it left the digest (the
        # arms that joined the merged study later were recorded without it): the record is its items' digest,
        # and its items without the key are today's
        assert rec["digest"] == bench.digest(rec["items"]), key
        assert json.loads(rec["items"]["env_config"]).get("fast_traffic", True) is True, key
        assert bench.digest(parts.as_current_items(rec["items"])) == bench.digest(bench.behaviour(sc)), key
    assert {k.split(" ")[0] for k in recorded["arms"]} == set(bench.SCENARIOS.values())
    _, arms = output.read_episodes(bench.BASELINES / "episodes.csv")
    for sc in bench.SCENARIOS.values():
        bench.check_digests(sc, bench.baseline_arms(arms, sc), recorded["arms"])  # what `bench` checks: accepted


def test_fast_traffic_is_not_behaviour_and_old_digests_with_it_still_verify():
    sc = "simvis/cutout-v0"
    on, off = (grid.Arm(sc, "idm-mobil", "off", "calibrated", env_extra={"fast_traffic": v}) for v in (True, False))
    assert parts.arm_behaviour(on)["digest"] == parts.arm_behaviour(off)["digest"]
    assert "fast_traffic" not in json.loads(bench.behaviour(sc)["env_config"])
    arm = grid.Arm(sc, "idm-mobil", "off", "calibrated")
    key = f"{sc} {arm.name}"
    now = bench.behaviour(sc)
    legacy = {**now, "env_config": json.dumps({**json.loads(now["env_config"]), "fast_traffic": True}, sort_keys=True)}
    assert bench.digest(legacy) != bench.digest(now)
    bench.check_digests(sc, [arm], {key: {"digest": bench.digest(legacy), "items": legacy}})  # accepted
    with pytest.raises(ValueError, match="not the digest of its recorded items"):
        bench.check_digests(sc, [arm], {key: {"digest": bench.digest(now), "items": legacy}})
    other = {**legacy, "env_config": json.dumps({**json.loads(legacy["env_config"]), "duration": 99.0},
                                                sort_keys=True)}
    with pytest.raises(ValueError, match="not comparable: env_config differ"):
        bench.check_digests(sc, [arm], {key: {"digest": bench.digest(other), "items": other}})


def test_an_incomparable_baseline_is_refused_saying_why():
    sc = "simvis/left-turn-v0"
    arm = grid.Arm(sc, "idm-mobil", "off", "calibrated")
    now = bench.behaviour(sc)
    bench.check_digests(sc, [arm], {f"{sc} {arm.name}": {"digest": bench.digest(now), "items": now}})
    old = {**now, "calibration_sha256": "0" * 64}
    with pytest.raises(ValueError, match="not comparable: calibration_sha256 differ"):
        bench.check_digests(sc, [arm], {f"{sc} {arm.name}": {"digest": bench.digest(old), "items": old}})
    with pytest.raises(ValueError, match="no recorded digest"):
        bench.check_digests(sc, [arm], {})
    assert bench.behaviour(sc, {"duration": 60})["env_config"] != now["env_config"]  # a longer horizon differs


def test_the_planner_is_loaded_from_a_file_outside_the_repository(tmp_path):
    f = tmp_path / "mine.py"
    f.write_text(PLANNER)
    assert bench.load_planner(f"{f}:KeepGap").__name__ == "KeepGap"
    assert bench.register(f"{f}:KeepGap") == "KeepGap" and "KeepGap" in grid.known_planners()
    assert not grid.reads_visibility("KeepGap")
    for spec, msg in ((str(f), "expected module:attribute"), (f"{tmp_path}/none.py:X", "no such file"),
                      (f"{f}:Nope", "has no callable 'Nope'"), ("no_such_module_xyz:X", "importing no_such_module")):
        with pytest.raises(ValueError, match=msg):
            bench.load_planner(spec)
    (tmp_path / "broken.py").write_text("raise RuntimeError('boom')\n")
    with pytest.raises(ValueError, match="RuntimeError: boom"):
        bench.load_planner(f"{tmp_path}/broken.py:X")


def test_the_leaderboard_keeps_one_row_per_planner_and_scenario(tmp_path):
    board = tmp_path / "benchmark.md"
    board.write_text(f"# board\n\n{bench.BOARD_START}\n{bench.BOARD_END}\ntail\n")
    arm = {"n": 2, "collision": {"rate": 0.5, "lo": 0.1, "hi": 0.9}, "progress": {"value": 12.5}}
    vs = {"b": "idm-mobil|vis=off|calibrated", "tests": {"collided": {"difference": {"diff": 0.5, "lo": 0.0, "hi": 0.9}}}}
    result = {"name": "KeepGap", "benchmark": "simvis occlusion benchmark v1",
              "scenarios": {"simvis/cutout-v0": {"arms": [arm], "comparisons": [vs]}}}
    bench.update_leaderboard(result, board)
    bench.update_leaderboard(result, board)
    text = board.read_text()
    assert text.count("| KeepGap | simvis/cutout-v0 | 2 | 50.0 [10.0, 90.0] | 12.5 | +50.0 [+0.0, +90.0] % |") == 1
    assert text.endswith("tail\n")


@pytest.mark.slow
def test_bench_end_to_end_at_tiny_size(tmp_path):
    """A planner from a file outside the repository on 2 left-turn seeds, paired with the committed baselines."""
    f = tmp_path / "elsewhere" / "mine.py"
    f.parent.mkdir()
    f.write_text(PLANNER)
    out = tmp_path / "out"
    assert bench.main(["--planner", f"{f}:KeepGap", "--scenarios", "left-turn", "--size", "tiny",
                       "--out", str(out)]) == 0
    res = json.loads((out / "bench.json").read_text())
    part = res["scenarios"]["simvis/left-turn-v0"]
    assert part["arms"][0]["arm"] == "KeepGap|vis=off|calibrated" and part["arms"][0]["n"] == 2
    rows, _ = output.read_episodes(bench.BASELINES / "episodes.csv")
    idm = [r for r in rows if r["arm"] == "idm-mobil|vis=off|calibrated" and r["scenario"] == "simvis/left-turn-v0"
           and r["eval_seed"] < 10_000_002]
    (c,) = [c for c in part["comparisons"] if c["b"] == "idm-mobil|vis=off|calibrated"]
    assert c["n_pairs"] == 2 and c["tests"]["collided"]["test"] == "mcnemar"
    # the baseline's row is its committed episodes', not a re-run
    base = next(a for a in part["arms"] if a["arm"] == "idm-mobil|vis=off|calibrated")
    assert base["collision"]["k"] == sum(r["collided"] for r in idm)
    assert (out / "pareto.png").stat().st_size > 0 and "KeepGap" in (out / "bench.md").read_text()
    with pytest.raises(SystemExit, match="earlier result"):
        bench.main(["--planner", f"{f}:KeepGap", "--scenarios", "left-turn", "--size", "tiny", "--out", str(out)])
