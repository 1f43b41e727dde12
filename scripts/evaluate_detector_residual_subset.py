#!/usr/bin/env python
"""Where the residual head's error on one scenario comes from, per true positive (issue 31, item 1: the one
subset where seed 0 misses "no subset worse", occluded-merge at score >= 0.4).

    nice -n 5 .venv/bin/python scripts/evaluate_detector_residual_subset.py       # occluded-merge-v0, both heads

For each residual head (``--residual``), split (val, test) and score threshold (``--thresholds``): the
detector's cached predictions (``scripts/evaluate_detector_scenarios.py``'s cache), the head's refinement on the
scenario's frames, the true positives of the official matching (``simvis.detect.scenarios.collect``) and
``simvis.detect.residual.subset_breakdown``: how many are fully visible, on how many the algorithm is exact, on
how many the residual moves off the truth and by how much. A diagnosis only: nothing is chosen from it.
Writes ``--out`` (JSON, atomically; an existing file only with ``--force``) and prints a table.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simvis.benchmark import markdown_table  # noqa: E402
from simvis.detect import Detector, ResidualHead  # noqa: E402
from simvis.detect.data import ground_truth  # noqa: E402
from simvis.detect.residual import subset_breakdown  # noqa: E402
from simvis.detect.scenario_data import cached_predictions, load_split  # noqa: E402
from simvis.detect.scenarios import collect, scenario_of  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, check_outputs_or_exit, run_main  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--model", default="models/detector_mixed_3k_w0.pt", help="the detector")
    ap.add_argument("--scenario", default="occluded-merge-v0", help="the scenario (shard prefix) to break down")
    ap.add_argument("--thresholds", default="0.3,0.4", help="score thresholds, comma-separated")
    ap.add_argument("--residual", action="append", default=[],
                    help="a residual head (repeatable; default both committed seeds)")
    ap.add_argument("--out", default="results/detector/residual/occluded_merge_breakdown.json", help="JSON written")
    ap.add_argument("--force", action="store_true", help="overwrite an existing --out")
    ap.add_argument("--data", default="data/mixed", help="dataset root")
    ap.add_argument("--cache", default="runs/detector/scenario_eval", help="folder of cached detections")
    args = ap.parse_args(argv)
    check_outputs_or_exit(ap, files=[args.out])
    if Path(args.out).exists() and not args.force:
        ap.error(f"--out {args.out}: exists; pass --force to overwrite it")
    torch.set_num_threads(1)
    heads = args.residual or ["models/residual_mixed_3k_w0.pt", "models/residual_mixed_3k_w0_seed1.pt"]
    try:
        thresholds = [float(x) for x in args.thresholds.split(",")]
    except ValueError:
        raise SystemExit(f"--thresholds {args.thresholds!r}: expected numbers separated by commas") from None
    for p in [args.model, *heads]:
        if not Path(p).is_file():
            raise SystemExit(f"{p}: no such file")
    det = Detector.load(args.model)
    command = shlex.join(["python", "scripts/evaluate_detector_residual_subset.py", *(sys.argv[1:] if argv is None else argv)])
    rows, out = [], {"command": command, "model": args.model, "scenario": args.scenario, "results": []}
    for split in ("val", "test"):
        try:
            frames = load_split(args.data, split, det.config.point_range, 0)
        except (FileNotFoundError, ValueError) as e:
            raise SystemExit(str(e)) from None
        preds = cached_predictions(det, args.model, frames, split, args.cache, args.data)
        keep = [i for i, f in enumerate(frames) if scenario_of(f["shard"]) == args.scenario]
        if not keep:
            raise SystemExit(f"--scenario {args.scenario}: no {split} frames of it in {args.data}")
        frames, preds = [frames[i] for i in keep], [preds[i] for i in keep]
        gts = [ground_truth(f, det.config) for f in frames]
        occ = [np.asarray(f["occluders"], float).reshape(-1, 7) for f in frames]
        origins = [(0.0, 0.0, float(f["sensor_height"])) for f in frames]
        for path in heads:
            res = ResidualHead.load(path)
            refined = [{**p, "visibility": res.refine(f["points"], p, o)} for f, p, o in zip(frames, preds, origins)]
            for thr in thresholds:
                tp = collect(gts, refined, occ, origins, [args.scenario] * len(frames), det.config.classes, thr)["tp"]
                b = subset_breakdown(tp, np.ones(len(tp["truth"]), bool))
                out["results"].append({"residual": path, "split": split, "score_threshold": thr,
                                       "frames": len(frames), **b})
                rows.append({"residual": Path(path).stem, "split": split, "thr": thr, **b,
                             "largest_s": "; ".join(f"{r:.3f} vs {a:.3f}" for r, a in b["largest"])})
    write_json_atomic(args.out, out)
    print(markdown_table(rows, [("residual", "residual head", "{}"), ("split", "split", "{}"),
                                ("thr", "score >=", "{:g}"), ("n", "TP", "{}"),
                                ("not_fully_visible", "truth < 1", "{}"), ("algorithm_exact", "algorithm exact", "{}"),
                                ("residual_off", "residual off > 0.001", "{}"), ("residual_off_01", "> 0.01", "{}"),
                                ("residual_better", "residual better", "{}"), ("residual_worse", "worse", "{}"),
                                ("residual_ae", "residual AE", "{:.4f}"), ("algorithm_ae", "algorithm AE", "{:.4f}"),
                                ("largest_s", "largest residual errors (vs algorithm)", "{}")]))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    run_main(main, "evaluate_detector_residual_subset.py")
