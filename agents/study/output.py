"""The study's outputs: episodes.csv, summary.json, summary.md and the plots, all written atomically.

The plots (``collision_rate.png``, ``min_ttc.png``, ``partner_visibility.png``, ``time_to_arrival.png``,
``pareto.png``) are drawn by :mod:`agents.study.plots`.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from simvis.io import write_atomic, write_json_atomic
from simvis.outputs import read_text_file

from .analysis import MIN_TRAIN_SEEDS
from .grid import Arm
from .plots import plot_summary  # noqa: F401  (re-exported: the plots moved to agents.study.plots)

#: Columns of episodes.csv that hold text (the rest are numbers, booleans or empty = None).
STR_COLUMNS = {"scenario", "arm", "family", "planner", "visibility", "perception", "params", "env_extra",
               "ppo_model", "run", "outcome", "lad_status", "partner_role"}


def _pct(r: dict) -> str:
    return f"{100 * r['rate']:.1f} [{100 * r['lo']:.1f}, {100 * r['hi']:.1f}]"


def _mean(r: dict | None, digits: int = 2) -> str:
    if r is None:
        return "-"
    return f"{r['mean']:.{digits}f} [{r['lo']:.{digits}f}, {r['hi']:.{digits}f}]"


def _km(r: dict | None) -> str:
    if r is None:
        return "-"
    return f"{r['median']:.1f} [{r['median_lo']:.1f}, {r['median_hi']:.1f}]; RMST {r['restricted_mean']:.1f}"


def p_text(t: dict) -> str:
    """A test's ``p raw / Holm``."""
    return f"{t['p']:.2g} / {t['p_holm']:.2g}"


def rate_difference_text(t: dict) -> str:
    """A rate test's difference in points with its interval (none in a summary computed without intervals)."""
    d = t["difference"]
    ci = f" [{100 * d['lo']:+.1f}, {100 * d['hi']:+.1f}]" if "lo" in d else ""
    return f"{100 * d['diff']:+.1f}{ci} %"


def _diff_mean(t: dict) -> str:
    d = t.get("difference")
    if d is None:
        return "-"
    ci = f" [{d['lo']:+.2f}, {d['hi']:+.2f}]" if "lo" in d else ""
    return f"{d['mean']:+.2f}{ci}"


def _partner_role_table(arms: list[dict]) -> list[str]:
    """Whom each arm's collisions hit (the partner's role in the scenario) and its lane changes; empty where no
    arm of the scenario recorded roles or lane changes (parts written before they existed)."""
    def recorded(a: dict) -> bool:
        return "lane_change" in a or set(a["collision_partner"].get("by_role", {})) - {"not recorded"}

    shown = [a for a in arms if recorded(a)]
    if not shown:
        return []
    roles = sorted({r for a in arms for r in a["collision_partner"].get("by_role", {})} - {"not recorded"})
    roles += ["not recorded"] if any("not recorded" in a["collision_partner"].get("by_role", {}) for a in arms) else []
    cols = ["arm", "collisions", *roles, "episodes with a lane change % [95% CI]",
            "first lane change s: median (quartiles)"]
    lines = ["", "Collisions by the partner's role in the scenario, and the ego's lane changes:", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for a in arms:
        by = a["collision_partner"].get("by_role", {})
        first = a.get("first_lane_change_time") or {}
        when = "-" if not first.get("n") else f"{first['median']:.1f} ({first['q25']:.1f}-{first['q75']:.1f})"
        cells = [a["arm"], str(a["collision_partner"]["collisions"]), *(str(by.get(r, 0)) for r in roles),
                 _pct(a["lane_change"]) if "lane_change" in a else "-", when]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def summary_header(meta: dict) -> str:
    """The first paragraph of summary.md, from the summary's meta data alone (the size note, and the evaluation
    wall time and load where this part ran episodes), so that a summary rebuilt from its episodes has it too."""
    last = (meta.get("parts") or [{}])[-1]
    wall = (f" Evaluation wall time {meta['eval_wall_s']:.0f} s (load average {meta['host']['load_average'][0]:.1f})."
            if last.get("episodes") and meta.get("eval_wall_s") is not None and meta.get("host") else "")
    return (f"# simvis planner study\n\n{meta.get('size', '')}. Intervals: Wilson 95 % for rates, Kaplan-Meier "
            "(lifelines) for time-to-arrival, bootstrap 95 % for means (hierarchical over PPO training seeds), "
            "Newcombe for paired differences of rule planners' rates; comparisons with a trained policy: the training "
            "seed is the unit (two-level bootstrap, permutation / sign-flip tests). Speed, TTC, PET and headway over "
            f"pre-crash frames only.{wall}")


def road_visibility_markdown(entries: list[dict]) -> list[str]:
    """The road visibility arms' endpoints (:func:`agents.study.analysis.road_visibility_endpoints`) as a table;
    an endpoint on fewer pairs than pre-registered, or on another map than 3D, says EXPLORATORY and why."""
    if not entries:
        return []
    lines = ["", "### Road visibility endpoints (issue 25; fixed in docs/study.md before the run)", "",
             "P1: crash rate against the baseline sweep's member nearest in progress (exact McNemar, Newcombe; in "
             "the rule-planner Holm family). P2: the mean paired crash difference from the sweep's Pareto front at "
             "the planner's progress (BCa bootstrap over seeds; an estimate, not a test). Goal: against IDM+MOBIL "
             "under oracle (crash at most +3 points, progress at most 1.5 times). P3: the 3D map against the 2D "
             "map, and beside it the constant (all-visible) and lidar maps against the 3D one (exact McNemar, "
             "Newcombe, Holm; timeouts A / B).", "",
             "| endpoint | scenario | map | B | pairs | progress A / B | crash A-B [95% CI] | p / Holm | verdict | "
             "label |", "|" + "---|" * 10]
    for e in entries:
        d = e["difference"]
        mean = d["diff"] if "diff" in d else d["mean"]
        ci = f" [{100 * d['lo']:+.1f}, {100 * d['hi']:+.1f}]" if "lo" in d else ""
        if e["endpoint"] == "P2":
            b = "front of " + ", ".join(f"{w:.2f} x {n}" for n, w in e["weights"].items())
            prog = f"{abs(e['progress_a']):.2f} / -"
            p, verdict = "-", (f"{d['position']} the front" if "position" in d else "-")
        else:
            b = e["b"] + ("" if e.get("matched", True) else " (defaults: its sweep has not run)")
            prog = ("-" if e.get("progress_a") is None or e.get("progress_b") is None
                    else f"{abs(e['progress_a']):.2f} / {abs(e['progress_b']):.2f}")
            p = f"{e['p']:.2g} / {e['p_holm']:.2g}" if "p" in e and e.get("p_holm") is not None else "-"
            verdict = f"timeouts {e['timeouts'][0]} / {e['timeouts'][1]}" if e.get("timeouts") else "-"
            if e["endpoint"] == "goal":
                ratio = "-" if e["progress_ratio"] is None else f"{e['progress_ratio']:.2f}x"
                verdict = (f"crash {'met' if e['crash_goal_met'] else 'NOT met'}; progress {ratio} "
                           + ("-" if e["progress_goal_met"] is None else "met" if e["progress_goal_met"] else "NOT met"))
        label = f"EXPLORATORY: {e['reason']}" if e["exploratory"] else "-"
        lines.append(f"| {e['endpoint']} | {e['scenario']} | {e['map']} | {b} | {e['n_pairs']} | {prog} | "
                     f"{100 * mean:+.1f}{ci} % | {p} | {verdict} | {label} |")
    return lines


def summary_markdown(summary: dict, header: str = "") -> str:
    """The study tables (intervals in brackets) and the paired comparisons, as Markdown."""
    lines = [header] if header else []
    rule_n = summary.get("family_size", "?")
    if summary.get("primary"):
        lines += ["", "### Primary endpoints (collision rate, A - B; fixed in docs/study.md before the run)", "",
                  "Matched on progress without the crashed episodes' fate (mean time-to-arrival over crash-free "
                  "episodes, a timeout counting as the horizon; without a goal, mean speed over crash-free "
                  "episodes). The last column: study v2's matching (restricted mean time-to-arrival with a crash "
                  "counted as the horizon; mean speed over every episode), reported only.", "",
                  "| scenario | A | B | matched progress | progress A / B | pairs | crashes A-only/B-only | crash rate "
                  f"A-B [95% CI, Newcombe] | p (exact McNemar) | p Holm (the {rule_n} rule-planner tests) | "
                  "v2 matching: B, progress A / B, A-B, p |",
                  "|" + "---|" * 11]
        for e in summary["primary"]:
            d = e["difference"]
            matched = "yes" if e["matched"] else "no: B at its defaults (its sweep has not run)"
            prog = "-" if e.get("progress_a") is None else f"{abs(e['progress_a']):.2f} / {abs(e['progress_b']):.2f}"
            old = e.get("old_matching")
            if not old:
                old_cell = "-"
            else:
                od = old.get("difference")
                same = " (the same B)" if old["same_as_new"] else ""
                old_cell = (f"{old['b']}{same}, {abs(old['progress_a']):.2f} / {abs(old['progress_b']):.2f}"
                            + (f", {100 * od['diff']:+.1f} [{100 * od['lo']:+.1f}, {100 * od['hi']:+.1f}], "
                               f"{old['p']:.2g}" if od else ""))
            ci = f" [{100 * d['lo']:+.1f}, {100 * d['hi']:+.1f}]" if "lo" in d else ""
            lines.append(f"| {e['scenario']} | {e['a']} | {e['b']} | {matched} | {prog} | {e['n_pairs']} | "
                         f"{e['a_only']}/{e['b_only']} | {100 * d['diff']:+.1f}{ci} % | {e['p']:.2g} | "
                         f"{e['p_holm']:.2g} | {old_cell} |")
    lines += road_visibility_markdown(summary.get("road_visibility") or [])
    for sc in sorted({a["scenario"] for a in summary["arms"]}):
        arms = [a for a in summary["arms"] if a["scenario"] == sc]
        goal = any("arrival" in a for a in arms)
        lines += ["", f"### {sc}", ""]
        cols = ["arm", "n", "crash % [95% CI]"]
        cols += ["arrival % [95% CI]", "timeout %", "time-to-arrival s: KM median [95% CI]; restricted mean"] if goal else []
        cols += ["collisions: hidden / visible at last avoidable decision / unavoidable / unknown partner",
                 "min TTC 2D s", "min TTC path s", "min PET s", "headway<1 s %", "mean speed m/s (pre-crash)"]
        lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        for a in arms:
            cp = a["collision_partner"]
            cells = [a["arm"], str(a["n"]), _pct(a["collision"])]
            if goal:
                cells += [_pct(a["arrival"]), f"{100 * a['timeout']['rate']:.1f}", _km(a.get("time_to_arrival"))]
            cells += [f"{cp['hidden_at_last_avoidable_decision']} / {cp['visible_at_last_avoidable_decision']} / "
                      f"{cp['unavoidable']} / {cp['unknown_partner']}",
                      _mean(a.get("min_ttc_2d")), _mean(a.get("min_ttc_path")), _mean(a.get("min_pet")),
                      f"{100 * a['share_headway_below_1']['mean']:.1f}" if "share_headway_below_1" in a else "-",
                      _mean(a.get("mean_speed"))]
            lines.append("| " + " | ".join(cells) + " |")
        lines += _partner_role_table(arms)
        ruled = [a for a in arms if "rule_V3a" in a]
        if ruled:
            rules = ("V1", "V2a", "V2b", "V3a", "V3b", "V4")
            lines += ["", "Share of decisions at which each visibility rule's condition held (mean over episodes, %):",
                      "", "| arm | " + " | ".join(rules) + " |", "|" + "---|" * (len(rules) + 1)]
            for a in ruled:
                lines.append(f"| {a['arm']} | " + " | ".join(f"{100 * a['rule_' + r]['mean']:.1f}" for r in rules)
                             + " |")
    rule = [c for c in summary["comparisons"] if c.get("pairing") != "training-seed"]
    learned = [c for c in summary["comparisons"] if c.get("pairing") == "training-seed"]
    if rule:
        lines += ["", f"### Paired comparisons of rule planners (same evaluation seeds; p raw / Holm over the "
                  f"{rule_n} tests of the rule-planner family)", "",
                  "| scenario | A | B | question | pairs | crashes A-only/B-only | crash rate A-B [95% CI, Newcombe] "
                  "| p | pairs for 80 % power | arrival A-B [95% CI] | p | mean speed A-B [95% CI] | p |",
                  "|" + "---|" * 13]
        for c in rule:
            t = c["tests"]
            col, arr, sp = t["collided"], t.get("arrived"), t.get("mean_speed")
            cells = [c["scenario"], c["a"], c["b"], c["question"], str(c["n_pairs"]),
                     f"{col['a_only']}/{col['b_only']}", rate_difference_text(col), p_text(col),
                     str(col.get("pairs_for_80pct_power") or "-"), rate_difference_text(arr) if arr else "-",
                     p_text(arr) if arr else "-", _diff_mean(sp) if sp else "-", p_text(sp) if sp else "-"]
            lines.append("| " + " | ".join(cells) + " |")
    for fam in sorted({c["family"] for c in learned}):
        rows = [c for c in learned if c["family"] == fam]
        lines += ["", f"### Comparisons with a trained policy: Holm family \"{fam}\" "
                  f"({summary.get('families', {}).get(fam, '?')} tests)", "",
                  "The training seed is the unit. Interval: two-level bootstrap over training seeds and evaluation "
                  "seeds (95 %, percentile). Test: exact permutation over training seeds (trained vs trained) or "
                  "exact sign-flip of the per-training-seed differences (vs a rule planner); its floor is the "
                  f"smallest p it can give. Fewer than {MIN_TRAIN_SEEDS} training seeds per trained arm: "
                  "exploratory. Welch / one-sample t on the seed means for reference only.", "",
                  "| A | B | question | label | training seeds A / B | evaluation seeds | crash rate A-B [95% CI, "
                  "two-level bootstrap] | test | p (floor) | p Holm | t p | arrival A-B [95% CI] | p | "
                  "mean speed A-B [95% CI] | p |", "|" + "---|" * 15]
        for c in rows:
            t = c["tests"]
            col, arr, sp = t["collided"], t.get("arrived"), t.get("mean_speed")
            label = "exploratory" if c["exploratory"] else "-"
            cells = [c["a"], c["b"], c["question"], label, f"{c['n_train_a']} / {c['n_train_b']}",
                     str(c["n_pairs"]), rate_difference_text(col), col["test"], f"{col['p']:.2g} ({col['p_floor']:.2g})",
                     f"{col['p_holm']:.2g}", "-" if col.get("t_p") is None else f"{col['t_p']:.2g}",
                     rate_difference_text(arr) if arr else "-", p_text(arr) if arr else "-",
                     _diff_mean(sp) if sp else "-", p_text(sp) if sp else "-"]
            lines.append("| " + " | ".join(cells) + " |")
    if summary.get("identities"):
        lines += ["", "### Identities (not tests: left out of every Holm family)", "",
                  "| scenario | A | B | question | tests left out | why |", "|" + "---|" * 6]
        for i in summary["identities"]:
            lines.append(f"| {i['scenario']} | {i['a']} | {i['b']} | {i['question']} | {i['tests']} | "
                         f"{i['reason']} |")
    return "\n".join(lines) + "\n"


def write_csv(rows: list[dict], path: Path) -> Path:
    """episodes.csv: one row per episode (columns: the union over rows, in first-seen order; None as empty)."""
    if not rows:
        raise ValueError("no episodes to write")
    cols = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols)
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})
    return write_atomic(path, lambda f: f.write(buf.getvalue()))


def _parse_cell(path: Path, line: int, key: str, value: str):
    if key in STR_COLUMNS:
        return value
    if value == "":
        return None
    if value in ("True", "False"):
        return value == "True"
    for conv in (int, float):
        try:
            return conv(value)
        except ValueError:
            pass
    raise ValueError(f"{path}:{line}: column {key!r} has the non-numeric value {value!r}")


def _parse_params(text: str) -> tuple:
    if not text:
        return ()
    return tuple((k, float(v)) for k, v in (item.split("=", 1) for item in text.split(";")))


def read_episodes(path: Path) -> tuple[list[dict], list[Arm]]:
    """Rows of an ``episodes.csv`` written by :func:`write_csv`, and the arms they belong to.

    A file from before a column existed reads with its default (no ``ppo_model``: ``"final"``). Each row's arm is
    rebuilt from its columns; a row whose ``arm`` is not the name so rebuilt raises ``ValueError`` naming the file
    and line (a merge would otherwise drop its episodes). A row of an arm on another road map than 3D written
    before the map entered the arm's name reads with the name of today (``|map=2d``)."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: no such episodes.csv")
    text = read_text_file(path, "episodes.csv")  # a binary or undecodable file is named, not a UnicodeDecodeError
    rows = [{k: _parse_cell(path, i + 2, k, v) for k, v in r.items()}
            for i, r in enumerate(csv.DictReader(io.StringIO(text, newline="")))]
    runs: dict[tuple, dict[int, str]] = defaultdict(dict)
    keys: list[tuple] = []  # each row's arm key, in row order
    for r in rows:
        r.setdefault("params", "")
        r.setdefault("env_extra", "")
        r.setdefault("family", f"{r['planner']}|vis={r['visibility']}|{r['perception']}")
        r["ppo_model"] = r.get("ppo_model") or "final"
        if not r.get("outcome"):  # episodes recorded before the outcome column (results/study-v1): their flags
            r["outcome"] = "crash" if r["collided"] else "arrival" if r["arrived"] else "timeout"
        keys.append((r["scenario"], r["planner"], r["visibility"], r["perception"], r["params"] or "",
                     r["env_extra"] or "", r["ppo_model"]))
        runs[keys[-1]][r["train_index"]] = r["run"]
    arms = {}
    for key, rr in runs.items():
        sc, pl, vis, per, params, extra, model = key
        arms[key] = Arm(sc, pl, vis, per, tuple(v for _, v in sorted(rr.items()) if v), _parse_params(params),
                        extra or "{}", model)
    for i, (r, key) in enumerate(zip(rows, keys)):
        arm = arms[key]
        if arm.name != r["arm"] and r["arm"] == _name_without_road_map(arm):
            r["arm"], r["family"] = arm.name, arm.family  # written before the road map entered the name
        if arm.name != r["arm"]:
            raise ValueError(f"{path}, line {i + 2}: arm {r['arm']!r}, but its columns make {arms[key].name!r} "
                             "(a ppo_model, params or planner column missing or changed)")
    return rows, list(arms.values())


def _name_without_road_map(arm: Arm) -> str:
    """The arm's name as episodes.csv wrote it before an arm on another road map than 3D carried ``|map=...``
    (2026-12-24): such rows read with the name of today."""
    return arm.name.replace(f"|map={arm.road_map}", "", 1)


def jsonable(obj):
    """``obj`` with paths as strings and numpy values as Python ones, for printing and JSON."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj


def write_outputs(rows: list[dict], summary: dict, out: Path, header: str, meta: dict) -> dict:
    """episodes.csv, summary.json, summary.md and the plots into ``out``; returns their paths (as strings)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"episodes": write_csv(rows, out / "episodes.csv")}
    paths["summary"] = write_json_atomic(out / "summary.json", jsonable({"meta": meta, **summary}), indent=1)
    md = summary_markdown(summary, header)
    paths["markdown"] = write_atomic(out / "summary.md", lambda f: f.write(md))
    paths["plots"] = plot_summary(summary, rows, out, meta)
    return jsonable(paths)


def read_summary(out: Path) -> dict | None:
    """The summary.json of an earlier run directory, or None if it has none."""
    path = Path(out) / "summary.json"
    if not path.exists():
        return None
    try:
        return json.loads(read_text_file(path, "summary.json"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}:{e.lineno}: not valid JSON ({e.msg})") from None
