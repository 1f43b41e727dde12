"""Geometry on the unit sphere around the sensor: solid angles and gnomonic cube-face charts.

The sphere of directions is tiled by the 6 faces of a cube. On face ``f`` a direction is written
``d = u * e_a + v * e_b + e_f`` with ``|u|, |v| <= 1`` (gnomonic, i.e. central, projection). Great circles are
straight lines in such a chart, so the cone of directions towards a convex box is a convex polygon on every face
it touches, and boolean operations can be done with planar polygons (shapely). Areas are *never* taken in the
chart (the chart's area element varies by up to x5.2): ring vertices are lifted back to 3D directions and their
solid angle is summed exactly with Van Oosterom & Strackee's triangle formula.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from .boxes import (
    EDGE_FACES,
    EDGES,
    FACES,
    box_corners,
    check_origin_outside,
    front_faces,
    validate_boxes,
    validate_origin,
)

# Right-handed chart frames (e_a, e_b, e_f) with e_a x e_b = e_f, one per cube face: +x, -x, +y, -y, +z, -z.
FACE_FRAMES = np.array(
    [
        [[0, 1, 0], [0, 0, 1], [1, 0, 0]],
        [[0, -1, 0], [0, 0, 1], [-1, 0, 0]],
        [[-1, 0, 0], [0, 0, 1], [0, 1, 0]],
        [[1, 0, 0], [0, 0, 1], [0, -1, 0]],
        [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
        [[0, 1, 0], [1, 0, 0], [0, 0, -1]],
    ],
    dtype=np.float64,
)
N_FACES = 6

# Inward normals of the 4 planes through the origin that bound each face's pyramid: d . n >= 0 inside.
_PYRAMID_PLANES = np.stack(
    [
        np.stack([fr[2] - fr[0], fr[2] + fr[0], fr[2] - fr[1], fr[2] + fr[1]]) / np.sqrt(2.0)
        for fr in FACE_FRAMES
    ]
)  # (6, 4, 3)

#: Inside-test tolerance of ``cone_polygons`` on unit vectors. It must stay far below the angular size of the
#: smallest cones: at 1e-9 rad a car 2 km away (a cone of ~1e-3 rad) was off by 1e-7 in visibility.
_TOL = 1e-13

_POLYGON = int(shapely.GeometryType.POLYGON)


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``np.cross`` for (..., 3) arrays without its axis bookkeeping (a hot path here)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _dot(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def triangle_solid_angle(a: ArrayLike, b: ArrayLike, c: ArrayLike) -> NDArray[np.float64]:
    """Signed solid angle (sr) of the spherical triangles with vertex directions ``a, b, c``, shape (..., 3).

    Van Oosterom & Strackee (1983); positive when ``a . (b x c) > 0`` (counter-clockwise seen from outside
    the sphere). The vectors need not be unit length.
    """
    a, b, c = (np.asarray(x, dtype=np.float64) for x in (a, b, c))
    la, lb, lc = np.sqrt(_dot(a, a)), np.sqrt(_dot(b, b)), np.sqrt(_dot(c, c))
    num = _dot(a, _cross(b, c))
    den = la * lb * lc + _dot(a, b) * lc + _dot(a, c) * lb + _dot(b, c) * la
    return 2.0 * np.arctan2(num, den)


def solid_angle(boxes: ArrayLike, origin: ArrayLike = (0.0, 0.0, 0.0)) -> NDArray[np.float64]:
    """Exact solid angle (steradians) that each box subtends at ``origin``, shape (N,).

    A ray that hits a convex box enters through exactly one front-facing face, so the box's solid angle is the
    sum of its front faces' solid angles (two triangles each); no boolean operation is needed.

    Parameters
    ----------
    boxes : array_like, shape (N, 7)
        Rows ``[x, y, z, dx, dy, dz, heading]`` (see ``simvis.boxes``).
    origin : array_like, shape (3,)
        Sensor position, metres, same frame as the boxes.

    Returns
    -------
    ndarray of float64, shape (N,)

    Raises
    ------
    ValueError
        Bad rows (named), or the origin inside a box.

    Examples
    --------
    A unit cube 3 m ahead, seen along its axis: only its near face counts, ``4 asin(a^2 / (a^2 + d^2))`` with
    half side ``a = 0.5`` at ``d = 3``:

    >>> import numpy as np, simvis
    >>> simvis.solid_angle([[3.5, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]]).round(6)
    array([0.108121])
    >>> float(round(4 * np.arcsin(0.25 / (0.25 + 9.0)), 6))
    0.108121
    """
    b = validate_boxes(boxes)
    o = validate_origin(origin)
    check_origin_outside(b, o)
    if len(b) == 0:
        return np.zeros(0)
    corners = box_corners(b) - o  # (N, 8, 3)
    quads = corners[:, FACES]  # (N, 6, 4, 3)
    tri1 = triangle_solid_angle(quads[..., 0, :], quads[..., 1, :], quads[..., 2, :])
    tri2 = triangle_solid_angle(quads[..., 0, :], quads[..., 2, :], quads[..., 3, :])
    per_face = np.abs(tri1 + tri2)
    return np.where(front_faces(b, o), per_face, 0.0).sum(axis=1)


# --------------------------------------------------------------------------------------------------------------
# Cones of boxes as polygons on the cube-face charts
# --------------------------------------------------------------------------------------------------------------


def direction_faces(d: NDArray[np.float64]) -> NDArray[np.intp]:
    """Cube face index (0..5, order +x, -x, +y, -y, +z, -z) of each direction, shape (...,)."""
    axis = np.argmax(np.abs(d), axis=-1)
    negative = np.take_along_axis(d, axis[..., None], -1)[..., 0] < 0
    return 2 * axis + negative


def to_chart(d: NDArray[np.float64], face: NDArray[np.intp] | int) -> NDArray[np.float64]:
    """Gnomonic chart coordinates ``(u, v)`` of directions ``d`` (..., 3) on cube faces ``face`` (...,)."""
    fr = FACE_FRAMES[face]  # (..., 3, 3)
    comp = np.einsum("...ij,...j->...i", fr, d)
    return comp[..., :2] / comp[..., 2:3]


def from_chart(uv: NDArray[np.float64], face: NDArray[np.intp] | int) -> NDArray[np.float64]:
    """Directions ``u e_a + v e_b + e_f`` (..., 3) of chart points ``uv`` (..., 2) on faces ``face``."""
    fr = FACE_FRAMES[face]
    return uv[..., 0:1] * fr[..., 0, :] + uv[..., 1:2] * fr[..., 1, :] + fr[..., 2, :]


def cone_polygons(planes: NDArray[np.float64], faces: NDArray[np.intp] | int) -> NDArray[np.object_]:
    """Chart polygons of convex cones ``{d : planes . d >= 0}`` (one per row of ``planes``, (B, L, 3)) on
    cube faces ``faces`` (B,) (or one face for all rows).

    Zero plane rows are ignored. The polygon is the convex hull of the cone's extreme rays inside the face's
    pyramid, found among the pairwise intersections of all bounding planes (the cone's and the pyramid's).
    Rows whose cone misses the face give ``None``.
    """
    b = planes.shape[0]
    faces = np.broadcast_to(np.asarray(faces, dtype=np.intp), (b,))
    allp = np.concatenate([planes, _PYRAMID_PLANES[faces]], axis=1)  # (B, L+4, 3)
    n_pl = allp.shape[1]
    ii, jj = np.triu_indices(n_pl, 1)
    rays = _cross(allp[:, ii], allp[:, jj])  # (B, P, 3)
    ef = FACE_FRAMES[faces, 2]  # (B, 3)
    along = np.einsum("bpi,bi->bp", rays, ef)
    rays = rays * np.sign(along)[..., None]
    norm = np.linalg.norm(rays, axis=-1)
    valid = norm > 1e-12
    rays = rays / np.where(valid, norm, 1.0)[..., None]
    inside = (np.einsum("bpi,bli->bpl", rays, allp) >= -_TOL).all(-1) & valid & (np.abs(along) > 1e-12 * norm)
    out = np.full(b, None, dtype=object)
    rows, cols = np.nonzero(inside)
    if len(rows) == 0:
        return out
    uv = to_chart(rays[rows, cols], faces[rows])
    present, dense = np.unique(rows, return_inverse=True)  # multipoints wants indices 0..K-1
    hulls = shapely.convex_hull(shapely.multipoints(uv, indices=dense))
    out[present] = np.where(shapely.get_type_id(hulls) == _POLYGON, hulls, None)
    return out


# a corner counts as in front of a face's plane when its component along the face's axis exceeds this share of
# its distance: projected chart coordinates then stay below 1e3
_AHEAD_TOL = 1e-3

# half-angle of the cap around a face's centre direction that contains the face's whole pyramid
_FACE_CAP = np.arccos(1.0 / np.sqrt(3.0))


def _silhouette_cycles() -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """For each 6-bit pattern of front faces, the silhouette loop as corner indices, padded to 6.

    A box's outline seen from outside is the loop of edges between its front and back faces; which faces are
    front fixes that loop, so it is tabulated once (26 valid patterns) instead of taking convex hulls.
    """
    table = np.zeros((64, 6), dtype=np.intp)
    length = np.zeros(64, dtype=np.intp)
    for mask in range(64):
        front = np.array([(mask >> f) & 1 for f in range(6)], dtype=bool)
        if front[0] & front[1] or front[2] & front[3] or front[4] & front[5] or not front.any():
            continue
        sil = EDGES[front[EDGE_FACES[:, 0]] != front[EDGE_FACES[:, 1]]]
        nxt = {}
        for a, b in sil:
            nxt.setdefault(a, []).append(b)
            nxt.setdefault(b, []).append(a)
        loop = [sil[0][0], sil[0][1]]
        while len(loop) < len(sil):
            a, b = nxt[loop[-1]]
            loop.append(a if a != loop[-2] else b)
        table[mask] = loop + [loop[-1]] * (6 - len(loop))
        length[mask] = len(loop)
    return table, length


_SIL_TABLE, _SIL_LEN = _silhouette_cycles()


@dataclass(frozen=True)
class ChartPlan:
    """How each box's cone meets each cube face, before any polygon is built (shared by both exact routes).

    Attributes
    ----------
    rows, faces : (E,) int
        Box and face of every "projected" entry: all 8 corners clearly in front of the face's plane, so the
        silhouette loop projects to the chart.
    loops : (E, 6, 3) float
        The silhouette loops (corners relative to the origin, in order; 4-corner loops repeat their last corner).
    six : (E,) bool
        The loop has 6 distinct corners (else 4: corners 0..3).
    whole : (E,) bool
        The box lies on this face alone: the projected loop is the polygon. Otherwise it is clipped to the
        chart square |u|, |v| <= 1.
    cut_rows, cut_faces : (C,) int
        Box and face where the face's plane cuts the box: the cone is clipped exactly against the pyramid.
    cut_planes : (C, 6, 3) float
        The cone's bounding planes through the origin (unit normals into the cone; zero rows are none).
    """

    rows: NDArray[np.intp]
    faces: NDArray[np.intp]
    loops: NDArray[np.float64]
    six: NDArray[np.bool_]
    whole: NDArray[np.bool_]
    cut_rows: NDArray[np.intp]
    cut_faces: NDArray[np.intp]
    cut_planes: NDArray[np.float64]


def chart_plan(boxes: NDArray[np.float64], origin: NDArray[np.float64]) -> ChartPlan:
    """Which (box, face) chart polygons exist and how each is built; see ``box_chart_polygons``. ``origin`` is
    (3,) or one per box (N, 3)."""
    corners = box_corners(boxes) - (origin if np.ndim(origin) == 1 else origin[:, None])  # (N, 8, 3)
    front = front_faces(boxes, origin)
    mask = (front * (1 << np.arange(6))).sum(axis=1)
    loops = corners[np.arange(len(boxes))[:, None], _SIL_TABLE[mask]]  # (N, 6, 3), the silhouette in order
    six = _SIL_LEN[mask] == 6
    along = corners @ FACE_FRAMES[:, 2].T  # (N, 8, 6): component of each corner along each face's axis
    # the whole box is clearly in front of that face's plane (N, 6); corners nearly in the plane would project
    # to huge chart coordinates (up to 1e16 for a face 1 ulp off the plane), so those boxes are clipped exactly
    clear = along > _AHEAD_TOL * np.sqrt(_dot(corners, corners))[..., None]
    ahead = clear.all(axis=1)
    cut = (along > 0).any(axis=1) & ~ahead  # the face's plane cuts the box...
    # ...and its bounding cap can reach the face's pyramid (trucks are cut by the sensor's horizontal plane
    # but rarely reach the top face)
    centre = boxes[:, :3] - origin
    dist = np.sqrt(_dot(centre, centre))
    radius = 0.5 * np.sqrt(_dot(boxes[:, 3:6], boxes[:, 3:6]))
    # within the bounding sphere the cap says nothing: allow every face
    half = np.where(dist > radius, np.arcsin(np.clip(radius / np.where(dist > 0, dist, 1.0), 0.0, 1.0)), np.pi)
    with np.errstate(invalid="ignore", divide="ignore"):
        ang = np.arccos(np.clip((centre / dist[:, None]) @ FACE_FRAMES[:, 2].T, -1.0, 1.0))  # (N, 6)
    cut &= ~(ang > half[:, None] + _FACE_CAP + 1e-9)
    cf = direction_faces(corners)
    single = (cf == cf[:, :1]).all(axis=1)

    rows, faces = np.nonzero(ahead)
    sel = ~single[rows] | (faces == cf[rows, 0])  # a single-face box is only projected on its own face
    rows, faces = rows[sel], faces[sel]

    rc, fc = np.nonzero(cut)
    planes = loop_planes(loops[rc], corners[rc].mean(axis=1))
    return ChartPlan(rows.astype(np.intp), faces.astype(np.intp), loops[rows], six[rows], single[rows],
                     rc.astype(np.intp), fc.astype(np.intp), planes.reshape(-1, 6, 3))


def loop_planes(loops: NDArray[np.float64], inner: NDArray[np.float64]) -> NDArray[np.float64]:
    """A cone's bounding planes through the origin and consecutive silhouette corners ``loops`` (C, 6, 3), as
    unit normals into the cone (towards ``inner`` (C, 3), a direction inside it); zero rows where corners
    repeat."""
    planes = _cross(loops, np.roll(loops, -1, axis=1))  # (C, 6, 3); repeated corners give zero rows
    planes *= np.sign(_dot(planes, inner[:, None]))[..., None]
    norm = np.sqrt(_dot(planes, planes))[..., None]
    return np.where(norm > 1e-12 * _dot(inner, inner)[:, None, None], planes / np.where(norm > 0, norm, 1), 0)


def box_chart_polygons(
    boxes: NDArray[np.float64], origin: NDArray[np.float64]
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.object_], NDArray[np.float64]]:
    """Every box's cone as chart polygons: ``(box_index, face, polygon, solid_angle)``, one entry per face it
    touches (the solid angle, in sr, is that polygon's part of the box's).

    A box's outline is its silhouette loop, tabulated by its pattern of front faces. Where all 8 corners lie
    on one face (the common case) the projected loop is the polygon. On a face whose plane has every corner in
    front of it, the projected loop is clipped to the chart square; on a face whose plane cuts the box, the
    cone is clipped exactly against the face's pyramid (``cone_polygons``).
    """
    plan = chart_plan(boxes, origin)
    rows, faces, loops = plan.rows, plan.faces, plan.loops
    uv = to_chart(loops, np.repeat(faces[:, None], 6, axis=1))
    closed = np.concatenate([uv, uv[:, :1]], axis=1)
    polys = np.empty(len(rows), dtype=object)
    six_r = plan.six
    polys[six_r] = shapely.polygons(closed[six_r])
    polys[~six_r] = shapely.polygons(closed[~six_r][:, [0, 1, 2, 3, 6]])
    areas = np.empty(len(rows))
    whole = plan.whole
    # exact solid angle of a whole convex loop: a triangle fan from its first corner (repeats add zero)
    lw = loops[whole]
    areas[whole] = np.abs(triangle_solid_angle(lw[:, :1], lw[:, 1:-1], lw[:, 2:]).sum(axis=1))
    part = np.flatnonzero(~whole)
    if len(part):
        polys[part] = shapely.clip_by_rect(polys[part], -1.0, -1.0, 1.0, 1.0)
        areas[part] = chart_area(polys[part], faces[part])
    box_idx, face_idx, poly_list, area_list = [rows], [faces], [polys], [areas]

    if len(plan.cut_rows):
        p = cone_polygons(plan.cut_planes, plan.cut_faces)
        keep = np.flatnonzero(p != None)  # noqa: E711 (elementwise on an object array)
        box_idx.append(plan.cut_rows[keep])
        face_idx.append(plan.cut_faces[keep])
        poly_list.append(p[keep])
        area_list.append(chart_area(p[keep], plan.cut_faces[keep]))
    box_idx = np.concatenate(box_idx).astype(np.intp)
    face_idx = np.concatenate(face_idx).astype(np.intp)
    polys = np.concatenate(poly_list)
    areas = np.concatenate(area_list)
    ok = (areas > 0) & (shapely.get_type_id(polys) == _POLYGON)
    return box_idx[ok], face_idx[ok], polys[ok], areas[ok]


def chart_area(geoms: NDArray[np.object_], faces: NDArray[np.intp]) -> NDArray[np.float64]:
    """Exact solid angle (sr) of chart geometries (polygons, multipolygons, collections) on their faces.

    Each ring is lifted to 3D directions and summed as a signed triangle fan (exact for non-convex rings and
    holes, since every face lies in an open hemisphere); lines and points in a collection count zero.
    """
    geoms = np.asarray(geoms, dtype=object)
    faces = np.asarray(faces, dtype=np.intp)
    out = np.zeros(len(geoms))
    if len(geoms) == 0:
        return out
    # fast path: plain polygons without holes are one ring each
    simple = (shapely.get_type_id(geoms) == _POLYGON) & (shapely.get_num_interior_rings(geoms) == 0)
    if simple.any():
        idx = np.flatnonzero(simple)
        out[idx] = _ring_areas(geoms[idx], faces[idx])
    rest = np.flatnonzero(~simple)
    if len(rest) == 0:
        return out
    parts, part_of = shapely.get_parts(geoms[rest], return_index=True)
    is_poly = shapely.get_type_id(parts) == _POLYGON
    parts, part_of = parts[is_poly], part_of[is_poly]
    if len(parts) == 0:
        return out
    rings, ring_of = shapely.get_rings(parts, return_index=True)
    # exterior rings come first within each polygon: +1 for them, -1 for holes
    first = np.ones(len(rings), dtype=bool)
    first[1:] = ring_of[1:] != ring_of[:-1]
    ring_area = _ring_areas(rings, faces[rest][part_of[ring_of]])
    signed = np.where(first, ring_area, -ring_area)
    part_area = np.bincount(ring_of, weights=signed, minlength=len(parts))
    out[rest] = np.bincount(part_of, weights=part_area, minlength=len(rest))
    return out


def _ring_areas(rings: NDArray[np.object_], faces: NDArray[np.intp]) -> NDArray[np.float64]:
    """Unsigned solid angle enclosed by each closed chart ring (or polygon shell): a triangle fan from its first
    vertex over consecutive vertex pairs (the closing vertex repeats the first, adding zero)."""
    coords, ring = shapely.get_coordinates(rings, return_index=True)
    if len(coords) == 0:
        return np.zeros(len(rings))
    d = from_chart(coords, faces[ring])
    start = np.flatnonzero(np.r_[True, ring[1:] != ring[:-1]])
    first = np.zeros(len(rings), dtype=np.intp)
    first[ring[start]] = start  # position of each ring's first vertex (empty rings have none)
    apex = d[first[ring]]
    same = ring[1:] == ring[:-1]
    tri = triangle_solid_angle(apex[:-1][same], d[:-1][same], d[1:][same])
    return np.abs(np.bincount(ring[:-1][same], weights=tri, minlength=len(rings)))
