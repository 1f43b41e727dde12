"""The paper's two-backbone table (issue 31, item 2): mAP with and without the visibility head, the head's
cost in mAP, the visibility AE by class and level, and the head's added inference time, per backbone and seed.

It reads what the evaluation already wrote: the ``metrics.json`` of ``scripts/evaluate_detector_scenarios.py``
(one per evaluation run; the pillar models' is ``results/detector/mixed/metrics.json``, the voxel models'
``results/detector/voxel/metrics.json``: the same test frames and the official AP) and the JSON of
``scripts/bench_detector_head.py``. An entry names a backbone, a seed, the metrics file and the two model names
in it (with the head, without it). Nothing is recomputed here.

* mAP: the test part, all scenarios, AP|R40 and AP|R11, BEV and 3D; the head's cost is ``without - with`` per
  seed (positive: the head costs mAP), then the mean over seeds, the spread of the seeds of a variant and the
  paired 95 % t interval of the mean cost (AP|R40 BEV; ``scipy.stats.ttest_1samp``). The issue's rule: the seeds
  within 2 mAP BEV, or seeds added until that interval is narrower than 2 points.
* AE: the operating point (score >= 0.3, official KITTI matching), on the true positives of each model: the
  head and the exact algorithm on the with-head model's detections, the algorithm on the no-head model's
  (the post-prediction workflow), by class and by visibility level.

Examples
--------
>>> m = {"ap": {"test": {"all": {"map": {"bev": 50.0, "3d": 40.0}, "map_r11": {"bev": 51.0, "3d": 42.0}}}}}
>>> map_row(m)
{'r40_bev': 50.0, 'r40_3d': 40.0, 'r11_bev': 51.0, 'r11_3d': 42.0}
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from .scenario_report import LEVELS, fmt

#: The mAP columns: key -> (AP field in the metrics, view).
MAP_COLUMNS = {"r40_bev": ("map", "bev"), "r40_3d": ("map", "3d"), "r11_bev": ("map_r11", "bev"),
               "r11_3d": ("map_r11", "3d")}
#: The visibility setting of the AE columns: the operating point with the official matching.
AE_SETTING = "operating_official"
#: The issue's rule (mAP BEV points): the seeds of a variant within this of each other, or the paired interval of
#: the head's cost narrower than this.
SEED_AGREEMENT = 2.0


def map_row(model: Mapping[str, Any], part: str = "test") -> dict[str, float]:
    """The four mAP figures of one evaluated model (``metrics["models"][name]``) on ``part``, all scenarios."""
    ap = model["ap"][part]["all"]
    return {k: float(ap[field][view]) for k, (field, view) in MAP_COLUMNS.items()}


def ae_row(model: Mapping[str, Any], estimate: str, classes: Sequence[str]) -> dict[str, Any]:
    """AE of ``estimate`` ("head" or "algorithm") at :data:`AE_SETTING`: per class, per level, levels 2-3 and
    all, each with its number of true positives (``n_<key>``)."""
    e = model["visibility"][AE_SETTING]["errors"]
    cells = {**{c: e["class"].get(c) for c in classes}, **{lv: e["level"].get(lv) for lv in LEVELS},
             "levels_2_3": e["levels_2_3"], "all": e["all"]}
    row: dict[str, Any] = {}
    for k, c in cells.items():
        row[k] = float(c[estimate]) if c and c.get("n") else float("nan")
        row[f"n_{k}"] = int(c["n"]) if c else 0
    row["score_threshold"] = float(model["visibility"][AE_SETTING]["score_threshold"])
    return row


def load_model(metrics_path: str | Path, name: str, cache: dict | None = None) -> Mapping[str, Any]:
    """``metrics["models"][name]`` of one metrics file; a missing file or name is a one-line ``ValueError``."""
    cache = {} if cache is None else cache
    path = str(metrics_path)
    if path not in cache:
        try:
            cache[path] = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"{path}: cannot read the metrics ({e})") from None
    models = cache[path].get("models", {})
    if name not in models:
        raise ValueError(f"{path}: no model named {name!r} (it has {sorted(models)})")
    return models[name]


def backbone_table(entries: Sequence[Mapping[str, Any]], classes: Sequence[str],
                   bench: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Per entry (``backbone``, ``seed``, ``with``, ``without``: evaluated models) the mAP rows and the head's
    cost, the AE rows; per backbone the mean cost over seeds, the seeds' spread per variant and the timing of
    ``bench`` (``bench["models"][backbone]``, if there)."""
    rows, by_backbone = [], {}
    for e in entries:
        w, wo = map_row(e["with"]), map_row(e["without"])
        cost = {k: wo[k] - w[k] for k in MAP_COLUMNS}
        ae = {"head": ae_row(e["with"], "head", classes), "algorithm": ae_row(e["with"], "algorithm", classes),
              "algorithm, no-head model": ae_row(e["without"], "algorithm", classes)}
        row = {"backbone": e["backbone"], "seed": e["seed"], "with": w, "without": wo, "cost": cost, "ae": ae,
               "models": {"with": e["with"].get("model"), "without": e["without"].get("model")},
               "steps": {"with": e["with"].get("meta", {}).get("steps"),
                         "without": e["without"].get("meta", {}).get("steps")}}
        rows.append(row)
        by_backbone.setdefault(e["backbone"], []).append(row)
    summary = {}
    for b, rs in by_backbone.items():
        s: dict[str, Any] = {"seeds": [r["seed"] for r in rs],
                             "cost_mean": {k: float(np.mean([r["cost"][k] for r in rs])) for k in MAP_COLUMNS}}
        if len(rs) >= 2:
            s["spread_bev"] = {v: float(np.ptp([r[v]["r40_bev"] for r in rs])) for v in ("with", "without")}
            s["seeds_agree"] = all(x <= SEED_AGREEMENT for x in s["spread_bev"].values())
            s["cost_bev_range"] = [float(min(r["cost"]["r40_bev"] for r in rs)),
                                   float(max(r["cost"]["r40_bev"] for r in rs))]
            ci = stats.ttest_1samp([r["cost"]["r40_bev"] for r in rs], 0.0).confidence_interval(0.95)
            s["cost_bev_interval"] = [float(ci.low), float(ci.high)]
            s["interval_narrow"] = bool(ci.high - ci.low < SEED_AGREEMENT)
        if bench and b in bench.get("models", {}):
            t = bench["models"][b]
            s["timing"] = {"head_cpu_ms": t["head_cpu_ms"], "head_cpu_ms_iqr": t["head_cpu_ms_iqr"],
                           "with_head_cpu_ms": t["ways"]["with head"]["cpu_ms_median"],
                           "head_skipped_cpu_ms": t["ways"]["head skipped"]["cpu_ms_median"],
                           "algorithm_cpu_ms": t["algorithm_cpu_ms"], "frames": t["frames"],
                           "passes": t["passes"], "load_before": bench.get("load_before"),
                           "load_after": bench.get("load_after"), "detections_median": t.get("detections_median")}
            if "head_stage" in t:  # the head alone (timing.head_stage_times)
                s["timing"]["head_alone_cpu_ms"] = t["head_stage"]["head_cpu_ms"]
                s["timing"]["head_alone_cpu_ms_iqr"] = t["head_stage"]["head_cpu_ms_iqr"]
        summary[b] = s
    return {"rows": rows, "backbones": summary, "classes": list(classes), "ae_setting": AE_SETTING}


def table_markdown(table: Mapping[str, Any]) -> str:
    """The three tables (mAP and the head's cost, AE by class and level, inference time) as markdown."""
    classes = table["classes"]
    out = ["| backbone | seed | model | AP\\|R40 BEV / 3D | AP\\|R11 BEV / 3D |", "|---|---|---|---|---|"]
    for r in table["rows"]:
        for v, label in (("with", "with head"), ("without", "without head")):
            m = r[v]
            out.append(f"| {r['backbone']} | {r['seed']} | {label} ({r['steps'][v]} steps) | "
                       f"{fmt(m['r40_bev'], 1)} / {fmt(m['r40_3d'], 1)} | {fmt(m['r11_bev'], 1)} / {fmt(m['r11_3d'], 1)} |")
        c = r["cost"]
        out.append(f"| {r['backbone']} | {r['seed']} | **head's cost** (without - with) | "
                   f"{c['r40_bev']:+.1f} / {c['r40_3d']:+.1f} | {c['r11_bev']:+.1f} / {c['r11_3d']:+.1f} |")
    for b, s in table["backbones"].items():
        c = s["cost_mean"]
        spread = (f"; seeds' spread BEV R40: with {s['spread_bev']['with']:.1f}, without "
                  f"{s['spread_bev']['without']:.1f} ({'within' if s['seeds_agree'] else 'NOT within'} "
                  f"{SEED_AGREEMENT:g}); the cost's paired 95 % interval BEV R40 [{s['cost_bev_interval'][0]:+.1f}, "
                  f"{s['cost_bev_interval'][1]:+.1f}] ({'narrower' if s['interval_narrow'] else 'NOT narrower'} than "
                  f"{SEED_AGREEMENT:g})") if "spread_bev" in s else " (one seed)"
        out.append(f"| {b} | mean of {len(s['seeds'])} | head's cost{spread} | {c['r40_bev']:+.1f} / "
                   f"{c['r40_3d']:+.1f} | {c['r11_bev']:+.1f} / {c['r11_3d']:+.1f} |")
    keys = [*classes, *LEVELS, "levels_2_3", "all"]
    names = [*classes, *(LEVELS[k] for k in LEVELS), "levels 2-3", "all"]
    out += ["", "| backbone | seed | estimate (score >= 0.3, official matching) | " + " | ".join(names) + " |",
            "|---|---|---|" + "---|" * len(keys)]
    for r in table["rows"]:
        for est, a in r["ae"].items():
            out.append(f"| {r['backbone']} | {r['seed']} | {est} | " +
                       " | ".join(f"{fmt(a[k])} ({a['n_' + k]})" for k in keys) + " |")
    timed = {b: s["timing"] for b, s in table["backbones"].items() if "timing" in s}
    if timed:
        out += ["", "| backbone | frames | predict with head, CPU ms | head skipped | head's cost, paired median "
                "[IQR] | the head alone, median [IQR] | algorithm instead, paired median | load before / after |",
                "|---|---|---|---|---|---|---|---|"]
        for b, t in timed.items():
            alone = (f"{t['head_alone_cpu_ms']:+.3f} [{t['head_alone_cpu_ms_iqr'][0]:+.3f}, "
                     f"{t['head_alone_cpu_ms_iqr'][1]:+.3f}]") if "head_alone_cpu_ms" in t else "-"
            out.append(f"| {b} | {t['frames']} x {t['passes']} | {t['with_head_cpu_ms']:.1f} | "
                       f"{t['head_skipped_cpu_ms']:.1f} | {t['head_cpu_ms']:+.2f} [{t['head_cpu_ms_iqr'][0]:+.2f}, "
                       f"{t['head_cpu_ms_iqr'][1]:+.2f}] | {alone} | {t['algorithm_cpu_ms']:+.2f} | "
                       f"{t['load_before'][0]} / {t['load_after'][0]} |")
    return "\n".join(out) + "\n"
