"""The object classes of simvis: names, label ids and typical sizes -- the one source of these facts.

Every module that needs a class name, a label id or a default vehicle size imports it from here: the random
scenes (``simvis.scenes``), the lidar dataset (``simvis.lidar_dataset``), the plots (``simvis.plot``), the detector
(``simvis.detect.config``) and the simulated traffic (``envs.vehicles``, ``envs.occluders``).

Sizes are full box sizes in metres in the box convention of ``simvis.boxes``: length ``dx`` along the heading,
width ``dy`` across it, height ``dz``. A class has a size *range* per dimension ``(low, high)``; a fixed size
has ``low == high``. Shares are the default relative frequencies of the classes in simulated traffic.

>>> CLASS_NAMES
('car', 'truck', 'motorcycle')
>>> CLASS_IDS["truck"]
1
>>> TRUCK.size
(12.0, 2.5, 3.8)
>>> CAR.size is None  # a car's size is drawn from a range
True
>>> class_index(["motorcycle", "car"]).tolist()
[2, 0]
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "ClassSpec",
    "CAR",
    "TRUCK",
    "MOTORCYCLE",
    "CLASSES",
    "CLASS_NAMES",
    "CLASS_IDS",
    "CLASS_SHARES",
    "CLASS_SIZE_RANGES",
    "TRUCK_SIZE",
    "MOTORCYCLE_SIZE",
    "CAR_SIZE_RANGE",
    "DEFAULT_VEHICLE_SIZE",
    "SCENARIO_CLASSES",
    "VAN",
    "class_index",
    "vehicle_mix",
]


@dataclass(frozen=True)
class ClassSpec:
    """One object class.

    Parameters
    ----------
    name : str
        The class name (lower case), as stored in datasets and configs.
    label : int
        The label id: the class's index into ``CLASS_NAMES``.
    share : float
        Default relative frequency in simulated traffic.
    length, width, height : tuple of float
        Size ranges ``(low, high)`` in metres of ``dx``, ``dy`` and ``dz``; ``low == high`` for a fixed size.

    Examples
    --------
    >>> MOTORCYCLE.size_range
    ((2.2, 2.2), (0.8, 0.8), (1.5, 1.5))
    """

    name: str
    label: int
    share: float
    length: tuple[float, float]
    width: tuple[float, float]
    height: tuple[float, float]

    @property
    def size_range(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """``(length, width, height)`` ranges, each ``(low, high)`` in metres."""
        return (self.length, self.width, self.height)

    @property
    def size(self) -> tuple[float, float, float] | None:
        """The fixed size ``(dx, dy, dz)`` in metres, or ``None`` when some dimension is a range."""
        if all(lo == hi for lo, hi in self.size_range):
            return (self.length[0], self.width[0], self.height[0])
        return None


CAR = ClassSpec("car", 0, 0.75, (4.2, 5.0), (1.8, 2.0), (1.4, 1.7))
"""Passenger cars: 4.2-5 m long, 1.8-2 m wide, 1.4-1.7 m high."""

TRUCK = ClassSpec("truck", 1, 0.15, (12.0, 12.0), (2.5, 2.5), (3.8, 3.8))
"""Trucks (articulated lorries): 12 x 2.5 x 3.8 m. Parked trucks used as static occluders have this size too."""

MOTORCYCLE = ClassSpec("motorcycle", 2, 0.10, (2.2, 2.2), (0.8, 0.8), (1.5, 1.5))
"""Motorcycles with rider: 2.2 x 0.8 x 1.5 m."""

#: All classes in label order.
CLASSES: tuple[ClassSpec, ...] = (CAR, TRUCK, MOTORCYCLE)

#: Class names in label order: ``CLASS_NAMES[label]`` is the name of a label id.
CLASS_NAMES: tuple[str, ...] = tuple(c.name for c in CLASSES)

#: Class name -> label id.
CLASS_IDS: dict[str, int] = {c.name: c.label for c in CLASSES}

#: Class name -> default relative frequency in simulated traffic.
CLASS_SHARES: dict[str, float] = {c.name: c.share for c in CLASSES}

#: Class name -> ``(length, width, height)`` ranges, each ``(low, high)`` metres.
CLASS_SIZE_RANGES: dict[str, tuple[tuple[float, float], ...]] = {c.name: c.size_range for c in CLASSES}

#: Fixed sizes ``(dx, dy, dz)`` in metres.
TRUCK_SIZE: tuple[float, float, float] = TRUCK.size  # type: ignore[assignment]
MOTORCYCLE_SIZE: tuple[float, float, float] = MOTORCYCLE.size  # type: ignore[assignment]

#: A car's size ranges ``((dx_lo, dx_hi), (dy_lo, dy_hi), (dz_lo, dz_hi))``, metres.
CAR_SIZE_RANGE = CAR.size_range

#: highway-env's vehicle footprint (5 x 2 m) with simvis's height 1.5 m: vehicles without a class (no vehicle
#: mix) and the ego.
DEFAULT_VEHICLE_SIZE: tuple[float, float, float] = (5.0, 2.0, 1.5)

assert all(c.label == i for i, c in enumerate(CLASSES)), "label ids must be the indices into CLASS_NAMES"

VAN = ClassSpec("van", -1, 0.0, (6.0, 6.0), (2.1, 2.1), (2.8, 3.2))
"""Vans the occlusion scenarios place by hand (the cut-out's lead, the left turn's queued and parked vans):
6 x 2.1 m, 2.8-3.2 m high. Not a label class (label -1, share 0): ``CLASSES``, their ids and shares, the vehicle
mix and the detector's labels are unchanged by it."""

#: Classes that scenarios add beside the label classes, by name (sizes only; no label id, never spawned by a mix).
SCENARIO_CLASSES: dict[str, ClassSpec] = {VAN.name: VAN}


def class_index(classes: Iterable[str]) -> NDArray[np.int64]:
    """Class names -> label ids (indices into ``CLASS_NAMES``).

    Parameters
    ----------
    classes : iterable of str
        Class names.

    Returns
    -------
    (N,) int64 label ids.

    Raises
    ------
    ValueError
        Naming the position and value of the first unknown class.

    Examples
    --------
    >>> class_index(["truck", "car"]).tolist()
    [1, 0]
    >>> class_index(["bus"])
    Traceback (most recent call last):
    ...
    ValueError: classes[0] = 'bus': not one of ('car', 'truck', 'motorcycle')
    """
    out = []
    for i, c in enumerate(classes):
        try:
            out.append(CLASS_IDS[str(c)])
        except KeyError:
            raise ValueError(f"classes[{i}] = {c!r}: not one of {CLASS_NAMES}") from None
    return np.array(out, dtype=np.int64)


def vehicle_mix() -> dict[str, dict[str, object]]:
    """The classes as a ``vehicle_mix`` config value of the envs (a fresh dict each call).

    A fixed dimension is one number, a range a ``[low, high]`` list, as the envs' config documents.

    Examples
    --------
    >>> vehicle_mix()["truck"]
    {'share': 0.15, 'length': 12.0, 'width': 2.5, 'height': 3.8}
    >>> vehicle_mix()["car"]["length"]
    [4.2, 5.0]
    """

    def dim(r: tuple[float, float]) -> float | list[float]:
        return r[0] if r[0] == r[1] else [r[0], r[1]]

    return {
        c.name: {"share": c.share, "length": dim(c.length), "width": dim(c.width), "height": dim(c.height)}
        for c in CLASSES
    }
