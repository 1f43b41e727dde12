"""The tuning loop shared by agents.planner_tuning and agents.phantom_tuning: the episode row, the resumable
(scenario, point) loop, and the committed tuning outputs, which must still load and summarize to what they say."""

from __future__ import annotations

from pathlib import Path

import pytest

import envs
from agents import metrics
from agents.phantom_tuning import main as phantom_tuning_main
from agents.phantom_tuning import point_name as phantom_point_name
from agents.planner_tuning import (
    EPISODE_FIELDS,
    _csv_text,
    episode_rows,
    read_episodes,
    summarize,
    tune,
    tuning_seeds,
)
from agents.planner_tuning import main as planner_tuning_main
from agents.rollout import record_episode
from agents.rule_based import make_planner

RESULTS = Path(__file__).resolve().parent.parent / "results" / "planner_tuning"

#: Each committed tuning folder and the seeds its summary covers (None: all its episodes).
COMMITTED = {"": range(40), "confirm": None, "worst-case-hidden/tuning": None,
             "worst-case-hidden/tuning-left-turn": None, "worst-case-hidden/exploratory-calibrated": None,
             "worst-case-hidden/exploratory-oracle": None, "worst-case-hidden/exploratory-oracle-merge": None}


@pytest.mark.parametrize("folder", sorted(COMMITTED))
def test_committed_tuning_outputs_summarize_to_their_tables(folder):
    d = RESULTS / folder
    rows = read_episodes(d / "episodes.csv")
    assert rows and set(rows[0]) == set(EPISODE_FIELDS)
    keep = COMMITTED[folder]
    summary = summarize([r for r in rows if keep is None or int(r["seed"]) in keep])
    assert _csv_text(summary, summary[0].keys()) == (d / "tuning.csv").read_text(encoding="utf-8")


def test_episode_rows_record_what_the_metrics_say():
    env = envs.make("simvis/cutout-v0", {"duration": 1})
    planner = make_planner("idm-mobil", env)
    log = record_episode(env, planner, 4)  # reset(seed=) reproduces: the same episode again below
    rows = episode_rows(env, planner, [4], "simvis/cutout-v0", "oracle", "idm-mobil")
    (row,) = rows
    assert list(row) == list(EPISODE_FIELDS)
    assert (row["seed"], row["point"], row["margin_k"], row["phantom_s"]) == (4, "idm-mobil", "", "")
    assert row["outcome"] == metrics.outcome(log) and row["collided"] == int(metrics.outcome(log) == "crash")
    assert row["duration_s"] == round(metrics.duration(log), 3) == 1.0
    assert row["mean_speed"] == round(metrics.mean_speed(log), 4) and row["cpu_s"] > 0


def _fake_run(calls):
    """A run callback that records what it was asked for and returns rows of the episode fields."""

    def run(scenario, point, todo):
        calls.append((scenario, point, tuple(todo)))
        return [dict.fromkeys(EPISODE_FIELDS, "") | {
            "scenario": scenario, "perception": "oracle", "point": phantom_point_name(point), "seed": s,
            "outcome": "crash" if s % 2 else "timeout", "collided": s % 2, "duration_s": 1.0, "mean_speed": 2.0,
            "cpu_s": 0.1} for s in todo]

    return run


def test_tune_runs_only_what_is_missing(tmp_path):
    seeds = tuning_seeds(3)
    points = [None, {"phantom_speed_margin": 1.0}]
    calls, lines = [], []
    tune(tmp_path, ["a", "b"], "oracle", points, seeds, "meta", phantom_point_name, _fake_run(calls), lines.append)
    assert calls == [(sc, p, (0, 1, 2)) for sc in ("a", "b") for p in points] and len(lines) == 4
    # a rerun finds every row and runs nothing; the summary is the one written
    again = []
    summary = tune(tmp_path, ["a", "b"], "oracle", points, seeds, "meta", phantom_point_name, _fake_run(again))
    assert again == [] and len(summary) == 4
    assert (tmp_path / "tuning.md").read_text().startswith("meta\n")
    # more seeds: only the new ones run; the rows of the first run are kept
    more = []
    tune(tmp_path, ["a"], "oracle", points, tuning_seeds(5), "meta", phantom_point_name, _fake_run(more))
    assert more == [("a", p, (3, 4)) for p in points]
    rows = read_episodes(tmp_path / "episodes.csv")
    assert len(rows) == 4 * 3 + 2 * 2


@pytest.mark.parametrize("main, extra", [(planner_tuning_main, []), (phantom_tuning_main, ["--point", "margin=1"])])
def test_both_command_lines_refuse_bad_counts_in_one_line(main, extra, capsys, tmp_path):
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path), "--episodes", "0", *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("error: --episodes must be > 0, got 0")
    assert not any(tmp_path.iterdir())  # nothing written


def test_phantom_tuning_refuses_an_unknown_field(capsys, tmp_path):
    with pytest.raises(SystemExit):
        phantom_tuning_main(["--out", str(tmp_path), "--point", "bogus=1"])
    assert "'bogus=1' is not <field>=<number>" in capsys.readouterr().err
