"""Value checks shared by the envs' config parsers (envs.config, envs.vehicles, the scenarios)."""

from __future__ import annotations

import numpy as np


def is_number(x: object) -> bool:
    """A real number, not a bool (``True`` is an int in Python, never a size or a rate here).

    >>> is_number(1.5), is_number(np.int64(3)), is_number(True), is_number("1")
    (True, True, False, False)
    """
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def is_int(x: object) -> bool:
    """An integer, not a bool.

    >>> is_int(3), is_int(3.0), is_int(False)
    (True, False, False)
    """
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def parse_range(
    value: object, where: str, *, lo: float = -np.inf, hi: float = np.inf, positive: bool = False,
    what: str = "a number",
) -> tuple[float, float]:
    """A number (a fixed value) or ``[low, high]`` as ``(low, high)``; ``ValueError`` starting with ``where``.

    Bounds: ``lo <= low <= high <= hi``, and ``0 < low`` when ``positive``; both ends finite.

    >>> parse_range([1.5, 4.0], "config key 'cutout_ttc'", lo=0.0, hi=20.0)
    (1.5, 4.0)
    >>> parse_range(3, "config key 'cutout_ttc'", lo=0.0, hi=20.0)
    (3.0, 3.0)
    >>> parse_range([2, 1], "vehicle_mix, class 'car', field 'length'", positive=True)
    Traceback (most recent call last):
    ...
    ValueError: vehicle_mix, class 'car', field 'length': need 0 < low <= high (finite), got [2, 1]
    """
    if is_number(value):
        low = high = float(value)
    elif isinstance(value, (list, tuple)) and len(value) == 2 and all(is_number(v) for v in value):
        low, high = float(value[0]), float(value[1])
    else:
        raise ValueError(f"{where}: expected {what} or a [low, high] range, got {value!r}")
    ok = np.isfinite(low) and np.isfinite(high) and lo <= low <= high <= hi and (low > 0 or not positive)
    if not ok:
        need = "0 < low <= high (finite)" if positive else f"{lo} <= low <= high <= {hi}"
        raise ValueError(f"{where}: need {need}, got {value!r}")
    return low, high
