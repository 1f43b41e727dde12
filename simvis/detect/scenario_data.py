"""The mixed dataset's frames per scenario, and the detector's predictions on them, cached.

The data side of :mod:`simvis.detect.scenarios` (which scores them): :func:`load_split` reads a split's
``simvis.lidar_dataset`` shards reduced to ``FRAME_KEYS``, :func:`scenario_of` names a frame's scenario from its shard,
and :func:`cached_predictions` runs ``Detector.predict`` once per model file and dataset.
"""

from __future__ import annotations

import hashlib
import os
import pickle
from collections.abc import Mapping, Sequence
from pathlib import Path

from ..io import write_atomic
from .detector import Detector

#: The dataset frame keys the evaluation keeps (the rest of a shard's frame is dropped to save memory).
FRAME_KEYS = ("points", "boxes", "labels", "visibility", "num_points", "occluders", "sensor_height", "seed",
              "shard", "step")


def scenario_of(shard: str) -> str:
    """The scenario of a dataset frame from its shard's name: the part before ``_d``.

    Parameters
    ----------
    shard : the shard file name (``frame["shard"]``), as written by ``scripts/make_lidar_dataset.py``.

    Returns
    -------
    str : the scenario, e.g. the env id's name with a ``+parked<S>`` suffix for parked trucks.

    Examples
    --------
    >>> scenario_of("highway-fast-v0+parked25_d3_s200001.npz")
    'highway-fast-v0+parked25'
    >>> scenario_of("merge-v0_d2_s5.npz")
    'merge-v0'
    """
    return str(shard).split("_d")[0]


def load_split(root: str | os.PathLike, split: str, point_range: Sequence[float] | None = None,
               max_frames: int = 0, progress: bool = True) -> list[dict]:
    """The frames of ``<root>/<split>`` (``simvis.lidar_dataset`` shards), each reduced to ``FRAME_KEYS``.

    Parameters
    ----------
    root : the dataset directory (with ``train/``, ``val/``, ``test/``).
    split : the sub-directory to read.
    point_range : crop the points to the detector's grid (``DetectorConfig.point_range``) while loading.
    max_frames : stop after this many frames (0: all).
    progress : show a tqdm bar.

    Raises
    ------
    FileNotFoundError : naming the directory, if there is none.

    Examples
    --------
    >>> load_split("no/such/dataset", "val")
    Traceback (most recent call last):
    ...
    FileNotFoundError: no shards at no/such/dataset/val: make them with scripts/make_lidar_dataset.py (see docs/detector.md)
    """
    from ..lidar_dataset import load_shards

    d = Path(root) / split
    if not d.is_dir():
        raise FileNotFoundError(f"no shards at {d}: make them with scripts/make_lidar_dataset.py "
                                "(see docs/detector.md)")
    if max_frames < 0:
        raise ValueError(f"max_frames must be >= 0 (0: all), got {max_frames}")
    it = load_shards(d, point_range=point_range)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"loading {d}", leave=False)
    frames = []
    for f in it:
        frames.append({k: f[k] for k in FRAME_KEYS})
        if max_frames and len(frames) >= max_frames:
            break
    return frames


def frames_per_scenario(frames: Sequence[Mapping]) -> dict[str, int]:
    """How many frames each scenario has (:func:`scenario_of` their shards), sorted by scenario.

    >>> frames_per_scenario([{"shard": "merge-v0_d2_s1.npz"}, {"shard": "cutout-v0_d2_s3.npz"},
    ...                      {"shard": "merge-v0_d2_s2.npz"}])
    {'cutout-v0': 1, 'merge-v0': 2}
    """
    per: dict[str, int] = {}
    for f in frames:
        s = scenario_of(f["shard"])
        per[s] = per.get(s, 0) + 1
    return dict(sorted(per.items()))


def cached_predictions(det: Detector | None, model_path: str | os.PathLike, frames: Sequence[Mapping], split: str,
                       cache: str | os.PathLike, data: str | os.PathLike, progress: bool = True) -> list[dict]:
    """``det.predict`` on every frame's points (the head's visibility if it has one, else none), cached.

    The cache file is ``<cache>/<model stem>_<split>_<key>.pkl``, the key a hash of the model file's resolved
    path, size and modification time, the dataset's resolved path, the split and the number of frames: a
    retrained model or another dataset misses the cache, the same ones hit it. Written atomically.

    Parameters
    ----------
    det : the detector loaded from ``model_path``.
    model_path : its file (the cache key).
    frames : the frames (``points``).
    split, data : the split's name and the dataset root (the cache key).
    cache : the cache directory.
    progress : show a tqdm bar while predicting.

    Returns
    -------
    list of dict : one ``Detector.predict`` output per frame.

    Examples
    --------
    >>> import tempfile
    >>> import numpy as np
    >>> from simvis.detect import DetectorConfig
    >>> tmp = Path(tempfile.mkdtemp())
    >>> det = Detector(DetectorConfig())
    >>> _ = det.save(tmp / "m.pt")
    >>> frames = [{"points": np.array([[10.0, 0.0, 0.5], [10.2, 0.3, 0.9]], np.float32)}]
    >>> first = cached_predictions(det, tmp / "m.pt", frames, "val", tmp / "cache", tmp, progress=False)
    >>> again = cached_predictions(None, tmp / "m.pt", frames, "val", tmp / "cache", tmp)  # from the cache
    >>> sorted(first[0]) == sorted(again[0]), len(list((tmp / "cache").glob("m_val_*.pkl")))
    (True, 1)
    """
    path = Path(model_path)
    st = path.stat()
    key = hashlib.sha1(f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{Path(data).resolve()}|{split}|"
                       f"{len(frames)}".encode()).hexdigest()[:16]
    file = Path(cache) / f"{path.stem}_{split}_{key}.pkl"
    if file.is_file():
        with open(file, "rb") as fh:
            return pickle.load(fh)
    if det is None:
        raise ValueError(f"cached_predictions: no cache file {file} and no detector to predict with")
    mode = "head" if det.has_vis_head else "none"
    it = frames
    if progress:
        from tqdm import tqdm

        it = tqdm(frames, desc=f"{path.name} [{split}]", leave=False)
    out = [det.predict(f["points"], visibility=mode) for f in it]
    write_atomic(file, lambda fh: pickle.dump(out, fh, protocol=pickle.HIGHEST_PROTOCOL), mode="wb")
    return out
