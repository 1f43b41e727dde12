"""The markdown report of the per-scenario evaluation (``scripts/evaluate_detector_scenarios.py``).

:func:`summary_markdown` renders the ``metrics.json`` that :func:`simvis.detect.scenarios.metrics_header` and
:func:`simvis.detect.scenarios.evaluate_scenario_model` build: an overview (one row per model and setting),
then per model the official AP per scenario and, per visibility setting, the bootstrap differences, the goal
check and the AE tables (overall / per level / per range, per scenario, per class) and the recall.

Examples
--------
>>> fmt(0.12345), fmt(float("nan")), fmt(None), fmt(49.38, 1)
('0.123', '-', '-', '49.4')
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .scenarios import LOOSE_IOU, OPERATING_THRESHOLD, UNLABELED_MIN

#: The visibility levels' labels in the tables.
LEVELS = {"v1": "v1 (0-40 %)", "v2": "v2 (40-60 %)", "v3": "v3 (60-80 %)", "v4": "v4 (80-100 %)"}
#: The issue's goal for the head's AE: overall, and on levels 2-3.
GOAL_ALL, GOAL_23 = 0.05, 0.10
#: The header of every AE table.
AE_HEAD = ["| scenario | subset | n | head | algorithm on detections | min(head, algorithm) | algorithm on GT vehicles "
           "| median | 1.0 |", "|---|---|---|---|---|---|---|---|---|"]


def fmt(v: float | None, nd: int = 3) -> str:
    """``v`` with ``nd`` decimals, ``-`` for None or a non-finite value (an empty subset).

    >>> fmt(1 / 3), fmt(float("inf"))
    ('0.333', '-')
    """
    return "-" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def distinct_settings(visibility: Mapping[str, Mapping]) -> list[Mapping]:
    """The visibility settings of one model, without an ``operating`` setting that repeats the ``chosen`` one.

    When the threshold chosen on validation is the detector perception's operating point, both settings hold
    the same numbers; the report shows them once.

    >>> vis = {"chosen_official": {"which": "chosen", "match": "official", "score_threshold": 0.3},
    ...        "operating_official": {"which": "operating", "match": "official", "score_threshold": 0.3},
    ...        "chosen_iou0.5": {"which": "chosen", "match": "iou0.5", "score_threshold": 0.25},
    ...        "operating_iou0.5": {"which": "operating", "match": "iou0.5", "score_threshold": 0.3}}
    >>> [(v["which"], v["match"]) for v in distinct_settings(vis)]
    [('chosen', 'official'), ('chosen', 'iou0.5'), ('operating', 'iou0.5')]
    """
    chosen = {v["match"]: v["score_threshold"] for v in visibility.values() if v["which"] == "chosen"}
    return [v for v in visibility.values()
            if v["which"] == "chosen" or not _same_threshold(chosen.get(v["match"]), v["score_threshold"])]


def _same_threshold(a: float | None, b: float | None) -> bool:
    return a is not None and b is not None and bool(np.isclose(a, b))


def ae_row(label: str, sub: str, e: Mapping[str, float]) -> str:
    """One row of an AE table from :func:`simvis.detect.scenarios.errors`' output.

    >>> ae_row("all", "all", {"n": 2, "head": 0.1, "algorithm": 0.2, "fused": 0.08, "algorithm_gt": 0.0,
    ...                       "median": 0.3, "one": 0.3})
    '| all | all | 2 | 0.100 | 0.200 | 0.080 | 0.000 | 0.300 | 0.300 |'
    """
    return (f"| {label} | {sub} | {e['n']} | {fmt(e['head'])} | {fmt(e['algorithm'])} | {fmt(e.get('fused'))} | "
            f"{fmt(e['algorithm_gt'])} | {fmt(e['median'])} | {fmt(e['one'])} |")


def ap_lines(ap: Mapping[str, Mapping], classes: Sequence[str]) -> list[str]:
    """The official AP|R40 table, BEV / 3D per class and mAP, one row per scenario of
    :func:`simvis.detect.scenarios.scenario_ap`'s output.

    >>> r = {"n_gt": {"car": 3}, "ap": {"bev": {"car": 97.5}, "3d": {"car": 90.0}}, "map": {"bev": 97.5, "3d": 90.0}}
    >>> ap_lines({"all": r}, ["car"])[2]
    '| all | 3 | 97.5 / 90.0 | 97.5 / 90.0 |'
    """
    lines = ["| scenario | GT (car/truck/moto) | " + " | ".join(f"{c} BEV / 3D" for c in classes) +
             " | mAP BEV / 3D |", "|" + "---|" * (len(classes) + 3)]
    for s, r in ap.items():
        n = "/".join(str(r["n_gt"][c]) for c in classes)
        cells = [f"{fmt(r['ap']['bev'][c], 1)} / {fmt(r['ap']['3d'][c], 1)}" for c in classes]
        lines.append(f"| {s} | {n} | " + " | ".join(cells) + f" | {fmt(r['map']['bev'], 1)} / "
                     f"{fmt(r['map']['3d'], 1)} |")
    return lines


def triple(e: Mapping[str, float]) -> str:
    """``head / algorithm / fused`` AE of one :func:`simvis.detect.scenarios.errors` row (``-`` for a missing one).

    >>> triple({"head": 0.2, "algorithm": 0.3, "fused": 0.1})
    '0.200 / 0.300 / 0.100'
    """
    return f"{fmt(e['head'])} / {fmt(e['algorithm'])} / {fmt(e.get('fused'))}"


def overview_lines(metrics: Mapping) -> list[str]:
    """One row per model and visibility setting: mAP, and the AE of head / algorithm on detections overall, on
    levels 2-3 and on the unlabelled-occluded true positives, with the bootstrap of their difference there."""
    lines = ["## Overview (test)", "",
             "| model | mAP BEV / 3D | setting | n | head / algorithm / min, all | levels 2-3 (n) | "
             "unlabelled-occluded (n) | algorithm - head, unlabelled-occluded [95 %] |", "|---|---|---|---|---|---|---|---|"]
    for name, m in metrics["models"].items():
        ap = m["ap"]["test"]["all"]
        for vis in distinct_settings(m["visibility"]):
            e = vis["errors"]
            a, l23, u = e["all"], e["levels_2_3"], e["unlabeled"]["all"]
            d = vis.get("algorithm_minus_head", {}).get("unlabelled-occluded")
            diff = f"{d['mean']:+.3f} [{d['lo']:+.3f}, {d['hi']:+.3f}]" if d else "-"
            lines.append(f"| {name} | {fmt(ap['map']['bev'], 1)} / {fmt(ap['map']['3d'], 1)} | score >= "
                         f"{vis['score_threshold']:.2f}, {vis['match']} | {a['n']} | {triple(a)} | {triple(l23)} "
                         f"({l23['n']}) | {triple(u)} ({u['n']}) | {diff} |")
    return [*lines, ""]


def _visibility_lines(vis: Mapping, has_vis_head: bool) -> list[str]:
    thr = vis["score_threshold"]
    src = "chosen on validation" if vis["which"] == "chosen" else "the detector perception's operating point"
    if vis["which"] == "chosen" and _same_threshold(thr, OPERATING_THRESHOLD):
        src += ", also the detector perception's operating point"
    match = ("official KITTI matching (IoU above 0.7 car / truck, 0.5 motorcycle)" if vis["match"] == "official"
             else f"KITTI's matching rule at BEV IoU above {LOOSE_IOU:g} for every class")
    e = vis["errors"]
    lines = [f"### Visibility AE on true positives, score >= {thr:.2f} ({src}), {match}", ""]
    for key, what in (("algorithm_minus_head", "Algorithm on detections AE minus head AE (positive: the head is "
                                               "better)"),
                      ("head_minus_fused", "Head AE minus min(head, algorithm) AE (positive: the minimum is better)")):
        if key in vis:
            lines += [f"{what}, mean and 95 % bootstrap interval over episodes:", ""]
            lines += [f"* {k}: {r['mean']:+.3f} [{r['lo']:+.3f}, {r['hi']:+.3f}] (n {r['n']}, {r['groups']} "
                      "episodes)" for k, r in vis[key].items()]
            lines.append("")
    if has_vis_head and e["all"]["n"]:
        a, l23 = e["all"], e["levels_2_3"]
        ok = a["head"] <= GOAL_ALL and l23["head"] <= GOAL_23
        fused_ok = a["fused"] <= GOAL_ALL and l23["fused"] <= GOAL_23
        lines += [f"Goal (head AE <= {GOAL_ALL} overall and <= {GOAL_23} on levels 2-3): "
                  f"**{'met' if ok else 'not met'}** -- overall {fmt(a['head'])}, levels 2-3 "
                  f"{fmt(l23['head'])} (n {l23['n']}); min(head, algorithm): "
                  f"{'met' if fused_ok else 'not met'}, {fmt(a['fused'])} and {fmt(l23['fused'])}.", ""]
    lines += ["#### Overall, per level and per range", "", *AE_HEAD]
    for label, block in (("all", e), ("unlabelled-occluded", e["unlabeled"]), ("vehicles only", e["vehicles_only"])):
        lines.append(ae_row(label, "all", block["all"]))
        lines += [ae_row(label, LEVELS[k], r) for k, r in block["level"].items() if r["n"]]
        lines.append(ae_row(label, "levels 2-3", block["levels_2_3"]))
        lines += [ae_row(label, k, r) for k, r in block["range"].items() if r["n"]]
    lines += ["", "#### Signed error (estimate - truth) per level: the bias", "",
              "| subset | n | head | algorithm on detections | min(head, algorithm) |", "|---|---|---|---|---|"]
    for k, r in (("all", e["all"]), *((LEVELS[k], r) for k, r in e["level"].items() if r["n"])):
        lines.append(f"| {k} | {r['n']} | " + " | ".join(f"{r[f'{c}_bias']:+.3f}" if np.isfinite(r[f"{c}_bias"])
                                                       else "-" for c in ("head", "algorithm", "fused")) + " |")
    lines += ["", "#### Per scenario x level", "", *AE_HEAD]
    for s, block in e["scenario"].items():
        lines.append(ae_row(s, "all", block["all"]))
        lines += [ae_row(s, LEVELS[k], r) for k, r in block["level"].items() if r["n"]]
    lines += ["", "#### Per scenario x range", "", *AE_HEAD]
    for s, block in e["scenario"].items():
        lines += [ae_row(s, k, r) for k, r in block["range"].items() if r["n"]]
    lines += ["", "#### Per class", "", *AE_HEAD]
    lines += [ae_row(c, "all", r) for c, r in e["class"].items() if r["n"]]
    lines += ["", "#### Recall (objects on the grid with a lidar point, matched by a true positive)", "",
              "| scenario | all | v1 | v2 | v3 | v4 | unlabelled-occluded |", "|---|---|---|---|---|---|---|"]
    for s, row in vis["recall"].items():
        cells = [f"{fmt(row[k]['recall'], 2)} ({row[k]['n']})" for k in ("all", "v1", "v2", "v3", "v4", "unlabeled")]
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    lines.append("")
    return lines


def summary_markdown(metrics: Mapping) -> str:
    """The whole ``summary.md`` of the per-scenario evaluation from its ``metrics.json`` content.

    Parameters
    ----------
    metrics : :func:`simvis.detect.scenarios.metrics_header` with ``models``: name ->
        :func:`simvis.detect.scenarios.evaluate_scenario_model`.

    Examples
    --------
    >>> import numpy as np, simvis
    >>> from simvis.detect import Detector, DetectorConfig
    >>> from simvis.detect.scenarios import evaluate_scenario_model, metrics_header
    >>> car, building = [[20.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]], [[15.0, 3.0, 3.0, 2.0, 6.0, 6.0, 0.0]]
    >>> truth = simvis.visibility(np.array(car), (0, 0, 1.8), occluders=np.array(building))
    >>> frame = {"boxes": np.array(car), "labels": np.array([0]), "visibility": truth, "num_points": np.array([9]),
    ...          "occluders": np.array(building), "sensor_height": 1.8, "shard": "left-turn-v0_d2_s1.npz"}
    >>> pred = {"boxes": np.array(car), "labels": np.array([0]), "scores": np.array([0.9]), "visibility": truth}
    >>> split = {"val": [frame], "test": [frame]}
    >>> metrics = {**metrics_header(split, "data/x", ("car", "truck", "motorcycle")),
    ...            "models": {"m": evaluate_scenario_model(Detector(DetectorConfig()), "m.pt", split,
    ...                                                    {"val": [pred], "test": [pred]})}}
    >>> text = summary_markdown(metrics)
    >>> [line for line in text.splitlines() if line.startswith("| m |")][0]
    '| m | 0.0 / 0.0 | score >= 0.10, official | 1 | 0.000 / 0.500 / 0.000 | 0.000 / 0.500 / 0.000 (1) | 0.000 / 0.500 / 0.000 (1) | +0.500 [+0.500, +0.500] |'

    (AP|R40 is 0 with one box: by the devkit's rule it is at most 100 (n_tp - 1) / 40, see ``simvis.detect.kitti``.)
    """
    classes = metrics["classes"]
    d = metrics["frames"]
    lines = ["# Detector evaluation per scenario, unlabelled occluders (issue 10, item 3)", "",
             f"Data {d['data']}: validation {d['val']} frames (score threshold, median constants), test {d['test']} "
             "frames (everything below). Truth: the exact visibility with every occluder, static ones included. "
             "Head / algorithm on detections: on the same true positives (official KITTI BEV matching, "
             "class-agnostic NMS at the score threshold); min(head, algorithm): the smaller of the two per "
             "detection; algorithm on GT vehicles: the exact algorithm on the "
             "ground-truth vehicle boxes alone (no static occluders: the paper's reference); median: per-class "
             "median true visibility of the validation true positives. Detections lying mostly inside a static "
             "occluder (a parked truck, a queued turner) are don't care. 'unlabelled-occluded': true positives "
             f"whose visibility the static occluders lower by at least {UNLABELED_MIN}.", "",
             "Frames per scenario (test): " + ", ".join(f"{s} {n}" for s, n in d["test_per_scenario"].items()), ""]
    lines += overview_lines(metrics)
    for name, m in metrics["models"].items():
        lines += [f"## {name} (`{m['model']}`)", ""]
        meta = m["meta"]
        lines += [f"Trained: {meta.get('steps', '?')} steps of {meta.get('batch_size', '?')} frames on "
                  f"{meta.get('train_frames', '?')} frames of `{meta.get('data', '?')}`"
                  + (" (truncated by the time budget)" if meta.get("truncated") else "") + ".", ""]
        lines += ["### Official AP|R40 (%), test", "", *ap_lines(m["ap"]["test"], classes), ""]
        for vis in distinct_settings(m["visibility"]):
            lines += _visibility_lines(vis, m["has_vis_head"])
        for match, search in m["threshold_search"].items():
            lines += [f"Validation search ({match} matching; algorithm on detections, mean AE): " +
                      ", ".join(f"{k}: {v:.4f}" for k, v in search.items()), ""]
    return "\n".join(lines)
