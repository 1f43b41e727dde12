"""Pictures of visibility: an equirectangular panorama of the sensor's sphere beside a bird's-eye view.

``plot_scene`` draws the paper's Figure 2 for any scene: on the left every box's projection on the unit sphere
(azimuth x elevation), outlined in a colour that encodes its visibility, its visible part filled and its
occluded part hatched; on the right the same scene from above.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
import shapely
from numpy.typing import ArrayLike

from .boxes import bev_corners, box_corners, validate_boxes, validate_origin
from .classes import CLASS_NAMES
from .occlusion import visibility as _visibility
from .occlusion import visible_regions
from .spherical import from_chart


def _ring_azel(coords: np.ndarray, face: int, step: float = 0.02) -> np.ndarray:
    """Chart ring -> (K, 2) azimuth/elevation in degrees, densified so great-circle edges curve right."""
    ring = shapely.segmentize(shapely.linearrings(coords), step)
    d = from_chart(shapely.get_coordinates(ring), face)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    az = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    el = np.degrees(np.arcsin(np.clip(d[:, 2], -1, 1)))
    return np.stack([az, el], 1)


def _azel_geometry(geoms, faces) -> shapely.Geometry:
    """Union, in azimuth/elevation degrees, of chart geometries on their faces (for drawing only).

    A region that straddles the +-180 degree seam is returned with azimuths in [0, 360).
    """
    polys = []
    for geom, face in zip(geoms, faces):
        if geom is None or shapely.is_empty(geom):
            continue
        for part in shapely.get_parts(geom):
            if shapely.get_type_id(part) != shapely.GeometryType.POLYGON or part.area <= 0:
                continue
            shell = _ring_azel(shapely.get_coordinates(part.exterior), int(face))
            holes = [_ring_azel(shapely.get_coordinates(r), int(face)) for r in part.interiors]
            polys.append([shell, *holes])
    if not polys:
        return shapely.Polygon()
    wrap = np.ptp(np.concatenate([p[0][:, 0] for p in polys])) > 180
    out = []
    for rings in polys:
        if wrap:
            for r in rings:
                r[:, 0] = np.where(r[:, 0] < 0, r[:, 0] + 360, r[:, 0])
        out.append(shapely.make_valid(shapely.Polygon(rings[0], rings[1:])))
    # a hair of buffer closes the slits left where one box's parts meet along a cube-face edge
    return shapely.union_all(shapely.buffer(np.array(out, dtype=object), 1e-6))


def _draw(ax, geom, **kw) -> None:
    """Draw the polygons of an azimuth/elevation geometry, once more shifted by -360 where it wraps."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    if geom is None or shapely.is_empty(geom):
        return
    for part in shapely.get_parts(geom):
        if shapely.get_type_id(part) != shapely.GeometryType.POLYGON:
            continue
        rings = [np.asarray(part.exterior.coords)] + [np.asarray(r.coords) for r in part.interiors]
        shifts = (0.0, -360.0) if rings[0][:, 0].max() > 180 else (0.0,)
        for shift in shifts:
            verts = np.concatenate([r + [shift, 0.0] for r in rings])
            codes = np.concatenate(
                [[MplPath.MOVETO] + [MplPath.LINETO] * (len(r) - 2) + [MplPath.CLOSEPOLY] for r in rings]
            )
            ax.add_patch(PathPatch(MplPath(verts, codes), **kw))


def plot_scene(
    boxes: ArrayLike,
    origin: ArrayLike = (0.0, 0.0, 0.0),
    *,
    occluders: ArrayLike | None = None,
    classes: Sequence[int] | None = None,
    ordering: str = "depth",
    title: str | None = None,
    elevation_range: tuple[float, float] | None = None,
    bev_range: float | None = None,
    path: str | os.PathLike | None = None,
):
    """Draw a scene's visibility: panorama (azimuth x elevation, degrees) and bird's-eye view.

    Parameters
    ----------
    boxes : array_like, shape (N, 7)
        Scored boxes (``simvis.boxes`` convention), ego frame.
    origin : array_like, shape (3,)
        Sensor position, metres.
    occluders : array_like, shape (M, 7), optional
        Boxes that block sight but are not scored (drawn grey).
    classes : sequence of int, optional
        Label id per box (``simvis.classes``: 0 car, 1 truck, 2 motorcycle), shown in the bird's-eye view.
    ordering : str
        Visibility ordering (see ``simvis.visibility``).
    title : str, optional
        Figure title.
    elevation_range : (float, float), optional
        Panorama elevation limits in degrees (default: fitted to the boxes' corners).
    bev_range : float, optional
        Half-length of the bird's-eye view along x in metres (default: fitted to the boxes).
    path : path-like, optional
        If given, the figure is saved there as PNG (atomically) and closed.

    Returns
    -------
    matplotlib.figure.Figure or None
        The figure, or ``None`` when saved to ``path``. matplotlib is imported only here, so ``import
        simvis.plot`` does not need it.

    Examples
    --------
    >>> from simvis.scenes import DEFAULT_SENSOR, sample_highway_scene
    >>> boxes, classes = sample_highway_scene()
    >>> fig = plot_scene(boxes, DEFAULT_SENSOR, classes=classes)  # doctest: +SKIP
    """
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon as MplPolygon

    b = validate_boxes(boxes, "boxes")
    o = validate_origin(origin)
    occ = validate_boxes([] if occluders is None else occluders, "occluders")
    if classes is not None and len(classes) != len(b):
        raise ValueError(f"classes: {len(classes)} entries for {len(b)} boxes")
    occ_arg = occ if len(occ) else None
    vis = _visibility(b, o, ordering=ordering, occluders=occ_arg)
    regions = visible_regions(b, o, ordering=ordering, occluders=occ_arg)
    allb = np.concatenate([b, occ]) if len(occ) else b
    cmap = matplotlib.colormaps["viridis"]
    norm = Normalize(0, 1)

    # the object-oriented API: the caller's matplotlib backend and open figures are left alone
    fig = Figure(figsize=(15, 5.2))
    FigureCanvasAgg(fig)
    ax_p, ax_b = fig.subplots(1, 2, gridspec_kw={"width_ratios": [2.2, 1]})
    for i in range(len(allb)):
        sel = regions.box == i
        outline = _azel_geometry(regions.outline[sel], regions.face[sel])
        if i >= len(b):  # static occluder
            _draw(ax_p, outline, facecolor="0.6", edgecolor="0.35", lw=0.8, alpha=0.8)
            continue
        colour = cmap(norm(vis[i]))
        visible = _azel_geometry(regions.visible[sel], regions.face[sel])
        _draw(ax_p, shapely.difference(outline, visible), facecolor="none", edgecolor="0.45", hatch="////", lw=0)
        _draw(ax_p, visible, facecolor=colour, edgecolor="none", alpha=0.55)
        _draw(ax_p, outline, facecolor="none", edgecolor=colour, lw=1.4)
    rel = allb[:, :3] - o
    if elevation_range is None and len(allb):
        c = box_corners(allb) - o
        el = np.degrees(np.arctan2(c[..., 2], np.linalg.norm(c[..., :2], axis=-1)))
        elevation_range = (max(-90.0, el.min() - 3), min(90.0, max(5.0, el.max() + 3)))
    ax_p.set_xlim(180, -180)  # +azimuth (the ego's left) on the left, as seen from the sensor
    ax_p.set_ylim(*(elevation_range or (-30.0, 20.0)))
    ax_p.set_xlabel("azimuth (deg, + is left of the heading)")
    ax_p.set_ylabel("elevation (deg)")
    ax_p.set_title("unit-sphere panorama: visible part filled, occluded part hatched")
    for i in range(len(b)):
        az = np.degrees(np.arctan2(rel[i, 1], rel[i, 0]))
        el = np.degrees(np.arctan2(rel[i, 2], np.linalg.norm(rel[i, :2])))
        ax_p.annotate(f"{i}", (az, el), fontsize=7, ha="center", va="center")
    ax_p.grid(alpha=0.3)

    for i, corners in enumerate(bev_corners(b)):
        ax_b.add_patch(MplPolygon(corners, closed=True, facecolor=cmap(norm(vis[i])), edgecolor="k", lw=0.6))
        name = CLASS_NAMES[classes[i]][0].upper() if classes is not None and 0 <= classes[i] < len(CLASS_NAMES) else ""
        ax_b.annotate(f"{i}{name}", b[i, :2] + [0, b[i, 4] / 2 + 0.6], fontsize=6, ha="center")
    for corners in bev_corners(occ) if len(occ) else []:
        ax_b.add_patch(MplPolygon(corners, closed=True, facecolor="0.6", edgecolor="0.3", hatch="xx", lw=0.6))
    ax_b.plot(o[0], o[1], marker="*", color="red", ms=12, ls="none", label="sensor")
    half = bev_range or (max(20.0, 1.1 * np.abs(rel[:, 0]).max()) if len(rel) else 20.0)
    half_y = max(12.0, 1.3 * np.abs(rel[:, 1]).max()) if len(rel) else 12.0
    ax_b.set_xlim(-half, half)
    ax_b.set_ylim(-half_y, half_y)
    ax_b.set_xlabel("x (m, ego heading)")
    ax_b.set_ylabel("y (m, left)")
    ax_b.set_title("bird's-eye view (C car, T truck, M motorcycle)")
    ax_b.legend(loc="lower right", fontsize=7)
    ax_b.grid(alpha=0.3)
    fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), ax=[ax_p, ax_b], label="visibility",
                 fraction=0.025, pad=0.01)
    if title:
        fig.suptitle(title)
    if path is None:
        return fig
    from .io import write_atomic

    write_atomic(path, lambda fh: fig.savefig(fh, format="png", dpi=130, bbox_inches="tight"), mode="wb")
    return None
