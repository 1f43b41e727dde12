"""Vehicles with a class and their own 3D size; an IDM whose gap counts the real lengths.

highway-env's vehicles are all 5 x 2 m and have no height. simvis gives each vehicle a class (``car``,
``truck``, ``motorcycle``, or any name in ``vehicle_mix``) and sets ``LENGTH``, ``WIDTH`` and ``diagonal`` *per
instance* (the maintainer's advice, highway-env issue #490), so collisions, the bicycle model and rendering use
the real footprint. What simvis knows of a road object beyond highway-env -- its episode id, class and height --
lives in a side table keyed by the object (:func:`tag_of`, :func:`simvis_id`, :func:`simvis_class`,
:func:`simvis_height`), never as attributes stamped onto highway-env's objects.

IDM's jam distance in highway-env (``DISTANCE_WANTED = 5 + 5``) assumes two 5 m vehicles (it is a centre to
centre gap); :class:`LengthAwareIDMVehicle` replaces the 5 m by the mean length of the actual pair, so a car
behind a 12 m truck keeps the same bumper-to-bumper jam gap as behind a car. For two 5 m vehicles it is exactly
highway-env's IDM.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from simvis.classes import DEFAULT_VEHICLE_SIZE, vehicle_mix

from .checks import is_number, parse_range

#: Height given to vehicles when no mix is used (highway-env's 5 x 2 m car), and to the ego, metres.
DEFAULT_HEIGHT = DEFAULT_VEHICLE_SIZE[2]

#: Size of highway-env's road obstacles (``Obstacle``: 2 x 2 m footprint); their height, metres.
OBSTACLE_HEIGHT = 1.0

#: The default vehicle mix (from :mod:`simvis.classes`, the one source of class sizes): share (relative weight)
#: and size ranges ``[low, high]`` in metres (a single number is a fixed size). Sizes are drawn uniformly and
#: independently per vehicle.
DEFAULT_VEHICLE_MIX: dict[str, dict[str, object]] = vehicle_mix()

_DIMS = ("length", "width", "height")


@dataclass(frozen=True)
class VehicleClass:
    """One entry of a validated vehicle mix: name, normalised share, size ranges (low, high) in metres."""

    name: str
    share: float
    length: tuple[float, float]
    width: tuple[float, float]
    height: tuple[float, float]


def parse_vehicle_mix(mix: object, key: str = "vehicle_mix") -> tuple[VehicleClass, ...] | None:
    """Validate a ``vehicle_mix`` config value; ``None`` means highway-env's uniform 5 x 2 m cars.

    Raises ``ValueError`` naming the class and field for a missing or unknown field, a negative share, a size
    that is not a positive number or ``[low, high]`` range with ``0 < low <= high``, or shares summing to 0.
    """
    if mix is None:
        return None
    if not isinstance(mix, dict) or not mix:
        raise ValueError(f"config key {key!r}: expected a non-empty dict class -> spec or None, got {mix!r}")
    classes = []
    for name, spec in mix.items():
        where = f"config key {key!r}, class {name!r}"
        if not isinstance(name, str) or not name:
            raise ValueError(f"config key {key!r}: class names must be non-empty strings, got {name!r}")
        if not isinstance(spec, dict):
            raise ValueError(f"{where}: expected a dict with share, length, width, height; got {spec!r}")
        unknown = set(spec) - {"share", *_DIMS}
        if unknown:
            raise ValueError(f"{where}: unknown field(s) {sorted(unknown)}; known: share, length, width, height")
        missing = [f for f in ("share", *_DIMS) if f not in spec]
        if missing:
            raise ValueError(f"{where}: missing field(s) {missing}")
        share = spec["share"]
        if not is_number(share) or not np.isfinite(share) or share < 0:
            raise ValueError(f"{where}: 'share' must be a number >= 0, got {share!r}")
        ranges = {}
        for dim in _DIMS:
            ranges[dim] = parse_range(spec[dim], f"{where}, field {dim!r}", positive=True, what="a size in metres")
        classes.append((name, float(share), ranges))
    total = sum(c[1] for c in classes)
    if total <= 0:
        raise ValueError(f"config key {key!r}: the shares sum to {total}; at least one must be > 0")
    return tuple(
        VehicleClass(name, share / total, r["length"], r["width"], r["height"]) for name, share, r in classes
    )




def sample_sizes(
    mix: tuple[VehicleClass, ...], rng: np.random.Generator
) -> tuple[str, float, float, float]:
    """Draw one vehicle's (class, length, width, height) from a parsed mix."""
    shares = np.array([c.share for c in mix])
    k = int(rng.choice(len(mix), p=shares))
    c = mix[k]
    length, width, height = (float(rng.uniform(*getattr(c, dim))) for dim in _DIMS)
    return c.name, length, width, height


@dataclass
class SimvisTag:
    """simvis's facts about one highway-env road object: its episode id (None until the env adopts it), its class
    and height (None until sized)."""

    id: int | None = None
    cls: str | None = None
    height: float | None = None


#: Road object -> :class:`SimvisTag`. Weak keys: an object that leaves the road and is freed leaves the table (its
#: ``id()`` may be reused by CPython, the object itself never is).
_TAGS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def tag_of(obj) -> SimvisTag:
    """The (mutable) tag of a road object, created empty on first use."""
    tag = _TAGS.get(obj)
    if tag is None:
        tag = _TAGS[obj] = SimvisTag()
    return tag


def simvis_id(obj, default=None):
    """The episode-unique id the simvis env gave a road object (ego 0), or ``default`` before it adopted it."""
    tag = _TAGS.get(obj)
    return default if tag is None or tag.id is None else tag.id


def simvis_class(obj, default=None):
    """A road object's simvis class (``car``, ``truck``, ...), or ``default`` when it has none."""
    tag = _TAGS.get(obj)
    return default if tag is None or tag.cls is None else tag.cls


def simvis_height(obj, default=None):
    """A road object's height in metres, or ``default`` when it has none."""
    tag = _TAGS.get(obj)
    return default if tag is None or tag.height is None else tag.height


def set_simvis_id(obj, value: int) -> None:
    """Give a road object its episode id (the env does this when it adopts the object)."""
    tag_of(obj).id = int(value)


def set_class(obj, cls: str, height: float) -> None:
    """Give a road object its class and height (no footprint change: :func:`set_size` does both)."""
    tag = tag_of(obj)
    tag.cls, tag.height = cls, float(height)


def set_size(vehicle: Vehicle, length: float, width: float, height: float, cls: str) -> None:
    """Give one vehicle its own size and class (per instance; the class constants stay untouched)."""
    vehicle.LENGTH = float(length)
    vehicle.WIDTH = float(width)
    vehicle.diagonal = float(np.hypot(length, width))
    set_class(vehicle, cls, height)


class LengthAwareIDMVehicle(IDMVehicle):
    """highway-env's IDM/MOBIL vehicle whose desired gap counts the real lengths of both vehicles.

    highway-env measures gaps centre to centre and its ``DISTANCE_WANTED`` (10 m) is a 5 m jam gap plus one 5 m
    length (half of each of two 5 m cars). Here the 5 m length is replaced by ``(L_self + L_front) / 2``:
    ``d0 = DISTANCE_WANTED - 5 + (L_ego + L_front) / 2``. Identical to ``IDMVehicle`` for 5 m vehicles.
    """

    def desired_gap(self, ego_vehicle: Vehicle, front_vehicle: Vehicle = None, projected: bool = True) -> float:
        gap = super().desired_gap(ego_vehicle, front_vehicle, projected)
        return gap + 0.5 * (ego_vehicle.LENGTH + front_vehicle.LENGTH) - Vehicle.LENGTH
