#!/usr/bin/env python
"""Evaluate the shipped detector (and, if present, the one without the visibility head) on held-out seeds.

    .venv/bin/python scripts/evaluate_detector.py                       # simvis/data/detector.pt on data/calibration/val
    .venv/bin/python scripts/evaluate_detector.py --without-model runs/detector/without/detector.pt
    .venv/bin/python scripts/evaluate_detector.py --synthetic 60        # simulated frames, no dataset needed

Frames: the shards of ``--data`` (default ``data/calibration/val``, made by ``scripts/calibrate_perception.py``:
seeds 100000-100019, disjoint from training), split by seed: the lowest ``--val-seeds`` seeds (per density) are
the *validation* part -- the frames of the earlier committed results, used to choose the baselines' score
threshold and constants -- the others the *test* part, where everything is reported.

Reports (``results/detector/metrics.json``, ``summary.md``, ``visibility_time.png``, atomically):

* official KITTI AP|R40 and AP|R11 (``simvis.detect.kitti``), BEV and 3D, per class, on test and validation;
  ground truth off the grid or without a lidar point is don't-care;
* the visibility absolute error on true positives of the head, of the exact algorithm on the same detected
  boxes (class-agnostic NMS, score threshold chosen on validation), of the per-class median constant (the best
  constant for absolute error, from validation) and of 1.0, overall and per visibility level;
* inference time per frame, one torch thread, the head on and skipped alternated on the same frames, with the
  machine's load average.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simvis import visibility as exact_visibility  # noqa: E402
from simvis import visibility_level  # noqa: E402
from simvis.detect import Detector  # noqa: E402
from simvis.detect.baselines import (  # noqa: E402
    NMS_IOU,
    algorithm_on_detections,
    choose_score_threshold,
    select_detections,
)
from simvis.detect.data import crop_points, ground_truth  # noqa: E402
from simvis.detect.detector import algorithm_visibility  # noqa: E402
from simvis.detect.evaluation import DEFAULT_IOU_THRESHOLDS, evaluate, uniform_random_error  # noqa: E402
from simvis.io import write_atomic, write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, check_outputs_or_exit, run_main  # noqa: E402

LEVELS = {"v1": "v1 (0-40 %)", "v2": "v2 (40-60 %)", "v3": "v3 (60-80 %)", "v4": "v4 (80-100 %)"}
#: The ``detector`` perception's operating point (envs.detector_perception), reported beside the chosen one.
OPERATING_THRESHOLD = 0.3


def timed(fn, *a, **kw):
    t = time.perf_counter()
    r = fn(*a, **kw)
    return r, 1000 * (time.perf_counter() - t)


def timed_cpu(fn, *a, **kw):
    """(result, wall ms, this thread's CPU ms): the CPU time is less stretched by other jobs on the machine."""
    t, c = time.perf_counter(), time.thread_time()
    r = fn(*a, **kw)
    return r, 1000 * (time.perf_counter() - t), 1000 * (time.thread_time() - c)


def load_frames(args) -> tuple[list[dict], list[dict], dict]:
    """(validation frames, test frames, description)."""
    if args.synthetic:
        from simvis.detect.synthetic import synthetic_frame

        rng = np.random.default_rng(10_000 + args.seed)  # seeds disjoint from the training script's
        frames = [synthetic_frame(rng, int(rng.integers(5, 41)), scanner="lidar", extent=80.0)
                  for _ in tqdm(range(args.synthetic), desc="simulating frames", leave=False)]
        k = max(1, len(frames) // 3)
        return frames[:k], frames[k:], {"data": f"synthetic:{args.synthetic}", "val": f"first {k}", "test": "rest"}
    from simvis.lidar_dataset import load_shards

    root = Path(args.data)
    if not root.is_dir():
        raise SystemExit(f"no shards at {root}: run scripts/calibrate_perception.py (makes data/calibration/val) "
                         "or pass --data / --synthetic N")
    frames = list(load_shards(root))
    if args.max_frames:
        frames = frames[: args.max_frames]
    seeds = sorted({int(f["seed"]) for f in frames})
    val_seeds = set(seeds[: args.val_seeds])
    val = [f for f in frames if int(f["seed"]) in val_seeds]
    test = [f for f in frames if int(f["seed"]) not in val_seeds]
    if not val or not test:
        raise SystemExit(f"{root}: {len(seeds)} seeds; need more than --val-seeds {args.val_seeds} for a test part")
    desc = {"data": str(root), "val": f"seeds {min(val_seeds)}-{max(val_seeds)} ({len(val)} frames)",
            "test": f"seeds {min(set(seeds) - val_seeds)}-{max(seeds)} ({len(test)} frames)"}
    return val, test, desc


def predict_all(det: Detector, clouds, desc: str) -> list[dict]:
    mode = "head" if det.has_vis_head else "none"
    return [det.predict(c, visibility=mode) for c in tqdm(clouds, desc=desc, leave=False)]


def tp_errors(gts, preds, classes, threshold) -> dict:
    """Per class: true-positive (gt, pred) visibility at ``threshold`` (official BEV matching)."""
    return evaluate(gts, preds, classes, kinds=("bev",), tp_score_threshold=threshold)["tp_visibility"]


def error_table(tv_head: dict, tv_alg: dict, medians: dict, train_mean: dict, classes, tv_gt_alg: dict) -> dict:
    """AE of head, algorithm, median, 1.0, training mean, random per class and level (same true positives);
    ``tv_gt_alg[c]["gt"]``: the algorithm on the ground-truth vehicle boxes alone, in ``tv_head``'s order."""
    out = {}
    for c in classes:
        if c not in tv_head or not len(tv_head[c]["gt"]):
            continue
        g, h = tv_head[c]["gt"], tv_head[c]["pred"]
        ga, a = tv_alg[c]["gt"], tv_alg[c]["pred"]
        if not np.array_equal(np.sort(g), np.sort(ga)):
            raise RuntimeError(f"{c}: head and algorithm were not scored on the same true positives")
        order_h, order_a = np.argsort(g, kind="stable"), np.argsort(ga, kind="stable")
        g, h, a, ag = g[order_h], h[order_h], a[order_a], tv_gt_alg[c]["gt"][order_h]
        lv = visibility_level(g)
        rows = {}
        for key, sel in [("all", np.ones(len(g), bool))] + [(k, lv == int(k[1])) for k in LEVELS]:
            n = int(sel.sum())
            if not n:
                continue
            rows[key] = {
                "n": n,
                "head": float(np.abs(h[sel] - g[sel]).mean()),
                "algorithm": float(np.abs(a[sel] - g[sel]).mean()),
                "algorithm_on_gt": float(np.abs(ag[sel] - g[sel]).mean()),
                "median": float(np.abs(medians[c] - g[sel]).mean()),
                "one": float(np.abs(1.0 - g[sel]).mean()),
                "train_mean": float(np.abs(train_mean.get(c, train_mean.get("all", 0.5)) - g[sel]).mean()),
                "random": float(uniform_random_error(g[sel]).mean()),
            }
        out[c] = rows
    return out


def alternated_timing(det: Detector, clouds, n: int) -> dict:
    """Median ms per frame (wall and thread CPU) of predict with the head and with it skipped, alternated on the
    same frames (the order flips every frame), after a warm-up."""
    for c in clouds[:3]:
        det.predict(c, visibility="none")
    acc: dict = {"head": ([], []), "none": ([], [])}
    for i, c in enumerate(clouds[:n]):
        for mode in (("head", "none") if i % 2 == 0 else ("none", "head")):
            _, wall, cpu = timed_cpu(det.predict, c, visibility=mode)
            acc[mode][0].append(wall)
            acc[mode][1].append(cpu)
    (hw, hc), (sw, sc) = acc["head"], acc["none"]
    return {"frames": len(hw), "with_head_ms": float(np.median(hw)), "head_skipped_ms": float(np.median(sw)),
            "with_head_p90_ms": float(np.percentile(hw, 90)), "head_skipped_p90_ms": float(np.percentile(sw, 90)),
            "with_head_cpu_ms": float(np.median(hc)), "head_skipped_cpu_ms": float(np.median(sc)),
            "paired_difference_ms": float(np.median(np.array(hw) - np.array(sw))),
            "paired_difference_cpu_ms": float(np.median(np.array(hc) - np.array(sc)))}


def vis_head_ms(det: Detector, points: np.ndarray, repeats: int = 20) -> float:
    """Median time of the visibility head alone (its per-cell MLP + sigmoid) on the shared head features."""
    m = det.model
    with torch.inference_mode():
        feats = m.head.shared(m.backbone(m.encoder([torch.from_numpy(points)]))).permute(0, 2, 3, 1)
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            torch.sigmoid(m.head.heads["vis"](feats))
            ts.append(1000 * (time.perf_counter() - t))
    return float(np.median(ts))


def scaling_benchmark(det_with: Detector, sizes, rng, repeats: int) -> dict:
    """Algorithm (exact ``simvis.visibility``) time vs number of boxes, beside the head's time on the same scenes."""
    from simvis.lidar import scan
    from simvis.scenes import DEFAULT_SENSOR, random_highway_scene

    out = {"n_boxes": [], "algorithm_ms": [], "head_ms": []}
    for n in tqdm(sizes, desc="visibility time vs boxes", leave=False):
        alg, head, got = [], [], []
        for _ in range(repeats):
            boxes = random_highway_scene(rng, n)
            got.append(len(boxes))
            _, ms = timed(exact_visibility, boxes, DEFAULT_SENSOR)
            alg.append(ms)
            pts = crop_points(scan(boxes, origin=DEFAULT_SENSOR, rng=rng).points, det_with.config)
            head.append(vis_head_ms(det_with, pts, repeats=5))
        out["n_boxes"].append(int(np.median(got)))
        out["algorithm_ms"].append(float(np.median(alg)))
        out["head_ms"].append(float(np.median(head)))
    return out


def fmt(v, nd: int = 2) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def ap_rows(models: dict, part: str, classes) -> list[str]:
    lines = ["| Model | metric | " + " | ".join(f"{c} BEV | {c} 3D" for c in classes) + " | mAP BEV | mAP 3D |",
             "|" + "---|" * (2 * len(classes) + 4)]
    for name, m in models.items():
        ev = m["ap"][part]
        for metric, key, mkey in (("AP\\|R40", "ap", "map"), ("AP\\|R11", "ap_r11", "map_r11")):
            cells = [fmt(ev[key][k][c]) for c in classes for k in ("bev", "3d")]
            cells += [fmt(ev[mkey]["bev"]), fmt(ev[mkey]["3d"])]
            lines.append(f"| {name} | {metric} | " + " | ".join(cells) + " |")
    return lines


def summary(metrics: dict) -> str:
    classes = metrics["classes"]
    d = metrics["frames"]
    lines = ["# Detector evaluation", "",
             f"Frames: {d['data']}; validation part {d['val']}, test part {d['test']}. Official KITTI AP "
             "(simvis.detect.kitti, the devkit's rule), IoU above " +
             ", ".join(f"{c} {metrics['iou_thresholds'][c]}" for c in classes) +
             "; ground truth off the grid or without a lidar point is don't-care.", ""]
    for part in ("test", "val"):
        ngt = metrics["n_gt"][part]
        lines += [f"## Official AP on the {part} part (%)", "", *ap_rows(metrics["models"], part, classes), "",
                  "Ground truth counted: " + ", ".join(f"{c} {ngt[c]}" for c in classes), ""]
    for vis in metrics["visibility"].values():
        lines += [f"## Visibility absolute error on true positives, {vis['title']}", "",
                  f"Score threshold {vis['score_threshold']:.2f} ({vis['threshold_from']}), class-agnostic NMS at "
                  f"BEV IoU > {vis['nms_iou']}; the head and the algorithm are scored on the same boxes and the "
                  "same true positives (official BEV matching). Algorithm on GT vehicles: the exact algorithm on the "
                  "ground-truth vehicle boxes alone, blind to static occluders (the paper's reference). Median: "
                  "per-class median true visibility of the validation true positives.", "",
                  "| class | level | n | head | algorithm on detections | algorithm on GT vehicles | median | 1.0 | "
                  "training mean | random |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for c in classes:
            for lv, row in vis["errors"].get(c, {}).items():
                name = "all" if lv == "all" else LEVELS[lv]
                lines.append(f"| {c} | {name} | {row['n']} | {fmt(row['head'], 3)} | {fmt(row['algorithm'], 3)} | "
                             f"{fmt(row['algorithm_on_gt'], 3)} | {fmt(row['median'], 3)} | {fmt(row['one'], 3)} | {fmt(row['train_mean'], 3)} | "
                             f"{fmt(row['random'], 3)} |")
        lines.append("")
    if "threshold_search" in metrics:
        ts = metrics["threshold_search"]
        lines += ["Validation search (algorithm on detections, mean AE over all classes' true positives): " +
                  ", ".join(f"{t}: {e:.4f}" for t, e in ts.items()), ""]
    t = metrics["timing"]
    lines += [f"## Inference time (ms per frame, {t['threads']} torch thread(s), test frames)", "",
              f"Load average (1, 5, 15 min) before {t['load_before']}, after {t['load_after']}; "
              f"{os.cpu_count()} cores shared with other jobs.", "",
              "| | median wall | p90 wall | median thread CPU |", "|---|---|---|---|"]
    for name, r in t["models"].items():
        lines.append(f"| {name}, head on | {r['with_head_ms']:.2f} | {r['with_head_p90_ms']:.2f} | "
                     f"{r['with_head_cpu_ms']:.2f} |")
        lines.append(f"| {name}, head skipped | {r['head_skipped_ms']:.2f} | {r['head_skipped_p90_ms']:.2f} | "
                     f"{r['head_skipped_cpu_ms']:.2f} |")
    for name, r in t["models"].items():
        lines.append(f"| {name}: paired difference (head on - skipped), median over {r['frames']} frames, "
                     f"alternated | {r['paired_difference_ms']:.2f} | | {r['paired_difference_cpu_ms']:.2f} |")
    for name, r in t.get("without_head", {}).items():
        lines.append(f"| {name} (no head), same frames | {r['ms']:.2f} | {r['p90_ms']:.2f} | {r['cpu_ms']:.2f} |")
    if "algorithm_ms" in t:
        lines.append(f"| exact algorithm on the NMS'd detections (median) | {t['algorithm_ms']:.2f} | "
                     f"{t['algorithm_p90_ms']:.2f} | |")
    if "vis_head_only_ms" in t:
        lines.append(f"| the visibility head alone | {t['vis_head_only_ms']:.2f} | | |")
    lines.append("")
    if "scaling" in metrics:
        sc = metrics["scaling"]
        lines += ["## Visibility time vs number of boxes (median ms)", "", "| boxes | algorithm | head |",
                  "|---|---|---|"]
        lines += [f"| {n} | {a:.2f} | {h:.2f} |" for n, a, h in zip(sc["n_boxes"], sc["algorithm_ms"],
                                                                   sc["head_ms"])]
        lines += ["", "![visibility time](visibility_time.png)", ""]
    return "\n".join(lines)


def plot(metrics: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    pf = metrics.get("per_frame")
    if pf:
        ax[0].plot(pf["algorithm_ms"], color="tab:orange", label="algorithm (exact, predicted boxes)", lw=0.8)
        ax[0].plot(pf["head_ms"], color="tab:blue", label="visibility head", lw=0.8)
        ax[0].set_xlabel("validation frame")
        ax[0].set_ylabel("extra visibility time per frame (ms)")
        ax[0].set_title("Fig. 6: visibility time over the validation frames")
        ax[0].legend()
    sc = metrics.get("scaling")
    if sc:
        ax[1].plot(sc["n_boxes"], sc["algorithm_ms"], "o-", color="tab:orange", label="algorithm (exact)")
        ax[1].plot(sc["n_boxes"], sc["head_ms"], "o-", color="tab:blue", label="visibility head")
        ax[1].set_xlabel("number of boxes in the scene")
        ax[1].set_ylabel("visibility time (ms)")
        ax[1].set_title("Fig. 7: time vs number of boxes")
        ax[1].legend()
    fig.tight_layout()
    write_atomic(path, lambda f: fig.savefig(f, format="png", dpi=110), mode="wb")
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--model", default="simvis/data/detector.pt", help="the model with the head (the shipped one)")
    ap.add_argument("--without-model", default="runs/detector/without/detector.pt",
                    help="a model without the head, evaluated beside it if the file exists")
    ap.add_argument("--data", default="data/calibration/val", help="folder of held-out shards")
    ap.add_argument("--val-seeds", type=int, default=6, help="the lowest this many seeds are the validation part")
    ap.add_argument("--synthetic", type=int, default=0, help="evaluate on N simulated frames instead of --data")
    ap.add_argument("--max-frames", type=int, default=0, help="cap on frames read (0: all)")
    ap.add_argument("--min-points", type=int, default=1, help="fewer lidar points on a box: don't care")
    ap.add_argument("--seed", type=int, default=0, help="seed of the evaluation's random draws")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--timing-frames", type=int, default=200, help="frames of the inference timing")
    ap.add_argument("--scaling-sizes", default="5,10,20,40,60,80,100",
                    help="boxes per scene of the scaling runs, comma-separated")
    ap.add_argument("--scaling-repeats", type=int, default=3, help="repeats per scaling size")
    ap.add_argument("--out", default="results/detector", help="output folder")
    args = ap.parse_args(argv)
    check_outputs_or_exit(ap, dirs=[args.out])  # before any work: a bad output is one line
    torch.set_num_threads(max(1, args.threads))
    paths = {"Pillars + Visibility": args.model}
    if args.without_model and Path(args.without_model).is_file():
        paths["Pillars"] = args.without_model
    if not Path(args.model).is_file():
        raise SystemExit(f"--model {args.model}: no such file")
    dets = {k: Detector.load(p) for k, p in paths.items()}
    main_name = "Pillars + Visibility"
    det = dets[main_name]
    if not det.has_vis_head:
        raise SystemExit(f"--model {args.model}: has no visibility head")
    cfg = det.config
    classes = list(cfg.classes)
    val, test, desc = load_frames(args)
    parts = {"val": val, "test": test}
    gts = {k: [ground_truth(f, cfg, args.min_points) for f in v] for k, v in parts.items()}
    clouds = {k: [crop_points(f["points"], cfg) for f in v] for k, v in parts.items()}
    print(f"validation {desc['val']}, test {desc['test']}")
    metrics: dict = {"classes": classes, "iou_thresholds": {c: DEFAULT_IOU_THRESHOLDS.get(c, 0.7) for c in classes},
                     "min_points": args.min_points, "frames": desc, "models": {}, "n_gt": {}, "visibility": {},
                     "paths": paths}
    preds: dict = {}
    for name, d in dets.items():
        preds[name] = {k: predict_all(d, clouds[k], f"{name} [{k}]") for k in parts}
        entry = {"model": paths[name], "meta": d.meta, "ap": {}}
        for k in parts:
            ev = evaluate(gts[k], preds[name][k], classes)
            entry["ap"][k] = {key: ev[key] for key in ("ap", "ap_r11", "map", "map_r11")}
            metrics["n_gt"][k] = ev["n_gt"]
        metrics["models"][name] = entry

    # visibility: the head against the algorithm on the same detections, threshold chosen on validation
    origin = cfg.sensor_origin
    # the paper's post-prediction reference: the exact algorithm on the ground-truth vehicle boxes alone, blind
    # to static occluders (buildings, barriers) and non-vehicle objects, carried in the "visibility" slot
    gts_vehicles_only = [{**g, "visibility": algorithm_visibility(g["boxes"], origin)} for g in gts["test"]]
    best, search = choose_score_threshold(gts["val"], preds[main_name]["val"], classes, origin)
    metrics["threshold_search"] = {f"{t:.2f}": e for t, e in search.items()}
    train_mean = det.meta.get("train_visibility_mean", {})
    settings = [("chosen", best, "chosen on validation")]
    if best != OPERATING_THRESHOLD:
        settings.append(("operating", OPERATING_THRESHOLD, "the detector perception's operating point"))
    for key, thr, src in settings:
        sel = {k: [select_detections(p, thr) for p in preds[main_name][k]] for k in parts}
        alg = {k: [algorithm_on_detections(p, thr, origin) for p in preds[main_name][k]] for k in parts}
        tv_val = tp_errors(gts["val"], sel["val"], classes, thr)
        medians = {c: float(np.median(tv_val[c]["gt"])) if c in tv_val and len(tv_val[c]["gt"]) else 1.0
                   for c in classes}
        errs = error_table(tp_errors(gts["test"], sel["test"], classes, thr),
                           tp_errors(gts["test"], alg["test"], classes, thr), medians, train_mean, classes,
                           tp_errors(gts_vehicles_only, sel["test"], classes, thr))
        metrics["visibility"][key] = {"title": f"test part, score >= {thr:.2f} ({src})", "score_threshold": thr,
                                      "threshold_from": src, "nms_iou": NMS_IOU, "medians": medians,
                                      "errors": errs}

    # timing: one thread, head on / skipped alternated on the same test frames
    t: dict = {"threads": torch.get_num_threads(), "load_before": [round(x, 2) for x in os.getloadavg()],
               "models": {}}
    for name, d in dets.items():
        if d.has_vis_head:
            t["models"][name] = alternated_timing(d, clouds["test"], args.timing_frames)
        else:
            for c in clouds["test"][:3]:
                d.predict(c, visibility="none")
            runs = [timed_cpu(d.predict, c, visibility="none")[1:] for c in clouds["test"][: args.timing_frames]]
            wall, cpu = np.array(runs).reshape(-1, 2).T
            t.setdefault("without_head", {})[name] = {"ms": float(np.median(wall)),
                                                      "p90_ms": float(np.percentile(wall, 90)),
                                                      "cpu_ms": float(np.median(cpu))}
    alg_ms = [timed(algorithm_on_detections, p, best, origin)[1] for p in preds[main_name]["test"][: args.timing_frames]]
    t["algorithm_ms"], t["algorithm_p90_ms"] = float(np.median(alg_ms)), float(np.percentile(alg_ms, 90))
    head_ms = [vis_head_ms(det, c, repeats=3) for c in clouds["test"][:100]]
    t["vis_head_only_ms"] = float(np.median(head_ms))
    t["load_after"] = [round(x, 2) for x in os.getloadavg()]
    metrics["timing"] = t
    metrics["per_frame"] = {"algorithm_ms": alg_ms[:100], "head_ms": head_ms[: len(alg_ms[:100])]}
    if args.scaling_sizes:
        sizes = [int(s) for s in args.scaling_sizes.split(",") if s]
        metrics["scaling"] = scaling_benchmark(det, sizes, np.random.default_rng(args.seed), args.scaling_repeats)
    out = Path(args.out)
    text = summary(metrics)
    write_json_atomic(out / "metrics.json", metrics)
    write_atomic(out / "summary.md", lambda f: f.write(text))
    plot(metrics, out / "visibility_time.png")
    print(text)
    return 0


if __name__ == "__main__":
    run_main(main, "evaluate_detector.py")  # a bad value or Ctrl-C: one line, not a traceback
