#!/usr/bin/env python
"""Write ``simvis/data/perception_calibration.json``: the shipped detector's recall and errors per visibility and range.

    .venv/bin/python scripts/calibrate_perception.py          # data/calibration/val, made first if missing
    .venv/bin/python scripts/calibrate_perception.py --model models/detector_mixed_3k_w0.pt --data data/mixed \
        --split test --out simvis/data/perception_calibration_mixed-v3.json \
        --table results/detector/calibration_mixed-v3.md     # the named alternative "mixed-v3" (docs/detector.md)

Evaluates the detector (default the shipped ``simvis/data/detector.pt``) on held-out frames -- the validation split
of ``--data`` (default ``data/calibration``: seeds from 100000, disjoint from training; if it is missing it is
made first with ``scripts/make_lidar_dataset.py --train-seeds 0 --val-seeds 20``, 60 episodes of
simvis/highway-fast-v0 at densities 2, 3, 4, about two minutes) -- and writes the table the
``calibrated`` perception reads (schema: docs/detector.md, logic: ``simvis.detect.calibration``), atomically.
The operating score threshold defaults to the ``detector`` perception's (``envs.detector_perception``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from simvis.outputs import HelpFormatter, check_outputs_or_exit, run_main  # noqa: E402


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--model", default="simvis/data/detector.pt", help="the detector checkpoint evaluated")
    ap.add_argument("--data", type=Path, default=Path("data/calibration"),
                    help="dataset root holding the split (made first if the val split is missing)")
    ap.add_argument("--split", default="val", help="the split evaluated (only 'val' can be made here)")
    ap.add_argument("--val-seeds", type=int, default=20, help="episodes per density when the split is made")
    ap.add_argument("--max-frames", type=int, default=0, help="cap on frames (0: all)")
    ap.add_argument("--score-threshold", type=float, default=None,
                    help="operating point (default: the detector perception's score_threshold)")
    ap.add_argument("--iou", type=float, default=None, help="class-agnostic BEV IoU for a match (default 0.5)")
    ap.add_argument("--min-count", type=int, default=None, help="bins with fewer samples are filled (default 10)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--out", type=Path, default=Path("simvis/data/perception_calibration.json"),
                    help="the calibration table written (what the calibrated perception reads)")
    ap.add_argument("--table", type=Path, default=Path("results/detector/calibration.md"),
                    help="the printed table, as markdown")
    args = ap.parse_args(argv)
    check_outputs_or_exit(ap, files=[args.out, args.table])  # before any work: a bad output is one line

    import torch

    from simvis.detect import Detector
    from simvis.detect import calibration as cal
    from simvis.io import write_atomic, write_json_atomic
    from simvis.lidar_dataset import load_shards

    if args.score_threshold is None:
        from envs.detector_perception import DEFAULTS

        args.score_threshold = float(DEFAULTS["score_threshold"])
    torch.set_num_threads(max(1, args.threads))
    root = args.data / args.split
    if not root.is_dir():
        if args.split != "val":
            raise SystemExit(f"no split at {root}: only 'val' can be made here (scripts/make_lidar_dataset.py)")
        print(f"{root} missing: making the validation split with scripts/make_lidar_dataset.py")
        sys.path.insert(0, str(ROOT / "scripts"))
        from make_lidar_dataset import main as make_dataset

        make_dataset(["--out", str(args.data), "--train-seeds", "0", "--val-seeds", str(args.val_seeds),
                      "--workers", "1"])
    det = Detector.load(args.model)
    frames = []
    for f in load_shards(root):
        frames.append(f)
        if args.max_frames and len(frames) >= args.max_frames:
            break
    if not frames:
        raise SystemExit(f"no frames in {root}")
    table = cal.calibrate(det, frames, score_threshold=args.score_threshold,
                          iou_threshold=cal.MATCH_IOU if args.iou is None else args.iou,
                          min_count=cal.MIN_COUNT if args.min_count is None else args.min_count)
    seeds = sorted({int(f["seed"]) for f in frames})
    envs_ = sorted({str(f["env"]) for f in frames})
    out = {
        "version": cal.SCHEMA_VERSION,
        "source": {"detector": args.model, "frames": len(frames), "seeds": seeds, "envs": envs_,
                   "data": str(root), "commit": git_commit(),
                   "command": "python scripts/calibrate_perception.py" + "".join(f" {a}" for a in (argv or sys.argv[1:]))},
        **table,
    }
    write_json_atomic(args.out, out)
    head = (f"{len(frames)} frames ({', '.join(envs_)}), seeds {seeds[0]}..{seeds[-1]}, "
            f"{sum(map(sum, table['counts']))} objects, detector {args.model}, score >= {args.score_threshold}")
    text = f"# Perception calibration ({args.out})\n\n{head}\n\n{cal.format_table(table)}"
    write_atomic(args.table, lambda f: f.write(text))
    print(text)
    return out


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    run_main(main, "calibrate_perception.py")  # a bad value or Ctrl-C: one line, not a traceback
