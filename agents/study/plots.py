"""The study's plots, drawn from a summary (``summary.json``) and its episode rows.

* ``collision_rate.png``: collision rate per arm with Wilson 95 % intervals, horizontal bars (one panel per
  scenario), coloured by perception mode (legend);
* ``min_ttc.png``: per-episode minimum TTC (2D, pre-crash frames) per arm, horizontal box plots;
* ``partner_visibility.png``: the collision partners' minimum true visibility in the 2 s before the collision;
* ``time_to_arrival.png``: Kaplan-Meier share arrived over time, one panel per scenario with a goal and
  perception mode (bands drawn only where a panel has few curves, so they stay readable);
* ``pareto.png``: collision rate against progress, the measure the study matches on: over crash-free episodes
  (mean time-to-arrival where the scenario has a goal, else mean speed) where the summary records it, else study
  v2's Kaplan-Meier restricted mean or mean speed over every episode (with intervals); one line per planner
  family through its parameter sweep with every swept point labelled by its parameter value, and the direction
  of "better" on both axes.

Every arm is named in words (:func:`arm_label`), never by its raw key; one colour per planner and column
(:func:`planner_colors`, the same in every panel and file), one marker per perception mode. A summary whose
``meta`` says ``quick`` (or with fewer than :data:`FEW_EPISODES` episodes in every arm) is marked as a pipeline
check on every figure.

The figures use matplotlib's object-oriented API (``Figure`` and the Agg canvas): this module never switches
the process's backend.
"""

from __future__ import annotations

import re
from collections import defaultdict
from pathlib import Path

import numpy as np

from simvis.io import write_atomic

#: Words for the study's planners (a planner missing here, e.g. a user's own, keeps its registered name).
PLANNER_LABELS = {
    "idm-mobil": "IDM+MOBIL",
    "idm-creep": "IDM+creep",
    "visibility-rule": "visibility rule",
    "visibility-shadow-only": "visibility rule, shadows only",
    "visibility-column-only": "visibility rule, column only",
    "visibility-calibrated": "visibility-calibrated",
    "ppo": "PPO",
    "ppo-guard": "PPO behind the lane-change guard",
    "ppo-attn": "PPO, ego-attention",
    "worst-case-hidden": "worst-case-hidden road user",
}
#: Words for the visibility column's arms.
COLUMN_LABELS = {"on": "column on", "off": "column off", "constant": "column constant",
                 "shuffled": "column shuffled"}
#: Planners that never read the column: their (always "off") column is not named.
NO_COLUMN = {"idm-mobil", "idm-creep"}
#: Planners that read the road's visibility from the env, not the column: their column is not named either.
ROAD_MAP_PLANNERS = {"worst-case-hidden"}
#: Words for the parameters of the Pareto sweeps.
PARAM_LABELS = {"time_gap": "time gap {} s", "approach_distance": "approach {} m"}
#: One fixed colour and marker per perception mode (the same in every figure).
PERCEPTION_STYLE = {
    "oracle": ("#1b9e77", "o"),
    "occluded": ("#7570b3", "s"),
    "calibrated": ("#d95f02", "^"),
    "detector": ("#e7298a", "D"),
}
_OTHER_PERCEPTION = ("#666666", "v")
#: Below this many episodes in every arm a summary is marked as a pipeline check.
FEW_EPISODES = 30
#: Curves per Kaplan-Meier panel above which the confidence bands are left out (they would cover each other).
MAX_BANDS = 3
#: The Pareto view's x axis: time-to-arrival where the scenario has a goal (shorter is better), else speed;
#: over crash-free episodes where the summary has that measure (the study's matching since v3: crashes do not
#: bend it), else study v2's measures over every episode.
PROGRESS_LABEL = {
    "time": "<- better    mean time-to-arrival over crash-free episodes, s (a timeout counts as the horizon)",
    "speed": "mean speed over crash-free episodes, m/s    better ->",
    "time-v2": "<- better    time-to-arrival, s: Kaplan-Meier restricted mean to the horizon (95 %)",
    "speed-v2": "mean speed before any crash, m/s (95 %)    better ->",
}
#: Line style per visibility column, so that arms whose curves coincide stay apart.
COLUMN_STYLE = {"off": "-", "on": "-", "constant": "--", "shuffled": ":"}
#: The figures' resolution (dots per inch).
DPI = 110


def _num(v: float) -> str:
    return f"{v:g}"


def params_label(params: dict | None) -> str:
    """The parameter overrides of an arm in words (``""`` at the defaults).

    >>> params_label({"time_gap": 1.0})
    'time gap 1 s'
    >>> params_label({"k": 0.5})
    'k = 0.5'
    """
    parts = []
    for k, v in sorted((params or {}).items()):
        fmt = PARAM_LABELS.get(k)
        parts.append(fmt.format(_num(v)) if fmt else f"{k} = {_num(v)}")
    return ", ".join(parts)


def planner_label(planner: str, visibility: str) -> str:
    """A planner and its visibility column in words.

    >>> planner_label("visibility-calibrated", "shuffled")
    'visibility-calibrated, column shuffled'
    >>> planner_label("idm-mobil", "off")
    'IDM+MOBIL'
    """
    name = PLANNER_LABELS.get(planner, planner)
    if planner in NO_COLUMN and visibility == "off" or planner in ROAD_MAP_PLANNERS:
        return name
    return f"{name}, {COLUMN_LABELS.get(visibility, 'column ' + visibility)}"


#: The road maps other than 3D in words (an arm's ``|map=...``, :attr:`agents.study.grid.Arm.road_map`).
ROAD_MAP_LABELS = {"2d": "2D road map", "constant": "all-visible road map", "lidar": "lidar road map"}


def _road_map(arm: dict) -> str | None:
    """The road map an arm summary's name carries (``|map=2d``: :attr:`agents.study.grid.Arm.road_map`), None for
    the 3D default."""
    road = re.search(r"\|map=([a-z0-9]+)", arm.get("arm", ""))
    return road.group(1) if road else None


def arm_label(arm: dict, perception: bool = True) -> str:
    """An arm of a summary in words, instead of its key (``idm-mobil|vis=off|calibrated``).

    >>> arm_label({"planner": "idm-mobil", "visibility": "off", "perception": "calibrated", "params": {}})
    'IDM+MOBIL · calibrated'
    >>> arm_label({"planner": "ppo", "visibility": "on", "perception": "oracle", "params": {},
    ...            "arm": "ppo|vis=on|oracle|model=best"})
    'PPO, column on (best model) · oracle'
    >>> arm_label({"planner": "worst-case-hidden", "visibility": "on", "perception": "calibrated", "params": {},
    ...            "arm": "worst-case-hidden|vis=on|calibrated|map=2d"})
    'worst-case-hidden road user, 2D road map · calibrated'
    >>> arm_label({"planner": "idm-creep", "visibility": "off", "perception": "occluded",
    ...            "params": {"approach_distance": 15.0}}, perception=False)
    'IDM+creep, approach 15 m'
    """
    text = planner_label(arm["planner"], arm["visibility"])
    if "|model=best" in arm.get("arm", ""):
        text += " (best model)"
    road = _road_map(arm)
    if road:
        text += f", {ROAD_MAP_LABELS.get(road, road + ' road map')}"
    p = params_label(arm.get("params"))
    if p:
        text += f", {p}"
    if perception:
        text += f" · {arm['perception']}"
    return text


def distinct_colors(n: int) -> list[str]:
    """``n`` distinct colours as hex strings: tab10, then tab20's lighter shades, then evenly spaced hues.

    >>> len(set(distinct_colors(17)))
    17
    """
    from matplotlib import colormaps
    from matplotlib.colors import to_hex

    tab20 = [to_hex(c) for c in colormaps["tab20"].colors]
    palette = tab20[0::2] + tab20[1::2]
    if n <= len(palette):
        return palette[:n]
    return [to_hex(colormaps["hsv"](k / n)) for k in range(n)]


def _colour_key(arm: dict) -> tuple[str, str]:
    road = _road_map(arm)  # another road map: another colour
    return arm["planner"], arm["visibility"] + (f"|map={road}" if road else "")


def planner_colors(arms: list[dict]) -> dict[tuple[str, str], str]:
    """One distinct colour per (planner, visibility column, road map) of ``arms``, in the order of
    :data:`PLANNER_LABELS` (so a planner keeps its colour across panels and files of one summary)."""
    order = list(PLANNER_LABELS)
    keys = sorted({_colour_key(a) for a in arms},
                  key=lambda k: (order.index(k[0]) if k[0] in order else len(order), k[0],
                                 list(COLUMN_LABELS).index(k[1]) if k[1] in COLUMN_LABELS else 9, k[1]))
    return dict(zip(keys, distinct_colors(len(keys))))


def perception_style(perception: str) -> tuple[str, str]:
    """(colour, marker) of a perception mode."""
    return PERCEPTION_STYLE.get(perception, _OTHER_PERCEPTION)


def is_quick(summary: dict, meta: dict | None = None) -> bool:
    """Whether a summary is a pipeline check: ``meta["quick"]``, or fewer than :data:`FEW_EPISODES` episodes in
    every arm."""
    meta = meta if meta is not None else summary.get("meta") or {}
    if meta.get("quick"):
        return True
    ns = [a.get("n", 0) for a in summary.get("arms", [])]
    return bool(ns) and max(ns) < FEW_EPISODES


def _quick_note(summary: dict) -> str:
    ns = sorted({a.get("n", 0) for a in summary["arms"]})
    n = ns[0] if len(ns) == 1 else f"{ns[0]}-{ns[-1]}"
    return f"QUICK RUN, n = {n} episodes per arm: a pipeline check, too small for any conclusion"


def _short(scenario: str) -> str:
    return scenario.split("/")[-1]


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _mark(fig, summary: dict, quick: bool, title: str) -> None:
    if quick:
        fig.suptitle(f"{title}\n{_quick_note(summary)}", color="#b00000", fontsize=11, fontweight="bold")
    else:
        fig.suptitle(title, fontsize=11)


def _save(fig, path: Path) -> Path:
    write_atomic(path, lambda f: fig.savefig(f, format="png", dpi=DPI), mode="wb")
    return path


def _by_scenario(summary: dict) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = defaultdict(list)
    for a in summary["arms"]:
        out[a["scenario"]].append(a)
    return dict(sorted(out.items()))


def _arm_panels(summary: dict):
    """A figure of one horizontal-bar panel per scenario, stacked, each as tall as its arms need."""
    groups = _by_scenario(summary)
    heights = [1.0 + 0.26 * len(arms) for arms in groups.values()]
    fig = _figure(10.0, 0.6 + sum(heights))
    axes = fig.subplots(len(groups), 1, squeeze=False, gridspec_kw={"height_ratios": heights})[:, 0]
    return fig, list(zip(axes, groups.items()))


def _arm_ticks(ax, arms: list[dict]) -> np.ndarray:
    y = np.arange(len(arms))
    ax.set_yticks(y, [arm_label(a) for a in arms], fontsize=8)
    ax.set_ylim(len(arms) - 0.5, -0.5)
    return y


def collision_rate_figure(summary: dict, quick: bool = False):
    """Collision rate per arm (Wilson 95 %), bars coloured by perception mode."""
    fig, panels = _arm_panels(summary)
    for ax, (sc, arms) in panels:
        y = _arm_ticks(ax, arms)
        rate = np.array([100 * a["collision"]["rate"] for a in arms])
        lo = np.clip(rate - [100 * a["collision"]["lo"] for a in arms], 0, None)
        hi = np.clip(np.array([100 * a["collision"]["hi"] for a in arms]) - rate, 0, None)
        colors = [perception_style(a["perception"])[0] for a in arms]
        ax.barh(y, rate, xerr=[lo, hi], color=colors, capsize=3, height=0.7, error_kw={"lw": 0.8})
        ax.scatter(rate, y, color=colors, s=16, zorder=3)  # a 0 % bar stays visible
        ax.set_xlim(0, 100 if quick else max(5.0, float(np.max(rate + hi)) * 1.1))
        _finish_arm_panel(ax, sc, arms, "collision rate %, Wilson 95 % interval (lower is better)")
    _mark(fig, summary, quick, "Collision rate per arm (bar colour: perception mode)")
    return fig


def _finish_arm_panel(ax, sc: str, arms: list[dict], xlabel: str) -> None:
    """The x label, the scenario's title with the episodes per arm, the grid and the perception legend of a
    per-arm panel."""
    ax.set_xlabel(xlabel)
    ax.set_title(f"{_short(sc)} (n = {_n_text(arms)} episodes per arm)", fontsize=10, loc="left")
    ax.grid(axis="x", alpha=0.3)
    _perception_legend(ax, arms)


def _n_text(arms: list[dict]) -> str:
    ns = sorted({a["n"] for a in arms})
    return str(ns[0]) if len(ns) == 1 else f"{ns[0]}-{ns[-1]}"


def _perception_legend(ax, arms: list[dict]) -> None:
    from matplotlib.patches import Patch

    modes = list(dict.fromkeys(a["perception"] for a in arms))
    ax.legend(handles=[Patch(color=perception_style(m)[0], label=m) for m in modes], title="perception",
              fontsize=7, title_fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)


def min_ttc_figure(summary: dict, rows: list[dict], quick: bool = False):
    """Per-episode minimum 2D TTC before any crash, one horizontal box per arm."""
    fig, panels = _arm_panels(summary)
    for ax, (sc, arms) in panels:
        y = _arm_ticks(ax, arms)
        data = [[r["min_ttc_2d"] for r in rows if r["scenario"] == sc and r["arm"] == a["arm"]
                 and r.get("min_ttc_2d") is not None] for a in arms]
        bp = ax.boxplot(data, positions=y, orientation="horizontal", showmeans=True, widths=0.6,
                        patch_artist=True, medianprops={"color": "black", "lw": 1.5},
                        meanprops={"marker": "D", "markerfacecolor": "white", "markeredgecolor": "black", "ms": 5})
        for box, a in zip(bp["boxes"], arms):
            box.set_facecolor(perception_style(a["perception"])[0])
            box.set_alpha(0.6)
        ax.set_yticks(y, [arm_label(a) for a in arms], fontsize=8)
        _finish_arm_panel(ax, sc, arms, "per-episode minimum TTC before any crash, 2D, s (capped at 10; higher is safer)")
    _mark(fig, summary, quick, "Minimum time-to-collision per episode (box colour: perception mode; black line: median; diamond: mean)")
    return fig


def partner_visibility_figure(summary: dict, quick: bool = False):
    """The collision partners' minimum true visibility in the 2 s before each collision, per arm."""
    fig, panels = _arm_panels(summary)
    for ax, (sc, arms) in panels:
        y = _arm_ticks(ax, arms)
        ax.set_yticks(y, [f"{arm_label(a)} ({len(a['partner_visibility'])})" for a in arms], fontsize=8)
        for k, a in enumerate(arms):
            v = a["partner_visibility"]
            if v:  # a little vertical spread, well inside the arm's row
                ax.scatter(v, np.full(len(v), y[k]) + np.linspace(-0.15, 0.15, len(v)), s=14,
                           color=perception_style(a["perception"])[0], alpha=0.7)
        ax.axvline(0.4, color="grey", ls="--", lw=1)
        ax.set_xlim(-0.05, 1.05)
        ax.set_xlabel("collision partner: minimum true visibility in the 2 s before the collision "
                      "(dashed: the occluded mode's 0.4)")
        n_coll = sum(len(a["partner_visibility"]) for a in arms)
        ax.set_title(f"{_short(sc)}: {n_coll} collisions with a known partner", fontsize=10, loc="left")
        ax.grid(axis="x", alpha=0.3)
        _perception_legend(ax, arms)
    _mark(fig, summary, quick, "Was the collision partner hidden? (one dot per collision; in brackets: collisions "
                               "with a known partner)")
    return fig


def time_to_arrival_figure(summary: dict, quick: bool = False):
    """Kaplan-Meier share arrived, one panel per (scenario with a goal, perception mode); arms at their default
    parameters only. None when no scenario has a goal."""
    groups = {sc: [a for a in arms if "time_to_arrival" in a and not a.get("params")]
              for sc, arms in _by_scenario(summary).items()}
    groups = {sc: arms for sc, arms in groups.items() if arms}
    if not groups:
        return None
    colors = planner_colors(summary["arms"])
    modes = {sc: list(dict.fromkeys(a["perception"] for a in arms)) for sc, arms in groups.items()}
    ncols = max(len(m) for m in modes.values())
    fig = _figure(3.6 * ncols + 3.2, 0.8 + 3.4 * len(groups))
    axes = fig.subplots(len(groups), ncols, squeeze=False, sharey=True)
    for row, (sc, arms) in zip(axes, groups.items()):
        for ax in row[len(modes[sc]):]:
            ax.set_visible(False)
        for ax, mode in zip(row, modes[sc]):
            shown = [a for a in arms if a["perception"] == mode]
            for a in shown:
                km = a["time_to_arrival"]
                c = colors[_colour_key(a)]
                ax.step(km["timeline"], 1 - np.array(km["survival"]), where="post", color=c, lw=1.4,
                        ls=COLUMN_STYLE.get(a["visibility"], "-"), label=arm_label(a, perception=False))
                if len(shown) <= MAX_BANDS:
                    ax.fill_between(km["timeline"], 1 - np.array(km["lo"]), 1 - np.array(km["hi"]), step="post",
                                    alpha=0.12, color=c, lw=0)
            ax.set_ylim(0, 1)
            ax.set_title(f"{_short(sc)} · {mode}", fontsize=10)
            ax.set_xlabel("time since reset, s")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="lower right", frameon=False)  # curves rise late: that corner is free
        row[0].set_ylabel("share arrived (1 - Kaplan-Meier)")
    bands = f"95 % bands where a panel has at most {MAX_BANDS} curves"
    _mark(fig, summary, quick, f"Time to arrival: timeouts censored, crashes never arrive ({bands})")
    return fig


def _crash_free(a: dict) -> bool:
    return (a.get("progress") or {}).get("value") is not None


def _progress(a: dict, crash_free: bool) -> tuple[float, float, float]:
    """(x, lo, hi) of an arm's progress: over crash-free episodes (no interval recorded) where ``crash_free``,
    else the restricted mean time-to-arrival where the arm has one, or its mean speed."""
    if crash_free:
        return (a["progress"]["value"], np.nan, np.nan) if _crash_free(a) else (np.nan, np.nan, np.nan)
    if "time_to_arrival" in a:
        # the restricted mean: finite where fewer than half arrive, and not stepped by the policy period as the
        # median is
        km = a["time_to_arrival"]
        return km["restricted_mean"], km.get("restricted_mean_lo", np.nan), km.get("restricted_mean_hi", np.nan)
    s = a["mean_speed"]
    return s["mean"], s["lo"], s["hi"]


def pareto_figure(summary: dict, quick: bool = False):
    """Collision rate against progress per scenario, one line per planner family through its sweep."""
    groups = _by_scenario(summary)
    colors = planner_colors(summary["arms"])
    fig = _figure(11.0, 0.8 + 3.6 * len(groups))
    axes = fig.subplots(len(groups), 1, squeeze=False)[:, 0]
    for ax, (sc, arms) in zip(axes, groups.items()):
        fams: dict[str, list[dict]] = defaultdict(list)
        for a in arms:
            fams[a["family"]].append(a)
        goal = any("time_to_arrival" in a for a in arms)
        crash_free = any(_crash_free(a) for a in arms)
        for fam_arms in sorted(fams.values(), key=lambda f: arm_label(f[0])):
            pts = np.array([_progress(a, crash_free) for a in fam_arms], float)
            rate = np.array([[100 * a["collision"][k] for k in ("rate", "lo", "hi")] for a in fam_arms])
            keep = np.isfinite(pts[:, 0])
            order = np.argsort(pts[keep, 0])
            x, xlo, xhi = (pts[keep][order][:, j] for j in range(3))
            y, ylo, yhi = (rate[keep][order][:, j] for j in range(3))
            sel = [a for a, k in zip(fam_arms, keep) if k]
            sel = [sel[i] for i in order]
            a0 = fam_arms[0]
            colour = colors[_colour_key(a0)]
            marker = perception_style(a0["perception"])[1]
            swept = len(fam_arms) > 1
            label = arm_label({**a0, "params": {}})
            if swept:
                names = sorted({k for a in fam_arms for k in (a.get("params") or {})})
                label += f" (sweep of {', '.join(PARAM_LABELS.get(n, n).split(' {')[0] for n in names)})"
            ax.errorbar(x, y, xerr=[np.clip(np.nan_to_num(x - xlo), 0, None), np.clip(np.nan_to_num(xhi - x), 0, None)],
                        yerr=[np.clip(y - ylo, 0, None), np.clip(yhi - y, 0, None)], color=colour, marker=marker,
                        ms=5, capsize=2, lw=1.2 if swept else 0, elinewidth=0.6, label=label, alpha=0.85,
                        ls=COLUMN_STYLE.get(a0["visibility"], "-"))
            if swept:
                for i, (a, xi, yi) in enumerate(zip(sel, x, y)):  # above and below in turn: neighbours stay apart
                    ax.annotate(params_label(a.get("params")) or "default", (xi, yi), xytext=(4, 4 if i % 2 else -10),
                                textcoords="offset points", fontsize=7, color=colour)
        ax.set_xlabel(PROGRESS_LABEL[("time" if goal else "speed") + ("" if crash_free else "-v2")])
        ax.margins(x=0.1, y=0.1)  # room for the sweep labels at the ends
        ax.set_ylabel("collision rate %, Wilson 95 %\n(lower is better)")
        ax.set_title(f"{_short(sc)}: safety against progress (n = {_n_text(arms)} episodes per arm)",
                     fontsize=10, loc="left")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False,
                  title="marker: o oracle, s occluded, ^ calibrated, D detector", title_fontsize=7)
    _mark(fig, summary, quick, "Safety against progress: each line joins one planner family's parameter sweep")
    return fig


def figures(summary: dict, rows: list[dict], meta: dict | None = None) -> dict:
    """The study's figures (module docstring) by file name, as matplotlib ``Figure`` objects; ``meta`` (or
    ``summary["meta"]``) says whether the run was quick. ``time_to_arrival.png`` only where a scenario has a
    goal."""
    quick = is_quick(summary, meta)
    out = {"collision_rate.png": collision_rate_figure(summary, quick),
           "min_ttc.png": min_ttc_figure(summary, rows, quick),
           "partner_visibility.png": partner_visibility_figure(summary, quick),
           "time_to_arrival.png": time_to_arrival_figure(summary, quick),
           "pareto.png": pareto_figure(summary, quick)}
    return {name: fig for name, fig in out.items() if fig is not None}


def plot_summary(summary: dict, rows: list[dict], out: Path, meta: dict | None = None) -> list[Path]:
    """Write :func:`figures` as PNG files into ``out`` (atomically); returns their paths."""
    return [_save(fig, Path(out) / name) for name, fig in figures(summary, rows, meta).items()]
