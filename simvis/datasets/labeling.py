"""Label a whole dataset: resumable, one row per object, written atomically (``scripts/label_dataset.py``)."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from simvis.datasets.table import out_format, read_rows, summary_table, write_rows
from simvis.outputs import check_output_file, clean_stale_tmp, interrupted

__all__ = ["FORMATS", "LabelInterrupted", "LabelRun", "label_dataset", "dataset_summary"]


class LabelInterrupted(Exception):
    """Ctrl-C stopped the labelling; every frame labelled so far was written. One line: "interrupted at frame N;
    rerun to resume" (N: the frames now in the output)."""

    def __init__(self, frame: int, path: Path) -> None:
        self.frame, self.path = frame, path
        super().__init__(f"interrupted at frame {frame}; rerun to resume")

#: The dataset formats: name -> (the dataset's occlusion measure, its levels).
FORMATS: dict[str, tuple[str, dict[int, str]]] = {
    "kitti": ("KITTI occluded", {0: "fully visible", 1: "partly occluded", 2: "largely occluded", 3: "unknown"}),
    "nuscenes": ("nuScenes visibility", {1: "v0-40", 2: "v40-60", 3: "v60-80", 4: "v80-100"}),
}


@dataclass(frozen=True)
class LabelRun:
    """What one ``label_dataset`` call did: all rows now in the output, how many frames it labelled, how many
    it skipped as already there, and the output path."""

    rows: list[dict[str, Any]]
    frames_labelled: int
    frames_skipped: int
    path: Path


def _frames(
    fmt: str, root: str | os.PathLike, done: set[str], version: str, sensor: str | None
) -> tuple[int, Iterator[tuple[str, list]]]:
    if fmt == "kitti":
        from simvis.datasets.kitti_frames import frame_ids
        from simvis.datasets.kitti_visibility import iter_frames

        ids = frame_ids(root)
        return sum(i not in done for i in ids), iter_frames(root, skip=done, sensor=sensor or "velodyne")
    from simvis.datasets import nuscenes

    if sensor not in (None, "LIDAR_TOP"):
        raise ValueError(f"sensor {sensor!r}: nuScenes is labelled from LIDAR_TOP")
    nusc = nuscenes.open_dataset(root, version=version)
    tokens = [s["token"] for s in nusc.sample]
    return sum(t not in done for t in tokens), nuscenes.iter_samples(nusc, skip=done)


def label_dataset(
    fmt: str,
    root: str | os.PathLike,
    out: str | os.PathLike,
    *,
    version: str = "v1.0-mini",
    checkpoint_every: int = 200,
    limit: int | None = None,
    progress: Callable[[Iterable, int], Iterable] | None = None,
    sensor: str | None = None,
) -> LabelRun:
    """Label every frame of a dataset into ``out`` (CSV or Parquet), resuming where a previous run stopped.

    Frames whose rows are already in ``out`` are skipped (a frame with no object has no row and is relabelled,
    at no cost). The file is rewritten atomically every ``checkpoint_every`` frames and at the end, so an
    interrupted run loses at most the frames since the last checkpoint and never leaves a half-written file.

    Parameters
    ----------
    fmt : {"kitti", "nuscenes"}
    root : path-like
        The dataset root (KITTI: the folder holding ``training/`` or ``label_2/`` and ``calib/``; nuScenes: the
        ``dataroot`` of the devkit).
    out : path-like
        ``.csv`` or ``.parquet`` (Parquet needs pyarrow).
    version : str
        nuScenes version (``v1.0-mini``, ``v1.0-trainval``, ...).
    checkpoint_every : int
        Frames between atomic rewrites of ``out``.
    limit : int, optional
        Label at most this many new frames, at least 1 (then stop; rerun to go on).
    progress : callable, optional
        ``progress(iterable, total) -> iterable``, e.g. a tqdm bar.
    sensor : str, optional
        Where visibility is seen from: KITTI ``"velodyne"`` (default) or ``"camera"`` (see
        ``simvis.datasets.kitti_visibility.label_frame``); nuScenes ``"LIDAR_TOP"`` (the only one). An output file holds
        one sensor: resuming with another is refused.

    Raises
    ------
    LabelInterrupted
        On Ctrl-C, after writing every frame labelled so far.
    """
    if fmt not in FORMATS:
        raise ValueError(f"format {fmt!r}: must be one of {sorted(FORMATS)}")
    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int) or checkpoint_every < 1:
        raise ValueError(f"checkpoint_every = {checkpoint_every!r}: must be an integer >= 1")
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
        raise ValueError(f"limit = {limit!r}: must be an integer >= 1 (or None for every frame)")
    out_format(out)  # a wrong suffix or a missing pyarrow is said before any work
    out = check_output_file(out)  # so is an output that cannot be written
    clean_stale_tmp(out.parent, f".{out.name}.*.tmp")  # a killed run's half-written rewrite
    rows = read_rows(out) if out.exists() else []
    other = {r["dataset"] for r in rows} - {fmt}
    if other:
        raise ValueError(f"{out}: holds {sorted(other)} rows; label {fmt} into another file")
    want = sensor or ("velodyne" if fmt == "kitti" else "LIDAR_TOP")
    seen = {r["sensor"] for r in rows} - {want}
    if seen:
        raise ValueError(f"{out}: holds visibility seen from {sorted(seen)}; label sensor {want!r} into another file")
    done = {r["frame"] for r in rows}
    total, frames = _frames(fmt, root, done, version, sensor)
    if limit is not None:
        total = min(total, int(limit))
    it: Iterable = frames if progress is None else progress(frames, total)
    labelled = since = 0
    try:
        for _, frame_rows in it:
            rows.extend(frame_rows)
            labelled += 1
            since += 1
            if since >= checkpoint_every:
                write_rows(out, rows)
                since = 0
            if limit is not None and labelled >= limit:
                break
    except BaseException as e:  # Ctrl-C (also wrapped by numba or pickle): keep what is labelled, say where
        if interrupted(e) is None:
            raise
        if rows:
            write_rows(out, rows)
        raise LabelInterrupted(len(done) + labelled, out) from None
    write_rows(out, rows)
    return LabelRun(rows=rows, frames_labelled=labelled, frames_skipped=len(done), path=out)


def dataset_summary(fmt: str, rows: list[dict[str, Any]]) -> str:
    """The markdown summary table of simvis visibility against the dataset's own occlusion levels."""
    name, levels = FORMATS[fmt]
    return summary_table(rows, name, levels)
