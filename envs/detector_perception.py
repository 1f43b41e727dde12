"""``perception="detector"``: the prediction-stage path in the loop.

Every observation: a simulated lidar scan of the scene (``simvis.lidar.scan``, occluders included), the pillar
detector (``simvis.detect.Detector``), and its boxes and predicted visibility become what the ego perceives.
highway-env's Kinematics observation describes real vehicles, so each detection (score at least
``score_threshold``, by decreasing score) is matched to the nearest not yet matched scene object within
``match_distance`` metres (centre distance in the ground plane) and within ``perception_range``: that object is
listed, with the detector's visibility in the observation's ``visibility`` column. Objects nobody detected are
not listed (a miss); detections that match no object are dropped (Kinematics has no row for a ghost).

Usage::

    import envs, envs.detector_perception  # registers the mode
    env = gym.make("simvis/highway-v0", config={
        "perception": "detector",
        "perception_config": {"checkpoint": "my_detector.pt"},  # or leave it out: the shipped model
    })

``perception_config`` keys (defaults in ``DEFAULTS``):

* ``checkpoint`` -- path of a ``Detector.save`` / ``scripts/train_detector.py`` checkpoint (default: the shipped
  ``simvis/data/detector.pt``, package data);
* ``score_threshold`` -- minimum detection score (0.3);
* ``match_distance`` -- metres (2.0);
* ``pattern`` -- a ``simvis.lidar.PATTERNS`` key (``"hdl64e"``);
* ``noise`` -- apply the pattern's range noise and drop (True);
* ``visibility`` -- the detector's ``predict(visibility=...)``: ``"auto"`` (its head if it has one, else
  ``simvis.visibility`` on the predicted boxes), ``"head"`` or ``"algorithm"``;
* ``seed`` -- mixed with the episode's reset seed and the step into the lidar noise seed (0).

The lidar noise is reproducible: ``reset(seed=s)`` replays the same scans. The detector is loaded once per
checkpoint file (cached by path and modification time).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from simvis.boxes import contains_origin
from simvis.data import detector_path

from .perception import Perception, PerceptionContext, is_registered, register_perception

#: The trained default model shipped with simvis as package data (``scripts/train_detector.py --export``).
SHIPPED_MODEL = detector_path()

DEFAULTS = {
    "checkpoint": None,  # None: the shipped model
    "score_threshold": 0.3,
    "match_distance": 2.0,
    "pattern": "hdl64e",
    "noise": True,
    "visibility": "auto",
    "seed": 0,
}


@functools.lru_cache(maxsize=4)
def _load_detector(path: str, mtime_ns: int):
    from simvis.detect import Detector

    return Detector.load(path)


def load_detector(checkpoint) -> object:
    """The detector of a checkpoint path, loaded once per (path, modification time)."""
    if checkpoint is None:
        if not SHIPPED_MODEL.is_file():
            raise ValueError(
                "perception 'detector': no perception_config['checkpoint'] given and the shipped model "
                f"{str(SHIPPED_MODEL)!r} is missing (train one with scripts/train_detector.py --export)"
            )
        checkpoint = SHIPPED_MODEL
    path = Path(os.fspath(checkpoint)).resolve()
    if not path.is_file():
        raise ValueError(f"perception 'detector': checkpoint {str(path)!r}: no such file")
    return _load_detector(str(path), path.stat().st_mtime_ns)


def match_detection_index(
    det_boxes: np.ndarray,
    det_scores: np.ndarray,
    scene_boxes: np.ndarray,
    candidates: np.ndarray,
    *,
    score_threshold: float,
    match_distance: float,
) -> np.ndarray:
    """Greedy matching of detections to scene rows by BEV centre distance, highest score first.

    Returns (N,) int64: for each scene row, the index of the detection matched to it, -1 if none. Only rows with
    ``candidates`` True can be matched; detections scoring below ``score_threshold`` are ignored.
    """
    n = len(scene_boxes)
    match = np.full(n, -1, dtype=np.int64)
    keep = np.flatnonzero(np.asarray(det_scores) >= score_threshold)
    if len(keep) == 0 or n == 0:
        return match
    keep = keep[np.argsort(-np.asarray(det_scores)[keep], kind="stable")]
    d = np.hypot(
        np.asarray(det_boxes)[keep, None, 0] - scene_boxes[None, :, 0],
        np.asarray(det_boxes)[keep, None, 1] - scene_boxes[None, :, 1],
    )
    d[:, ~np.asarray(candidates, dtype=bool)] = np.inf
    for k, row in enumerate(d):
        row = np.where(match >= 0, np.inf, row)
        j = int(np.argmin(row))
        if row[j] <= match_distance:
            match[j] = keep[k]
    return match


def match_detections(
    det_boxes: np.ndarray,
    det_scores: np.ndarray,
    det_visibility: np.ndarray,
    scene_boxes: np.ndarray,
    candidates: np.ndarray,
    *,
    score_threshold: float,
    match_distance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`match_detection_index` as ``listed`` (N,) bool and ``visibility`` (N,) float64 (the matched
    detection's, clipped to [0, 1]; 0 for rows not listed)."""
    match = match_detection_index(
        det_boxes, det_scores, scene_boxes, candidates, score_threshold=score_threshold, match_distance=match_distance
    )
    listed = match >= 0
    vis = np.zeros(len(scene_boxes))
    vis[listed] = np.clip(np.asarray(det_visibility, dtype=np.float64)[match[listed]], 0.0, 1.0)
    return listed, vis


def _check(cfg) -> None:
    from simvis.lidar import PATTERNS

    for key in ("score_threshold", "match_distance"):
        v = cfg[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v < 0:
            raise ValueError(f"perception_config[{key!r}] = {v!r}: must be a number >= 0")
    if cfg["pattern"] not in PATTERNS:
        raise ValueError(f"perception_config['pattern'] = {cfg['pattern']!r}: not one of {sorted(PATTERNS)}")
    if cfg["visibility"] not in ("auto", "head", "algorithm"):
        raise ValueError(
            f"perception_config['visibility'] = {cfg['visibility']!r}: not one of 'auto', 'head', 'algorithm'"
        )
    if not isinstance(cfg["noise"], bool):
        raise ValueError(f"perception_config['noise'] = {cfg['noise']!r}: must be True or False")
    if isinstance(cfg["seed"], bool) or not isinstance(cfg["seed"], int) or cfg["seed"] < 0:
        raise ValueError(f"perception_config['seed'] = {cfg['seed']!r}: must be an integer >= 0")


def detector_perception(ctx: PerceptionContext) -> Perception:
    """The ``"detector"`` perception mode (see the module docstring)."""
    from simvis.lidar import PATTERNS, scan

    cfg = ctx.config
    det = load_detector(cfg["checkpoint"])
    boxes = ctx.scene.boxes
    occ = ctx.scene.occluders
    origin = np.asarray(ctx.origin, dtype=np.float64)
    # a box containing the sensor (a crash) cannot be scanned from inside: left out of the scan (the core's test)
    scanned = ~contains_origin(boxes, origin) if len(boxes) else np.zeros(0, dtype=bool)
    occ = occ[~contains_origin(occ, origin)] if len(occ) else occ
    env = ctx.env
    episode_seed = int(getattr(env, "np_random_seed", 0) or 0) & 0xFFFFFFFF
    tick = int(round(float(getattr(env, "time", 0.0)) * 1000))
    rng = np.random.default_rng([int(cfg["seed"]), episode_seed, tick])
    pattern = PATTERNS[cfg["pattern"]]
    kw = {} if cfg["noise"] else {"noise_std": 0.0, "drop_prob": 0.0}
    s = scan(boxes[scanned], origin, occluders=occ, pattern=pattern, rng=rng, **kw)
    out = det.predict(s.points, visibility=cfg["visibility"])
    match = match_detection_index(
        out["boxes"],
        out["scores"],
        boxes,
        ctx.in_range & scanned,
        score_threshold=float(cfg["score_threshold"]),
        match_distance=float(cfg["match_distance"]),
    )
    listed = match >= 0
    vis = np.zeros(len(boxes))
    vis[listed] = np.clip(np.asarray(out["visibility"], dtype=np.float64)[match[listed]], 0.0, 1.0)
    perceived = boxes.copy()
    perceived[listed] = np.asarray(out["boxes"], dtype=np.float64)[match[listed]]  # the detector's own boxes
    # the detector is single-frame: it has no velocity; the true one stands in (a tracker's job)
    return Perception(listed=listed, visibility=vis, boxes=perceived)


if not is_registered("detector"):
    register_perception("detector", detector_perception, defaults=DEFAULTS, validate=_check)
