"""Static occluders: boxes that block the ego's sight and are drawn, but are never tracked objects.

They are kept out of highway-env's ``road.objects`` (which Kinematics would list as rows) and stored on the env
as boxes ``[x, y, z, dx, dy, dz, heading]`` in *highway-env's world frame* (its ``y`` and heading as highway-env
uses them; see ``envs.scene`` for the conversion to the ego frame). They stand off the road, so nothing drives
into them.

* ``buildings`` -- one block on each corner of ``simvis/intersection-v0`` (default there).
* ``parked_truck_spacing`` -- trucks parked on the shoulder of highway / merge every ~spacing metres
  (right shoulder on the highway, left shoulder on the merge, whose right side has the on-ramp). 0 = none.
* ``boxes`` -- any extra boxes, world frame.
"""

from __future__ import annotations

import numpy as np
from highway_env.road.lane import AbstractLane
from highway_env.vehicle.kinematics import Vehicle

from simvis.boxes import validate_boxes
from simvis.classes import TRUCK_SIZE

#: Corner buildings: inner corner at (SETBACK, SETBACK) from the intersection centre, square, metres.
BUILDING_SETBACK = 8.0
BUILDING_SIZE = 20.0
BUILDING_HEIGHT = 10.0

#: Parked trucks: size (length, width, height) and clearance from the lane edge, metres.
PARKED_TRUCK_SIZE = TRUCK_SIZE
SHOULDER_CLEARANCE = 0.5

DEFAULT_OCCLUDERS = {"buildings": False, "parked_truck_spacing": 0.0, "boxes": []}


def parse_occluders(value: object, defaults: dict, env_kind: str, key: str = "occluders") -> dict:
    """Validate the ``occluders`` config value; a dict is merged over the env's defaults, None/False = none."""
    if value is None or value is False:
        return {"buildings": False, "parked_truck_spacing": 0.0, "boxes": np.zeros((0, 7))}
    if not isinstance(value, dict):
        raise ValueError(
            f"config key {key!r}: expected a dict with keys {sorted(DEFAULT_OCCLUDERS)} or None, got {value!r}"
        )
    unknown = set(value) - set(DEFAULT_OCCLUDERS)
    if unknown:
        raise ValueError(f"config key {key!r}: unknown field(s) {sorted(unknown)}; known: {sorted(DEFAULT_OCCLUDERS)}")
    merged = {**defaults, **value}
    if not isinstance(merged["buildings"], bool):
        raise ValueError(f"config key {key!r}, field 'buildings': expected a bool, got {merged['buildings']!r}")
    if merged["buildings"] and env_kind != "intersection":
        raise ValueError(f"config key {key!r}, field 'buildings': corner buildings exist only at the intersection")
    spacing = merged["parked_truck_spacing"]
    if (
        not isinstance(spacing, (int, float, np.integer, np.floating))
        or isinstance(spacing, bool)
        or not np.isfinite(spacing)
        or spacing < 0
        or 0 < spacing < PARKED_TRUCK_SIZE[0] + 2
    ):
        raise ValueError(
            f"config key {key!r}, field 'parked_truck_spacing': expected 0 (none) or a spacing >= "
            f"{PARKED_TRUCK_SIZE[0] + 2} m, got {spacing!r}"
        )
    if spacing > 0 and env_kind not in ("highway", "merge"):
        raise ValueError(f"config key {key!r}, field 'parked_truck_spacing': parked trucks exist only on highway/merge")
    boxes = validate_boxes(merged["boxes"], name=f"config key {key!r}, field 'boxes'")
    return {"buildings": merged["buildings"], "parked_truck_spacing": float(spacing), "boxes": boxes}


def corner_buildings() -> np.ndarray:
    """Four buildings, one per corner of highway-env's intersection (centred on the world origin), (4, 7)."""
    c = BUILDING_SETBACK + BUILDING_SIZE / 2
    return np.array(
        [[sx * c, sy * c, BUILDING_HEIGHT / 2, BUILDING_SIZE, BUILDING_SIZE, BUILDING_HEIGHT, 0.0]
         for sx in (-1, 1) for sy in (-1, 1)]
    )


def parked_trucks(y: float, x_start: float, x_end: float, spacing: float, rng: np.random.Generator) -> np.ndarray:
    """Trucks parked along ``y`` (world frame) from ``x_start`` to ``x_end``, about ``spacing`` m apart, (M, 7)."""
    length, width, height = PARKED_TRUCK_SIZE
    xs = []
    x = x_start + rng.uniform(0, spacing)
    while x < x_end:
        xs.append(x)
        x += spacing * rng.uniform(0.7, 1.3)
    out = np.zeros((len(xs), 7))
    out[:, 0] = xs
    out[:, 1] = y
    out[:, 2] = height / 2
    out[:, 3:6] = (length, width, height)
    return out


def build_occluders(env, spec: dict, env_kind: str, rng: np.random.Generator) -> np.ndarray:
    """All static occluders of a freshly reset env, world frame, (M, 7)."""
    parts = [spec["boxes"]]
    if spec["buildings"]:
        parts.append(corner_buildings())
    spacing = spec["parked_truck_spacing"]
    if spacing > 0:
        half_lane = AbstractLane.DEFAULT_WIDTH / 2
        offset = half_lane + SHOULDER_CLEARANCE + PARKED_TRUCK_SIZE[1] / 2
        if env_kind == "highway":
            lanes = env.config["lanes_count"]
            y = (lanes - 1) * AbstractLane.DEFAULT_WIDTH + offset
            x0 = float(env.vehicle.position[0]) - 60.0
            x1 = float(env.vehicle.position[0]) + float(env.config["duration"]) * Vehicle.MAX_SPEED
        else:  # merge: the main road's lanes are at y = 0 and 4; the on-ramp joins from +y
            y = -offset
            x0, x1 = 0.0, 460.0
        parts.append(parked_trucks(y, x0, x1, spacing, rng))
    return np.concatenate(parts, axis=0) if parts else np.zeros((0, 7))
