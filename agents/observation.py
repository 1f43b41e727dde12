"""Decode highway-env's Kinematics observation back into metric objects, for the rule-based planners.

The planners see other road users *only* through the observation: whatever the env's perception dropped (hidden
vehicles under ``perception="occluded"``) does not exist for them. The decoding undoes the observation's
normalisation (``features_range``) and relative coordinates, using the observation type's own settings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

#: Footprint assumed for listed objects when the observation carries no ``length`` / ``width`` column (m).
DEFAULT_LENGTH = 5.0
DEFAULT_WIDTH = 2.0


@dataclass
class Perceived:
    """The other road users listed by one observation (ego row excluded), world frame.

    Shapes ``(K,)`` / ``(K, 2)`` for ``K`` listed objects: ``xy`` [m], ``vxy`` [m/s], ``heading`` [rad],
    ``length``, ``width`` [m], ``visibility`` (the observation's visibility column, 1.0 when the observation has
    none).
    """

    xy: NDArray[np.float64]
    vxy: NDArray[np.float64]
    heading: NDArray[np.float64]
    length: NDArray[np.float64]
    width: NDArray[np.float64]
    visibility: NDArray[np.float64]
    has_visibility: bool

    def __len__(self) -> int:
        return int(self.xy.shape[0])

    @property
    def speed(self) -> NDArray[np.float64]:
        return np.hypot(self.vxy[:, 0], self.vxy[:, 1])


def kinematics_settings(env) -> dict:
    """The decoding settings of ``env``'s (unwrapped) Kinematics observation type."""
    ot = env.unwrapped.observation_type
    features = list(getattr(ot, "features", []))
    for need in ("presence", "x", "y", "vx", "vy"):
        if need not in features:
            raise ValueError(
                f"the rule-based planners need the Kinematics feature {need!r}; observation features are {features}"
            )
    if getattr(ot, "visibility_feature", "off") != "off":
        features = features + ["visibility"]  # simvis's extra last column (envs.observation)
    return {
        "features": features,
        "normalize": bool(getattr(ot, "normalize", False)),
        "features_range": dict(getattr(ot, "features_range", None) or {}),
        "absolute": bool(getattr(ot, "absolute", False)),
    }


def decode(obs: NDArray, settings: dict, ego_xy: NDArray, ego_vxy: NDArray) -> Perceived:
    """Listed objects of one Kinematics observation ``obs`` (shape (N, F)) as metric world-frame arrays.

    ``ego_xy``, ``ego_vxy``: the ego's own position and velocity (the ego knows its own state), used to undo
    relative coordinates.
    """
    obs = np.asarray(obs, dtype=np.float64)
    feats = settings["features"]
    if obs.ndim != 2 or obs.shape[1] != len(feats):
        raise ValueError(f"observation shape {obs.shape} does not match the {len(feats)} features {feats}")
    col = {f: obs[1:, i] for i, f in enumerate(feats)}
    rows = col["presence"] > 0.5
    rng = settings["features_range"] if settings["normalize"] else {}

    def value(name: str) -> NDArray:
        v = col[name][rows]
        if name in rng:
            lo, hi = rng[name]
            v = lo + (v + 1.0) * 0.5 * (hi - lo)
        return v

    xy = np.stack([value("x"), value("y")], -1)
    vxy = np.stack([value("vx"), value("vy")], -1)
    if not settings["absolute"]:
        xy = xy + np.asarray(ego_xy, float)
        vxy = vxy + np.asarray(ego_vxy, float)
    if "cos_h" in col and "sin_h" in col:
        heading = np.arctan2(value("sin_h"), value("cos_h"))
    elif "heading" in col:
        heading = value("heading")
    else:
        speed = np.hypot(vxy[:, 0], vxy[:, 1])
        heading = np.where(speed > 0.5, np.arctan2(vxy[:, 1], vxy[:, 0]), 0.0)
    k = int(rows.sum())
    length = value("length") if "length" in col else np.full(k, DEFAULT_LENGTH)
    width = value("width") if "width" in col else np.full(k, DEFAULT_WIDTH)
    has_vis = "visibility" in col
    vis = np.clip(value("visibility"), 0.0, 1.0) if has_vis else np.ones(k)
    return Perceived(xy, vxy, heading, length, width, vis, has_vis)
