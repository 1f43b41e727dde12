"""Visibility labels for a real dataset: one row per object (CSV or Parquet), resumable, with a summary table.

    simvis label --format kitti --root /data/kitti --out results/kitti_visibility.csv
    simvis label --format nuscenes --root /data/nuscenes --version v1.0-mini --out nu.parquet

The work is ``simvis.datasets.labeling.label_dataset``; see docs/lidar.md. Ctrl-C writes every labelled frame
and says "interrupted at frame N; rerun to resume".
"""

from __future__ import annotations

import argparse
import sys

from simvis.outputs import HelpFormatter, int_at_least


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--format", required=True, choices=["kitti", "nuscenes"], help="the dataset's format")
    ap.add_argument("--root", required=True, help="dataset root (KITTI: holds training/ or label_2/ + calib/)")
    ap.add_argument("--out", required=True, help="output file, .csv or .parquet (Parquet needs pyarrow); "
                    "rows already there are kept and their frames skipped")
    ap.add_argument("--version", default="v1.0-mini", help="nuScenes version")
    ap.add_argument("--sensor", default=None,
                    help="KITTI: velodyne (None: velodyne) or camera (the left colour camera's centre)")
    ap.add_argument("--checkpoint-every", type=int_at_least(1, "--checkpoint-every"), default=200,
                    help="frames between atomic rewrites of --out")
    ap.add_argument("--limit", type=int_at_least(1, "--limit"), default=None,
                    help="label at most this many new frames (None: all)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)

    from simvis.datasets.labeling import LabelInterrupted, dataset_summary, label_dataset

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
    except LabelInterrupted as exc:  # every frame labelled so far is in --out
        print(exc, file=sys.stderr)
        return 130
    print(
        f"{run.path}: {len(run.rows)} objects; {run.frames_labelled} frames labelled now, "
        f"{run.frames_skipped} already there"
    )
    print(dataset_summary(args.format, run.rows))
    return 0

