#!/usr/bin/env python
"""Visibility labels for a real dataset: one row per object (CSV or Parquet), resumable, with a summary table.

    python scripts/label_dataset.py --format kitti --root /data/kitti --out results/kitti_visibility.csv
    python scripts/label_dataset.py --format nuscenes --root /data/nuscenes --version v1.0-mini --out nu.parquet

The work is ``simvis.datasets.labeling.label_dataset``; see docs/lidar.md.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--format", required=True, choices=["kitti", "nuscenes"])
    ap.add_argument("--root", required=True, help="dataset root (KITTI: holds training/ or label_2/ + calib/)")
    ap.add_argument("--out", required=True, help="output file, .csv or .parquet (Parquet needs pyarrow)")
    ap.add_argument("--version", default="v1.0-mini", help="nuScenes version (default v1.0-mini)")
    ap.add_argument(
        "--sensor", default=None, help="KITTI: velodyne (default) or camera (the left colour camera's centre)"
    )
    ap.add_argument("--checkpoint-every", type=int, default=200, help="frames between atomic rewrites")
    ap.add_argument("--limit", type=int, default=None, help="label at most this many new frames")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)

    from simvis.datasets.labeling import dataset_summary, label_dataset

    def bar(it, total):
        from tqdm import tqdm

        return tqdm(it, total=total, unit="frame", desc=f"labelling {args.format}")

    try:
        run = label_dataset(
            args.format, args.root, args.out, version=args.version, checkpoint_every=args.checkpoint_every,
            limit=args.limit, progress=None if args.no_progress else bar, sensor=args.sensor,
        )
    except (ValueError, ImportError) as exc:
        print(f"label_dataset: {exc}", file=sys.stderr)
        return 2
    print(
        f"{run.path}: {len(run.rows)} objects; {run.frames_labelled} frames labelled now, "
        f"{run.frames_skipped} already there"
    )
    print(dataset_summary(args.format, run.rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
