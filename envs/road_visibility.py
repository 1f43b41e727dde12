"""Road visibility: for each stretch of each lane, whether a road user could stand there unseen by the ego.

Per-object visibility describes only the objects perception lists; a hazard that is not listed yet is on the
road somewhere the ego cannot see. This module places hypothetical boxes (*probes*) of a reference vehicle
class along the centre line of every lane within ``perception_range``, with the lane's heading, and scores them
with :func:`simvis.probe_visibility` (probes never occlude each other) against what the ego *knows*:

* the boxes its perception mode lists (under ``calibrated`` a missed vehicle occludes nothing in the ego's map;
  the reported poses and sizes, not the true ones), and
* the map's static occluders (``envs.occluders``: buildings, parked trucks).

The ego's own body is never an occluder. A probe whose footprint overlaps a perceived box (or the ego's own
footprint) is *occupied*: a road user is known to be there, so it is reported apart from *hidden*. A probe
farther than ``perception_range`` (nearest point, ground plane, as for objects) counts as hidden.

``shadow="2d"`` is the ablation of what 2D simulators do (and the ``shadowed`` rule): every occluder's footprint
extruded to infinite height. It is exact, not an approximation: an occluder taller than both the sensor and
every probe blocks each sensor-to-probe ray exactly where an infinitely tall one does, since the height along
such a segment lies between its ends.

:class:`RoadVisibility` and :class:`LaneVisibility` are the contract planners build on (``env.unwrapped
.road_visibility()``, ``info["road_visibility"]``).
"""

from __future__ import annotations

import copy
import weakref
from dataclasses import dataclass, fields, replace

import numpy as np
from highway_env.road.lane import StraightLane

import simvis

from .scene import world_to_ego

#: The shadow models: ``"3d"`` the boxes as they are, ``"2d"`` footprints of infinite height, ``"lidar"`` the
#: detector's lidar rays (:mod:`envs.lidar_road_visibility`; ``perception="detector"`` only).
SHADOWS = ("3d", "2d", "lidar")


def _same(a, b) -> bool:
    """Field equality for the dataclasses below: arrays compared element-wise (determinism checks)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.shape(a) == np.shape(b) and bool(np.array_equal(a, b))
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def _fields_equal(x, y) -> bool:
    return all(_same(getattr(x, f.name), getattr(y, f.name)) for f in fields(x))


@dataclass(frozen=True, eq=False)
class LaneVisibility:
    """The probes of one lane and what the ego can see of them.

    Attributes
    ----------
    lane_index : tuple
        highway-env's lane index ``(from, to, id)``.
    s : ndarray of float64, shape (K,)
        Probe centres in the lane's own longitudinal coordinate (``lane.local_coordinates(...)[0]``), metres,
        increasing, ``spacing`` apart.
    visibility : ndarray of float64, shape (K,)
        Each probe's visibility in [0, 1] (:func:`simvis.probe_visibility`); 0 beyond ``perception_range``.
    occupied : ndarray of bool, shape (K,)
        The probe's footprint overlaps a perceived box or the ego's footprint.
    hidden : ndarray of bool, shape (K,)
        Not occupied, and visibility below the threshold or beyond ``perception_range``.
    stretches : tuple of (float, float)
        Hidden intervals ``(s_start, s_end)`` of the lane: runs of consecutive hidden probes, each extended by
        half a spacing on both sides (clipped to the lane), in increasing order.
    in_range : ndarray of bool, shape (K,)
        The probe's nearest point is within ``perception_range`` of the sensor (ground plane).
    """

    lane_index: tuple
    s: np.ndarray
    visibility: np.ndarray
    occupied: np.ndarray
    hidden: np.ndarray
    stretches: tuple[tuple[float, float], ...]
    in_range: np.ndarray

    def __eq__(self, other: object) -> bool:
        return _fields_equal(self, other) if isinstance(other, LaneVisibility) else NotImplemented

    __hash__ = None  # arrays inside

    def first_hidden(self, s_from: float = -np.inf) -> float | None:
        """Start of the first hidden stretch that ends after ``s_from`` (``max(start, s_from)``), or None.

        >>> lv = LaneVisibility(("a", "b", 0), np.array([1.0, 3.0, 5.0]), np.array([1.0, 0.0, 0.0]),
        ...                     np.zeros(3, bool), np.array([False, True, True]), ((2.0, 6.0),), np.ones(3, bool))
        >>> lv.first_hidden(), lv.first_hidden(4.0), lv.first_hidden(7.0)
        (2.0, 4.0, None)
        """
        for a, b in self.stretches:
            if b > s_from:
                return float(max(a, s_from))
        return None


@dataclass(frozen=True, eq=False)
class RoadVisibility:
    """Road visibility of one step: one :class:`LaneVisibility` per lane within range.

    Attributes
    ----------
    lanes : tuple of LaneVisibility
        In the road network's lane order.
    threshold : float
        A probe with visibility below it (and not occupied) is hidden.
    spacing : float
        Metres between probe centres along a lane.
    probe_size : (float, float, float)
        Probe length, width, height, metres.
    probe_class : str
        The reference class the probes stand for.
    shadow : str
        ``"3d"``, ``"2d"`` (footprints of infinite height) or ``"lidar"`` (the lidar's rays).
    constant : bool
        True for the constant "all visible" map (:meth:`all_visible`).
    """

    lanes: tuple[LaneVisibility, ...]
    threshold: float
    spacing: float = 0.0
    probe_size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    probe_class: str = ""
    shadow: str = "3d"
    constant: bool = False

    def __eq__(self, other: object) -> bool:
        return _fields_equal(self, other) if isinstance(other, RoadVisibility) else NotImplemented

    __hash__ = None  # arrays inside

    def lane(self, lane_index) -> LaneVisibility | None:
        """The lane with index ``(from, to, id)``, or None if it is not within range.

        >>> rv = RoadVisibility((LaneVisibility(("a", "b", 0), *[np.zeros(0)] * 4, (), np.zeros(0, bool)),), 0.1)
        >>> rv.lane(("a", "b", 0)).lane_index, rv.lane(("a", "b", 1))
        (('a', 'b', 0), None)
        """
        key = tuple(lane_index)
        for lv in self.lanes:
            if lv.lane_index == key:
                return lv
        return None

    @property
    def lane_indices(self) -> tuple[tuple, ...]:
        """The lane indices of :attr:`lanes`, in order."""
        return tuple(lv.lane_index for lv in self.lanes)

    def all_visible(self) -> RoadVisibility:
        """The same probes with every probe visible and nothing hidden (the control arm's constant map).

        Occupancy is kept (it is what perception lists, not what it cannot see).

        >>> lv = LaneVisibility(("a", "b", 0), np.array([1.0]), np.array([0.0]), np.zeros(1, bool),
        ...                     np.ones(1, bool), ((0.0, 2.0),), np.zeros(1, bool))
        >>> c = RoadVisibility((lv,), 0.1).all_visible()
        >>> c.lanes[0].visibility, c.lanes[0].hidden, c.lanes[0].stretches, c.constant
        (array([1.]), array([False]), (), True)
        """
        lanes = tuple(
            replace(lv, visibility=np.ones_like(lv.visibility), hidden=np.zeros_like(lv.hidden), stretches=())
            for lv in self.lanes
        )
        return replace(self, lanes=lanes, constant=True)


def merge_stretches(s: np.ndarray, hidden: np.ndarray, spacing: float, length: float) -> tuple:
    """Hidden intervals of a lane from its probes: consecutive hidden probes merged, each run extended by half a
    spacing on both sides and clipped to ``[0, length]``.

    >>> merge_stretches(np.array([2.5, 7.5, 12.5, 17.5]), np.array([True, True, False, True]), 5.0, 19.0)
    ((0.0, 10.0), (15.0, 19.0))
    """
    h = np.asarray(hidden, dtype=bool)
    return stretches_by_lane(np.asarray(s, dtype=np.float64), h, np.zeros(len(h), np.intp),
                              np.array([float(length)]), float(spacing))[0]


def stretches_by_lane(s: np.ndarray, hidden: np.ndarray, lane_of: np.ndarray, lengths: np.ndarray,
                       spacing: float) -> list[tuple]:
    """:func:`merge_stretches` of several lanes' probes at once: ``s``, ``hidden`` and ``lane_of`` (each probe's
    lane, non-decreasing) over all probes, ``lengths`` per lane; one tuple of stretches per lane."""
    out: list[list] = [[] for _ in range(len(lengths))]
    if hidden.any():
        h = hidden.astype(np.int8)
        same_prev = np.concatenate([[False], lane_of[1:] == lane_of[:-1]])
        same_next = np.concatenate([lane_of[:-1] == lane_of[1:], [False]])
        prev_h = np.concatenate([[0], h[:-1]]) * same_prev
        next_h = np.concatenate([h[1:], [0]]) * same_next
        starts = np.flatnonzero(hidden & (prev_h == 0))
        ends = np.flatnonzero(hidden & (next_h == 0))  # the k-th run starts at starts[k] and ends at ends[k]
        half = 0.5 * spacing
        lane = lane_of[starts]
        a = np.maximum(s[starts] - half, 0.0)
        b = np.minimum(s[ends] + half, lengths[lane])
        for k, x, y in zip(lane.tolist(), a.tolist(), b.tolist()):
            out[k].append((x, y))
    return [tuple(x) for x in out]


# ------------------------------------------------------------------------------------------------------------
# probes along the lanes
# ------------------------------------------------------------------------------------------------------------

#: Per road network: spacing -> list of (lane_index, lane, s, xy, heading) over each whole lane (world frame).
_PROBE_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def lane_probe_centres(lane, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Probe centres of a whole lane: ``s`` (K,) at ``(k + 1/2) spacing`` (one at mid-lane if shorter than a
    spacing), world positions (K, 2) on the centre line, headings (K,).

    >>> lane = StraightLane([0.0, 0.0], [10.0, 0.0])
    >>> s, xy, h = lane_probe_centres(lane, 4.0)
    >>> s.tolist(), xy[:, 0].tolist(), h.tolist()
    ([2.0, 6.0], [2.0, 6.0], [0.0, 0.0])
    """
    length = float(lane.length)
    k = int(np.floor(length / spacing))
    s = (np.arange(max(k, 1)) + 0.5) * spacing if k >= 1 else np.array([0.5 * length])
    if type(lane) is StraightLane:  # exact vectorized form of StraightLane.position / heading_at
        xy = np.asarray(lane.start, dtype=np.float64) + s[:, None] * np.asarray(lane.direction, dtype=np.float64)
        head = np.full(len(s), float(lane.heading))
    else:
        xy = np.array([lane.position(float(x), 0.0) for x in s], dtype=np.float64).reshape(-1, 2)
        head = np.array([lane.heading_at(float(x)) for x in s], dtype=np.float64)
    return s, xy, head


#: Straight lanes with more probes than this are windowed around the ego (highway-env's 10 km highway lanes).
_WINDOW_PROBES = 64


@dataclass(frozen=True)
class _NetworkProbes:
    """Every lane's probe centres over the whole lane, concatenated in the network's lane order (world frame)."""

    index: tuple  # lane indices
    lanes: tuple  # lane objects
    start: np.ndarray  # first probe of each lane
    count: np.ndarray  # probes of each lane
    windowed: np.ndarray  # lanes windowed around the ego (long straight lanes)
    s: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    all_probes: np.ndarray  # arange over every probe
    lane_of: np.ndarray  # each probe's lane


def _network_probes(network, spacing: float) -> _NetworkProbes:
    per_net = _PROBE_CACHE.setdefault(network, {})
    if spacing not in per_net:
        index, lanes, parts = [], [], []
        for a, tos in network.graph.items():
            for b, ls in tos.items():
                for i, lane in enumerate(ls):
                    index.append((a, b, i))
                    lanes.append(lane)
                    parts.append(lane_probe_centres(lane, spacing))
        count = np.array([len(p[0]) for p in parts], dtype=np.intp)
        windowed = np.array([type(ln) is StraightLane for ln in lanes], dtype=bool) & (count > _WINDOW_PROBES)
        per_net[spacing] = _NetworkProbes(
            tuple(index), tuple(lanes), np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.intp), count,
            windowed, np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]), np.arange(int(count.sum())),
            np.repeat(np.arange(len(count)), count),
        )
    return per_net[spacing]


def _near_distance(boxes: np.ndarray) -> np.ndarray:
    """Ground distance from the sensor axis to the nearest point of each box's bounding circle (as objects)."""
    return np.hypot(boxes[:, 0], boxes[:, 1]) - 0.5 * np.hypot(boxes[:, 3], boxes[:, 4])


def footprints_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Which boxes of ``a`` (N, 7) have a footprint that overlaps (with positive area) one of ``b`` (M, 7).

    Separating axes of two rectangles (their 4 edge normals, complete for rectangles), on the pairs whose
    bounding circles meet. Touching footprints do not overlap.

    >>> footprints_overlap(np.array([[0, 0, 0, 2, 2, 1, 0], [5, 0, 0, 2, 2, 1, 0]]),
    ...                    np.array([[1.5, 0, 0, 2, 2, 1, 0.3], [7, 0, 0, 2, 2, 1, 0]]))   # the 2nd only touches
    array([ True, False])
    """
    out = np.zeros(len(a), dtype=bool)
    if len(a) == 0 or len(b) == 0:
        return out
    ra, rb = 0.5 * np.hypot(a[:, 3], a[:, 4]), 0.5 * np.hypot(b[:, 3], b[:, 4])
    d2 = (a[:, None, 0] - b[None, :, 0]) ** 2 + (a[:, None, 1] - b[None, :, 1]) ** 2
    ia, ib = np.nonzero(d2 < (ra[:, None] + rb[None, :]) ** 2)
    if len(ia) == 0:
        return out
    pa, pb = a[ia], b[ib]
    d = pb[:, :2] - pa[:, :2]
    ca, sa, cb, sb = np.cos(pa[:, 6]), np.sin(pa[:, 6]), np.cos(pb[:, 6]), np.sin(pb[:, 6])
    cd, sd = np.abs(ca * cb + sa * sb), np.abs(sa * cb - ca * sb)  # |cos|, |sin| of the heading difference
    ha, wa, hb, wb = 0.5 * pa[:, 3], 0.5 * pa[:, 4], 0.5 * pb[:, 3], 0.5 * pb[:, 4]
    separated = (
        (np.abs(d[:, 0] * ca + d[:, 1] * sa) >= ha + cd * hb + sd * wb)
        | (np.abs(-d[:, 0] * sa + d[:, 1] * ca) >= wa + sd * hb + cd * wb)
        | (np.abs(d[:, 0] * cb + d[:, 1] * sb) >= hb + cd * ha + sd * wa)
        | (np.abs(-d[:, 0] * sb + d[:, 1] * cb) >= wb + sd * ha + cd * wa)
    )
    out[ia[~separated]] = True
    return out


def road_visibility(
    env,
    *,
    perceived_boxes: np.ndarray,
    static_occluders: np.ndarray,
    origin: np.ndarray,
    perception_range: float,
    spacing: float,
    probe_size: tuple[float, float, float],
    probe_class: str,
    threshold: float,
    shadow: str = "3d",
    scorer=None,
) -> RoadVisibility:
    """Road visibility of an env's current step from what the ego knows.

    Parameters
    ----------
    env
        An unwrapped simvis env (its road network and ego).
    perceived_boxes : (N, 7)
        The boxes perception lists, ego frame (the ego excluded).
    static_occluders : (M, 7)
        The map's static occluders, ego frame.
    origin : (3,)
        The sensor, ego frame.
    perception_range, spacing, probe_size, probe_class, threshold, shadow
        As the env's ``perception_range`` and ``road_visibility_*`` keys.
    scorer : callable, optional
        ``scorer(probes)`` -> visibility (K,) of the in-range probes (K, 7), ego frame, in place of
        :func:`simvis.probe_visibility` against the perceived boxes and occluders (the lidar map:
        :func:`envs.lidar_road_visibility.lidar_scorer`, with ``shadow="lidar"``).
    """
    if shadow not in SHADOWS:
        raise ValueError(f"shadow: {shadow!r} is not one of {SHADOWS}")
    if shadow == "lidar" and scorer is None:
        raise ValueError("shadow 'lidar': pass the state's lidar scorer (envs.lidar_road_visibility.lidar_scorer)")
    ego = env.vehicle
    length, width, height = (float(x) for x in probe_size)
    reach = float(perception_range) + 0.5 * float(np.hypot(length, width))
    ego_xy = np.asarray(ego.position, dtype=np.float64)

    net = _network_probes(env.road.network, float(spacing))
    lo, hi = net.start.copy(), net.start + net.count
    for k in np.flatnonzero(net.windowed):  # a straight lane's arc length is its chord: the window is exact
        s0 = float(net.lanes[k].local_coordinates(ego_xy)[0])
        a, b = np.searchsorted(net.s[lo[k] : hi[k]], [s0 - reach - spacing, s0 + reach + spacing])
        lo[k], hi[k] = lo[k] + a, lo[k] + b
    nonempty = np.flatnonzero(hi > lo)
    if not net.windowed.any():  # every lane whole: the network's probes as they are (computed once)
        sel, lane_of = net.all_probes, net.lane_of
    elif len(nonempty):
        sel = np.concatenate([np.arange(lo[k], hi[k]) for k in nonempty])
        lane_of = np.repeat(nonempty, hi[nonempty] - lo[nonempty])
    else:
        sel, lane_of = np.zeros(0, np.intp), np.zeros(0, np.intp)
    d = np.hypot(net.xy[sel, 0] - ego_xy[0], net.xy[sel, 1] - ego_xy[1])
    seg = np.concatenate([[0], np.cumsum(hi[nonempty] - lo[nonempty])[:-1]]).astype(np.intp)
    near = np.minimum.reduceat(d, seg) <= reach if len(sel) else np.zeros(0, bool)  # a probe in range
    keep_lane = nonempty[near]
    if len(keep_lane) == 0:
        return RoadVisibility((), float(threshold), float(spacing), (length, width, height), probe_class, shadow)
    lane_near = np.zeros(len(net.index), dtype=bool)
    lane_near[keep_lane] = True
    sel = sel[lane_near[lane_of]]  # the probes of the lanes with a probe in range, in lane order
    kept = [(net.index[k], net.lanes[k], net.s[lo[k] : hi[k]]) for k in keep_lane]

    xy_e, head_e = world_to_ego(env, net.xy[sel], net.heading[sel])
    probes = np.empty((len(xy_e), 7))
    probes[:, :2] = xy_e
    probes[:, 2] = 0.5 * height
    probes[:, 3:6] = (length, width, height)
    probes[:, 6] = head_e

    in_range = _near_distance(probes) <= perception_range
    perceived = np.asarray(perceived_boxes, dtype=np.float64).reshape(-1, 7)
    occ = np.concatenate([perceived, np.asarray(static_occluders, dtype=np.float64).reshape(-1, 7)])
    if len(occ):
        occ = occ[_near_distance(occ) <= perception_range]  # as for objects: beyond range nothing is known
    ego_box = np.array([[0.0, 0.0, 0.0, float(ego.LENGTH), float(ego.WIDTH), 1.0, 0.0]])
    occupied = footprints_overlap(probes, np.concatenate([perceived, ego_box]))
    vis = np.zeros(len(probes))
    idx = np.flatnonzero(in_range)
    if len(idx) and scorer is not None:
        vis[idx] = scorer(probes[idx])
    elif len(idx):
        blockers = occ
        if shadow == "2d" and len(blockers):
            tall = 2.0 * max(float(origin[2]), height) + 1.0  # taller than every sensor-to-probe segment
            blockers = blockers.copy()
            top = np.maximum(blockers[:, 2] + 0.5 * blockers[:, 5], tall)
            blockers[:, 2], blockers[:, 5] = 0.5 * top, top
        vis[idx] = simvis.probe_visibility(probes[idx], origin, occluders=blockers, contains_sensor="one")
    hidden = ~occupied & ((vis < threshold) | ~in_range)

    counts = [len(s) for _, _, s in kept]
    stretches = stretches_by_lane(net.s[sel], hidden, np.repeat(np.arange(len(kept)), counts),
                                   np.array([float(lane.length) for _, lane, _ in kept]), float(spacing))
    lanes, k = [], 0
    for (index, _, s), n, st in zip(kept, counts, stretches):
        sl = slice(k, k + n)
        k += n
        lanes.append(LaneVisibility(lane_index=index, s=s, visibility=vis[sl], occupied=occupied[sl],
                                    hidden=hidden[sl], stretches=st, in_range=in_range[sl]))
    return RoadVisibility(tuple(lanes), float(threshold), float(spacing), (length, width, height), probe_class,
                          shadow)


# ------------------------------------------------------------------------------------------------------------
# the env's road visibility (config keys road_visibility_*, shadow)
# ------------------------------------------------------------------------------------------------------------


def probe_reference(config: dict) -> tuple[str, tuple[float, float, float]]:
    """The probes' class and size ``(length, width, height)`` for an env config.

    ``road_visibility_class=None``: the smallest class ``vehicle_mix`` can spawn (share > 0, smallest volume at
    the low end of its ranges), at the low end of each range (the most hideable road user of the class);
    highway-env's 5 x 2 x 1.5 m car without a mix. A class name: that class of ``vehicle_mix``, else of
    ``simvis.classes``.

    Raises
    ------
    ValueError
        An unknown class name (naming the key and the known classes).

    Examples
    --------
    >>> from simvis.classes import vehicle_mix
    >>> probe_reference({"vehicle_mix": vehicle_mix(), "road_visibility_class": None})
    ('motorcycle', (2.2, 0.8, 1.5))
    >>> probe_reference({"vehicle_mix": vehicle_mix(), "road_visibility_class": "car"})
    ('car', (4.2, 1.8, 1.4))
    """
    from simvis.classes import CLASSES, DEFAULT_VEHICLE_SIZE

    from .vehicles import parse_vehicle_mix

    name = config.get("road_visibility_class")
    mix = parse_vehicle_mix(config.get("vehicle_mix"))
    classes = {c.name: (c.length[0], c.width[0], c.height[0]) for c in CLASSES}
    spawnable = {}
    if mix is not None:
        spawnable = {c.name: (c.length[0], c.width[0], c.height[0]) for c in mix if c.share > 0}
        classes.update({c.name: (c.length[0], c.width[0], c.height[0]) for c in mix})
    if name is None:
        if not spawnable:
            return "car", tuple(float(x) for x in DEFAULT_VEHICLE_SIZE)
        best = min(spawnable, key=lambda k: float(np.prod(spawnable[k])))
        return best, tuple(float(x) for x in spawnable[best])
    if not isinstance(name, str) or name not in classes:
        raise ValueError(f"config key 'road_visibility_class': {name!r} is not a class of vehicle_mix or "
                         f"simvis.classes ({sorted(classes)}), nor None")
    return name, tuple(float(x) for x in classes[name])


#: env -> ((tick, parameters), RoadVisibility, road, reference class) of its last computed step, per source.
_ENV_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_OTHER_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # a shadow other than the config's


def env_road_visibility(env, shadow: str | None = None) -> RoadVisibility:
    """The road visibility of a simvis env's current step, from its config and its perceived state (once per
    step: cached on the state's tick). What ``env.unwrapped.road_visibility()`` returns.

    ``shadow``: one of :data:`SHADOWS` in place of the config's (the comparison of the lidar map with the box
    maps of the same state, ``scripts/bench_road_visibility.py --lidar-agreement``; same probes)."""
    env = env.unwrapped
    cfg = env.config
    shadow = cfg["shadow"] if shadow is None else shadow
    if shadow not in SHADOWS:
        raise ValueError(f"shadow: {shadow!r} is not one of {SHADOWS}")
    if shadow == "lidar" and cfg["perception"] != "detector":
        raise ValueError(f"shadow 'lidar' needs perception 'detector', got {cfg['perception']!r}")
    st = env.simvis_state()
    threshold = cfg["road_visibility_threshold"]
    threshold = float(cfg["min_visibility"] if threshold is None else threshold)
    params = (float(cfg["road_visibility_spacing"]), cfg["road_visibility_class"], threshold, shadow,
              bool(cfg["road_visibility_constant"]), float(cfg["perception_range"]), float(cfg["sensor_height"]))
    cache = _ENV_CACHE if shadow == cfg["shadow"] else _OTHER_CACHE
    hit = cache.get(env)
    if hit is not None and hit[0] == (st.tick, params) and hit[2] is env.road:
        return hit[1]
    # the reference class changes only with the config: parse the mix again only when it differs
    if hit is not None and hit[3][1] == params[1] and hit[3][0] == cfg["vehicle_mix"]:
        reference = hit[3]
    else:
        reference = (copy.deepcopy(cfg["vehicle_mix"]), params[1], *probe_reference(cfg))
    cls, size = reference[2], reference[3]
    from .scene import sensor_origin

    scorer = None
    if shadow == "lidar":
        from .lidar_road_visibility import lidar_scorer, perception_pattern

        scorer = lidar_scorer(st.scene, sensor_origin(env), perception_pattern(cfg))
    rv = road_visibility(
        env,
        perceived_boxes=st.perceived_boxes[st.listed],
        static_occluders=st.scene.occluders,
        origin=sensor_origin(env),
        perception_range=params[5],
        spacing=params[0],
        probe_size=size,
        probe_class=cls,
        threshold=threshold,
        shadow=params[3],
        scorer=scorer,
    )
    if params[4]:
        rv = rv.all_visible()
    cache[env] = ((st.tick, params), rv, env.road, reference)
    return rv
