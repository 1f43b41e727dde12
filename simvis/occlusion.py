"""Spherical visibility of 3D boxes: the share of each box's solid angle that nothing nearer covers.

``visibility`` is the one entry point. Its exact method works on the gnomonic cube-face charts of
``simvis.spherical``: each box's cone becomes a convex polygon per face, a broad phase on the polygons' bounds
keeps only overlapping pairs, each pair is ordered (which box is first along the rays they share), and per face
the union of a target's occluders is removed from it with shapely. Areas go back on the sphere exactly.

Two orderings:

* ``"depth"`` (default) -- the physical one. Two disjoint convex boxes have a separating plane; a ray from the
  origin crosses it once, so the box on the origin's side is first along every ray they share. For boxes that
  rotate about z only, the separating axes to try are z and the 4 horizontal face normals of the pair.
  Interpenetrating boxes (crashes) have no separating plane; their overlap is split exactly along the great
  circles where the two entry depths are equal, so every ray keeps its own answer (the nearer entry wins).
* ``"center"`` -- the paper's rule: ``j`` occludes ``i`` where their projections overlap if ``j``'s centre is
  nearer the origin. It is wrong where a long box is near the ego: a car beside a 12 m truck in the adjacent
  lane can be 80 % hidden by the truck although the truck's centre is farther away, and the rule reports it as
  fully visible (errors of up to 0.8 on highway scenes). It is kept for comparison with the paper.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from .boxes import (
    _SURFACE_TOL,
    CORNER_SIGNS,
    EDGE_FACES,
    EDGES,
    FACES,
    box_corners,
    check_origin_outside,
    face_normals,
    front_faces,
    validate_boxes,
    validate_origin,
)
from .spherical import (
    _AHEAD_TOL,
    _FACE_CAP,
    _SIL_LEN,
    _SIL_TABLE,
    FACE_FRAMES,
    box_chart_polygons,
    chart_area,
    cone_polygons,
)

Ordering = Literal["depth", "center"]


def _face_edge_neighbours() -> NDArray[np.intp]:
    """For each face and each of its 4 edges (corner k to k+1), the face on the other side of that edge."""
    out = np.zeros((6, 4), dtype=np.intp)
    for f in range(6):
        for k in range(4):
            a, b = FACES[f][k], FACES[f][(k + 1) % 4]
            e = np.flatnonzero(((EDGES[:, 0] == a) & (EDGES[:, 1] == b)) | ((EDGES[:, 0] == b) & (EDGES[:, 1] == a)))[0]
            out[f, k] = EDGE_FACES[e][EDGE_FACES[e] != f][0]
    return out


_FACE_EDGE_NEIGHBOUR = _face_edge_neighbours()
Method = Literal["exact", "exact-shapely", "raster"]

_NEITHER = 2  # pair order: neither box hides the other

# nuScenes visibility levels: upper bounds of the bins 1..4
_LEVEL_EDGES = np.array([0.4, 0.6, 0.8])


def visibility_level(v: ArrayLike) -> NDArray[np.int64]:
    """nuScenes visibility level of visibilities ``v`` in [0, 1]: 1 (0-40 %), 2 (40-60 %), 3 (60-80 %), 4 (80-100 %).

    Bin edges belong to the upper bin (0.4 -> 2), as in nuScenes' ``v0-40``, ``v40-60``, ... tokens.

    Raises
    ------
    ValueError
        A value outside [0, 1] or not finite (its index named).

    Examples
    --------
    >>> visibility_level([0.0, 0.4, 0.79, 1.0])
    array([1, 2, 3, 4])
    """
    a = np.asarray(v, dtype=np.float64)
    if not np.isfinite(a).all() or (a < 0).any() or (a > 1).any():
        bad = np.flatnonzero(~(np.isfinite(a) & (a >= 0) & (a <= 1)).ravel())[0]
        raise ValueError(f"visibility_level: value {a.ravel()[bad]} at index {bad} is not in [0, 1]")
    return (np.searchsorted(_LEVEL_EDGES, a, side="right") + 1).astype(np.int64)


ContainsSensor = Literal["raise", "zero", "one", "drop"]
_METHODS = ("exact", "exact-shapely", "raster")
_POLICIES = ("raise", "zero", "one", "drop")


def visibility(
    boxes: ArrayLike,
    origin: ArrayLike = (0.0, 0.0, 0.0),
    *,
    ordering: Ordering = "depth",
    method: Method = "exact",
    occluders: ArrayLike | None = None,
    resolution_deg: float = 0.1,
    contains_sensor: ContainsSensor = "raise",
) -> NDArray[np.float64]:
    """Visibility of each box from ``origin``: the unoccluded share of its solid angle, in [0, 1].

    Parameters
    ----------
    boxes : array_like, shape (N, 7)
        Boxes to score, rows ``[x, y, z, dx, dy, dz, heading]`` (metres, radians; see ``simvis.boxes``), in
        the same frame as ``origin``. Leave the ego's own box out (or see ``contains_sensor``).
    origin : array_like, shape (3,)
        Sensor position, metres.
    ordering : {"depth", "center"}
        ``"depth"`` (physical, default) or ``"center"`` (the paper's rule); see the module docs.
    method : {"exact", "exact-shapely", "raster"}
        ``"exact"``: polygon clipping on the cube-face charts, exact to rounding. ``"exact-shapely"``: the
        same geometry with shapely's overlays (the second route the tests compare against). ``"raster"``: a
        z-buffer over an azimuth x elevation grid with exact per-pixel solid angles (a cross-check).
    occluders : array_like, shape (M, 7), optional
        Boxes that block sight but are not scored (buildings, parked vehicles).
    resolution_deg : float
        Pixel size of ``method="raster"``, degrees, in (0, 10]; checked for every method.
    contains_sensor : {"raise", "zero", "one", "drop"}
        The one policy for a box that contains the sensor (or touches it within rounding; see
        ``simvis.boxes.contains_origin``), whose cone would be the whole sphere:

        * ``"raise"`` (default): ``ValueError`` naming the row;
        * ``"zero"``: it gets visibility 0 (no sensor sees a box from inside) and is not an occluder;
        * ``"one"``: it gets visibility 1 ("certainly sensed", as a crash partner touching the ego) and is
          not an occluder;
        * ``"drop"``: it is removed from the scene: not an occluder and not scored, so the result has one
          entry per box that does not contain the sensor, in order
          (``boxes[~simvis.boxes.contains_origin(boxes, origin)]``).

        An occluder that contains the sensor is dropped under every policy but ``"raise"``.

    Returns
    -------
    ndarray of float64, shape (N,)
        (fewer rows under ``contains_sensor="drop"``). A box that nothing covers has visibility exactly 1.
        Coincident boxes (a box written twice, or in two spellings of its heading) tie along every ray they
        share, and a tie hides neither: both keep the visibility either would have alone.

    Raises
    ------
    ValueError
        A bad row (named, with its problem), the origin inside a box under ``contains_sensor="raise"``, or a
        bad option (named).

    Examples
    --------
    >>> import numpy as np, simvis
    >>> boxes = np.array([[9.0, 4.0, 1.9, 12.0, 2.5, 3.8, 0.0],   # a truck in the left lane
    ...                   [5.0, 8.0, 0.8, 4.6, 1.9, 1.6, 0.0]])   # a car two lanes over, beside it
    >>> simvis.visibility(boxes, origin=(0, 0, 1.8)).round(3)
    array([1.   , 0.471])
    >>> simvis.visibility(boxes, origin=(0, 0, 1.8), ordering="center").round(3)   # the paper's rule
    array([0.908, 1.   ])
    >>> ego = [0.0, 0.0, 0.75, 4.5, 1.9, 1.5, 0.0]
    >>> simvis.visibility([ego, boxes[1]], origin=(0, 0, 1.0), contains_sensor="one")
    array([1., 1.])
    """
    return _scored(_visibility_checked, boxes, origin, occluders, ordering, method, resolution_deg, contains_sensor)


def visibility_many(
    scenes,
    origins: ArrayLike = (0.0, 0.0, 0.0),
    *,
    occluders=None,
    ordering: Ordering = "depth",
    method: Method = "exact",
    resolution_deg: float = 0.1,
    contains_sensor: ContainsSensor = "raise",
) -> list[NDArray[np.float64]]:
    """``visibility`` of many frames in one call (a lidar dataset, a recorded episode): one array per frame.

    Equal to ``[visibility(s, o, ...) for s, o in zip(scenes, origins)]``. With ``method="exact"`` all frames
    go through the kernel together, so the fixed cost of a call is paid once, not per frame.

    Parameters
    ----------
    scenes : sequence of array_like, each (N_k, 7)
        The boxes to score in each frame (frames may have different counts, also 0).
    origins : array_like, shape (3,) or (F, 3)
        The sensor position of each frame, or one for all.
    occluders : None, array_like (M, 7), or sequence of F array_likes
        Occluders shared by every frame, or one set per frame.
    ordering, method, resolution_deg, contains_sensor
        As in ``visibility``.

    Returns
    -------
    list of ndarray of float64
        ``out[k]`` has one value per box of ``scenes[k]`` (fewer under ``contains_sensor="drop"``).

    Raises
    ------
    ValueError
        As ``visibility``, naming the frame: ``scenes[3] row 1: ...``.

    Examples
    --------
    >>> import numpy as np, simvis
    >>> truck, car = [9.0, 4.0, 1.9, 12.0, 2.5, 3.8, 0.0], [5.0, 8.0, 0.8, 4.6, 1.9, 1.6, 0.0]
    >>> out = simvis.visibility_many([[truck, car], [car], []], origins=[(0, 0, 1.8), (0, 0, 1.8), (0, 0, 1.8)])
    >>> [v.round(3).tolist() for v in out]
    [[1.0, 0.471], [1.0], []]
    """
    if isinstance(scenes, np.ndarray) and scenes.ndim == 2:
        raise ValueError("scenes: got one (N, 7) array; pass a sequence of scenes (or call visibility)")
    try:
        scenes = list(scenes)
    except TypeError:
        raise ValueError(f"scenes: expected a sequence of (N, 7) box arrays, got {type(scenes).__name__}") from None
    f = len(scenes)
    o_list = _per_frame(origins, f, "origins", row_ndim=1)
    occ_list = [None] * f if occluders is None else _per_frame(occluders, f, "occluders", row_ndim=2)
    frames = []
    for k in range(f):
        try:
            b, o, occ = _check_inputs(scenes[k], o_list[k], occ_list[k], ordering, method, resolution_deg,
                                      contains_sensor)
            b, occ, inside = _apply_sensor_policy(b, o, occ, contains_sensor)
        except ValueError as exc:
            raise ValueError(f"scenes[{k}]: {exc}" if not str(exc).startswith("origin") else
                             f"origins[{k}]: {exc}") from None
        frames.append((b, o, occ, inside))
    if method != "exact":
        vis = [_visibility_checked(b, o, occ, ordering, method, resolution_deg) for b, o, occ, _ in frames]
    else:
        vis = _kernel_many([(b, o, occ) for b, o, occ, _ in frames], ordering)
    return [_with_policy_values(v, inside, contains_sensor) for (_, _, _, inside), v in zip(frames, vis)]


def probe_visibility(
    probes: ArrayLike,
    origin: ArrayLike = (0.0, 0.0, 0.0),
    *,
    occluders: ArrayLike | None,
    ordering: Ordering = "depth",
    method: Method = "exact",
    resolution_deg: float = 0.1,
    contains_sensor: ContainsSensor = "raise",
) -> NDArray[np.float64]:
    """Visibility of each probe box against ``occluders`` only: probes never occlude each other.

    A probe is a hypothetical box ("could a road user stand here unseen?"): each one is scored as if it were the
    only probe in the scene, so ``probe_visibility(P, o, occluders=M)[k]`` equals
    ``visibility([P[k]], o, occluders=M)[0]`` -- the same exact geometry, depth ordering, tie rule (a tie hides
    neither), interpenetration rule (a probe that overlaps an occluder is hidden exactly where the occluder is
    entered first) and policy for a box containing the sensor -- but all probes go through one kernel call,
    whose broad phase never pairs two probes.

    Parameters
    ----------
    probes : array_like, shape (N, 7)
        The probe boxes, rows ``[x, y, z, dx, dy, dz, heading]`` (``simvis.boxes``), in ``origin``'s frame.
    origin : array_like, shape (3,)
        Sensor position, metres.
    occluders : array_like, shape (M, 7), or None
        The boxes that block sight (keyword only and required: a probe map is only meaningful against what the
        sensor knows to be there). ``None`` or an empty array: every probe is visible.
    ordering, method, resolution_deg
        As in ``visibility``. ``method="raster"`` scores one probe at a time (a cross-check, slow).
    contains_sensor : {"raise", "zero", "one", "drop"}
        As in ``visibility``, for probes and occluders alike (the one policy, ``simvis.boxes.contains_origin``).

    Returns
    -------
    ndarray of float64, shape (N,)
        (fewer rows under ``contains_sensor="drop"``). A probe that no occluder covers has visibility exactly 1.

    Raises
    ------
    ValueError
        As ``visibility``: a bad row (named), the origin inside a box under ``contains_sensor="raise"``, a bad
        option.

    Examples
    --------
    >>> import numpy as np, simvis
    >>> barrier = [[10.0, 0.0, 0.5, 0.5, 8.0, 1.0, 0.0]]        # a barrier 1 m high, 10 m ahead
    >>> car = [20.0, 0.0, 0.75, 4.5, 1.9, 1.5, 0.0]             # a car-sized probe behind it
    >>> truck = [32.0, 0.0, 1.9, 12.0, 2.5, 3.8, 0.0]           # a truck-sized probe behind the car probe
    >>> simvis.probe_visibility([car, truck], origin=(0, 0, 1.8), occluders=barrier).round(3)
    array([0.735, 1.   ])
    >>> simvis.visibility([car, truck], origin=(0, 0, 1.8), occluders=barrier).round(3)   # as real boxes
    array([0.735, 0.619])
    """
    return _scored(_probe_visibility_checked, probes, origin, occluders, ordering, method, resolution_deg,
                   contains_sensor)


def _scored(score, boxes, origin, occluders, ordering, method, resolution_deg, contains_sensor):
    """The one front end of ``visibility`` and ``probe_visibility``: inputs checked, the sensor policy applied,
    ``score(boxes, origin, occluders, ordering, method, resolution_deg)`` of what is left, and the boxes that
    contain the sensor filled in by the policy."""
    b, o, occ = _check_inputs(boxes, origin, occluders, ordering, method, resolution_deg, contains_sensor)
    b, occ, inside = _apply_sensor_policy(b, o, occ, contains_sensor)
    return _with_policy_values(score(b, o, occ, ordering, method, resolution_deg), inside, contains_sensor)


def _with_policy_values(vis, inside, policy):
    """``vis`` of the boxes that do not contain the sensor, with the policy's value (0 under "zero", else 1) at
    the boxes that do (``inside``; None: every box was scored)."""
    if inside is None:
        return vis
    out = np.full(len(inside), 0.0 if policy == "zero" else 1.0)
    out[~inside] = vis
    return out


def _probe_visibility_checked(p, o, occ, ordering, method, resolution_deg):
    """``probe_visibility`` of validated inputs, no box containing the sensor."""
    if len(p) == 0 or len(occ) == 0:
        return np.ones(len(p))
    if method == "raster":
        return np.concatenate([_visibility_checked(p[k : k + 1], o, occ, ordering, method, resolution_deg)
                               for k in range(len(p))])
    allb = np.concatenate([p, occ])
    if method == "exact-shapely":
        return _exact_visibility(allb, o, len(p), ordering, targets_occlude=False)
    return _kernel_probe_visibility(allb, o, len(p), ordering)


def _per_frame(value, f: int, name: str, row_ndim: int) -> list:
    """``value`` as one item per frame: shared when it has the dimensions of one item (an origin (3,), an
    occluder array (M, 7) or ``[]``), else a sequence of ``f`` items."""
    try:
        nd = np.ndim(np.ma.getdata(value) if np.ma.isMaskedArray(value) else value)
    except ValueError:
        nd = None  # ragged: one item per frame
    if nd == row_ndim or (row_ndim == 2 and nd == 1 and len(value) == 0):
        return [value] * f
    try:
        items = list(value)
    except TypeError:
        raise ValueError(f"{name}: expected one for all scenes or a sequence of {f}, got {value!r}") from None
    if len(items) != f:
        raise ValueError(f"{name}: {len(items)} given for {f} scenes (give one per scene, or one for all)")
    return items


#: Boxes per kernel call of ``visibility_many``: enough to amortize a call's fixed cost over small frames, few
#: enough that the arrays of one call stay in cache.
_MANY_BATCH = 2000


def _kernel_many(frames, ordering: Ordering) -> list[NDArray[np.float64]]:
    """The kernel route over validated frames ``(boxes, origin, occluders)``, in batches of about
    ``_MANY_BATCH`` boxes."""
    out, batch, size = [], [], 0
    for fr in frames:
        batch.append(fr)
        size += len(fr[0]) + len(fr[2])
        if size >= _MANY_BATCH:
            out.extend(_kernel_batch(batch, ordering))
            batch, size = [], 0
    if batch:
        out.extend(_kernel_batch(batch, ordering))
    return out


def _kernel_batch(frames, ordering: Ordering) -> list[NDArray[np.float64]]:
    """The kernel route over several validated frames ``(boxes, origin, occluders)`` in one call."""
    rows, origin, target, group, counts = [], [], [], [], []
    for k, (b, o, occ) in enumerate(frames):
        n = len(b) + len(occ)
        rows.extend([b, occ])
        origin.append(np.broadcast_to(o, (n, 3)))
        target.append(np.arange(n) < len(b))
        group.append(np.full(n, k, dtype=np.intp))
        counts.append(len(b))
    allb = np.concatenate(rows) if rows else np.zeros((0, 7))
    if len(allb) == 0 or sum(counts) == 0:
        return [np.zeros(c) for c in counts]
    target = np.concatenate(target)
    vis = _kernel_visibility(allb, np.concatenate(origin), target, ordering, np.concatenate(group))
    return np.split(vis[target], np.cumsum(counts)[:-1])


def _check_inputs(boxes, origin, occluders, ordering, method, resolution_deg, contains_sensor):
    """The one validation of ``visibility``'s arguments: ``(boxes, origin, occluders)`` as float64 arrays."""
    b = validate_boxes(boxes, "boxes")
    o = validate_origin(origin)
    occ = validate_boxes([] if occluders is None else occluders, "occluders")
    if ordering not in ("depth", "center"):
        raise ValueError(f"ordering: {ordering!r} is not one of 'depth', 'center'")
    if method not in _METHODS:
        raise ValueError(f"method: {method!r} is not one of {', '.join(map(repr, _METHODS))}")
    if contains_sensor not in _POLICIES:
        raise ValueError(f"contains_sensor: {contains_sensor!r} is not one of {', '.join(map(repr, _POLICIES))}")
    if isinstance(resolution_deg, (bool, np.bool_)) or not isinstance(resolution_deg, (int, float, np.integer,
                                                                                        np.floating)):
        raise ValueError(f"resolution_deg: {resolution_deg!r} is not a number of degrees")
    if not (np.isfinite(resolution_deg) and 0 < resolution_deg <= 10):
        raise ValueError(f"resolution_deg: {resolution_deg} must be in (0, 10]")
    return b, o, occ


def _apply_sensor_policy(b, o, occ, policy):
    """Boxes and occluders left after the sensor policy, and the mask of scored boxes that contain the sensor
    (None when they are scored as usual, i.e. under "raise" or "drop")."""
    inside, inside_occ = _contains_origin(b, o), _contains_origin(occ, o)
    if policy == "raise":
        if inside.any():
            check_origin_outside(b, o, "boxes")  # the one message, naming the row
        if inside_occ.any():
            check_origin_outside(occ, o, "occluders")
        return b, occ, None
    if inside_occ.any():
        occ = occ[~inside_occ]
    if not inside.any():
        return b, occ, (None if policy == "drop" else inside)
    return b[~inside], occ, (None if policy == "drop" else inside)


def _contains_origin(boxes: NDArray[np.float64], origin: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``simvis.boxes.contains_origin`` by its compiled twin (``simvis.kernel.contains_origin``, the same
    arithmetic): the policy's test costs microseconds, not the ~20 numpy calls of the reference."""
    from . import kernel

    if len(boxes) == 0:
        return np.zeros(0, dtype=bool)
    return kernel.contains_origin(boxes, origin, np.cos(boxes[:, 6]), np.sin(boxes[:, 6]), _SURFACE_TOL)


def _visibility_checked(b, o, occ, ordering, method, resolution_deg):
    """``visibility`` of validated inputs, no box containing the sensor."""
    if len(b) == 0:
        return np.zeros(0)
    allb = np.concatenate([b, occ]) if len(occ) else b
    if method == "raster":
        from .raster import raster_visibility

        return raster_visibility(allb, o, len(b), ordering=ordering, resolution_deg=float(resolution_deg))
    if method == "exact-shapely":
        return _exact_visibility(allb, o, len(b), ordering)
    return _kernel_visibility(allb, o, len(b), ordering)


# --------------------------------------------------------------------------------------------------------------
# exact method
# --------------------------------------------------------------------------------------------------------------


#: Candidate pairs handled at once: the pair stages' temporaries stay bounded (memory near-linear in the boxes).
_PAIR_CHUNK = 1 << 17


def _candidate_pair_chunks(
    poly_box: NDArray[np.intp], poly_face: NDArray[np.intp], bounds: NDArray[np.float64], n_targets,
    targets_occlude: bool = True,
):
    """Unordered pairs of polygons on the same face whose chart bounds overlap, at least one of a target, in
    chunks of about ``_PAIR_CHUNK`` u-overlapping pairs: ``(a, b)`` polygon index arrays.

    Sort and sweep: polygons are sorted by face, then by their lower u bound; each one is paired with the
    polygons that start before it ends on u, and those are filtered on v. The cost grows with the number of
    overlapping pairs, not with N^2, so sparse scenes stay cheap. With ``targets_occlude=False`` (probes) a pair
    of two targets is dropped too: exactly one of the two is a target.
    """
    from . import kernel

    # a face offset on u keeps different faces apart (chart coordinates lie in [-1, 1])
    key = 4.0 * poly_face
    order = np.lexsort((bounds[:, 0], poly_face))
    lo, hi = bounds[order, 0] + key[order], bounds[order, 2] + key[order]
    pos = np.arange(len(order))
    end = np.searchsorted(lo, hi, side="left")  # polygons after `pos` starting before `hi` overlap on u
    n = np.maximum(end - pos - 1, 0)
    is_t = _is_target(poly_box, n_targets)
    csum = np.cumsum(n)
    cuts = np.searchsorted(csum, np.arange(_PAIR_CHUNK, int(csum[-1]) if len(csum) else 0, _PAIR_CHUNK))
    bounds = np.ascontiguousarray(bounds, dtype=np.float64)
    order, end = order.astype(np.int64), end.astype(np.int64)
    for p0, p1 in zip(np.r_[0, cuts], np.r_[cuts, len(pos)]):
        # the v test and the target test on the fly (simvis.kernel.sweep_pairs): occluder-occluder pairs are
        # never needed, target-target pairs not when targets are probes
        a, b = kernel.sweep_pairs(order, end, bounds, np.ascontiguousarray(is_t), bool(targets_occlude), int(p0),
                                  int(p1))
        if len(a):
            yield a.astype(np.intp), b.astype(np.intp)


def candidate_pairs(
    poly_box: ArrayLike, poly_face: ArrayLike, bounds: ArrayLike, n_targets
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The exact method's broad phase: unordered pairs of chart polygons on the same face whose bounds overlap
    (strictly), at least one of them a target's.

    Parameters
    ----------
    poly_box, poly_face : array_like of int, shape (P,)
        The box and the cube face (or any group key) of each polygon.
    bounds : array_like, shape (P, 4)
        Chart bounds ``[u_min, v_min, u_max, v_max]``.
    n_targets : int or bool array
        Boxes ``< n_targets`` are scored (or a mask over the boxes).

    Returns
    -------
    (a, b) : ndarrays of int
        Polygon indices of each pair, each pair once.

    Examples
    --------
    >>> a, b = candidate_pairs([0, 1, 2], [0, 0, 1], [[0, 0, 1, 1], [0.5, 0.5, 2, 2], [0, 0, 1, 1]], 3)
    >>> a.tolist(), b.tolist()
    ([0], [1])
    """
    poly_box, poly_face = np.asarray(poly_box, dtype=np.intp), np.asarray(poly_face, dtype=np.intp)
    bounds = np.asarray(bounds, dtype=np.float64)
    chunks = list(_candidate_pair_chunks(poly_box, poly_face, bounds, n_targets))
    if not chunks:
        e = np.zeros(0, dtype=np.intp)
        return e, e
    return np.concatenate([c[0] for c in chunks]), np.concatenate([c[1] for c in chunks])


def _directed_pairs(
    allb: NDArray[np.float64], origin: NDArray[np.float64], poly_box: NDArray[np.intp], poly_face: NDArray[np.intp],
    bounds: NDArray[np.float64], n_targets, ordering: Ordering, targets_occlude: bool = True,
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.int8]]:
    """Directed (target polygon, other polygon) entries of overlapping polygons and their order: +1 the other
    box is first along every shared ray, 0 the two interpenetrate, ``_NEITHER`` neither hides the other
    (entries with -1 are dropped). Shared by both exact routes; computed chunk by chunk.

    Coincident boxes (the same box written twice, or with another spelling of its heading, within rounding)
    tie along every shared ray; the one tie rule is that a tie hides neither. ``targets_occlude=False``: targets
    never occlude each other (probes).
    """
    from . import kernel

    rel = allb[:, :3] - origin
    if ordering == "depth":
        cos_h, sin_h = np.cos(allb[:, 6]), np.sin(allb[:, 6])
    out_tp, out_op, out_order = [np.zeros(0, dtype=np.intp)], [np.zeros(0, dtype=np.intp)], [np.zeros(0, np.int8)]
    for pa, pb in _candidate_pair_chunks(poly_box, poly_face, bounds, n_targets, targets_occlude):
        ia, ib = poly_box[pa], poly_box[pb]
        if ordering == "depth":
            # separating axes, and coincident boxes (within rounding) tie: simvis.kernel.depth_order
            order_ab = kernel.depth_order(allb, rel, cos_h, sin_h, ia.astype(np.int64), ib.astype(np.int64),
                                          _NEITHER)
        else:
            da, db = np.linalg.norm(rel[ia], axis=1), np.linalg.norm(rel[ib], axis=1)
            # equal centre distances: neither occludes the other (the rule needs a strictly nearer centre)
            order_ab = np.where(db < da, 1, np.where(db > da, -1, _NEITHER)).astype(np.int8)
        ta, tb = _is_target(ia, n_targets), _is_target(ib, n_targets)
        tp, op = np.concatenate([pa[ta], pb[tb]]), np.concatenate([pb[ta], pa[tb]])
        order = np.concatenate([order_ab[ta], np.where(np.abs(order_ab[tb]) == 1, -order_ab[tb], order_ab[tb])])
        keep = order != -1
        out_tp.append(tp[keep])
        out_op.append(op[keep])
        out_order.append(order[keep].astype(np.int8))
    return np.concatenate(out_tp), np.concatenate(out_op), np.concatenate(out_order)


def _is_target(box: NDArray[np.intp], n_targets) -> NDArray[np.bool_]:
    """Whether rows ``box`` are scored: ``n_targets`` is a count (the first rows) or a mask over all boxes."""
    if np.ndim(n_targets) == 0:
        return box < n_targets
    return n_targets[box]


def _per_box(origin: NDArray[np.float64], rows) -> NDArray[np.float64]:
    """The origin of boxes ``rows``: the one origin (3,), or their rows of one origin per box (N, 3)."""
    return origin if origin.ndim == 1 else origin[rows]


def _interpenetration_pieces(
    bi: NDArray[np.float64], bj: NDArray[np.float64], origin: NDArray[np.float64], face: int
) -> list:
    """Chart polygons on ``face`` of the directions where box ``j`` is entered before box ``i`` (both hit).

    Over each pair of front faces (one of each box) the entry depths are ``h / (n . d)``; ``t_j < t_i`` is the
    half-space ``(h_i n_j - h_j n_i) . d > 0``: a plane through the origin. Each piece is the cone of face
    ``fi`` intersected with the cone of face ``fj`` and that half-space, so the split is exact.
    """
    pair = np.stack([bi, bj])
    corners = box_corners(pair) - origin  # (2, 8, 3)
    normals = face_normals(pair)  # (2, 6, 3)
    front = front_faces(pair, origin)
    planes = []
    for fi in np.flatnonzero(front[0]):
        for fj in np.flatnonzero(front[1]):
            rows = []
            for box, f in ((0, fi), (1, fj)):
                quad = corners[box, FACES[f]]
                edge_n = np.cross(quad, np.roll(quad, -1, axis=0))  # edges' planes through the origin
                centre = quad.mean(axis=0)
                edge_n *= np.sign(edge_n @ centre)[:, None]
                if box == 0:
                    # beyond the target's own silhouette there is nothing to hide: leave those sides open, so
                    # that no piece runs exactly along the target's outline (overlays are fragile there)
                    edge_n = edge_n[front[0][_FACE_EDGE_NEIGHBOUR[f]]]
                rows.append(edge_n)
            ni, nj = normals[0, fi], normals[1, fj]
            h_i, h_j = ni @ corners[0, FACES[fi][0]], nj @ corners[1, FACES[fj][0]]
            w = h_i * nj - h_j * ni
            if np.linalg.norm(w) <= 1e-9 * (abs(h_i) + abs(h_j)):
                continue  # the same plane: equal depth on every shared ray, a tie leaves both visible
            rows.append(w[None])
            p = np.concatenate(rows)
            p /= np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-300)
            planes.append(p)
    if not planes:
        return []
    polys = cone_polygons(np.stack(planes), face)
    return [p for p in polys if p is not None]


@dataclass(frozen=True)
class Regions:
    """Exact visible regions on the cube-face charts, one entry per (box, face) polygon.

    Attributes
    ----------
    box : (P,) int
        Row of the box in ``boxes`` followed by ``occluders``.
    face : (P,) int
        Cube face (``simvis.spherical.FACE_FRAMES`` order) of the chart.
    outline : (P,) object
        Shapely polygons: the box's whole projection on that face (chart coordinates).
    visible : (P,) object
        Shapely geometries: the part of ``outline`` that nothing in front covers.
    area, visible_area : (P,) float
        Solid angles of ``outline`` and ``visible``, sr.
    """

    box: NDArray[np.intp]
    face: NDArray[np.intp]
    outline: NDArray[np.object_]
    visible: NDArray[np.object_]
    area: NDArray[np.float64]
    visible_area: NDArray[np.float64]


def visible_regions(
    boxes: ArrayLike,
    origin: ArrayLike = (0.0, 0.0, 0.0),
    *,
    ordering: Ordering = "depth",
    occluders: ArrayLike | None = None,
) -> Regions:
    """The exact method's geometry: every box's projection and its visible part, per cube face (for plots
    and for users who need more than the ratio), computed on the shapely route.

    Occluders are scored too here (their rows follow the boxes). Same arguments and errors as ``visibility``
    (a box containing the sensor is always refused here).

    Examples
    --------
    >>> import numpy as np
    >>> r = visible_regions([[10, 0, 0.75, 4.5, 1.9, 1.5, 0], [20, 0, 0.75, 4.5, 1.9, 1.5, 0]], (0, 0, 1.8))
    >>> (np.bincount(r.box, weights=r.visible_area) / np.bincount(r.box, weights=r.area)).round(3)
    array([1.   , 0.122])
    """
    b, o, occ = _check_inputs(boxes, origin, occluders, ordering, "exact", 0.1, "raise")
    b, occ, _ = _apply_sensor_policy(b, o, occ, "raise")
    allb = np.concatenate([b, occ]) if len(occ) else b
    return _exact_regions(allb, o, len(allb), ordering)


def _exact_visibility(
    allb: NDArray[np.float64], origin: NDArray[np.float64], n_targets: int, ordering: Ordering,
    targets_occlude: bool = True,
) -> NDArray[np.float64]:
    r = _exact_regions(allb, origin, n_targets, ordering, targets_occlude)
    tgt = r.box < n_targets
    total = np.bincount(r.box[tgt], weights=r.area[tgt], minlength=n_targets)
    seen = np.bincount(r.box[tgt], weights=r.visible_area[tgt], minlength=n_targets)
    # exactly 1 for a box nothing covers: its visible area is its area, term by term
    with np.errstate(invalid="ignore", divide="ignore"):
        vis = np.where(total > 0, seen / np.where(total > 0, total, 1.0), 1.0)
    return np.clip(vis, 0.0, 1.0)


def _exact_regions(
    allb: NDArray[np.float64], origin: NDArray[np.float64], n_targets: int, ordering: Ordering,
    targets_occlude: bool = True,
) -> Regions:
    """Visible regions of the first ``n_targets`` boxes of ``allb`` (the rest only occlude)."""
    if len(allb) == 0:
        e = np.zeros(0)
        return Regions(e.astype(np.intp), e.astype(np.intp), e.astype(object), e.astype(object), e, e)
    poly_box, poly_face, polys, poly_area = box_chart_polygons(allb, origin)
    visible = polys.copy()
    visible_area = poly_area.copy()
    regions = Regions(poly_box, poly_face, polys, visible, poly_area, visible_area)

    tp, op, order = _directed_pairs(allb, origin, poly_box, poly_face, shapely.bounds(polys), n_targets, ordering,
                                    targets_occlude)
    if len(tp) == 0:
        return regions
    i, j = poly_box[tp], poly_box[op]

    # occluder geometries for each target polygon: the whole polygon of a box in front (``occ_src`` is its
    # polygon index), or, for an interpenetrating pair, the exact pieces where the other box is entered first
    front = order == 1
    occ_tp, occ_src, occ_geom = [tp[front]], [op[front]], [polys[op[front]]]
    for k in np.flatnonzero(order == 0):
        pieces = _interpenetration_pieces(allb[i[k]], allb[j[k]], origin, int(poly_face[tp[k]]))
        if pieces:
            occ_tp.append(np.full(len(pieces), tp[k]))
            occ_src.append(np.full(len(pieces), -1))
            occ_geom.append(np.array(pieces + [None], dtype=object)[:-1])
    occ_tp, occ_src, occ_geom = (np.concatenate(x) for x in (occ_tp, occ_src, occ_geom))
    if len(occ_tp) == 0:
        return regions

    shapely.prepare(occ_geom)
    covering = shapely.covers(occ_geom, polys[occ_tp])  # this occluder alone hides the target polygon
    keep = _drop_redundant(occ_tp, occ_src, covering, poly_area)
    hidden = np.zeros(len(polys), dtype=bool)
    hidden[occ_tp[covering]] = True
    visible[hidden] = shapely.Polygon()
    visible_area[hidden] = 0.0
    keep &= ~hidden[occ_tp]
    occ_tp, occ_geom = occ_tp[keep], occ_geom[keep]
    if len(occ_tp) == 0:
        return regions

    # the rest subtract their occluders one at a time, vectorized across targets, largest (nearest) first:
    # about twice as fast as a union of the occluders followed by one difference
    srt = np.lexsort((-shapely.area(occ_geom), occ_tp))
    occ_tp, occ_geom = occ_tp[srt], occ_geom[srt]
    uniq, start, count = np.unique(occ_tp, return_index=True, return_counts=True)
    vis = _subtract_sequential(polys[uniq], occ_geom, start, count)
    visible[uniq] = vis
    visible_area[uniq] = chart_area(vis, poly_face[uniq])
    return regions


def _polygonal(geoms: NDArray[np.object_]) -> NDArray[np.object_]:
    """Only the polygonal parts of overlay results (snap-rounding can leave lines and points in a collection,
    which the next overlay refuses as mixed-dimension input)."""
    mixed = np.flatnonzero(shapely.get_type_id(geoms) == int(shapely.GeometryType.GEOMETRYCOLLECTION))
    if len(mixed) == 0:
        return geoms
    parts, of = shapely.get_parts(geoms[mixed], return_index=True)
    poly = shapely.get_type_id(parts) == _POLYGON_ID
    out = geoms.copy()
    out[mixed] = shapely.Polygon()
    if poly.any():
        keep = np.unique(of[poly])
        out[mixed[keep]] = shapely.multipolygons(parts[poly], indices=np.searchsorted(keep, of[poly]))
    return out


_POLYGON_ID = int(shapely.GeometryType.POLYGON)

#: Grid of the shapely route's overlays, relative to each target polygon's chart size.
SHAPELY_GRID = 1e-11


def _subtract_sequential(
    targets: NDArray[np.object_], occ: NDArray[np.object_], start: NDArray[np.intp], count: NDArray[np.intp]
) -> NDArray[np.object_]:
    """``targets[r]`` minus ``occ[start[r] : start[r] + count[r]]``, one occluder per round for all targets at
    once; a target is dropped from later rounds once empty.

    The overlays run on a grid of ``SHAPELY_GRID`` times each target's size (GEOS snap-rounding): with full
    precision, GEOS 3.14 returns wrong geometry for valid inputs whose vertices differ by one ulp or that leave
    slivers of ~1e-17 sr (a crash pair's A - B came back empty).
    """
    vis = targets.copy()
    alive = np.ones(len(vis), dtype=bool)
    b = shapely.bounds(targets)
    # shapely takes one grid per call: sizes are bucketed by powers of two
    grid = np.exp2(np.floor(np.log2(SHAPELY_GRID * np.maximum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]))))
    for step in range(int(count.max(initial=0))):
        rows = np.flatnonzero(alive & (count > step))
        if len(rows) == 0:
            break
        for g in np.unique(grid[rows]):
            r = rows[grid[rows] == g]
            vis[r] = _polygonal(shapely.difference(vis[r], occ[start[r] + step], grid_size=float(g)))
        alive[rows] = ~shapely.is_empty(vis[rows])
    return vis


def _drop_redundant(
    occ_tp: NDArray[np.intp], occ_src: NDArray[np.intp], covering: NDArray[np.bool_], area: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Mask of occluder entries worth subtracting: an occluder polygon ``p`` of target ``t`` is redundant when
    another occluder ``q`` of ``t`` covers ``p`` on its own (the union is unchanged without ``p``).

    ``covering[e]`` says that entry ``e``'s geometry covers its target polygon; where that target is itself a
    full polygon ``p`` that also occludes other targets, the pair (p covered by q) is reused for them.
    """
    keep = np.ones(len(occ_tp), dtype=bool)
    n_polys = len(area)
    full = np.flatnonzero(occ_src >= 0)
    t_full, p_full = occ_tp[full], occ_src[full]
    # q covers p; with equal areas the polygons are equal and only the lower index may drop the other
    larger = (area[p_full] > area[t_full]) | ((area[p_full] == area[t_full]) & (p_full < t_full))
    cov = covering[full] & larger
    if not cov.any():
        return keep
    covered, coverer = t_full[cov], p_full[cov]  # polygon `covered` lies inside polygon `coverer`
    # every target t that has `coverer` among its occluders: (t, covered) is then redundant
    by_src = np.argsort(p_full, kind="stable")
    lo = np.searchsorted(p_full[by_src], coverer, side="left")
    hi = np.searchsorted(p_full[by_src], coverer, side="right")
    n = hi - lo
    if n.sum() == 0:
        return keep
    pick = by_src[np.repeat(lo, n) + (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n))]
    if n_polys <= 4096:  # a dense (target, occluder) table is cheaper than set membership on keys
        redundant = np.zeros((n_polys, n_polys), dtype=bool)
        redundant[t_full[pick], np.repeat(covered, n)] = True
        keep[full[redundant[t_full, p_full]]] = False
    else:
        redundant_keys = t_full[pick] * n_polys + np.repeat(covered, n)
        keep[full[np.isin(t_full * n_polys + p_full, redundant_keys)]] = False
    return keep


# --------------------------------------------------------------------------------------------------------------
# exact method, convex-piece kernel (simvis.kernel)
# --------------------------------------------------------------------------------------------------------------


def _kernel_polygons(allb: NDArray[np.float64], origin: NDArray[np.float64]):
    """Every box's chart polygons as padded vertex arrays: ``(box, face, uv, nv, area)``, built by
    ``simvis.kernel.chart_polygons`` (the geometry of ``chart_plan``)."""
    from . import kernel

    # a fresh writable C array always: np.ascontiguousarray leaves the read-only broadcast view as it is where no
    # copy is needed (one box, or per-row origins), and numba compiles a second chart_polygons for a read-only one
    origins = np.array(np.broadcast_to(origin, (len(allb), 3)), dtype=np.float64, order="C")
    box, face, uv, nv, area = kernel.chart_polygons(
        np.ascontiguousarray(allb), origins, _SIL_TABLE_I64, _SIL_LEN_I64, CORNER_SIGNS, FACE_FRAMES, _SURFACE_TOL, _AHEAD_TOL, float(_FACE_CAP))
    return box.astype(np.intp), face.astype(np.intp), uv, nv, area


def _polygon_bounds(uv: NDArray[np.float64]) -> NDArray[np.float64]:
    """(K, 4) chart bounds of padded polygons (the padding repeats a real vertex)."""
    # reduced over the last axis of a contiguous (K, 2, MAXV) copy: numpy's reduction over the middle axis of
    # (K, MAXV, 2) takes a slow strided path (4x slower at a few hundred polygons); the values are the same
    t = np.ascontiguousarray(uv.transpose(0, 2, 1))
    return np.concatenate([t.min(axis=2), t.max(axis=2)], axis=1)


_FACES_I64 = FACES.astype(np.int64)
_FACE_EDGE_NEIGHBOUR_I64 = _FACE_EDGE_NEIGHBOUR.astype(np.int64)
_SIL_TABLE_I64, _SIL_LEN_I64 = _SIL_TABLE.astype(np.int64), _SIL_LEN.astype(np.int64)


def _interpenetration_cones(allb, origin, i, j, faces):
    """Vectorized ``_interpenetration_pieces``: for each directed pair (target box ``i``, other box ``j``, chart
    face), the cones where ``j``'s front face ``fj`` is entered before ``i``'s front face ``fi``; returns the
    planes (K, 9, 3), their faces (K,) and the entry each belongs to (K,). The planes are built by
    ``simvis.kernel.interpenetration_planes`` from the boxes' corners, normals and front faces."""
    from . import kernel

    boxes = np.unique(np.concatenate([i, j]))
    sub, org = allb[boxes], _per_box(origin, boxes)
    corners = box_corners(sub) - (org if org.ndim == 1 else org[:, None])
    li, lj = np.searchsorted(boxes, i), np.searchsorted(boxes, j)
    planes, owner = kernel.interpenetration_planes(corners, face_normals(sub), front_faces(sub, org), _FACES_I64,
                                                   _FACE_EDGE_NEIGHBOUR_I64, li.astype(np.int64),
                                                   lj.astype(np.int64))
    owner = owner.astype(np.intp)
    return planes, faces[owner], owner


def _kernel_visibility(
    allb: NDArray[np.float64], origin: NDArray[np.float64], n_targets, ordering: Ordering,
    group: NDArray[np.intp] | None = None, targets_occlude: bool = True,
) -> NDArray[np.float64]:
    """``method="exact"``: the geometry of ``_exact_regions`` with the overlays done by ``simvis.kernel``.

    ``n_targets`` is a count (the first rows are scored, the result has that length) or a mask over the rows
    (the result has one value per row, meaningful where the mask is set). Several frames go in one call with
    ``origin`` (N, 3) one per row and ``group`` (N,) the frame of each row: boxes of different frames never
    meet. ``targets_occlude=False``: the targets are probes, scored against the other rows only.
    """
    from . import kernel

    box, face, uv, nv, area = _kernel_polygons(allb, origin)
    tgt = _is_target(box, n_targets)
    n_out = int(n_targets) if np.ndim(n_targets) == 0 else len(allb)
    total = np.bincount(box[tgt], weights=area[tgt], minlength=n_out)
    seen_poly = area.copy()
    key = face if group is None else face + 6 * group[box]  # pairs only within one face of one frame
    tp, op, order = _directed_pairs(allb, origin, box, key, _polygon_bounds(uv), n_targets, ordering,
                                    targets_occlude)
    front = order == 1
    occ_tp, occ_src = tp[front], op[front]
    meet = np.flatnonzero(order == 0)
    if len(meet):
        planes, pface, owner = _interpenetration_cones(allb, origin, box[tp[meet]], box[op[meet]], face[tp[meet]])
        if len(planes):
            puv = np.zeros((len(planes), kernel.MAXV, 2))
            pnv = np.zeros(len(planes), dtype=np.int64)
            parea = np.zeros(len(planes))
            kernel.cones_to_polygons(planes, pface, FACE_FRAMES, puv, pnv, parea)
            has = pnv >= 3
            base = len(uv)
            uv, nv = np.concatenate([uv, puv[has]]), np.concatenate([nv, pnv[has]])
            face = np.concatenate([face, pface[has]])
            area = np.concatenate([area, parea[has]])
            occ_tp = np.concatenate([occ_tp, tp[meet[owner[has]]]])
            occ_src = np.concatenate([occ_src, base + np.arange(int(has.sum()))])
    if len(occ_tp):
        # largest (nearest) occluders first: they leave the fewest pieces for the rest
        srt = np.lexsort((-area[occ_src], occ_tp))
        occ_tp, occ_src = occ_tp[srt], occ_src[srt]
        uniq, start = np.unique(occ_tp, return_index=True)
        bounds = np.append(start, len(occ_tp)).astype(np.int64)
        seen_poly[uniq] = kernel.subtract_occluders(uv, nv, face, FACE_FRAMES, uniq.astype(np.int64), bounds,
                                                     occ_src.astype(np.int64))
    n_poly = len(box)
    seen = np.bincount(box[tgt], weights=seen_poly[:n_poly][tgt], minlength=n_out)
    with np.errstate(invalid="ignore", divide="ignore"):
        vis = np.where(total > 0, seen / np.where(total > 0, total, 1.0), 1.0)
    return np.clip(vis, 0.0, 1.0)


def _kernel_probe_visibility(allb: NDArray[np.float64], origin: NDArray[np.float64], n_probes: int,
                             ordering: Ordering) -> NDArray[np.float64]:
    """``probe_visibility``'s exact route: the first ``n_probes`` rows scored against the rest in one compiled pass
    (``simvis.kernel.probe_visibility``: the geometry and order of ``_kernel_visibility`` for one probe at a time,
    with no Python work per probe or per pair)."""
    from . import kernel

    # cosines and sines by numpy, as the other routes take them (the same decisions at touching pairs)
    return kernel.probe_visibility(
        np.ascontiguousarray(allb), origin, int(n_probes), np.cos(allb[:, 6]), np.sin(allb[:, 6]),
        ordering == "depth", _NEITHER, _SIL_TABLE_I64, _SIL_LEN_I64, CORNER_SIGNS, FACE_FRAMES, _FACES_I64,
        _FACE_EDGE_NEIGHBOUR_I64, _SURFACE_TOL, _AHEAD_TOL, float(_FACE_CAP))
