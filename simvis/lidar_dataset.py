"""Lidar dataset shards: frames of lidar points, boxes with class, and exact visibility labels.

A shard is one compressed ``.npz`` file holding the frames of one episode (see docs/lidar.md for the keys).
Write with :func:`write_shard` (atomic), read with :func:`load_shard` / :func:`load_shards`. A frame is a dict:

* ``points`` (P, 3) float32, ego frame, metres; ``intensity`` (P,) float32 in [0, 1];
  ``point_box`` (P,) int64, index into the frame's boxes, -1 for the ground or an occluder;
* ``boxes`` (N, 7) float32 ``[x, y, z, dx, dy, dz, heading]``; ``labels`` (N,) int64 into ``CLASS_NAMES``;
  ``visibility`` (N,) float32; ``ids`` (N,) int64; ``num_points`` (N,) int64 lidar points on each box;
* ``occluders`` (M, 7) float32; ``sensor_height`` float; ``env``, ``seed``, ``step``, ``shard``.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from simvis.boxes import validate_boxes
from simvis.classes import CLASS_NAMES, class_index  # re-exported: the classes of the dataset
from simvis.io import write_atomic

__all__ = [
    "CLASS_NAMES",
    "FORMAT_VERSION",
    "POINT_SCALE",
    "class_index",
    "make_frame",
    "write_shard",
    "load_shard",
    "load_shards",
    "shard_paths",
]

FORMAT_VERSION = 1
#: Metres per unit of the stored int16 point coordinates (5 mm; covers +-163 m).
POINT_SCALE = 0.005
_MAX_COORD = 32767 * POINT_SCALE


def make_frame(
    boxes: ArrayLike,
    labels: ArrayLike,
    *,
    sensor_height: float = 1.8,
    occluders: ArrayLike | None = None,
    ids: ArrayLike | None = None,
    pattern=None,
    rng: np.random.Generator | int | None = None,
    visibility: ArrayLike | None = None,
) -> dict[str, Any]:
    """One frame: a lidar scan of the scene and its labels.

    Parameters
    ----------
    boxes : (N, 7) boxes in the ego frame; labels : (N,) class indices into ``CLASS_NAMES``.
    sensor_height : metres; the sensor is at ``(0, 0, sensor_height)``.
    occluders : (M, 7) static boxes that block rays and sight but are not objects.
    ids : (N,) object ids (default ``arange(N)``).
    pattern : a ``simvis.lidar.BeamPattern`` (default ``HDL64E``, with its noise and drop).
    rng : seed or Generator of the lidar noise and drop.
    visibility : (N,) labels; default ``simvis.visibility(boxes, origin, ordering="depth", occluders=...)``.
    """
    from simvis import lidar

    b = validate_boxes(boxes, "boxes")
    occ = validate_boxes([] if occluders is None else occluders, "occluders")
    lab = np.asarray(labels, dtype=np.int64).reshape(-1)
    if lab.shape != (len(b),):
        raise ValueError(f"labels: expected shape ({len(b)},) (one per box), got {lab.shape}")
    bad = (lab < 0) | (lab >= len(CLASS_NAMES))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"labels[{i}] = {lab[i]}: must index CLASS_NAMES {CLASS_NAMES}")
    idv = np.arange(len(b), dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64).reshape(-1)
    if idv.shape != (len(b),):
        raise ValueError(f"ids: expected shape ({len(b)},), got {idv.shape}")
    origin = np.array([0.0, 0.0, float(sensor_height)])
    if visibility is None:
        import simvis

        vis = np.asarray(simvis.visibility(b, origin, ordering="depth", occluders=occ), dtype=np.float64)
    else:
        vis = np.asarray(visibility, dtype=np.float64).reshape(-1)
        if vis.shape != (len(b),):
            raise ValueError(f"visibility: expected shape ({len(b)},), got {vis.shape}")
    badv = ~np.isfinite(vis) | (vis < 0) | (vis > 1)
    if badv.any():
        i = int(np.flatnonzero(badv)[0])
        raise ValueError(f"visibility[{i}] = {vis[i]}: must be in [0, 1]")
    s = lidar.scan(b, origin, occluders=occ, pattern=lidar.HDL64E if pattern is None else pattern, rng=rng)
    return {
        "points": s.points,
        "intensity": s.intensity,
        "point_box": s.box_index.astype(np.int64),
        "boxes": b.astype(np.float32),
        "labels": lab,
        "visibility": vis.astype(np.float32),
        "ids": idv,
        "num_points": np.bincount(s.box_index[s.box_index >= 0], minlength=len(b)).astype(np.int64),
        "occluders": occ.astype(np.float32),
        "sensor_height": float(sensor_height),
    }


def _offsets(counts: Sequence[int]) -> NDArray[np.int64]:
    return np.concatenate([[0], np.cumsum(counts, dtype=np.int64)]).astype(np.int64)


def write_shard(
    path: str | os.PathLike,
    frames: Sequence[Mapping[str, Any]],
    meta: Mapping[str, Any] | None = None,
    *,
    steps: Sequence[int] | None = None,
    compresslevel: int = 1,
) -> Path:
    """Pack ``frames`` (dicts as made by :func:`make_frame`) into one compressed ``.npz`` shard, atomically.

    ``meta`` (JSON-serialisable) is stored with the format version; ``steps`` are the frames' env steps
    (default ``0..F-1``). ``compresslevel`` is zlib's (1 fast ... 9 small).
    """
    if len(frames) == 0:
        raise ValueError("frames: a shard needs at least one frame")
    required = ("points", "intensity", "point_box", "boxes", "labels", "visibility", "ids", "occluders")
    for f, fr in enumerate(frames):
        missing = [k for k in required if k not in fr]
        if missing:
            raise ValueError(f"frames[{f}]: missing key(s) {missing}")
        pts = np.asarray(fr["points"])
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"frames[{f}]['points']: expected shape (P, 3), got {pts.shape}")
        if len(pts) and not (np.isfinite(pts).all() and np.abs(pts).max() <= _MAX_COORD):
            raise ValueError(
                f"frames[{f}]['points']: coordinates must be finite and within +-{_MAX_COORD:.0f} m"
            )
        for k in ("intensity", "point_box"):
            if np.asarray(fr[k]).shape != (len(pts),):
                raise ValueError(f"frames[{f}][{k!r}]: expected shape ({len(pts)},), got {np.shape(fr[k])}")
        n = len(validate_boxes(fr["boxes"], f"frames[{f}]['boxes']"))
        validate_boxes(fr["occluders"], f"frames[{f}]['occluders']")
        for k in ("labels", "visibility", "ids"):
            if np.asarray(fr[k]).shape != (n,):
                raise ValueError(f"frames[{f}][{k!r}]: expected shape ({n},), got {np.shape(fr[k])}")
    steps_arr = np.arange(len(frames)) if steps is None else np.asarray(steps)
    if steps_arr.shape != (len(frames),):
        raise ValueError(f"steps: expected shape ({len(frames)},), got {steps_arr.shape}")
    cat = np.concatenate
    arrays = {
        "points_q": cat([np.rint(np.asarray(fr["points"]) / POINT_SCALE) for fr in frames]).astype(np.int16),
        "point_scale": np.float32(POINT_SCALE),
        "intensity": np.rint(np.clip(cat([np.asarray(fr["intensity"]) for fr in frames]), 0, 1) * 255).astype(
            np.uint8
        ),
        "point_box": cat([np.asarray(fr["point_box"]) for fr in frames]).astype(np.int16),
        "point_offsets": _offsets([len(fr["points"]) for fr in frames]),
        "boxes": cat([np.asarray(fr["boxes"], dtype=np.float32).reshape(-1, 7) for fr in frames]),
        "labels": cat([np.asarray(fr["labels"]) for fr in frames]).astype(np.int8),
        "visibility": cat([np.asarray(fr["visibility"]) for fr in frames]).astype(np.float32),
        "ids": cat([np.asarray(fr["ids"]) for fr in frames]).astype(np.int64),
        "box_offsets": _offsets([len(np.asarray(fr["labels"])) for fr in frames]),
        "occluders": cat([np.asarray(fr["occluders"], dtype=np.float32).reshape(-1, 7) for fr in frames]),
        "occluder_offsets": _offsets([len(np.asarray(fr["occluders"]).reshape(-1, 7)) for fr in frames]),
        "steps": steps_arr.astype(np.int32),
        "sensor_height": np.array([float(fr.get("sensor_height", 1.8)) for fr in frames], dtype=np.float32),
        "meta": np.array(json.dumps({"format_version": FORMAT_VERSION, **dict(meta or {})})),
    }

    def write(f) -> None:
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=compresslevel) as z:
            for key, arr in arrays.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asanyarray(arr), allow_pickle=False)
                z.writestr(f"{key}.npy", buf.getvalue())

    return write_atomic(path, write, mode="wb")


def _check_range(point_range) -> NDArray[np.float32] | None:
    if point_range is None:
        return None
    try:
        r = np.asarray(point_range, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"point_range: not numbers ({exc})") from None
    if r.shape != (6,) or not np.isfinite(r).all() or not (r[:3] < r[3:]).all():
        raise ValueError(
            f"point_range: expected (x_min, y_min, z_min, x_max, y_max, z_max) with min < max, got {point_range!r}"
        )
    return r.astype(np.float32)


def load_shard(
    path: str | os.PathLike, *, point_range: Sequence[float] | None = None
) -> list[dict[str, Any]]:
    """The frames of one shard, as dicts (see the module docstring).

    ``point_range`` = (x_min, y_min, z_min, x_max, y_max, z_max) keeps only the points inside it (less memory);
    ``num_points`` still counts every point of the scan on each box.
    """
    crop = _check_range(point_range)
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a readable lidar shard ({exc})") from None
    with z:
        if "meta" not in z.files:
            raise ValueError(f"{path}: not a lidar shard (no 'meta')")
        meta = json.loads(str(z["meta"]))
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"{path}: format version {meta.get('format_version')}, this code reads {FORMAT_VERSION}"
            )
        d = {k: z[k] for k in z.files if k != "meta"}
    po, bo, oo = d["point_offsets"], d["box_offsets"], d["occluder_offsets"]
    points = d["points_q"].astype(np.float32) * np.float32(d["point_scale"])
    intensity = d["intensity"].astype(np.float32) / np.float32(255)
    frames = []
    for f in range(len(d["steps"])):
        p0, p1, b0, b1 = po[f], po[f + 1], bo[f], bo[f + 1]
        pb = d["point_box"][p0:p1].astype(np.int64)
        n = int(b1 - b0)
        num_points = np.bincount(pb[pb >= 0], minlength=n).astype(np.int64)
        pts, inten = points[p0:p1], intensity[p0:p1]
        if crop is not None:
            inside = ((pts >= crop[:3]) & (pts < crop[3:])).all(1)
            pts, inten, pb = pts[inside], inten[inside], pb[inside]
        frames.append(
            {
                "points": pts,
                "intensity": inten,
                "point_box": pb,
                "boxes": d["boxes"][b0:b1],
                "labels": d["labels"][b0:b1].astype(np.int64),
                "visibility": d["visibility"][b0:b1],
                "ids": d["ids"][b0:b1],
                "num_points": num_points,
                "occluders": d["occluders"][oo[f] : oo[f + 1]],
                "sensor_height": float(d["sensor_height"][f]),
                "env": meta.get("env"),
                "seed": meta.get("seed"),
                "step": int(d["steps"][f]),
                "shard": path.name,
            }
        )
    return frames


def shard_paths(source: str | os.PathLike | Iterable[str | os.PathLike]) -> list[Path]:
    """Shard files of a directory (sorted), or the given list of paths."""
    if isinstance(source, str | os.PathLike):
        p = Path(source)
        if p.is_dir():
            return sorted(q for q in p.glob("*.npz") if not q.name.startswith("."))
        if p.is_file():
            return [p]
        raise ValueError(f"{p}: no such shard or directory (make it with scripts/make_lidar_dataset.py)")
    return [Path(q) for q in source]


def load_shards(
    source: str | os.PathLike | Iterable[str | os.PathLike],
    *,
    shuffle: bool = False,
    rng: np.random.Generator | int | None = None,
    point_range: Sequence[float] | None = None,
) -> Iterator[dict[str, Any]]:
    """Iterate over the frames of a directory of shards (or a list of shard paths), one shard in memory at a
    time. ``shuffle`` shuffles the shard order and the frames within each shard with ``rng``;
    ``point_range`` crops the points as in :func:`load_shard`."""
    _check_range(point_range)
    paths = shard_paths(source)
    gen = np.random.default_rng(rng) if shuffle else None
    if gen is not None:
        paths = [paths[i] for i in gen.permutation(len(paths))]
    for p in paths:
        frames = load_shard(p, point_range=point_range)
        order = gen.permutation(len(frames)) if gen is not None else range(len(frames))
        for i in order:
            yield frames[i]
