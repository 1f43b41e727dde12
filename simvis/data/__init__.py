"""Files shipped inside the simvis package: the default detector weights and the default perception calibration.

They are package data (declared in pyproject.toml), found with ``importlib.resources``, so they are there
whether simvis runs from a clone, an editable install or a wheel installed into the user's own venv.

* ``detector.pt`` -- the pillar detector with the visibility head (``scripts/train_detector.py --export``;
  ``perception="detector"``'s default, ``simvis.detect.Detector.load``).
* ``perception_calibration.json`` -- its recall and errors per visibility and range bin
  (``scripts/calibrate_perception.py``; ``perception="calibrated"``'s default).
* ``perception_calibration_mixed-v3.json`` -- the same table of the 3000-step mixed pillar model on the mixed test
  frames (``perception_config={"calibration": "mixed-v3"}``, a named alternative; not the default).

Examples
--------
>>> from simvis.data import calibration_path, detector_path
>>> detector_path().name, detector_path().is_file()
('detector.pt', True)
>>> calibration_path().suffix
'.json'
"""

from __future__ import annotations

import atexit
import contextlib
from importlib.resources import as_file, files
from pathlib import Path

__all__ = ["DETECTOR", "CALIBRATION", "CALIBRATION_MIXED_V3", "SHIPPED", "shipped_path", "detector_path", "calibration_path"]

#: File name of the default detector weights.
DETECTOR = "detector.pt"
#: File name of the default perception calibration.
CALIBRATION = "perception_calibration.json"
#: File name of the named alternative calibration ``"mixed-v3"`` (``envs.calibrated.NAMED_CALIBRATIONS``).
CALIBRATION_MIXED_V3 = "perception_calibration_mixed-v3.json"
#: Every data file simvis ships (pyproject.toml's package data must declare each; tests/test_packaging.py checks).
SHIPPED = (DETECTOR, CALIBRATION, CALIBRATION_MIXED_V3)

# Files extracted from a zipped install live until the interpreter exits.
_EXTRACTED = contextlib.ExitStack()
atexit.register(_EXTRACTED.close)


def shipped_path(name: str) -> Path:
    """A file path of the shipped data file ``name`` (one of ``SHIPPED``).

    From an installed or cloned package this is the file itself; from a zipped install it is extracted once
    for the process. An installed or cloned package that lacks the file (a wheel built without its package data)
    still gets its path: the loader that opens it names the missing file.
    """
    if name not in SHIPPED:
        raise ValueError(f"simvis.data: {name!r} is not a shipped file (one of {list(SHIPPED)})")
    res = files(__name__) / name
    if isinstance(res, Path):
        return res  # whether it exists is said by the loader that opens it, naming this path
    if not res.is_file():
        raise ValueError(f"simvis.data: {name!r} is missing from this install ({res})")
    return _EXTRACTED.enter_context(as_file(res))


def detector_path() -> Path:
    """The shipped detector weights (``detector.pt``)."""
    return shipped_path(DETECTOR)


def calibration_path() -> Path:
    """The shipped perception calibration (``perception_calibration.json``)."""
    return shipped_path(CALIBRATION)
