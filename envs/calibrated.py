"""``perception="calibrated"``: a perception whose misses and errors grow as objects become less visible.

A real perception stack misses poorly visible objects more often, places them worse, and keeps tracks of what
it saw a moment ago. This mode reproduces that from a calibration table measured on the shipped lidar detector
(``simvis/data/perception_calibration.json``, package data, written by ``scripts/calibrate_perception.py``): per
visibility bin and range bin, the recall, the position and heading error, and the visibility head's error.
``perception_config["calibration"]`` selects another table: a name of :data:`NAMED_CALIBRATIONS` (``"mixed-v3"``:
the best pillar model on the mixed frames) or a file path; the default (None) is the shipped file.

At each observation, for every scene row within ``perception_range`` with true visibility ``v`` and ground
distance ``r``:

1. **Detection** with probability ``p(v, r)`` (the table's recall; 0 when ``v == 0``: no lidar point can hit a
   box nothing of which is visible).
2. **State noise** on a detection: position (each axis), heading and speed errors ``sigma(v, r) * z``, where
   ``z`` is a unit AR(1) process per object and channel with correlation time ``noise_correlation_s``
   (``z_t = rho z_{t-1} + sqrt(1 - rho^2) n_t``, ``rho = exp(-dt / tau)``): errors persist over frames as a
   tracker's do, rather than being drawn fresh each frame. Speed noise is ``speed_noise_gain`` (1/s) times the
   position sigma (the detector is single-frame; a tracker's velocity comes from positions). Sizes are true.
3. **Reported visibility** ``clip(v + bias(v, r) + sigma_vis(v, r) * z, 0, 1)``: the head's measured error.
4. **Track memory**: an object detected within the last ``track_memory_s`` seconds but missed now stays listed
   with a constant-velocity prediction from its last perceived state (so its error grows with the time since
   it was seen) and reported visibility 0 (no sensor evidence this frame).

All draws come from the episode's perception generator, in the order of the objects' simvis ids, a fixed
number per object and frame: the same reset seed gives the same misses and errors.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simvis.boxes import wrap_angle
from simvis.data import CALIBRATION_MIXED_V3, calibration_path, shipped_path

from .perception import Perception, PerceptionContext, is_registered, register_perception
from .scene import ego_to_world, velocity_to_ego, velocity_to_world, world_to_ego

#: The calibration shipped with simvis as package data (``scripts/calibrate_perception.py``).
SHIPPED_CALIBRATION = calibration_path()

#: Alternatives to the default, selected by name (``perception_config["calibration"] = "mixed-v3"``), each a file
#: shipped in simvis/data. They leave the default alone: the study's committed ``calibrated`` arms ran on it.
#: ``"mixed-v3"``: the 3000-step mixed pillar model (``models/detector_mixed_3k_w0.pt``, 76.0 mAP BEV) on the 1026
#: mixed test frames (docs/detector.md, "Perception calibration").
NAMED_CALIBRATIONS = {"mixed-v3": shipped_path(CALIBRATION_MIXED_V3)}

DEFAULTS = {
    "calibration": None,  # None: the shipped simvis/data/perception_calibration.json; or a name, or a file path
    "track_memory_s": 1.0,
    "noise_correlation_s": 1.0,
    "speed_noise_gain": 1.0,
}

#: Tables of the calibration file, each (n_visibility_bins, n_range_bins).
TABLES = ("recall", "position_sigma_m", "heading_sigma_rad", "visibility_sigma", "visibility_bias")

#: Noise channels per object: x, y, heading, speed, reported visibility.
_CHANNELS = 5


@dataclass(frozen=True)
class Calibration:
    """Per (visibility bin, range bin) error model of a perception stack; see the module docstring."""

    visibility_edges: np.ndarray
    range_edges_m: np.ndarray
    recall: np.ndarray
    position_sigma_m: np.ndarray
    heading_sigma_rad: np.ndarray
    visibility_sigma: np.ndarray
    visibility_bias: np.ndarray

    def bins(self, visibility: np.ndarray, distance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bin indices of each (visibility, distance); the last range bin is open to +inf."""
        nv, nr = self.recall.shape
        iv = np.clip(np.searchsorted(self.visibility_edges, visibility, side="right") - 1, 0, nv - 1)
        ir = np.clip(np.searchsorted(self.range_edges_m, distance, side="right") - 1, 0, nr - 1)
        return iv, ir


def _edges(data: Mapping, key: str, where: str) -> np.ndarray:
    e = np.asarray(data.get(key), dtype=np.float64) if key in data else None
    if e is None or e.ndim != 1 or len(e) < 2 or not np.isfinite(e).all() or (np.diff(e) <= 0).any():
        raise ValueError(f"{where}: {key!r} must be a strictly increasing list of >= 2 numbers, got {data.get(key)!r}")
    return e


def parse_calibration(data: object, where: str = "calibration") -> Calibration:
    """Check a calibration mapping (the JSON's content); ``ValueError`` naming the file and key."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}: expected a JSON object, got {type(data).__name__}")
    ve = _edges(data, "visibility_edges", where)
    re = _edges(data, "range_edges_m", where)
    shape = (len(ve) - 1, len(re) - 1)
    tables = {}
    for key in TABLES:
        if key not in data:
            raise ValueError(f"{where}: missing table {key!r}")
        try:
            t = np.asarray(data[key], dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: table {key!r} is not a numeric table") from None
        if t.shape != shape:
            raise ValueError(f"{where}: table {key!r} has shape {t.shape}, expected {shape} (visibility x range bins)")
        bad = ~np.isfinite(t)
        if key == "recall":
            bad |= (t < 0) | (t > 1)
        elif key != "visibility_bias":
            bad |= t < 0
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise ValueError(f"{where}: table {key!r} row {i} column {j} is {float(t[i, j])!r}")
        tables[key] = t
    return Calibration(ve, re, **tables)


@functools.lru_cache(maxsize=4)
def _load(path: str, mtime_ns: int) -> Calibration:
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except json.JSONDecodeError as exc:
        raise ValueError(f"calibration file {path!r}, line {exc.lineno}: not valid JSON ({exc.msg})") from None
    return parse_calibration(data, where=f"calibration file {path!r}")


def _valid_settings() -> str:
    return f"one of {sorted(NAMED_CALIBRATIONS)}, None (the shipped default) or a JSON file path"


def calibration_file(calibration: str | os.PathLike | None = None) -> Path:
    """The file a ``calibration`` setting selects: None the shipped default, a name of :data:`NAMED_CALIBRATIONS`
    its shipped file, anything else a file path (an unknown name or a missing file: ``ValueError``, one line).

    >>> calibration_file(None) == SHIPPED_CALIBRATION, calibration_file("mixed-v3").name
    (True, 'perception_calibration_mixed-v3.json')
    """
    if calibration is None:
        return SHIPPED_CALIBRATION
    if isinstance(calibration, str) and calibration in NAMED_CALIBRATIONS:
        return NAMED_CALIBRATIONS[calibration]
    p = Path(os.fspath(calibration))
    if p.is_file():
        return p
    if isinstance(calibration, str) and not p.suffix and len(p.parts) == 1:  # reads as a name, not a path
        raise ValueError(f"perception 'calibrated': no calibration named {calibration!r} ({_valid_settings()})")
    raise ValueError(
        f"perception 'calibrated': calibration file {str(p.resolve())!r} does not exist "
        f"(scripts/calibrate_perception.py writes it; the setting is {_valid_settings()})"
    )


def load_calibration(path: str | os.PathLike | None = None) -> Calibration:
    """The calibration a setting selects (:func:`calibration_file`: default the shipped one, or a name, or a
    file path), loaded once per (file, modification time)."""
    p = calibration_file(path).resolve()
    return _load(str(p), p.stat().st_mtime_ns)


def _check(cfg: Mapping) -> None:
    for key in ("track_memory_s", "noise_correlation_s", "speed_noise_gain"):
        v = cfg[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v < 0:
            raise ValueError(f"perception_config[{key!r}] = {v!r}: must be a number >= 0")
    c = cfg["calibration"]
    if c is not None and not isinstance(c, str | os.PathLike):
        raise ValueError(f"perception_config['calibration'] = {c!r}: must be {_valid_settings()}")
    load_calibration(c)


@dataclass
class _Track:
    z: np.ndarray  # (_CHANNELS,) AR(1) state
    last_seen: float = -np.inf  # time of the last detection
    xy: np.ndarray | None = None  # last perceived position, world frame (the ego moves)
    velocity: np.ndarray | None = None  # last perceived velocity, world frame
    heading: float = 0.0  # last perceived heading, world frame

    def copy(self) -> _Track:
        return _Track(self.z.copy(), self.last_seen, self.xy, self.velocity, self.heading)


def calibrated_perception(ctx: PerceptionContext) -> Perception:
    """The ``"calibrated"`` perception mode (see the module docstring)."""
    cfg = ctx.config
    cal = load_calibration(cfg["calibration"])
    mem = ctx.memory
    rng = ctx.rng if ctx.rng is not None else np.random.default_rng()
    # idempotent per step: the state may be rebuilt within one step (simvis_refresh); redo it from the state
    # and generator before this step instead of advancing twice
    if mem.get("time") != ctx.time:
        mem["before"] = (
            {k: t.copy() for k, t in mem.get("tracks", {}).items()},
            mem.get("last_time"),
            rng.bit_generator.state,
        )
        mem["time"] = ctx.time
    saved, last, rng_state = mem["before"]
    tracks = {k: t.copy() for k, t in saved.items()}
    rng.bit_generator.state = rng_state
    boxes = ctx.scene.boxes
    n = len(boxes)
    vel = np.zeros((n, 2)) if ctx.velocity is None else ctx.velocity
    vis = ctx.visibility
    dist = np.hypot(boxes[:, 0], boxes[:, 1])
    iv, ir = cal.bins(vis, dist)
    p_detect = np.where(vis > 0, cal.recall[iv, ir], 0.0)
    dt = ctx.dt if last is None else max(ctx.time - last, 0.0)
    tau = float(cfg["noise_correlation_s"])
    rho = float(np.exp(-dt / tau)) if tau > 0 else 0.0
    env = ctx.env

    order = np.argsort(ctx.scene.ids, kind="stable")
    u = np.empty(n)
    noise = np.empty((n, _CHANNELS))
    fresh = np.empty((n, _CHANNELS))
    for k in order:  # a fixed number of draws per object, in id order: reproducible whatever the branch
        u[k] = rng.random()
        noise[k] = rng.standard_normal(_CHANNELS)
        fresh[k] = rng.standard_normal(_CHANNELS)

    listed = np.zeros(n, dtype=bool)
    out_boxes = boxes.copy()
    out_vel = vel.copy()
    out_vis = np.zeros(n)
    seen_ids = set()
    memory_s = float(cfg["track_memory_s"])
    for k in range(n):
        oid = int(ctx.scene.ids[k])
        seen_ids.add(oid)
        track = tracks.get(oid)
        if track is None:
            track = tracks[oid] = _Track(z=fresh[k].copy())
        else:
            track.z = rho * track.z + np.sqrt(1.0 - rho * rho) * noise[k]
        if not ctx.in_range[k]:
            continue
        a, b = iv[k], ir[k]
        if u[k] < p_detect[k]:
            sp = cal.position_sigma_m[a, b]
            z = track.z
            out_boxes[k, 0] += sp * z[0]
            out_boxes[k, 1] += sp * z[1]
            out_boxes[k, 6] += cal.heading_sigma_rad[a, b] * z[2]
            speed = np.hypot(*vel[k])
            if speed > 0:
                out_vel[k] = vel[k] * (speed + cfg["speed_noise_gain"] * sp * z[3]) / speed
            out_vis[k] = np.clip(vis[k] + cal.visibility_bias[a, b] + cal.visibility_sigma[a, b] * z[4], 0.0, 1.0)
            listed[k] = True
            track.last_seen = ctx.time
            xy_w, h_w = ego_to_world(env, out_boxes[k, :2], out_boxes[k, 6:7])
            track.xy, track.heading = xy_w[0], float(h_w[0])
            track.velocity = velocity_to_world(env, out_vel[k])[0]
        elif track.xy is not None and ctx.time - track.last_seen <= memory_s + 1e-9:
            age = ctx.time - track.last_seen
            xy_e, h_e = world_to_ego(env, track.xy + track.velocity * age, [track.heading])  # constant velocity
            out_boxes[k, :2], out_boxes[k, 6] = xy_e[0], h_e[0]
            out_vel[k] = velocity_to_ego(env, track.velocity)[0]
            out_vis[k] = 0.0
            listed[k] = True
    mem["tracks"] = {k: t for k, t in tracks.items() if k in seen_ids}
    mem["last_time"] = ctx.time
    out_boxes[:, 6] = wrap_angle(out_boxes[:, 6])
    return Perception(listed=listed, visibility=out_vis, boxes=out_boxes, velocity=out_vel)


if not is_registered("calibrated"):
    register_perception("calibrated", calibrated_perception, defaults=DEFAULTS, validate=_check)
