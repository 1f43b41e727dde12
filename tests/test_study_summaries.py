"""The committed study summaries are what the code computes from the committed episodes (agents.study.rebuild).

After a change to the statistics: ``.venv/bin/python scripts/rebuild_summaries.py`` rewrites them all (then commit
them); ``--check`` lists the stale ones."""

import json
import shutil
from pathlib import Path

import pytest

from agents.study import rebuild

RESULTS = Path(__file__).resolve().parents[1] / "results" / "study"
#: The summaries the fast twin recomputes (without intervals), between them every path of the statistics: the
#: attention part of issue 27 (trained and rule arms, both families), the mixed-calibration part (a sweep: matched
#: progress, a primary endpoint whose v2 matching picks another point) and the guarded PPO part (the cut-out:
#: arrival identities, trained against rule). The slow test recomputes every summary in full.
QUICK_DIR = RESULTS / "side" / "intersection-attn-best"
QUICK_DIRS = [QUICK_DIR, RESULTS / "side" / "intersection-mixedcal", RESULTS / "side" / "cutout-guard"]


@pytest.mark.parametrize("d", QUICK_DIRS, ids=lambda d: d.name)
def test_committed_summaries_are_what_the_code_computes_quick(d):
    assert rebuild.check_summary(d, intervals=False) == []


def test_a_stale_summary_is_found(tmp_path):
    d = tmp_path / "part"
    d.mkdir()
    for name in ("episodes.csv", "summary.json"):
        shutil.copy(QUICK_DIR / name, d / name)
    summ = json.loads((d / "summary.json").read_text())
    summ["families"]["rule planners"] += 1  # one test more than the code finds
    summ["comparisons"][0]["tests"]["collided"]["p"] = 0.5
    (d / "summary.json").write_text(json.dumps(summ))
    diff = rebuild.check_summary(d, intervals=False)
    assert any(".families.rule planners: computed 7, committed 8" in x for x in diff), diff
    assert any(".comparisons[0].tests.collided.p" in x for x in diff), diff
    del summ["meta"]
    (d / "summary.json").write_text(json.dumps(summ))
    with pytest.raises(ValueError, match="without the 'meta'"):
        rebuild.check_summary(d, intervals=False)


def test_rebuild_writes_what_check_accepts(tmp_path):
    d = tmp_path / "part"
    d.mkdir()
    for name in ("episodes.csv", "summary.json"):
        shutil.copy(RESULTS / "side" / "cutout-roles" / name, d / name)
    (d / "summary.md").write_text("stale\n")
    rebuild.rebuild(d)
    assert rebuild.check_summary(d, intervals=False) == []
    assert (d / "summary.md").read_text().startswith("# simvis planner study")


@pytest.mark.slow
@pytest.mark.parametrize("d", rebuild.summary_dirs(RESULTS), ids=lambda d: str(d.relative_to(RESULTS)) or "merge")
def test_every_committed_summary_is_what_the_code_computes(d):
    assert rebuild.check_summary(d) == []
