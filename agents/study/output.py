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


def _p(t: dict) -> str:
    return f"{t['p']:.2g} / {t['p_holm']:.2g}"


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


def summary_markdown(summary: dict, header: str = "") -> str:
    """The study tables (intervals in brackets) and the paired comparisons, as Markdown."""
    lines = [header] if header else []
    if summary.get("primary"):
        lines += ["", "### Primary endpoints (collision rate, A - B; fixed in docs/study.md before the run)", "",
                  "| scenario | A | B | matched progress | pairs | crashes A-only/B-only | crash rate A-B [95% CI, "
                  f"Newcombe] | p (exact McNemar) | p Holm (all {summary.get('family_size', '?')} tests) |",
                  "|" + "---|" * 9]
        for e in summary["primary"]:
            d = e["difference"]
            matched = "yes" if e["matched"] else "no: B at its defaults (its sweep has not run)"
            lines.append(f"| {e['scenario']} | {e['a']} | {e['b']} | {matched} | {e['n_pairs']} | "
                         f"{e['a_only']}/{e['b_only']} | {100 * d['diff']:+.1f} [{100 * d['lo']:+.1f}, "
                         f"{100 * d['hi']:+.1f}] % | {e['p']:.2g} | {e['p_holm']:.2g} |")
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
    if summary["comparisons"]:
        lines += ["", f"### Paired comparisons (same evaluation seeds; p raw / Holm over all "
                  f"{summary.get('family_size', '?')} tests of this summary)", "",
                  "| scenario | A | B | question | pairs | crashes A-only/B-only | crash rate A-B [95% CI, Newcombe] "
                  "| p | pairs for 80 % power | arrival A-B [95% CI] | p | mean speed A-B [95% CI] | p |",
                  "|" + "---|" * 13]
        for c in summary["comparisons"]:
            t = c["tests"]
            col, arr = t["collided"], t["arrived"]
            sp = t.get("mean_speed")
            seed_means = c.get("pairing") == "seed-means"
            cells = [c["scenario"], c["a"], c["b"], c["question"], f"{c['n_pairs']}{' *' if seed_means else ''}",
                     f"{col['a_only']}/{col['b_only']}",
                     f"{100 * col['difference']['diff']:+.1f} [{100 * col['difference']['lo']:+.1f}, "
                     f"{100 * col['difference']['hi']:+.1f}] %", _p(col),
                     str(col["pairs_for_80pct_power"] or "-"),
                     f"{100 * arr['difference']['diff']:+.1f} [{100 * arr['difference']['lo']:+.1f}, "
                     f"{100 * arr['difference']['hi']:+.1f}] %", _p(arr),
                     (f"{sp['difference']['mean']:+.2f} [{sp['difference']['lo']:+.2f}, "
                      f"{sp['difference']['hi']:+.2f}]") if sp else "-", _p(sp) if sp else "-"]
            lines.append("| " + " | ".join(cells) + " |")
        if any(c.get("pairing") == "seed-means" for c in summary["comparisons"]):
            lines += ["", "\\* Arms of different training seeds (PPO against a rule planner): paired on the evaluation "
                      "seed, each arm's outcome averaged over its training seeds; A-only/B-only count the seeds where "
                      "A's / B's rate is the higher, every p is Wilcoxon's signed-rank test on the per-seed "
                      "differences and every interval a bootstrap over the seeds (agents.study.statistics."
                      "compare_seed_means)."]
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
    and line (a merge would otherwise drop its episodes)."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: no such episodes.csv")
    with open(path, newline="") as f:
        rows = [{k: _parse_cell(path, i + 2, k, v) for k, v in r.items()} for i, r in enumerate(csv.DictReader(f))]
    runs: dict[tuple, dict[int, str]] = defaultdict(dict)
    keys: list[tuple] = []  # each row's arm key, in row order
    for r in rows:
        r.setdefault("params", "")
        r.setdefault("env_extra", "")
        r.setdefault("family", f"{r['planner']}|vis={r['visibility']}|{r['perception']}")
        r["ppo_model"] = r.get("ppo_model") or "final"
        keys.append((r["scenario"], r["planner"], r["visibility"], r["perception"], r["params"] or "",
                     r["env_extra"] or "", r["ppo_model"]))
        runs[keys[-1]][r["train_index"]] = r["run"]
    arms = {}
    for key, rr in runs.items():
        sc, pl, vis, per, params, extra, model = key
        arms[key] = Arm(sc, pl, vis, per, tuple(v for _, v in sorted(rr.items()) if v), _parse_params(params),
                        extra or "{}", model)
    for i, (r, key) in enumerate(zip(rows, keys)):
        if arms[key].name != r["arm"]:
            raise ValueError(f"{path}, line {i + 2}: arm {r['arm']!r}, but its columns make {arms[key].name!r} "
                             "(a ppo_model, params or planner column missing or changed)")
    return rows, list(arms.values())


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
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}:{e.lineno}: not valid JSON ({e.msg})") from None
