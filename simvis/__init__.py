"""simvis: occlusion-aware perception for driving simulation.

The core API:

* ``simvis.solid_angle(boxes, origin)`` -- exact solid angle of 3D boxes (steradians).
* ``simvis.visibility(boxes, origin, ...)`` -- exact spherical visibility (share of solid angle not covered).
* ``simvis.visibility_many(scenes, origins, ...)`` -- ``visibility`` of many frames in one call.
* ``simvis.probe_visibility(probes, origin, occluders=...)`` -- visibility of hypothetical boxes (probes) against
  occluders only: the probes never occlude each other (road visibility: could a road user stand here unseen?).
* ``simvis.visibility_level(v)`` -- nuScenes' visibility bins 1..4.
* ``simvis.wrap_angle(a)`` -- the one angle wrapping, to (-pi, pi]; ``simvis.to_local`` -- the one rotation into box
  frames; ``simvis.contains_origin`` -- which boxes contain the sensor (``visibility``'s ``contains_sensor`` policy).

Beyond the core: ``simvis.plot.plot_scene`` (panorama + bird's-eye view), ``simvis.lidar.scan`` (a simulated
rotating lidar), ``simvis.lidar_dataset.load_shards`` (lidar frames with visibility labels) and ``simvis.detect``
(a pillar detector with a visibility head).

Boxes follow one convention everywhere, defined in ``simvis.boxes``: rows ``[x, y, z, dx, dy, dz, heading]``.
"""

from .boxes import BOX_DIM, box_corners, contains_origin, to_local, validate_boxes, wrap_angle
from .occlusion import probe_visibility, visibility, visibility_level, visibility_many
from .spherical import solid_angle


def _version_of_install() -> str:
    # one place for the version: pyproject.toml, as installed (editable or wheel)
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("simvis")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "0+unknown"


__all__ = [
    "BOX_DIM", "box_corners", "contains_origin", "probe_visibility", "solid_angle", "to_local", "validate_boxes", "visibility",
    "visibility_level", "visibility_many", "wrap_angle",
]
__version__ = _version_of_install()
