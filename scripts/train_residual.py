#!/usr/bin/env python
"""Train the residual visibility head on a detector's own detections and evaluate it (issue 31, item 1).

    nice -n 10 .venv/bin/python scripts/train_residual.py                     # models/detector_mixed_3k_w0.pt, data/mixed
    .venv/bin/python scripts/train_residual.py --max-frames 40 --steps 200 --out /tmp/residual_smoke

The library is ``simvis.detect.residual`` (features, net, training samples, fit, the comparison with the plain
head, the algorithm on detections and their minimum) over ``simvis.detect.scenarios`` (the evaluation of
``scripts/evaluate_detector_scenarios.py``, unchanged). Training frames: ``<data>/train`` (the detector's own
detections, matched to ground truth); early stopping on ``<data>/val``; everything reported on ``<data>/test``.
Writes ``<out>/residual.pt``, ``<out>/metrics.json`` (the scenario evaluation of the plain model and of the
model with the residual head, and the comparison) and ``<out>/summary.md``, atomically; refuses a non-empty
``--out`` without ``--force``. Detector predictions are cached under ``--cache`` (shared with the scenario
evaluation) and the training samples under ``--work``, so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simvis.detect import Detector  # noqa: E402
from simvis.detect.data import ground_truth  # noqa: E402
from simvis.detect.residual import (  # noqa: E402
    ResidualConfig,
    ResidualHead,
    compare_estimates,
    comparison_markdown,
    fit,
    training_samples,
)
from simvis.detect.scenario_data import cached_predictions, load_split  # noqa: E402
from simvis.detect.scenario_report import summary_markdown  # noqa: E402
from simvis.detect.scenarios import collect, evaluate_scenario_model, metrics_header, scenario_of  # noqa: E402
from simvis.io import write_atomic, write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, OutputError, refuse_non_empty  # noqa: E402


def samples_cached(head, frames, preds, det, split, work: Path, key: str, jitter):
    file = work / f"samples_{split}_{key}.pkl"
    if file.is_file():
        with open(file, "rb") as fh:
            return pickle.load(fh)
    s = training_samples(head, [f["points"] for f in frames], preds, [ground_truth(f, det.config) for f in frames],
                         [np.asarray(f["occluders"], float).reshape(-1, 7) for f in frames],
                         [(0.0, 0.0, float(f["sensor_height"])) for f in frames], [f["shard"] for f in frames],
                         jitter=jitter)
    write_atomic(file, lambda fh: pickle.dump(s, fh, protocol=pickle.HIGHEST_PROTOCOL), mode="wb")
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--model", default="models/detector_mixed_3k_w0.pt", help="the detector the head is trained on")
    ap.add_argument("--data", default="data/mixed", help="dataset root of the scenario frames")
    ap.add_argument("--out", default="results/detector/residual", help="output folder")
    ap.add_argument("--cache", default="runs/detector/scenario_eval", help="folder of cached detections")
    ap.add_argument("--work", default="runs/residual", help="working folder (training samples, checkpoints)")
    ap.add_argument("--config", default="{}", help="ResidualConfig overrides as JSON")
    ap.add_argument("--jitter", choices=("auto", "on", "off"), default="auto",
                    help="jittered ground-truth boxes: auto = only if matches < min_matches")
    ap.add_argument("--steps", type=int, default=4000, help="training steps of the head")
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    ap.add_argument("--max-frames", type=int, default=0, help="cap on frames per split (0: all)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--force", action="store_true", help="overwrite a non-empty --out")
    args = ap.parse_args(argv)

    out = Path(args.out)
    try:
        refuse_non_empty(out, allowed=args.force, hint="pass --force to overwrite it, or another --out")
    except OutputError as e:
        raise SystemExit(str(e)) from None
    torch.set_num_threads(max(1, args.threads))
    if not Path(args.model).is_file():
        raise SystemExit(f"--model {args.model}: no such file")
    det = Detector.load(args.model)
    try:
        cfg = ResidualConfig.from_dict(json.loads(args.config))
    except (ValueError, TypeError) as e:
        raise SystemExit(f"--config: {e}") from None
    head = ResidualHead(det.config, cfg, meta={"detector": args.model, "seed": args.seed})
    work = Path(args.work)
    digest = hashlib.sha1(f"{Path(args.model).resolve()}|{Path(args.model).stat().st_mtime_ns}|"
                          f"{json.dumps(cfg.to_dict())}|{args.jitter}|{args.max_frames}".encode()).hexdigest()[:12]
    key = f"{Path(args.model).stem}_{digest}"
    jitter = {"auto": None, "on": True, "off": False}[args.jitter]
    t0 = time.perf_counter()
    load_before = [round(x, 2) for x in os.getloadavg()]
    frames, preds, samples = {}, {}, {}
    for split in ("train", "val", "test"):
        try:
            fr = load_split(args.data, split, det.config.point_range, args.max_frames)
        except (FileNotFoundError, ValueError) as e:
            raise SystemExit(str(e)) from None
        preds[split] = cached_predictions(det, args.model, fr, split, args.cache, args.data)
        if split in ("train", "val"):
            samples[split] = samples_cached(head, fr, preds[split], det, split, work, key,
                                            jitter if split == "train" else False)
        frames[split] = fr
        print(f"{split}: {len(fr)} frames, {time.perf_counter() - t0:.0f} s", flush=True)
    tr = samples["train"]
    print(f"training samples: {len(tr['truth'])} ({tr['n_matched']} matched detections, jittered ground truth "
          f"{'added' if tr['jitter_added'] else 'not added'})", flush=True)
    torch.manual_seed(args.seed)
    head.net = type(head.net)(head.n_features, cfg.hidden)  # fresh weights drawn from the seed
    t_fit = time.perf_counter()
    hist = fit(head, tr, samples["val"], steps=args.steps, seed=args.seed)
    fit_s = time.perf_counter() - t_fit
    head.meta.update({"train_samples": int(len(tr["truth"])), "n_matched": int(tr["n_matched"]),
                      "jitter_added": bool(tr["jitter_added"]), "best_step": hist["best_step"],
                      "steps": args.steps, "fit_seconds": round(fit_s, 1)})
    head.save(out / "residual.pt")
    # refine every val / test detection; then the points are no longer needed
    refined = {}
    t_ref = time.perf_counter()
    for split in ("val", "test"):
        refined[split] = []
        for f, p in zip(frames[split], preds[split]):
            refined[split].append({**p, "visibility": head.refine(f["points"], p,
                                                                  (0.0, 0.0, float(f["sensor_height"])))})
            f["points"] = None
    refine_ms = 1000 * (time.perf_counter() - t_ref) / max(1, len(frames["val"]) + len(frames["test"]))
    ev = {"val": frames["val"], "test": frames["test"]}
    metrics = {**metrics_header(ev, args.data, det.config.classes), "load_before": load_before, "models": {}}
    name = Path(args.model).stem
    plain = evaluate_scenario_model(det, args.model, ev, {s: preds[s] for s in ev})
    resid = evaluate_scenario_model(det, args.model, ev, refined)
    metrics["models"][f"{name} (plain head)"] = plain
    metrics["models"][f"{name} + residual head (the 'head' column is the residual)"] = resid
    # the comparison on the same true positives, per setting of the scenario evaluation
    t = ev["test"]
    gts = [ground_truth(f, det.config) for f in t]
    occ = [np.asarray(f["occluders"], float).reshape(-1, 7) for f in t]
    origins = [(0.0, 0.0, float(f["sensor_height"])) for f in t]
    scen = [scenario_of(f["shard"]) for f in t]
    shards = np.array([f["shard"] for f in t], dtype=object)
    comparisons, md = {}, []
    for setting, res in plain["visibility"].items():
        thr, ious = res["score_threshold"], (None if res["iou_thresholds"] == "official" else res["iou_thresholds"])
        tp_h = collect(gts, preds["test"], occ, origins, scen, det.config.classes, thr, iou_thresholds=ious)["tp"]
        tp_r = collect(gts, refined["test"], occ, origins, scen, det.config.classes, thr, iou_thresholds=ious)["tp"]
        comparisons[setting] = compare_estimates(tp_h, tp_r, shards[tp_h["frame"]])
        md += comparison_markdown(comparisons[setting], f"{setting} (score >= {thr:g})")
    metrics["residual"] = {"model": str(out / "residual.pt"), "detector": args.model, "config": cfg.to_dict(),
                           "meta": head.meta, "fit": hist, "refine_ms_per_frame": round(refine_ms, 2),
                           "comparisons": comparisons}
    metrics["load_after"] = [round(x, 2) for x in os.getloadavg()]
    metrics["seconds"] = round(time.perf_counter() - t0, 1)
    text = "\n".join([
        f"# Residual visibility head on `{args.model}`", "",
        f"Training: {len(tr['truth'])} detections of `{args.data}/train` matched to ground truth "
        f"({tr['n_matched']} matched; jittered ground truth {'added' if tr['jitter_added'] else 'not added'}); "
        f"{args.steps} steps, best validation step {hist['best_step']} (val L1 {hist['best_val_l1']:.4f}); "
        f"fit {fit_s:.0f} s; refine {refine_ms:.1f} ms per frame (features + net); load {load_before} -> "
        f"{metrics['load_after']}.", "",
        "## Residual vs plain head vs algorithm on detections vs min(head, algorithm), same true positives", "",
        *md, "## The scenario evaluation of both (as `scripts/evaluate_detector_scenarios.py`)", "",
        summary_markdown(metrics)])
    write_json_atomic(out / "metrics.json", metrics)
    write_atomic(out / "summary.md", lambda f: f.write(text))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
