"""Per-object label rows of a real dataset: their columns, CSV / Parquet files and a summary table.

A row is a dict with the keys of ``COLUMNS`` (one row per object). Every dataset fills the common columns;
the dataset's own occlusion measure goes to ``dataset_level`` (KITTI's ``occluded`` 0-3, nuScenes' visibility
token 1-4), with the dataset's raw fields beside it.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from simvis.io import write_atomic
from simvis.outputs import read_text_file

__all__ = ["COLUMNS", "FLOAT_COLUMNS", "INT_COLUMNS", "read_rows", "write_rows", "summary_table", "out_format"]

#: Columns of a label row, in file order.
COLUMNS: tuple[str, ...] = (
    "dataset",  # "kitti" or "nuscenes"
    "sensor",  # where visibility is seen from: KITTI "velodyne" or "camera" (P2's centre), nuScenes "LIDAR_TOP"
    "frame",  # KITTI: the file stem ("000123"); nuScenes: the sample token
    "object",  # KITTI: the object's line in the label file (1-based); nuScenes: the annotation token
    "type",  # the dataset's class name ("Car", "vehicle.truck", ...)
    "simvis_class",  # the simvis class (simvis.classes) or "" when there is none
    "x", "y", "z", "dx", "dy", "dz", "heading",  # the box in the sensor frame (simvis.boxes convention)
    "distance",  # range of the box centre from the sensor, metres
    "visibility",  # simvis.visibility from the sensor (depth ordering), in [0, 1]
    "simvis_level",  # simvis.visibility_level of it: 1 (0-40 %) ... 4 (80-100 %)
    "dataset_level",  # the dataset's own occlusion level (KITTI occluded 0-3, nuScenes visibility 1-4)
    "truncated",  # KITTI truncated in [0, 1] (NaN for nuScenes)
    "occluded",  # KITTI occluded 0-3 (-1 for nuScenes)
    "difficulty",  # KITTI easy / moderate / hard / none ("" for nuScenes)
    "num_lidar_pts",  # nuScenes' lidar point count (-1 for KITTI)
)
FLOAT_COLUMNS = frozenset({"x", "y", "z", "dx", "dy", "dz", "heading", "distance", "visibility", "truncated"})
INT_COLUMNS = frozenset({"simvis_level", "dataset_level", "occluded", "num_lidar_pts"})


def out_format(path: str | os.PathLike) -> str:
    """``"csv"`` or ``"parquet"`` from the file name; ``ValueError`` for another suffix, and for Parquet
    without a working pyarrow (said before any work is done): not installed, or installed and failing to import,
    with pyarrow's own ImportError (pyarrow 26 needs numpy >= 2, for example)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        return "csv"
    if suffix in (".parquet", ".pq"):
        try:
            import pyarrow.parquet  # noqa: F401
        except ImportError as e:
            if isinstance(e, ModuleNotFoundError) and e.name == "pyarrow":
                raise ValueError(
                    f"{path}: writing Parquet needs pyarrow, which is not installed (pip install 'simvis[parquet]'), "
                    "or write a .csv file"
                ) from None
            raise ValueError(
                f"{path}: writing Parquet needs pyarrow, which is installed but does not import: {e} "
                "(pip install 'simvis[parquet]' installs a pyarrow and numpy that fit), or write a .csv file"
            ) from None
        return "parquet"
    raise ValueError(f"{path}: the output must end in .csv or .parquet, got {suffix or 'no suffix'!r}")


def _typed(row: Mapping[str, Any], where: str) -> dict[str, Any]:
    missing = [c for c in COLUMNS if c not in row]
    if missing:
        raise ValueError(f"{where}: missing column(s) {missing}")
    out = {}
    for c in COLUMNS:
        v = row[c]
        try:
            if c in FLOAT_COLUMNS:
                out[c] = float("nan") if v in ("", None) else float(v)
            elif c in INT_COLUMNS:
                out[c] = int(v)
            else:
                out[c] = "" if v is None else str(v)
        except (TypeError, ValueError):
            raise ValueError(f"{where}, column {c!r}: {v!r} is not a {'number' if c in FLOAT_COLUMNS else 'integer'}") from None
    return out


def write_rows(path: str | os.PathLike, rows: Iterable[Mapping[str, Any]]) -> Path:
    """Write label rows to ``path`` (CSV or Parquet by suffix) atomically: a reader never sees half a file."""
    fmt = out_format(path)
    typed = [_typed(r, f"row {i}") for i, r in enumerate(rows)]
    if fmt == "csv":

        def write(f) -> None:
            w = csv.DictWriter(f, fieldnames=COLUMNS, lineterminator="\n")
            w.writeheader()
            for r in typed:
                w.writerow({k: (repr(v) if isinstance(v, float) and math.isfinite(v) else v) for k, v in r.items()})

        return write_atomic(path, write, mode="w")
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({c: [r[c] for r in typed] for c in COLUMNS})
    return write_atomic(path, lambda f: pq.write_table(table, f), mode="wb")


def read_rows(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Read label rows written by ``write_rows``; ``ValueError`` naming the file and line of a bad row."""
    fmt = out_format(path)
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: no such file")
    if fmt == "parquet":
        import pyarrow.parquet as pq

        cols = pq.read_table(p).to_pydict()
        n = len(next(iter(cols.values()), []))
        return [_typed({c: cols.get(c, [None] * n)[i] for c in COLUMNS}, f"{p}, row {i}") for i in range(n)]
    import io

    reader = csv.DictReader(io.StringIO(read_text_file(p, "label file"), newline=""))  # a binary file: named
    if reader.fieldnames is None or tuple(reader.fieldnames) != COLUMNS:
        raise ValueError(f"{p}, line 1: not a simvis label file (expected the header {','.join(COLUMNS)})")
    return [_typed(r, f"{p}, line {reader.line_num}") for r in reader]


def summary_table(rows: Sequence[Mapping[str, Any]], level_name: str, level_names: Mapping[int, str]) -> str:
    """A markdown table of simvis visibility against the dataset's own occlusion levels.

    One line per dataset level (``level_names``: level -> description, in display order): the number of
    objects, simvis visibility's mean, median and 10th / 90th percentiles, the share with visibility under 0.1,
    and the share of each simvis level 1-4.

    Examples
    --------
    >>> rows = [{"dataset_level": 0, "visibility": 1.0}, {"dataset_level": 2, "visibility": 0.0}]
    >>> print(summary_table(rows, "KITTI occluded", {0: "fully visible", 2: "largely occluded"}))
    | KITTI occluded | objects | mean vis | median | p10 | p90 | vis < 0.1 | L1 | L2 | L3 | L4 |
    |---|---|---|---|---|---|---|---|---|---|---|
    | 0 fully visible | 1 | 1.000 | 1.000 | 1.000 | 1.000 | 0 % | 0 % | 0 % | 0 % | 100 % |
    | 2 largely occluded | 1 | 0.000 | 0.000 | 0.000 | 0.000 | 100 % | 100 % | 0 % | 0 % | 0 % |
    | all | 2 | 0.500 | 0.500 | 0.100 | 0.900 | 50 % | 50 % | 0 % | 0 % | 50 % |
    """
    from simvis.occlusion import visibility_level

    head = f"| {level_name} | objects | mean vis | median | p10 | p90 | vis < 0.1 | L1 | L2 | L3 | L4 |"
    lines = [head, "|" + "---|" * 11]
    levels = np.array([int(r["dataset_level"]) for r in rows], dtype=np.int64)
    vis = np.array([float(r["visibility"]) for r in rows], dtype=np.float64)
    groups = [(f"{k} {name}", levels == k) for k, name in level_names.items()]
    other = ~np.isin(levels, list(level_names))
    if other.any():
        groups.append(("other", other))
    groups.append(("all", np.ones(len(rows), dtype=bool)))
    for label, sel in groups:
        v = vis[sel]
        if len(v) == 0:
            lines.append(f"| {label} | 0 |" + " - |" * 9)
            continue
        share = np.bincount(visibility_level(v), minlength=5)[1:] / len(v)
        p10, p50, p90 = np.percentile(v, [10, 50, 90])
        cells = [f"{v.mean():.3f}", f"{p50:.3f}", f"{p10:.3f}", f"{p90:.3f}", f"{np.mean(v < 0.1):.0%}"]
        cells += [f"{s:.0%}" for s in share]
        lines.append(f"| {label} | {len(v)} | " + " | ".join(cells).replace("%", " %") + " |")
    return "\n".join(lines)
