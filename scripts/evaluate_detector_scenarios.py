#!/usr/bin/env python
"""Evaluate detectors per scenario on mixed frames with unlabelled occluders (issue 10, item 3).

    nice -n 12 .venv/bin/python scripts/evaluate_detector_scenarios.py                  # data/mixed, models/detector_mixed*.pt
    .venv/bin/python scripts/evaluate_detector_scenarios.py --model "Pillars + Visibility=models/detector.pt" \\
        --data data/mixed --out results/detector/mixed/highway_model

Frames: ``<data>/val`` (choose the algorithm's score threshold and the per-class median constants) and
``<data>/test`` (everything reported), made by ``scripts/make_lidar_dataset.py`` with disjoint seeds; the scenario
of a frame is its shard's name before ``_d`` (``frames.csv`` of the dataset lists them). The library is
``simvis.detect.scenarios``: the head, the exact algorithm on the detected boxes (class-agnostic NMS, the score
threshold chosen on validation), the algorithm on the ground-truth vehicle boxes (no static occluders), the
per-class median; the truth is the label, computed with every occluder. Background detections (mostly inside a
static occluder, e.g. a parked truck) are don't care. Writes ``<out>/metrics.json`` and ``<out>/summary.md``
(atomically); predictions are cached under ``--cache`` (keyed by model file, size and mtime).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simvis import visibility_level  # noqa: E402
from simvis.detect import Detector  # noqa: E402
from simvis.detect.data import ground_truth  # noqa: E402
from simvis.detect.scenarios import (  # noqa: E402
    RANGE_EDGES,
    UNLABELED_MIN,
    bootstrap_difference,
    choose_threshold,
    class_medians,
    collect,
    error_tables,
    range_names,
    recall_table,
    scenario_ap,
)
from simvis.io import write_atomic, write_json_atomic  # noqa: E402

#: The ``detector`` perception's operating point, reported beside the threshold chosen on validation.
OPERATING_THRESHOLD = 0.3
LEVELS = {"v1": "v1 (0-40 %)", "v2": "v2 (40-60 %)", "v3": "v3 (60-80 %)", "v4": "v4 (80-100 %)"}
GOAL_ALL, GOAL_23 = 0.05, 0.10
#: The looser matching of the visibility tables beside the official one: BEV IoU above this for every class
#: (the calibration's and the detector perception's "found" rule is 0.5, class-agnostic).
LOOSE_IOU = 0.5


def scenario_of(frame: dict) -> str:
    """The scenario of a dataset frame: its shard's name before ``_d`` (``merge-v0_d2_s5.npz`` -> ``merge-v0``).

    >>> scenario_of({"shard": "highway-fast-v0+parked25_d3_s200001.npz"})
    'highway-fast-v0+parked25'
    """
    return str(frame["shard"]).split("_d")[0]


def load_split(root: Path, split: str, point_range, max_frames: int) -> list[dict]:
    from simvis.dataset import load_shards

    d = root / split
    if not d.is_dir():
        raise SystemExit(f"no shards at {d}: make them with scripts/make_lidar_dataset.py (see docs/detector.md)")
    frames = []
    for f in tqdm(load_shards(d, point_range=point_range), desc=f"loading {d}", leave=False):
        frames.append({k: f[k] for k in ("points", "boxes", "labels", "visibility", "num_points", "occluders",
                                         "sensor_height", "seed", "shard", "step")})
        if max_frames and len(frames) >= max_frames:
            break
    return frames


def predictions(det: Detector, path: str, frames: list[dict], split: str, cache: Path, data: Path) -> list[dict]:
    st = Path(path).stat()
    key = hashlib.sha1(f"{Path(path).resolve()}|{st.st_size}|{st.st_mtime_ns}|{data.resolve()}|{split}|"
                       f"{len(frames)}".encode()).hexdigest()[:16]
    file = cache / f"{Path(path).stem}_{split}_{key}.pkl"
    if file.is_file():
        with open(file, "rb") as fh:
            return pickle.load(fh)
    mode = "head" if det.has_vis_head else "none"
    out = [det.predict(f["points"], visibility=mode) for f in tqdm(frames, desc=f"{Path(path).name} [{split}]",
                                                                     leave=False)]
    write_atomic(file, lambda fh: pickle.dump(out, fh, protocol=pickle.HIGHEST_PROTOCOL), mode="wb")
    return out


def fmt(v, nd: int = 3) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def ae_row(label: str, sub: str, e: dict) -> str:
    return (f"| {label} | {sub} | {e['n']} | {fmt(e['head'])} | {fmt(e['algorithm'])} | {fmt(e['algorithm_gt'])} | "
            f"{fmt(e['median'])} | {fmt(e['one'])} |")


AE_HEAD = ["| scenario | subset | n | head | algorithm on detections | algorithm on GT vehicles | median | 1.0 |",
           "|---|---|---|---|---|---|---|---|"]


def evaluate_model(name: str, det: Detector, path: str, frames: dict, args) -> dict:
    cfg = det.config
    classes = list(cfg.classes)
    parts = {}
    for split, fr in frames.items():
        gts = [ground_truth(f, cfg, args.min_points) for f in fr]
        parts[split] = {
            "gts": gts,
            "preds": predictions(det, path, fr, split, Path(args.cache), Path(args.data)),
            "occ": [np.asarray(f["occluders"], np.float64).reshape(-1, 7) for f in fr],
            "origins": [(0.0, 0.0, float(f["sensor_height"])) for f in fr],
            "scen": [scenario_of(f) for f in fr],
        }
    v, t = parts["val"], parts["test"]
    shards = np.array([f["shard"] for f in frames["test"]], dtype=object)
    entry: dict = {"model": path, "meta": det.meta, "has_vis_head": det.has_vis_head, "threshold_search": {},
                   "ap": {s: scenario_ap(p["gts"], p["preds"], p["occ"], p["scen"], classes)
                          for s, p in parts.items()},
                   "visibility": {}}
    for match, ious in (("official", None), (f"iou{LOOSE_IOU:g}", {c: LOOSE_IOU for c in classes})):
        best, search = choose_threshold(v["gts"], v["preds"], v["occ"], v["origins"], classes,
                                        iou_thresholds=ious)
        entry["threshold_search"][match] = {f"{k:.2f}": e for k, e in search.items()}
        for which, thr in (("chosen", best), ("operating", OPERATING_THRESHOLD)):
            val_tp = collect(v["gts"], v["preds"], v["occ"], v["origins"], v["scen"], classes, thr,
                             iou_thresholds=ious)["tp"]
            medians = class_medians(val_tp, classes)
            rec = collect(t["gts"], t["preds"], t["occ"], t["origins"], t["scen"], classes, thr, iou_thresholds=ious)
            tp = rec["tp"]
            res = {"match": match, "iou_thresholds": ious or "official", "which": which, "score_threshold": thr,
                   "medians": medians, "errors": error_tables(tp, medians, classes),
                   "recall": recall_table(rec["objects"])}
            if det.has_vis_head and len(tp["truth"]):
                ea, eh = np.abs(tp["algorithm"] - tp["truth"]), np.abs(tp["head"] - tp["truth"])
                lv = visibility_level(tp["truth"])
                groups = shards[tp["frame"]]
                subsets = {"all": np.ones(len(ea), bool), "levels 2-3": (lv == 2) | (lv == 3),
                           "unlabelled-occluded": tp["unlabeled"] >= UNLABELED_MIN}
                for s in sorted(set(tp["scenario"].tolist())):
                    subsets[f"unlabelled-occluded, {s}"] = (tp["unlabeled"] >= UNLABELED_MIN) & (tp["scenario"] == s)
                res["algorithm_minus_head"] = {k: bootstrap_difference(ea[m], eh[m], groups[m])
                                               for k, m in subsets.items() if m.any()}
            entry["visibility"][f"{which}_{match}"] = res
    return entry


def ap_lines(ap: dict, classes) -> list[str]:
    lines = ["| scenario | GT (car/truck/moto) | " + " | ".join(f"{c} BEV / 3D" for c in classes) +
             " | mAP BEV / 3D |", "|" + "---|" * (len(classes) + 3)]
    for s, r in ap.items():
        n = "/".join(str(r["n_gt"][c]) for c in classes)
        cells = [f"{fmt(r['ap']['bev'][c], 1)} / {fmt(r['ap']['3d'][c], 1)}" for c in classes]
        lines.append(f"| {s} | {n} | " + " | ".join(cells) + f" | {fmt(r['map']['bev'], 1)} / "
                     f"{fmt(r['map']['3d'], 1)} |")
    return lines


def overview(metrics: dict) -> list[str]:
    """One row per model and visibility setting: mAP, and the AE of head / algorithm on detections overall, on
    levels 2-3 and on the unlabelled-occluded true positives, with the bootstrap of their difference there."""
    lines = ["## Overview (test)", "",
             "| model | mAP BEV / 3D | setting | n | head / algorithm, all | levels 2-3 (n) | unlabelled-occluded (n) "
             "| algorithm - head, unlabelled-occluded [95 %] |", "|---|---|---|---|---|---|---|---|"]
    for name, m in metrics["models"].items():
        ap = m["ap"]["test"]["all"]
        for vis in m["visibility"].values():
            e = vis["errors"]
            a, l23, u = e["all"], e["levels_2_3"], e["unlabeled"]["all"]
            d = vis.get("algorithm_minus_head", {}).get("unlabelled-occluded")
            diff = f"{d['mean']:+.3f} [{d['lo']:+.3f}, {d['hi']:+.3f}]" if d else "-"
            lines.append(f"| {name} | {fmt(ap['map']['bev'], 1)} / {fmt(ap['map']['3d'], 1)} | score >= "
                         f"{vis['score_threshold']:.2f}, {vis['match']} | {a['n']} | {fmt(a['head'])} / "
                         f"{fmt(a['algorithm'])} | {fmt(l23['head'])} / {fmt(l23['algorithm'])} ({l23['n']}) | "
                         f"{fmt(u['head'])} / {fmt(u['algorithm'])} ({u['n']}) | {diff} |")
    return [*lines, ""]


def summary(metrics: dict) -> str:
    classes = metrics["classes"]
    d = metrics["frames"]
    lines = ["# Detector evaluation per scenario, unlabelled occluders (issue 10, item 3)", "",
             f"Data {d['data']}: validation {d['val']} frames (score threshold, median constants), test {d['test']} "
             "frames (everything below). Truth: the exact visibility with every occluder, static ones included. "
             "Head / algorithm on detections: on the same true positives (official KITTI BEV matching, "
             "class-agnostic NMS at the score threshold); algorithm on GT vehicles: the exact algorithm on the "
             "ground-truth vehicle boxes alone (no static occluders: the paper's reference); median: per-class "
             "median true visibility of the validation true positives. Detections lying mostly inside a static "
             "occluder (a parked truck, a queued turner) are don't care. 'unlabelled-occluded': true positives "
             f"whose visibility the static occluders lower by at least {UNLABELED_MIN}.", "",
             "Frames per scenario (test): " + ", ".join(f"{s} {n}" for s, n in d["test_per_scenario"].items()), ""]
    lines += overview(metrics)
    for name, m in metrics["models"].items():
        lines += [f"## {name} (`{m['model']}`)", ""]
        meta = m["meta"]
        lines += [f"Trained: {meta.get('steps', '?')} steps of {meta.get('batch_size', '?')} frames on "
                  f"{meta.get('train_frames', '?')} frames of `{meta.get('data', '?')}`"
                  + (" (truncated by the time budget)" if meta.get("truncated") else "") + ".", ""]
        lines += ["### Official AP|R40 (%), test", "", *ap_lines(m["ap"]["test"], classes), ""]
        for vis in m["visibility"].values():
            thr = vis["score_threshold"]
            src = "chosen on validation" if vis["which"] == "chosen" else "the detector perception's operating point"
            match = ("official KITTI matching (IoU above 0.7 car / truck, 0.5 motorcycle)" if vis["match"] == "official"
                     else f"KITTI's matching rule at BEV IoU above {LOOSE_IOU:g} for every class")
            e = vis["errors"]
            lines += [f"### Visibility AE on true positives, score >= {thr:.2f} ({src}), {match}", ""]
            if "algorithm_minus_head" in vis:
                lines += ["Algorithm on detections AE minus head AE (positive: the head is better), mean and 95 % "
                          "bootstrap interval over episodes:", ""]
                lines += [f"* {k}: {r['mean']:+.3f} [{r['lo']:+.3f}, {r['hi']:+.3f}] (n {r['n']}, {r['groups']} "
                          "episodes)" for k, r in vis["algorithm_minus_head"].items()]
                lines.append("")
            if m["has_vis_head"] and e["all"]["n"]:
                a, l23 = e["all"], e["levels_2_3"]
                ok = a["head"] <= GOAL_ALL and l23["head"] <= GOAL_23
                lines += [f"Goal (head AE <= {GOAL_ALL} overall and <= {GOAL_23} on levels 2-3): "
                          f"**{'met' if ok else 'not met'}** -- overall {fmt(a['head'])}, levels 2-3 "
                          f"{fmt(l23['head'])} (n {l23['n']}).", ""]
            lines += ["#### Overall, per level and per range", "", *AE_HEAD]
            for label, block in (("all", e), ("unlabelled-occluded", e["unlabeled"]),
                                 ("vehicles only", e["vehicles_only"])):
                lines.append(ae_row(label, "all", block["all"]))
                lines += [ae_row(label, LEVELS[k], r) for k, r in block["level"].items() if r["n"]]
                lines.append(ae_row(label, "levels 2-3", block["levels_2_3"]))
                lines += [ae_row(label, k, r) for k, r in block["range"].items() if r["n"]]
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
                cells = [f"{fmt(row[k]['recall'], 2)} ({row[k]['n']})" for k in ("all", "v1", "v2", "v3", "v4",
                                                                                  "unlabeled")]
                lines.append(f"| {s} | " + " | ".join(cells) + " |")
            lines.append("")
        for match, search in m["threshold_search"].items():
            lines += [f"Validation search ({match} matching; algorithm on detections, mean AE): " +
                      ", ".join(f"{k}: {v:.4f}" for k, v in search.items()), ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", action="append", default=[],
                    help="NAME=PATH (repeatable); default: models/detector_mixed.pt and, if present, "
                         "models/detector_mixed_no_head.pt")
    ap.add_argument("--data", default="data/mixed")
    ap.add_argument("--max-frames", type=int, default=0, help="cap on frames per split (0: all)")
    ap.add_argument("--min-points", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--cache", default="runs/detector/scenario_eval")
    ap.add_argument("--out", default="results/detector/mixed")
    args = ap.parse_args(argv)
    torch.set_num_threads(max(1, args.threads))
    specs = args.model or ["Pillars + Visibility=models/detector_mixed.pt"] + (
        ["Pillars=models/detector_mixed_no_head.pt"] if Path("models/detector_mixed_no_head.pt").is_file() else [])
    models = {}
    for s in specs:
        name, sep, path = s.partition("=")
        if not sep or not name or not path:
            raise SystemExit(f"--model {s!r}: expected NAME=PATH")
        if not Path(path).is_file():
            raise SystemExit(f"--model {s!r}: no such file {path}")
        models[name] = (path, Detector.load(path))
    cfg = next(iter(models.values()))[1].config
    t0 = time.perf_counter()
    frames = {split: load_split(Path(args.data), split, cfg.point_range, args.max_frames) for split in ("val", "test")}
    per = {}
    for f in frames["test"]:
        per[scenario_of(f)] = per.get(scenario_of(f), 0) + 1
    metrics: dict = {"classes": list(cfg.classes), "range_edges": list(RANGE_EDGES), "range_bins": range_names(),
                     "unlabeled_min": UNLABELED_MIN,
                     "frames": {"data": args.data, "val": len(frames["val"]), "test": len(frames["test"]),
                                "test_per_scenario": dict(sorted(per.items()))},
                     "load_before": [round(x, 2) for x in os.getloadavg()], "models": {}}
    for name, (path, det) in models.items():
        metrics["models"][name] = evaluate_model(name, det, path, frames, args)
    metrics["load_after"] = [round(x, 2) for x in os.getloadavg()]
    metrics["seconds"] = round(time.perf_counter() - t0, 1)
    out = Path(args.out)
    text = summary(metrics)
    write_json_atomic(out / "metrics.json", metrics)
    write_atomic(out / "summary.md", lambda f: f.write(text))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
