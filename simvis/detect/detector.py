"""``Detector``: the trained pillar detector behind one small API (load, save, predict)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from ..boxes import validate_boxes
from ..io import write_atomic
from .config import DetectorConfig
from .network import BEVDetectorNet, build_network

CHECKPOINT_FORMAT = "simvis-detector/1"


def validate_points(points: ArrayLike, name: str = "points") -> NDArray[np.float32]:
    """Check a point cloud: shape (P, 3) (extra columns are dropped), finite. Returns float32 (P, 3)."""
    try:
        p = np.asarray(points, dtype=np.float32)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot be read as an array of numbers ({exc})") from None
    if p.size == 0:
        return np.zeros((0, 3), np.float32)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"{name}: expected shape (P, 3) of x, y, z in metres, got {p.shape}")
    p = p[:, :3]
    bad = ~np.isfinite(p)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueError(f"{name} row {row}: column {'xyz'[col]!r} is {p[row, col]} (must be finite)")
    return np.ascontiguousarray(p)


class Detector:
    """Pillar detector with an optional visibility head.

    ``predict(points)`` returns ``boxes`` (K, 7) in the ``simvis.boxes`` convention (ego frame), ``labels`` (K,)
    indices into ``config.classes``, ``scores`` (K,) in (0, 1) and ``visibility`` (K,) in [0, 1].
    The visibility comes from the head when the model has one (the paper's prediction-stage workflow); a model
    trained without it computes ``simvis.visibility`` on its predicted boxes instead (the post-prediction workflow),
    unless ``visibility="none"``.

    See :meth:`predict` for an example.
    """

    def __init__(self, config: DetectorConfig | None = None, model: BEVDetectorNet | None = None,
                 meta: dict[str, Any] | None = None) -> None:
        self.config = config or DetectorConfig()
        self.model = model if model is not None else build_network(self.config)
        self.model.eval()
        self.meta: dict[str, Any] = dict(meta or {})

    # ---------------------------------------------------------------- persistence
    def state(self) -> dict[str, Any]:
        """The checkpoint dict: format tag, config (plain dict), weights and metadata."""
        return {
            "format": CHECKPOINT_FORMAT,
            "config": self.config.to_dict(),
            "state_dict": self.model.state_dict(),
            "meta": self.meta,
        }

    def save(self, path: str | os.PathLike) -> None:
        """Write the checkpoint atomically (temporary file in the same folder, then ``os.replace``)."""
        write_atomic(path, lambda f: torch.save(self.state(), f), mode="wb")

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> Detector:
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            fmt = state.get("format") if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"checkpoint: format {fmt!r} is not {CHECKPOINT_FORMAT!r}")
        config = DetectorConfig.from_dict(state["config"])
        model = build_network(config)
        model.load_state_dict(state["state_dict"])
        return cls(config, model, state.get("meta"))

    @classmethod
    def load(cls, path: str | os.PathLike, map_location: str = "cpu") -> Detector:
        """Load a checkpoint written by :meth:`save` (or by ``scripts/train_detector.py``)."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"checkpoint {str(path)!r}: no such file")
        state = torch.load(path, map_location=map_location, weights_only=True)
        if "detector" in state and "format" not in state:  # a training checkpoint
            state = state["detector"]
        return cls.from_state(state)

    # ---------------------------------------------------------------- inference
    @property
    def has_vis_head(self) -> bool:
        return self.config.vis_head

    def predict_batch(self, points: Sequence[ArrayLike], visibility: str = "auto") -> list[dict[str, NDArray]]:
        """:meth:`predict` for several frames at once (one forward pass)."""
        if visibility not in ("auto", "head", "algorithm", "none"):
            raise ValueError(f"visibility: {visibility!r} is not one of 'auto', 'head', 'algorithm', 'none'")
        if visibility == "head" and not self.has_vis_head:
            raise ValueError("visibility='head': this model was trained without the visibility head")
        clouds = [torch.from_numpy(validate_points(p, f"points[{i}]")) for i, p in enumerate(points)]
        skip = ("vis",) if self.has_vis_head and visibility in ("algorithm", "none") else ()
        self.model.eval()
        with torch.inference_mode():
            frames = self.model.detect(clouds, skip=skip)
        use_algo = visibility == "algorithm" or (visibility == "auto" and not self.has_vis_head)
        for f in frames:
            if use_algo:
                f["visibility"] = algorithm_visibility(f["boxes"], self.config.sensor_origin)
            elif visibility == "none":
                f.pop("visibility", None)
        return frames

    def predict(self, points: ArrayLike, visibility: str = "auto") -> dict[str, NDArray]:
        """Detect objects in one point cloud.

        Parameters
        ----------
        points : array_like
            (P, 3) lidar points ``x, y, z`` in metres, ego frame (extra columns are ignored).
        visibility : {"auto", "head", "algorithm", "none"}
            ``"auto"``: the head if present, else the algorithm; ``"algorithm"``: ``simvis.visibility`` on the
            predicted boxes; ``"none"``: no visibility key (skips the head).

        Returns
        -------
        dict
            ``boxes`` (K, 7) float64, ``labels`` (K,) int64, ``scores`` (K,) float64 and ``visibility`` (K,)
            float64, sorted by decreasing score.

        Examples
        --------
        A car 15 m ahead and a truck beside it, scanned by the simulated HDL-64E from the roof (1.8 m):

        >>> import numpy as np
        >>> from simvis.lidar import scan
        >>> scene = np.array([[15.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0], [25.0, 4.0, 1.9, 12.0, 2.5, 3.8, 0.0]])
        >>> points = scan(scene, origin=(0, 0, 1.8), rng=0).points
        >>> from simvis.data import detector_path
        >>> det = Detector.load(detector_path())     # the shipped model (package data: simvis/data/detector.pt)
        >>> out = det.predict(points)
        >>> keep = out["scores"] >= 0.3
        >>> sorted((det.config.classes[k], round(float(x))) for k, x in zip(out["labels"][keep], out["boxes"][keep, 0]))
        [('car', 15), ('truck', 25)]
        >>> bool(np.all(out["visibility"][keep] > 0.8))
        True
        """
        return self.predict_batch([points], visibility)[0]


def algorithm_visibility(boxes: NDArray[np.float64], origin: ArrayLike) -> NDArray[np.float64]:
    """Exact ``simvis.visibility`` of predicted boxes seen from ``origin``; a box containing the sensor (a
    detection on the ego itself) gets 0 and hides nothing (``contains_sensor="zero"``)."""
    from .. import visibility as exact_visibility

    b = validate_boxes(boxes, "predicted boxes")
    if len(b) == 0:
        return np.zeros(0)
    return np.asarray(exact_visibility(b, np.asarray(origin, dtype=np.float64), contains_sensor="zero"), float)
