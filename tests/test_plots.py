"""The study's plots are readable: words for arms, a distinct colour per planner, legends beside the axes (never
over the points), sizes within bounds, quick runs marked, the direction of "better" on the Pareto axes."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from agents.study import plots

ROOT = Path(__file__).resolve().parents[1]


def _arm(scenario, planner, vis, perception, params=None, n=300, rate=0.1, goal=True, k=0):
    params = params or {}
    name = f"{planner}|vis={vis}|{perception}" + "".join(f"|{a}={v:g}" for a, v in params.items())
    arm = {"scenario": scenario, "arm": name, "family": f"{planner}|vis={vis}|{perception}", "planner": planner,
           "visibility": vis, "perception": perception, "params": params, "n": n,
           "collision": {"rate": rate, "lo": max(0.0, rate - 0.03), "hi": rate + 0.03},
           "partner_visibility": [0.2, 0.9], "mean_speed": {"mean": 10.0 + k, "lo": 9.5 + k, "hi": 10.5 + k}}
    if goal:
        t = np.arange(0.0, 31.0)
        s = np.clip(1 - (t - 8 - k) / 20, 0.3, 1)
        arm["time_to_arrival"] = {"timeline": t.tolist(), "survival": s.tolist(), "lo": (s - 0.05).tolist(),
                                  "hi": np.minimum(s + 0.05, 1).tolist(), "restricted_mean": 20.0 + k,
                                  "restricted_mean_lo": 19.5 + k, "restricted_mean_hi": 20.5 + k}
    return arm


#: 17 arms on one scenario, as at the study's intersection: 9 planner/column pairs x perception modes, a sweep.
SEVENTEEN = [("idm-mobil", "off", "oracle"), ("idm-mobil", "off", "occluded"), ("idm-creep", "off", "oracle"),
             ("idm-creep", "off", "occluded"), ("idm-creep", "off", "detector"), ("visibility-rule", "on", "calibrated"),
             ("visibility-shadow-only", "on", "calibrated"), ("visibility-column-only", "on", "calibrated"),
             ("visibility-calibrated", "on", "calibrated"), ("visibility-calibrated", "constant", "calibrated"),
             ("visibility-calibrated", "shuffled", "calibrated"), ("visibility-calibrated", "on", "oracle"),
             ("visibility-calibrated", "on", "occluded"), ("visibility-calibrated", "on", "detector"),
             ("ppo", "on", "calibrated"), ("ppo", "off", "calibrated"), ("ppo", "constant", "calibrated")]


def _summary(n=300, scenarios=("simvis/intersection-v0",), goal=True):
    arms = []
    for sc in scenarios:
        for k, (pl, vis, per) in enumerate(SEVENTEEN):
            arms.append(_arm(sc, pl, vis, per, n=n, rate=0.05 + 0.01 * k, goal=goal, k=0.2 * k))
        arms += [_arm(sc, "idm-creep", "off", "calibrated", {"approach_distance": d}, n=n, rate=r, goal=goal, k=k)
                 for d, r, k in ((15.0, 0.2, 1), (30.0, 0.15, 2), (45.0, 0.1, 3))]
    rows = [{"scenario": a["scenario"], "arm": a["arm"], "min_ttc_2d": v} for a in arms for v in (1.0, 2.0, 3.0)]
    return {"arms": arms, "comparisons": []}, rows


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def test_labels_are_words_not_keys():
    assert plots.arm_label({"planner": "idm-mobil", "visibility": "off", "perception": "calibrated",
                            "params": {}}) == "IDM+MOBIL · calibrated"
    assert plots.arm_label({"planner": "idm-mobil", "visibility": "off", "perception": "calibrated",
                            "params": {"time_gap": 2.0}}) == "IDM+MOBIL, time gap 2 s · calibrated"
    assert plots.arm_label({"planner": "mine", "visibility": "on", "perception": "oracle", "params": {}}) \
        == "mine, column on · oracle"  # a user's own planner keeps its name


def test_the_committed_study_labels_each_arm_uniquely_in_words():
    summary = json.loads((ROOT / "results/study/summary.json").read_text())
    by_scenario: dict[str, list[str]] = {}
    for a in summary["arms"]:
        label = plots.arm_label(a)
        assert "|" not in label and "vis=" not in label, label
        by_scenario.setdefault(a["scenario"], []).append(label)
    for sc, labels in by_scenario.items():
        assert len(labels) == len(set(labels)), f"{sc}: two arms share a label"


def test_each_planner_and_column_gets_its_own_colour():
    assert len(set(plots.distinct_colors(20))) == 20
    assert len(set(plots.distinct_colors(31))) == 31
    summary, _ = _summary()
    colours = plots.planner_colors(summary["arms"])
    assert len(colours) == len({(a["planner"], a["visibility"]) for a in summary["arms"]})
    assert len(set(colours.values())) == len(colours)


def test_pareto_lines_are_distinct_and_legend_beside_the_axes():
    summary, _ = _summary()
    fig = plots.pareto_figure(summary)
    fig.canvas.draw()
    ax = fig.axes[0]
    styles = [(line.get_color(), line.get_marker(), line.get_linestyle()) for line in ax.lines
              if line.get_marker() not in (None, "None", "", "|", "_")]
    families = {a["family"] for a in summary["arms"]}
    assert len(styles) == len(families) == 18
    assert len(set(styles)) == len(styles), "two planner families are drawn alike"
    legend = ax.get_legend()
    labels = [t.get_text() for t in legend.get_texts()]
    assert all("|" not in t for t in labels)
    assert any("sweep of approach" in t for t in labels)
    renderer = fig.canvas.get_renderer()
    assert not _overlap(legend.get_window_extent(renderer), ax.get_window_extent(renderer))
    notes = {t.get_text() for t in ax.texts}
    assert {"approach 15 m", "approach 30 m", "approach 45 m"} <= notes  # the sweep's points are labelled


@pytest.mark.parametrize("goal, words", [(True, "<- better"), (False, "better ->")])
def test_pareto_x_axis_says_which_way_is_better(goal, words):
    summary, _ = _summary(goal=goal)
    ax = plots.pareto_figure(summary).axes[0]
    assert words in ax.get_xlabel()
    assert ("time-to-arrival" in ax.get_xlabel()) == goal
    assert "lower is better" in ax.get_ylabel()


def test_pareto_uses_the_crash_free_progress_where_the_summary_has_it():
    summary, _ = _summary()
    for k, a in enumerate(summary["arms"]):
        a["progress"] = {"measure": "mean time-to-arrival over crash-free episodes", "value": 30.0 - k,
                         "arrival_share": 0.9}
    ax = plots.pareto_figure(summary).axes[0]
    assert "crash-free" in ax.get_xlabel() and "<- better" in ax.get_xlabel()
    xs = sorted(float(x) for line in ax.lines if line.get_marker() not in (None, "None", "", "|", "_")
                for x in line.get_xdata())
    assert xs == sorted(30.0 - k for k in range(len(summary["arms"])))  # the crash-free values, not the RMST
    summary, _ = _summary(goal=False)
    assert "crash-free" not in plots.pareto_figure(summary).axes[0].get_xlabel()  # v2 summaries: v2's measure


def test_arm_panels_have_room_for_every_label():
    summary, _ = _summary()
    fig = plots.collision_rate_figure(summary)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    boxes = [t.get_window_extent(renderer) for t in ax.get_yticklabels()]
    assert len(boxes) == 20
    assert not any(_overlap(a, b) for a, b in zip(boxes, boxes[1:])), "tick labels overlap"
    assert not _overlap(ax.get_legend().get_window_extent(renderer), ax.get_window_extent(renderer))
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["oracle", "occluded", "detector", "calibrated"]


#: Arms per scenario of the committed study (results/study/summary.json: 47 arms over 6 scenarios).
STUDY_ARMS = (17, 14, 6, 6, 2, 2)


def _check_size(name: str, fig, n_arms: int) -> None:
    w, h = fig.get_size_inches() * plots.DPI
    assert 600 <= w <= 2000 and 400 <= h <= 3000, f"{name}: {w:.0f}x{h:.0f} px"
    if name in ("collision_rate.png", "min_ttc.png", "partner_visibility.png"):
        assert h / n_arms >= 25, f"{name}: {h / n_arms:.0f} px per arm"


def test_figure_sizes_stay_within_bounds():
    """20 arms on a scenario (the study's intersection has 17) fit a screen's width and leave each arm its row."""
    summary, _ = _summary()
    for name, fig in [("collision_rate.png", plots.collision_rate_figure(summary)),
                      ("pareto.png", plots.pareto_figure(summary)),
                      ("time_to_arrival.png", plots.time_to_arrival_figure(summary))]:
        _check_size(name, fig, 20)


@pytest.mark.slow
def test_figure_sizes_stay_within_bounds_at_the_studys_size(tmp_path):
    """The committed study's size (47 arms over 6 scenarios) fits a screen's width and a long page's height, and
    the PNG files have the figures' sizes."""
    summary, rows = _summary(scenarios=[f"simvis/s{k}-v0" for k in range(len(STUDY_ARMS))])
    keep = {f"simvis/s{k}-v0": [a["arm"] for a in summary["arms"] if a["scenario"] == f"simvis/s{k}-v0"][:n]
            for k, n in enumerate(STUDY_ARMS)}
    summary["arms"] = [a for a in summary["arms"] if a["arm"] in keep[a["scenario"]]]
    assert len(summary["arms"]) == 47
    figs = plots.figures(summary, rows)
    for name, fig in figs.items():
        _check_size(name, fig, 47)
    paths = plots.plot_summary(summary, rows, tmp_path)
    assert {p.name for p in paths} == set(figs) == {"collision_rate.png", "min_ttc.png", "partner_visibility.png",
                                                    "time_to_arrival.png", "pareto.png"}
    for p in paths:
        w = figs[p.name].get_size_inches()[0] * plots.DPI
        assert struct.unpack(">II", p.read_bytes()[16:24])[0] == pytest.approx(w, abs=1)


def _few(summary: dict) -> dict:
    return {**summary, "arms": [a for a in summary["arms"] if a["planner"] == "idm-creep"]}


def test_quick_runs_are_marked_on_every_figure():
    summary, rows = _summary(n=3)
    summary = _few(summary)
    for name, fig in plots.figures(summary, rows, meta={"quick": True}).items():
        assert "QUICK RUN, n = 3" in fig.get_suptitle(), name
    summary, rows = _summary(n=600)
    summary = _few(summary)
    assert not plots.is_quick(summary, {"quick": False})
    for fig in plots.figures(summary, rows, meta={}).values():
        assert "QUICK" not in fig.get_suptitle()
    assert plots.is_quick(_summary(n=10)[0], {})  # few episodes in every arm: marked without the flag


def test_time_to_arrival_draws_bands_only_where_they_stay_readable():
    from matplotlib.collections import PolyCollection

    summary, _ = _summary()
    fig = plots.time_to_arrival_figure(summary)
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        curves, bands = len(ax.lines), sum(isinstance(c, PolyCollection) for c in ax.collections)
        assert bands == (curves if curves <= plots.MAX_BANDS else 0), ax.get_title()
    assert plots.time_to_arrival_figure(_summary(goal=False)[0]) is None


@pytest.mark.parametrize("module", ["agents/study/plots.py", "simvis/plot.py"])
def test_library_never_switches_the_matplotlib_backend(module):
    source = (ROOT / module).read_text()
    assert "matplotlib.use" not in source and "pyplot" not in source
