#!/usr/bin/env python
"""Evaluate the detectors with and without the visibility head on held-out seeds (the paper's Tables 1-2, Figs 6-7).

    .venv/bin/python scripts/evaluate_detector.py                     # runs/detector/{with,without}, data/lidar/val
    .venv/bin/python scripts/evaluate_detector.py --synthetic 50      # simulated validation scenes

Writes ``results/detector/metrics.json``, ``summary.md`` and ``visibility_time.png`` (atomically) and prints the
tables. AP|R40 (percent) per class, BEV and 3D, IoU 0.7 car/truck, 0.5 motorcycle; visibility absolute error on
true positives (BEV matching) beside the uniform-random and constant training-mean baselines; inference time per
frame (median, ``--threads`` torch threads); the algorithm's visibility time against the head's as the number of
objects grows.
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
from simvis.detect import Detector  # noqa: E402
from simvis.detect.data import crop_points, ground_truth  # noqa: E402
from simvis.detect.detector import algorithm_visibility  # noqa: E402
from simvis.detect.evaluation import DEFAULT_IOU_THRESHOLDS, evaluate, visibility_errors  # noqa: E402
from simvis.io import write_atomic, write_json_atomic  # noqa: E402

LABEL = {"without": "Pillars", "with": "Pillars + Visibility"}


def timed(fn, *a, **kw):
    t = time.perf_counter()
    r = fn(*a, **kw)
    return r, 1000 * (time.perf_counter() - t)


def load_val(args) -> list[dict]:
    if args.synthetic:
        from simvis.detect.synthetic import synthetic_frame

        rng = np.random.default_rng(10_000 + args.seed)  # seeds disjoint from the training script's
        return [synthetic_frame(rng, int(rng.integers(5, 41)), scanner="lidar", extent=80.0)
                for _ in tqdm(range(args.synthetic), desc="simulating val frames", leave=False)]
    from simvis.dataset import load_shards

    root = Path(args.data) / "val"
    if not root.is_dir():
        raise SystemExit(f"no validation split at {root}: make the dataset or pass --synthetic N")
    frames = []
    for f in load_shards(root):
        frames.append(f)
        if args.max_frames and len(frames) >= args.max_frames:
            break
    return frames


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


def fmt(v: float, nd: int = 2) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def delta(v: float, ref: float, nd: int = 2, unit: str = "") -> str:
    if not (np.isfinite(v) and np.isfinite(ref)):
        return fmt(v, nd)
    return f"{v:.{nd}f}{unit} ({v - ref:+.{nd}f}{unit})"


def tables(metrics: dict) -> str:
    classes = metrics["classes"]
    models = metrics["models"]
    lines = ["## Table 1 - detection AP|R40 (%) on held-out seeds, BEV / 3D", ""]
    head = "| Method | " + " | ".join(f"{c} BEV | {c} 3D" for c in classes) + " | mAP BEV | mAP 3D | ms/frame |"
    lines += [head, "|" + "---|" * (2 * len(classes) + 4)]
    ref = models.get("without")
    for v in ("without", "with"):
        if v not in models:
            continue
        m = models[v]
        cells = []
        for c in classes:
            for kind in ("bev", "3d"):
                x = m["ap"][kind][c]
                cells.append(delta(x, ref["ap"][kind][c]) if (v == "with" and ref) else fmt(x))
        for kind in ("bev", "3d"):
            cells.append(delta(m["map"][kind], ref["map"][kind]) if (v == "with" and ref) else fmt(m["map"][kind]))
        t = m["inference_ms_median"]
        cells.append(delta(t, ref["inference_ms_median"], 1, " ms") if (v == "with" and ref) else f"{t:.1f} ms")
        lines.append(f"| {LABEL[v]} | " + " | ".join(cells) + " |")
    thr = ", ".join(f"{c} {metrics['iou_thresholds'][c]}" for c in classes)
    lines += ["", f"IoU thresholds: {thr}. Ground truth: {metrics['n_gt']} (objects with >= "
              f"{metrics['min_points']} lidar point(s) whose centre is on the grid; the others are don't-care).", ""]
    if "with" in models and "visibility" in models["with"]:
        vis = models["with"]["visibility"]
        lines += ["## Table 2 - visibility absolute error on true positives", "",
                  "| Method | " + " | ".join(classes) + " |", "|" + "---|" * (len(classes) + 1)]
        rand = {c: vis[c]["all"]["random"] for c in classes if c in vis}
        rows = [("Random (uniform, expected)", "random", False), ("Constant training mean", "mean", True),
                ("Pillars + visibility head", "model", True)]
        for label, key, show_delta in rows:
            cells = []
            for c in classes:
                if c not in vis:
                    cells.append("-")
                    continue
                x = vis[c]["all"][key]
                cells.append(delta(x, rand[c]) if show_delta else fmt(x))
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        if "without" in models and "visibility_algorithm" in models["without"]:
            va = models["without"]["visibility_algorithm"]
            cells = [delta(va[c]["all"]["model"], va[c]["all"]["random"]) if c in va else "-" for c in classes]
            lines.append("| Pillars + algorithm on its predicted boxes | " + " | ".join(cells) + " |")
        lines += ["", "True positives per class: " + ", ".join(f"{c} {vis[c]['all']['n']}" for c in classes if c in vis), ""]
        lines += ["### By visibility level of the ground truth (nuScenes bins), visibility head", "",
                  "| class | level | n | head | constant mean | random |", "|---|---|---|---|---|---|"]
        names = {"v1": "v1 (0-40 %)", "v2": "v2 (40-60 %)", "v3": "v3 (60-80 %)", "v4": "v4 (80-100 %)"}
        for c in classes:
            for lv in ("v1", "v2", "v3", "v4"):
                if c in vis and vis[c][lv]["n"]:
                    e = vis[c][lv]
                    lines.append(f"| {c} | {names[lv]} | {e['n']} | {fmt(e['model'], 3)} | {fmt(e['mean'], 3)} | "
                                 f"{fmt(e['random'], 3)} |")
        lines.append("")
    t = metrics["timing"]
    lines += [f"## Inference time (median per frame, {t['threads']} torch threads)", "",
              "| | ms |", "|---|---|"]
    for k, label in [("without_ms", "model without head"), ("with_ms", "model with head"),
                     ("with_head_skipped_ms", "model with head, head skipped"),
                     ("vis_head_only_ms", "visibility head alone"),
                     ("algorithm_on_predictions_ms", "algorithm on the predicted boxes")]:
        if k in t:
            lines.append(f"| {label} | {t[k]:.2f} |")
    if "with_ms" in t and "without_ms" in t:
        lines += ["", f"Head cost: {100 * t['vis_head_only_ms'] / t['with_ms']:.2f} % of the inference time "
                  f"(head alone); end to end {100 * (t['with_ms'] / t['without_ms'] - 1):+.1f} % "
                  "(two models, timing noise included)."]
    return "\n".join(lines) + "\n"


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
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", default="runs/detector", help="folder with with/ and without/ detector.pt")
    ap.add_argument("--with-model", default="", help="model with the head (default <runs>/with/detector.pt)")
    ap.add_argument("--without-model", default="", help="model without it (default <runs>/without/detector.pt)")
    ap.add_argument("--data", default="data/lidar")
    ap.add_argument("--synthetic", type=int, default=0, help="evaluate on N simulated frames instead of --data")
    ap.add_argument("--max-frames", type=int, default=0, help="cap on validation frames (0: all)")
    ap.add_argument("--min-points", type=int, default=1, help="fewer lidar points on a box: don't care")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--scaling-sizes", default="5,10,20,40,60,80,100")
    ap.add_argument("--scaling-repeats", type=int, default=3)
    ap.add_argument("--out", default="results/detector")
    args = ap.parse_args(argv)
    torch.set_num_threads(max(1, args.threads))
    paths = {"with": args.with_model or f"{args.runs}/with/detector.pt",
             "without": args.without_model or f"{args.runs}/without/detector.pt"}
    dets = {v: Detector.load(p) for v, p in paths.items() if Path(p).is_file()}
    if not dets:
        raise SystemExit(f"no model found at {list(paths.values())}: run scripts/train_detector.py first")
    any_det = next(iter(dets.values()))
    classes = list(any_det.config.classes)
    frames = load_val(args)
    gts = [ground_truth(f, any_det.config, args.min_points) for f in frames]
    clouds = [crop_points(f["points"], any_det.config) for f in frames]
    print(f"{len(frames)} validation frames, {sum(len(g['boxes']) for g in gts)} boxes on the grid")

    metrics: dict = {"classes": classes, "iou_thresholds": {c: DEFAULT_IOU_THRESHOLDS.get(c, 0.7) for c in classes},
                     "min_points": args.min_points, "n_frames": len(frames), "models": {},
                     "timing": {"threads": torch.get_num_threads()}, "data": f"synthetic:{args.synthetic}"
                     if args.synthetic else str(Path(args.data) / "val")}
    per_frame = {"algorithm_ms": [], "head_ms": []}
    for v, det in dets.items():
        # warm-up, then one frame at a time as the closed loop would call it
        for c in clouds[:3]:
            det.predict(c, visibility="none")
        preds, ms = [], []
        for c in tqdm(clouds, desc=f"predict [{v} head]", leave=False):
            p, t = timed(det.predict, c, "head" if det.has_vis_head else "none")
            preds.append(p)
            ms.append(t)
        ev = evaluate(gts, preds, classes)
        entry = {"ap": ev["ap"], "map": ev["map"], "inference_ms_median": float(np.median(ms)),
                 "inference_ms_p90": float(np.percentile(ms, 90)), "model": paths[v], "meta": det.meta}
        metrics["n_gt"] = ev["n_gt"]
        metrics["timing"][f"{v}_ms"] = entry["inference_ms_median"]
        if det.has_vis_head:
            means = det.meta.get("train_visibility_mean", {})
            entry["visibility"] = {
                c: visibility_errors(tv["gt"], tv["pred"], float(means.get(c, means.get("all", 0.5))))
                for c, tv in ev["tp_visibility"].items() if len(tv["gt"])
            }
            entry["train_visibility_mean"] = means
            skipped = [timed(det.predict, c, "none")[1] for c in clouds[: min(len(clouds), 50)]]
            metrics["timing"]["with_head_skipped_ms"] = float(np.median(skipped))
            head_ms = [vis_head_ms(det, c, repeats=3) for c in clouds[: min(len(clouds), 100)]]
            metrics["timing"]["vis_head_only_ms"] = float(np.median(head_ms))
            per_frame["head_ms"] = head_ms
        else:
            # the post-prediction workflow: exact visibility of the predicted boxes
            alg, vis_preds = [], []
            for p in tqdm(preds, desc="algorithm on predictions", leave=False):
                vp, t = timed(algorithm_visibility, p["boxes"], det.config.sensor_origin)
                alg.append(t)
                vis_preds.append({**p, "visibility": vp})
            metrics["timing"]["algorithm_on_predictions_ms"] = float(np.median(alg))
            per_frame["algorithm_ms"] = alg[:100]
            ev2 = evaluate(gts, vis_preds, classes, kinds=("bev",))
            entry["visibility_algorithm"] = {c: visibility_errors(tv["gt"], tv["pred"], 0.5)
                                             for c, tv in ev2["tp_visibility"].items() if len(tv["gt"])}
        metrics["models"][v] = entry
    if per_frame["algorithm_ms"] and per_frame["head_ms"]:
        n = min(len(per_frame["algorithm_ms"]), len(per_frame["head_ms"]))
        metrics["per_frame"] = {k: v[:n] for k, v in per_frame.items()}
    if "with" in dets and args.scaling_sizes:
        sizes = [int(s) for s in args.scaling_sizes.split(",") if s]
        metrics["scaling"] = scaling_benchmark(dets["with"], sizes, np.random.default_rng(args.seed),
                                               args.scaling_repeats)
    out = Path(args.out)
    text = "# Detector evaluation\n\n" + f"Validation: {metrics['data']}, {len(frames)} frames.\n\n" + tables(metrics)
    if "scaling" in metrics:
        sc = metrics["scaling"]
        text += "\n## Visibility time vs number of boxes (median ms)\n\n| boxes | algorithm | head |\n|---|---|---|\n"
        text += "".join(f"| {n} | {a:.2f} | {h:.2f} |\n" for n, a, h in zip(sc["n_boxes"], sc["algorithm_ms"],
                                                                          sc["head_ms"]))
        text += "\n![visibility time](visibility_time.png)\n"
    write_json_atomic(out / "metrics.json", metrics)
    write_atomic(out / "summary.md", lambda f: f.write(text))
    plot(metrics, out / "visibility_time.png")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
