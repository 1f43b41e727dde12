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


def _at_least_1(flag: str):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be an integer >= 1, got {text!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{flag} must be an integer >= 1, got {v}")
        return v

    return parse


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="label_dataset.py", description=__doc__,
                                 formatter_class=Formatter)
    ap.add_argument("--format", required=True, choices=["kitti", "nuscenes"], help="the dataset's format")
    ap.add_argument("--root", required=True, help="dataset root (KITTI: holds training/ or label_2/ + calib/)")
    ap.add_argument("--out", required=True, help="output file, .csv or .parquet (Parquet needs pyarrow); "
                    "rows already there are kept and their frames skipped")
    ap.add_argument("--version", default="v1.0-mini", help="nuScenes version")
    ap.add_argument("--sensor", default=None,
                    help="KITTI: velodyne (None: velodyne) or camera (the left colour camera's centre)")
    ap.add_argument("--checkpoint-every", type=_at_least_1("--checkpoint-every"), default=200,
                    help="frames between atomic rewrites of --out")
    ap.add_argument("--limit", type=_at_least_1("--limit"), default=None,
                    help="label at most this many new frames (None: all)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


class Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """The docstring as written, and every option's default."""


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


if __name__ == "__main__":
    from simvis.outputs import run_main

    # a Ctrl-C before the first frame (in the imports, or numba loading its cache) is one line too
    run_main(main, "label_dataset", interrupt_message="interrupted before the first frame; rerun to resume")
