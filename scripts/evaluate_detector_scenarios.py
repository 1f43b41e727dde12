#!/usr/bin/env python
"""Evaluate detectors per scenario on mixed frames with unlabelled occluders (issue 10, item 3).

    nice -n 12 .venv/bin/python scripts/evaluate_detector_scenarios.py                  # data/mixed, models/detector_mixed*.pt
    .venv/bin/python scripts/evaluate_detector_scenarios.py --model "Pillars + Visibility=simvis/data/detector.pt" \\
        --data data/mixed --out results/detector/mixed/highway_model

Frames: ``<data>/val`` (choose the algorithm's score threshold and the per-class median constants) and
``<data>/test`` (everything reported), made by ``scripts/make_lidar_dataset.py`` with disjoint seeds; the scenario
of a frame is its shard's name before ``_d`` (``frames.csv`` of the dataset lists them). The library is
``simvis.detect.scenarios`` (:func:`~simvis.detect.scenarios.evaluate_scenario_model`: the head, the exact
algorithm on the detected boxes (class-agnostic NMS, the score threshold chosen on validation), the algorithm on
the ground-truth vehicle boxes (no static occluders), the per-class median; the truth is the label, computed
with every occluder) and ``simvis.detect.scenario_report`` (the summary). Background detections (mostly inside a
static occluder, e.g. a parked truck) are don't care. Writes ``<out>/metrics.json`` and ``<out>/summary.md``
(atomically; an existing ``metrics.json`` only with ``--force``); predictions are cached under ``--cache`` (keyed by model file, size and mtime).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simvis.detect import Detector  # noqa: E402
from simvis.detect.scenario_data import cached_predictions, load_split  # noqa: E402
from simvis.detect.scenario_report import summary_markdown  # noqa: E402
from simvis.detect.scenarios import evaluate_scenario_model, metrics_header  # noqa: E402
from simvis.io import write_atomic, write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, check_outputs_or_exit, run_main  # noqa: E402

#: The models evaluated without ``--model``: those of these files that exist (docs/detector.md, the mixed models).
DEFAULT_MODELS = {"Pillars + Visibility": "models/detector_mixed.pt", "Pillars": "models/detector_mixed_no_head.pt"}


def parse_models(specs: list[str]) -> dict[str, str]:
    """``NAME=PATH`` specs (``--model``) to ``{name: path}``; without any, the existing ``DEFAULT_MODELS``."""
    if not specs:
        return {n: p for n, p in DEFAULT_MODELS.items() if n == "Pillars + Visibility" or Path(p).is_file()}
    models = {}
    for s in specs:
        name, sep, path = s.partition("=")
        if not sep or not name or not path:
            raise SystemExit(f"--model {s!r}: expected NAME=PATH")
        if name in models:
            raise SystemExit(f"--model {s!r}: the name {name!r} is given twice")
        models[name] = path
    return models


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--model", action="append", default=[],
                    help="NAME=PATH (repeatable); default: models/detector_mixed.pt and, if present, "
                         "models/detector_mixed_no_head.pt")
    ap.add_argument("--data", default="data/mixed", help="dataset root of the scenario frames")
    ap.add_argument("--max-frames", type=int, default=0, help="cap on frames per split (0: all)")
    ap.add_argument("--min-points", type=int, default=1, help="lidar points an object needs to count as detectable")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--cache", default="runs/detector/scenario_eval",
                    help="folder of cached detections (reused on a rerun)")
    ap.add_argument("--out", default="results/detector/mixed", help="output folder")
    ap.add_argument("--force", action="store_true", help="overwrite an existing <out>/metrics.json")
    args = ap.parse_args(argv)
    check_outputs_or_exit(ap, dirs=[args.out, args.cache])  # before any work: a bad output is one line
    if (Path(args.out) / "metrics.json").exists() and not args.force:
        ap.error(f"--out {args.out}: holds a metrics.json (a committed result?); pass --force to overwrite it")
    torch.set_num_threads(max(1, args.threads))
    models = {}
    for name, path in parse_models(args.model).items():
        if not Path(path).is_file():
            raise SystemExit(f"--model {name}={path}: no such file {path}")
        models[name] = (path, Detector.load(path))
    cfg = next(iter(models.values()))[1].config
    t0 = time.perf_counter()
    try:
        frames = {s: load_split(args.data, s, cfg.point_range, args.max_frames) for s in ("val", "test")}
    except (FileNotFoundError, ValueError) as e:
        raise SystemExit(str(e)) from None
    metrics: dict = {**metrics_header(frames, args.data, cfg.classes),
                     "load_before": [round(x, 2) for x in os.getloadavg()], "models": {}}
    for name, (path, det) in models.items():
        preds = {s: cached_predictions(det, path, fr, s, args.cache, args.data) for s, fr in frames.items()}
        metrics["models"][name] = evaluate_scenario_model(det, path, frames, preds, args.min_points)
    metrics["load_after"] = [round(x, 2) for x in os.getloadavg()]
    metrics["seconds"] = round(time.perf_counter() - t0, 1)
    out = Path(args.out)
    text = summary_markdown(metrics)
    write_json_atomic(out / "metrics.json", metrics)
    write_atomic(out / "summary.md", lambda f: f.write(text))
    print(text)
    return 0


if __name__ == "__main__":
    run_main(main, "evaluate_detector_scenarios.py")  # a bad value or Ctrl-C: one line, not a traceback
