"""highway-env's traffic hot paths, vectorized with numpy, giving the same decisions and trajectories.

highway-env stays the simulator: its vehicles, behaviour models (IDM, MOBIL, the junction's yielding rules),
road network and lanes are untouched. :func:`install_fast_traffic` swaps an episode's road (and its network) for
subclasses that answer the same questions with fewer Python calls:

* **lane coordinates** (:func:`lane_coordinates`): every vehicle's coordinates along a lane in one numpy
  expression, with highway-env's own arithmetic in the same order (the results are bitwise equal to
  ``lane.local_coordinates``; tests/test_fast_traffic.py checks it);
* **neighbours** (:meth:`FastTrafficMixin.neighbour_vehicles`): during ``Road.act`` (positions do not move while
  vehicles decide) each queried lane's objects are found and sorted along it once, and each query is a
  bisection with highway-env's tie rules, instead of ``O(N)`` ``local_coordinates`` calls per query (a straight
  lane among at most :data:`SCALAR_LANE_OBJECTS` objects is measured in plain floats, :func:`straight_lane_rows`:
  the same operations, cheaper than numpy's per-call cost on a junction's or a merge's few vehicles);
* **conflicts** (:meth:`FastTrafficMixin.is_conflict_possible`): at each ``enforce_road_rules`` every vehicle's
  constant-speed route prediction is made once (highway-env's own ``predict_trajectory_constant_speed``), the
  spherical pre-check runs over all pairs and times at once, and so does the rectangle test for the pairs it keeps
  (highway-env's own test where a corner lies within 1 nm of an edge); highway-env's own ``enforce_road_rules``
  loop then reads the answers, so who yields is decided by its code;
* **close objects** (:meth:`FastTrafficMixin.close_objects_to`, the Kinematics observation's query): distances and
  lane gaps of all objects in one pass, highway-env's filters and stable sort;
* **collisions** (:meth:`_FastStepRoad.step`): highway-env's pre-check over all pairs at once (with 1 um of
  slack), then highway-env's ``handle_collisions`` for the pairs it keeps, in highway-env's order, but for pairs
  of plain rectangles that :func:`surely_apart` proves untouched (an edge normal separating them by more than
  :data:`SEPARATION_MARGIN`, now and after the substep);
* **closest lane** (:meth:`FastRoadNetwork.get_closest_lane_index`): highway-env's ``distance_with_heading`` to
  every lane of the network in one compiled pass (:func:`closest_lanes_kernel`; the numpy route per lane type,
  :meth:`_LaneTable.distances_many`, where a lane is of another type), same ``argmin`` (first minimum);
* **straight lanes' coordinates** (:class:`StraightCoordinates`): each ``StraightLane`` of a fast road's network
  answers ``local_coordinates`` in plain floats, highway-env's operations (the lane's class is unchanged);
* **scalar clips** (:func:`scalar_clip`): highway-env's controllers and IDM clip one float at a time with
  ``np.clip``, about 20 us a call through numpy's dispatch (some 200 calls a step on the cut-out). While the fast
  road acts (and, from the env, through its whole ``_simulate``), the ``np`` that highway-env's
  ``vehicle.controller`` and ``vehicle.behavior`` modules see is numpy with ``clip`` answered by :func:`scalar_clip` for float scalars (numpy's own comparisons, NaN
  rule and ``float64`` result; anything else goes to ``np.clip``): :func:`scalar_clips` swaps it in and back.

Lane types other than ``StraightLane``, ``SineLane`` and ``CircularLane`` (or subclasses overriding their
geometry) fall back to their own scalar methods, still once per lane and vehicle rather than once per query.
A vehicle class that overrides ``handle_collisions`` or ``_is_colliding`` is never filtered out. With the
config key ``fast_traffic`` off nothing here runs.
"""

from __future__ import annotations

import functools
import math
import types
from bisect import bisect_left
from contextlib import contextmanager

import numpy as np
from highway_env import utils
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle import behavior as _hw_behavior
from highway_env.vehicle import controller as _hw_controller
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, RoadObject
from numba import njit

#: The time grid of highway-env's ``RegulatedRoad.is_conflict_possible`` defaults (horizon 3 s, step 0.25 s).
CONFLICT_HORIZON, CONFLICT_STEP = 3, 0.25

#: Slack added to highway-env's collision pre-check radius, m: a pair this close to the radius still reaches
#: highway-env's own check, which decides (the vectorized distance may differ from ``np.linalg.norm`` by ulps).
COLLISION_SLACK = 1e-6


# ---------------------------------------------------------------------------------------------- scalar clip
_CLIP_VALUES = (float, np.float64)
_CLIP_BOUNDS = (int, float, np.float64, np.int64)


def scalar_clip(a, a_min, a_max, *args, **kwargs):
    """``np.clip(a, a_min, a_max)`` with a fast path for one float and scalar bounds: the same ``np.float64``.

    numpy's float clip is ``min(max(a, a_min), a_max)`` with ``max(a, b) = a if isnan(a) or a >= b else b`` and
    ``min(a, b) = a if isnan(a) or a <= b else b``: a NaN propagates (``a``'s first), and of two equal values
    (``0.0`` and ``-0.0``) the clipped one is kept, as numpy 2 answers (tests/test_fast_traffic_paths.py checks
    every combination of signed zeros, infinities and NaN bit for bit). Any other input (arrays, ints, ``out=``)
    is ``np.clip``'s.

    >>> scalar_clip(1.5, -1, 1), scalar_clip(-0.0, 0.0, 1.0), scalar_clip(np.float64(0.25), 0.0, 1.0)
    (np.float64(1.0), np.float64(-0.0), np.float64(0.25))
    >>> scalar_clip(np.array([2.0, -3.0]), -1, 1).tolist()
    [1.0, -1.0]
    """
    if (
        args
        or kwargs
        or type(a) not in _CLIP_VALUES
        or type(a_min) not in _CLIP_BOUNDS
        or type(a_max) not in _CLIP_BOUNDS
    ):
        return np.clip(a, a_min, a_max, *args, **kwargs)
    lo, hi = float(a_min), float(a_max)  # numpy casts the bounds to float64 first (ints exactly as float() does)
    m = a if (a != a or a >= lo) else lo
    return np.float64(m if (m != m or m <= hi) else hi)


class _NumpyWithScalarClip(types.ModuleType):
    """numpy's namespace with ``clip`` = :func:`scalar_clip` (everything else is numpy's own object)."""

    def __init__(self) -> None:
        super().__init__("numpy")
        self.__dict__.update({k: v for k, v in vars(np).items() if not k.startswith("__")})
        self.clip = scalar_clip

    def __getattr__(self, name: str):  # numpy's lazily loaded attributes
        return getattr(np, name)


_NUMPY_WITH_SCALAR_CLIP = _NumpyWithScalarClip()

#: highway-env's modules whose per-vehicle control code clips scalars with ``np.clip``.
_SCALAR_CLIP_MODULES = (_hw_controller, _hw_behavior)


@contextmanager
def scalar_clips():
    """While inside, highway-env's controller and behaviour modules clip with :func:`scalar_clip`.

    Re-entrant (an inner use leaves the swap to the outer one); the modules' own ``np`` is back on exit.

    >>> with scalar_clips():
    ...     _hw_behavior.np.clip is scalar_clip
    True
    >>> _hw_behavior.np is np
    True
    """
    if _hw_behavior.np is _NUMPY_WITH_SCALAR_CLIP:
        yield
        return
    saved = [m.np for m in _SCALAR_CLIP_MODULES]
    for m in _SCALAR_CLIP_MODULES:
        m.np = _NUMPY_WITH_SCALAR_CLIP
    try:
        yield
    finally:
        for m, old in zip(_SCALAR_CLIP_MODULES, saved):
            m.np = old


# ---------------------------------------------------------------------------------------------- lane geometry
def _kind(lane: AbstractLane) -> str:
    t = type(lane)
    if t is StraightLane:
        return "straight"
    if t is SineLane:
        return "sine"
    if t is CircularLane:
        return "circular"
    return "other"


def lane_coordinates(lane: AbstractLane, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``lane.local_coordinates`` of many world positions at once: (longitudinal, lateral), each (N,).

    The arithmetic is highway-env's, term by term, so the values are bitwise equal to the scalar method's for
    straight, sine and circular lanes; any other lane type is evaluated by its own method, point by point.

    >>> lane = StraightLane([0.0, 0.0], [100.0, 0.0])
    >>> s, r = lane_coordinates(lane, np.array([[10.0, 1.0], [50.0, -2.0]]))
    >>> s.tolist(), r.tolist()
    ([10.0, 50.0], [1.0, -2.0])
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    kind = _kind(lane)
    if kind in ("straight", "sine"):
        d = p - lane.start
        u, w = lane.direction, lane.direction_lateral
        s = d[:, 0] * u[0] + d[:, 1] * u[1]
        r = d[:, 0] * w[0] + d[:, 1] * w[1]
        if kind == "sine":
            r = r - lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
        return s, r
    if kind == "circular":
        d = p - lane.center
        phi = np.arctan2(d[:, 1], d[:, 0])
        phi = lane.start_phase + utils.wrap_to_pi(phi - lane.start_phase)
        dist = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
        return lane.direction * (phi - lane.start_phase) * lane.radius, lane.direction * (lane.radius - dist)
    sr = np.array([lane.local_coordinates(q) for q in p], dtype=np.float64).reshape(-1, 2)
    return sr[:, 0], sr[:, 1]


class StraightCoordinates:
    """A straight lane's ``local_coordinates`` in plain floats, set on the lane instance by
    :func:`install_fast_traffic` (the lane's class and every other method stay highway-env's).

    highway-env's ``StraightLane.local_coordinates`` is ``delta = position - start`` and two ``np.dot`` of 2-vectors
    (``delta[0] * u[0] + delta[1] * u[1]``, no fused multiply-add on this machine: tests/test_fast_traffic.py checks
    the values bit for bit on every straight lane of recorded states): here the same IEEE operations on the lane's
    start and directions read once as floats, about 0.7 us a call against 4.9 (some 200 calls a step at the merge,
    from the controllers, IDM's gaps and ``follow_road``). The lane is taken as fixed once built, as highway-env's
    lanes are (their ``direction`` and ``length`` are computed once too).

    >>> lane = StraightLane([0.0, 4.0], [500.0, 4.0])
    >>> StraightCoordinates(lane)(np.array([123.4, 5.6])) == lane.local_coordinates(np.array([123.4, 5.6]))
    True
    """

    __slots__ = ("x0", "y0", "u0", "u1", "w0", "w1")

    def __init__(self, lane: StraightLane) -> None:
        self.x0, self.y0 = float(lane.start[0]), float(lane.start[1])
        self.u0, self.u1 = float(lane.direction[0]), float(lane.direction[1])
        self.w0, self.w1 = float(lane.direction_lateral[0]), float(lane.direction_lateral[1])

    def __getstate__(self) -> tuple:
        return self.x0, self.y0, self.u0, self.u1, self.w0, self.w1

    def __setstate__(self, state: tuple) -> None:
        self.x0, self.y0, self.u0, self.u1, self.w0, self.w1 = state

    def __call__(self, position) -> tuple[float, float]:
        dx, dy = float(position[0]) - self.x0, float(position[1]) - self.y0
        return dx * self.u0 + dy * self.u1, dx * self.w0 + dy * self.w1


def install_lane_coordinates(network: RoadNetwork) -> int:
    """Give every ``StraightLane`` (exactly that class) of ``network`` its :class:`StraightCoordinates` as the
    instance's ``local_coordinates``; returns how many lanes got one. Idempotent."""
    n = 0
    for to_dict in network.graph.values():
        for lanes in to_dict.values():
            for lane in lanes:
                if type(lane) is StraightLane and not isinstance(lane.__dict__.get("local_coordinates"),
                                                                  StraightCoordinates):
                    lane.local_coordinates = StraightCoordinates(lane)
                    n += 1
    return n


def lane_on_lane(lane: AbstractLane, s: np.ndarray, r: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """``lane.on_lane(position, s, r, margin)`` for arrays of lane coordinates (highway-env's inequalities)."""
    if _kind(lane) == "other":
        return np.array([bool(lane.on_lane(None, si, ri, margin)) for si, ri in zip(s, r)], dtype=bool)
    return (np.abs(r) <= lane.width / 2 + margin) & (-lane.VEHICLE_LENGTH <= s) & (s < lane.length + lane.VEHICLE_LENGTH)


#: Most objects for which :meth:`_ActSnapshot.lane` measures a straight lane with plain floats, not numpy.
SCALAR_LANE_OBJECTS = 64


def straight_lane_rows(lane: StraightLane, points: list, margin: float = 0.0) -> tuple[list, list]:
    """A straight (or sine) lane's :func:`lane_coordinates` longitudinals of ``points`` (``[[x, y], ...]``) and the
    rows on it (:func:`lane_on_lane` with ``margin``) sorted by (longitudinal, row), in plain Python floats.

    The same IEEE operations in the same order as the numpy route (``(x - x0) * u0 + (y - y0) * u1``, highway-env's
    ``local_coordinates``; a ``SineLane``'s lateral less ``amplitude * sin(pulsation * s + phase)``, ``math.sin``
    where :func:`libm_matches_numpy`, else ``np.sin``), so the values are bitwise equal; the sort
    is stable, as numpy's ``kind="stable"``.

    >>> lane = StraightLane([0.0, 0.0], [100.0, 0.0])
    >>> straight_lane_rows(lane, [[30.0, 0.5], [10.0, 9.0], [20.0, -1.0]], margin=1)
    ([30.0, 10.0, 20.0], [2, 0])
    """
    x0, y0 = float(lane.start[0]), float(lane.start[1])
    u0, u1 = float(lane.direction[0]), float(lane.direction[1])
    w0, w1 = float(lane.direction_lateral[0]), float(lane.direction_lateral[1])
    half, low, high = lane.width / 2 + margin, -lane.VEHICLE_LENGTH, lane.length + lane.VEHICLE_LENGTH
    s_all, rows = [], []
    if type(lane) is SineLane:
        amp, puls, phase = float(lane.amplitude), float(lane.pulsation), float(lane.phase)
        sin = math.sin if libm_matches_numpy() else np.sin  # numpy's own value where the C library's differs
        for k, (x, y) in enumerate(points):
            dx, dy = x - x0, y - y0
            s = dx * u0 + dy * u1
            s_all.append(s)
            if abs((dx * w0 + dy * w1) - amp * sin(puls * s + phase)) <= half and low <= s and s < high:
                rows.append(k)
        rows.sort(key=s_all.__getitem__)
        return s_all, rows
    for k, (x, y) in enumerate(points):
        dx, dy = x - x0, y - y0
        s = dx * u0 + dy * u1
        s_all.append(s)
        if abs(dx * w0 + dy * w1) <= half and low <= s and s < high:
            rows.append(k)
    rows.sort(key=s_all.__getitem__)
    return s_all, rows


# ---------------------------------------------------------------------------------------------- closest lane
#: Lane kinds of the compiled closest-lane search (:func:`closest_lanes_kernel`).
KERNEL_STRAIGHT, KERNEL_SINE, KERNEL_CIRCULAR = 0, 1, 2
_TWO_PI = 2 * np.pi  # highway-env's wrap_to_pi: ((x + np.pi) % (2 * np.pi)) - np.pi


@functools.cache
def libm_matches_numpy() -> bool:
    """Whether numpy's float64 ``arctan2``, ``arctan``, ``sin`` and ``cos`` give the C library's values on this
    machine, bit for bit, on 4096 fixed probes per function (cached: the answer is the CPU's and numpy's build's).

    :func:`closest_lanes_kernel` calls the C library (numba's ``math``), highway-env and the numpy route call
    numpy's loops. They agree where numpy runs its baseline loops (x86-64-v3); with AVX-512, numpy dispatches
    ``arctan2`` and the trigonometric loops to its SIMD (SVML) versions, which differ from the C library in the
    last bit on some inputs -- enough to flip the closest of two coincident circular lanes. Where this is False
    the lane table does not use the kernel (:attr:`_LaneTable.kernel` is None) and takes the numpy route,
    bitwise highway-env's, at its speed.

    >>> isinstance(libm_matches_numpy(), bool)
    True
    """
    n = 4096
    rng = np.random.default_rng(20261224)
    y, x = rng.uniform(-300.0, 300.0, size=(2, n))
    a = rng.uniform(-60.0, 60.0, size=n)
    t = rng.uniform(-6.0, 6.0, size=n)
    checks = ((np.arctan2(y, x), [math.atan2(u, v) for u, v in zip(y.tolist(), x.tolist())]),
              (np.arctan(t), [math.atan(u) for u in t.tolist()]),
              (np.sin(a), [math.sin(u) for u in a.tolist()]),
              (np.cos(a), [math.cos(u) for u in a.tolist()]))
    return all(np.array_equal(got, np.array(ref, dtype=np.float64)) for got, ref in checks)


@njit(cache=True, nogil=True, error_model="numpy")
def closest_lanes_kernel(positions, headings, use_heading, kinds, params, out):  # pragma: no cover - compiled
    """:meth:`_LaneTable.distances_many` and ``np.argmin`` along its rows, compiled: ``out`` (V, L) gets every
    distance, the return value (V,) the first minimum of each row (the first NaN where a row has one, as
    ``np.argmin``).

    The same IEEE operations in the same order as the numpy route (no fused multiply-add: numba contracts only
    under ``fastmath``); ``math.sin``, ``cos``, ``atan``, ``atan2`` and float ``%`` are the C library's, as numpy's
    float64 loops where :func:`libm_matches_numpy` (tests/test_fast_traffic.py compares the distances bit for bit;
    elsewhere the lane table does not call it). ``params`` rows:
    straight and sine ``(x0, y0, u0, u1, w0, w1, heading, length, amplitude, pulsation, phase)``, circular
    ``(cx, cy, radius, start_phase, direction, length, ...)``.
    """
    nv, nl = positions.shape[0], kinds.shape[0]
    best = np.zeros(nv, dtype=np.int64)
    for v in range(nv):
        px, py = positions[v, 0], positions[v, 1]
        for k in range(nl):
            q = params[k]
            if kinds[k] == KERNEL_CIRCULAR:
                dx, dy = px - q[0], py - q[1]
                phi = math.atan2(dy, dx)
                phi = q[3] + (((phi - q[3] + np.pi) % _TWO_PI) - np.pi)
                rad = math.sqrt(dx * dx + dy * dy)
                s = q[4] * (phi - q[3]) * q[2]
                r = q[4] * (q[2] - rad)
                length = q[5]
            else:
                dx, dy = px - q[0], py - q[1]
                s = dx * q[2] + dy * q[3]
                r = dx * q[4] + dy * q[5]
                if kinds[k] == KERNEL_SINE:
                    r = r - q[8] * math.sin(q[9] * s + q[10])
                length = q[7]
            after = s - length
            if after < 0.0:
                after = 0.0
            before = 0.0 - s
            if before < 0.0:
                before = 0.0
            d = abs(r) + after + before
            if use_heading:
                if kinds[k] == KERNEL_CIRCULAR:
                    lane_heading = q[4] * s / q[2] + q[3] + np.pi / 2 * q[4]
                elif kinds[k] == KERNEL_SINE:
                    lane_heading = q[6] + math.atan(q[8] * q[9] * math.cos(q[9] * s + q[10]))
                else:
                    lane_heading = q[6]
                d = d + 1.0 * abs(((headings[v] - lane_heading + np.pi) % _TWO_PI) - np.pi)
            out[v, k] = d
        m = out[v, 0]
        if m == m:
            for k in range(1, nl):
                d = out[v, k]
                if d < m:
                    m = d
                    best[v] = k
                elif d != d:
                    best[v] = k
                    break
    return best


class _LaneTable:
    """The network's lanes grouped by type, as arrays, in the network's iteration order."""

    def __init__(self, network: RoadNetwork) -> None:
        self.indexes, lanes = [], []
        for _from, to_dict in network.graph.items():
            for _to, ls in to_dict.items():
                for _id, lane in enumerate(ls):
                    self.indexes.append((_from, _to, _id))
                    lanes.append(lane)
        self.count = len(lanes)
        self.nodes = len(network.graph)
        kinds = [_kind(lane) for lane in lanes]
        self.groups = []
        for kind in ("straight", "sine", "circular", "other"):
            pos = np.array([i for i, k in enumerate(kinds) if k == kind], dtype=np.intp)
            if pos.size:
                self.groups.append((kind, pos, self._arrays(kind, [lanes[i] for i in pos])))
        # the compiled search's rows (:func:`closest_lanes_kernel`), in table order; None with an 'other' lane
        self.kernel_rows = None if "other" in kinds else self._kernel_arrays(lanes)

    @property
    def kernel(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The rows the compiled search uses: :attr:`kernel_rows` where the C library's functions are numpy's
        (:func:`libm_matches_numpy`), else None (the numpy route)."""
        return self.kernel_rows if libm_matches_numpy() else None

    @staticmethod
    def _kernel_arrays(lanes: list) -> tuple[np.ndarray, np.ndarray]:
        kinds = np.empty(len(lanes), dtype=np.int64)
        params = np.zeros((len(lanes), 11), dtype=np.float64)
        for k, ln in enumerate(lanes):
            if type(ln) is CircularLane:
                kinds[k] = KERNEL_CIRCULAR
                params[k, :6] = (*ln.center, ln.radius, ln.start_phase, ln.direction, ln.length)
            else:
                sine = type(ln) is SineLane
                kinds[k] = KERNEL_SINE if sine else KERNEL_STRAIGHT
                params[k, :8] = (*ln.start, *ln.direction, *ln.direction_lateral, ln.heading, ln.length)
                if sine:
                    params[k, 8:] = (ln.amplitude, ln.pulsation, ln.phase)
        return kinds, params

    def closest(self, positions: np.ndarray, headings: np.ndarray | None) -> np.ndarray:
        """The table column of ``get_closest_lane_index`` for V positions (and headings, or ``None``): (V,) ints.

        :func:`closest_lanes_kernel` where every lane is straight, sine or circular and
        :func:`libm_matches_numpy`, else ``np.argmin`` of :meth:`distances_many` (the same answers: first minimum,
        first NaN).
        """
        p = np.ascontiguousarray(positions, dtype=np.float64).reshape(-1, 2)
        kernel = self.kernel
        if kernel is None:
            return np.argmin(self.distances_many(p, headings), axis=1)
        use = headings is not None
        h = np.ascontiguousarray(headings if use else np.zeros(len(p)), dtype=np.float64).reshape(-1)
        out = np.empty((len(p), self.count), dtype=np.float64)
        return closest_lanes_kernel(p, h, use, kernel[0], kernel[1], out)

    @staticmethod
    def _arrays(kind: str, lanes: list) -> dict:
        a = {"length": np.array([ln.length for ln in lanes], dtype=np.float64)}
        if kind in ("straight", "sine"):
            a["start"] = np.array([ln.start for ln in lanes], dtype=np.float64)
            a["u"] = np.array([ln.direction for ln in lanes], dtype=np.float64)
            a["w"] = np.array([ln.direction_lateral for ln in lanes], dtype=np.float64)
            a["heading"] = np.array([ln.heading for ln in lanes], dtype=np.float64)
        if kind == "sine":
            for k in ("amplitude", "pulsation", "phase"):
                a[k] = np.array([getattr(ln, k) for ln in lanes], dtype=np.float64)
        if kind == "circular":
            a["center"] = np.array([ln.center for ln in lanes], dtype=np.float64)
            for k in ("radius", "start_phase", "direction"):
                a[k] = np.array([getattr(ln, k) for ln in lanes], dtype=np.float64)
        if kind == "other":
            a["lanes"] = lanes
        return a

    def distances(self, position: np.ndarray, heading: float | None) -> np.ndarray:
        """highway-env's ``lane.distance_with_heading(position, heading)`` for every lane, in table order."""
        h = None if heading is None else np.array([heading], dtype=np.float64)
        return self.distances_many(np.asarray(position, dtype=np.float64).reshape(1, 2), h)[0]

    def distances_many(self, positions: np.ndarray, headings: np.ndarray | None) -> np.ndarray:
        """``distance_with_heading`` of V positions (V, 2) and headings (V,) (or ``None``) to every lane: (V, L).

        Term by term highway-env's arithmetic (``abs(r) + max(s - length, 0) + max(0 - s, 0) + 1.0 * angle``),
        so each entry is bitwise the scalar method's.
        """
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        out = np.empty((len(p), self.count), dtype=np.float64)
        px, py = p[:, 0:1], p[:, 1:2]
        for kind, pos, a in self.groups:
            if kind == "other":
                for col, lane in zip(pos, a["lanes"]):
                    out[:, col] = [
                        lane.distance_with_heading(q, None if headings is None else headings[k]) for k, q in enumerate(p)
                    ]
                continue
            if kind == "circular":
                dx, dy = px - a["center"][:, 0], py - a["center"][:, 1]
                phi = np.arctan2(dy, dx)
                phi = a["start_phase"] + utils.wrap_to_pi(phi - a["start_phase"])
                rad = np.sqrt(dx * dx + dy * dy)
                s = a["direction"] * (phi - a["start_phase"]) * a["radius"]
                r = a["direction"] * (a["radius"] - rad)
            else:
                dx, dy = px - a["start"][:, 0], py - a["start"][:, 1]
                s = dx * a["u"][:, 0] + dy * a["u"][:, 1]
                r = dx * a["w"][:, 0] + dy * a["w"][:, 1]
                if kind == "sine":
                    r = r - a["amplitude"] * np.sin(a["pulsation"] * s + a["phase"])
            dist = np.abs(r) + np.maximum(s - a["length"], 0.0) + np.maximum(0.0 - s, 0.0)
            if headings is not None:
                if kind == "straight":
                    lane_heading = a["heading"]
                elif kind == "sine":
                    lane_heading = a["heading"] + np.arctan(
                        a["amplitude"] * a["pulsation"] * np.cos(a["pulsation"] * s + a["phase"])
                    )
                else:
                    lane_heading = a["direction"] * s / a["radius"] + a["start_phase"] + np.pi / 2 * a["direction"]
                hd = np.asarray(headings, dtype=np.float64).reshape(-1, 1)
                dist = dist + 1.0 * np.abs(utils.wrap_to_pi(hd - lane_heading))
            out[:, pos] = dist
        return out


class FastRoadNetwork(RoadNetwork):
    """highway-env's ``RoadNetwork`` whose closest-lane search measures every lane in one numpy pass."""

    def lane_table(self) -> _LaneTable:
        """The lanes as arrays, built once (``add_lane`` drops it; so does a changed number of origin nodes)."""
        table = self.__dict__.get("_fast_lane_table")
        if table is None or table.nodes != len(self.graph):
            table = self.__dict__["_fast_lane_table"] = _LaneTable(self)
        return table

    def add_lane(self, _from, _to, lane) -> None:
        self.__dict__.pop("_fast_lane_table", None)
        super().add_lane(_from, _to, lane)
        if type(lane) is StraightLane:
            lane.local_coordinates = StraightCoordinates(lane)

    def get_closest_lane_index(self, position: np.ndarray, heading: float | None = None):
        table = self.lane_table()
        return table.indexes[int(table.closest(position, None if heading is None else np.array([heading]))[0])]

    def closest_lane_indexes(self, positions: np.ndarray, headings: np.ndarray | None) -> list:
        """``get_closest_lane_index`` of many positions (and headings) at once, same answers."""
        table = self.lane_table()
        return [table.indexes[k] for k in table.closest(positions, headings).tolist()]


# ---------------------------------------------------------------------------------------------- the road
#: Lane classes :func:`straight_lane_rows` measures in plain floats.
_SCALAR_LANE_TYPES = (StraightLane, SineLane)

_LANDMARK_TYPES: dict = {}


def _is_landmark(o) -> bool:
    """``isinstance(o, Landmark)``, memoized per class (``RoadObject`` is an ABC: its isinstance is slow)."""
    t = type(o)
    hit = _LANDMARK_TYPES.get(t)
    if hit is None:
        hit = _LANDMARK_TYPES[t] = isinstance(o, Landmark)
    return hit


class _ActSnapshot:
    """Positions of the road's objects while vehicles decide (``Road.act``), and each queried lane's objects
    sorted along it."""

    def __init__(self, road: Road) -> None:
        self.objects = [o for o in road.vehicles + road.objects if not _is_landmark(o)]
        self.row = {id(o): k for k, o in enumerate(self.objects)}
        self.positions = np.array([o.position for o in self.objects], dtype=np.float64).reshape(-1, 2)
        self.lanes: dict = {}
        self._points: list | None = None  # the positions as Python floats, for the scalar route

    def lane(self, lane: AbstractLane) -> tuple[np.ndarray | list, list, list]:
        """Every object's longitudinal coordinate on ``lane`` (N,), and the objects on it (highway-env's
        ``on_lane`` with margin 1) sorted by (coordinate, row): their coordinates and rows as lists.

        A straight or sine lane and at most :data:`SCALAR_LANE_OBJECTS` objects take :func:`straight_lane_rows` (the
        same values in plain floats: some 30 numpy calls cost more than the loop); otherwise numpy, for all at once.
        """
        hit = self.lanes.get(id(lane))
        if hit is None and type(lane) in _SCALAR_LANE_TYPES and len(self.objects) <= SCALAR_LANE_OBJECTS:
            if self._points is None:
                self._points = self.positions.tolist()
            s, rows = straight_lane_rows(lane, self._points, margin=1)
            hit = self.lanes[id(lane)] = (s, [s[k] for k in rows], rows, lane)
        if hit is None:
            s, r = lane_coordinates(lane, self.positions)
            rows = np.flatnonzero(lane_on_lane(lane, s, r, margin=1))
            rows = rows[np.argsort(s[rows], kind="stable")]  # stable: equal coordinates keep the road's order
            hit = self.lanes[id(lane)] = (s, s[rows].tolist(), rows.tolist(), lane)
        return hit[0], hit[1], hit[2]


class FastTrafficMixin:
    """Put in front of a highway-env ``Road`` class: cached neighbours during ``act``, vectorized conflicts."""

    _fast_act: _ActSnapshot | None = None
    _fast_conflicts: tuple | None = None

    def __getstate__(self) -> dict:
        # a copy (highway-env deep-copies vehicles, and so their road, to predict them) answers from its own
        # state: the act-time snapshot and the conflict matrix describe the original's objects
        state = self.__dict__.copy()
        state.pop("_fast_act", None)
        state.pop("_fast_conflicts", None)
        return state

    def act(self) -> None:
        self._fast_act = _ActSnapshot(self)
        try:
            with scalar_clips():
                super().act()
        finally:
            self._fast_act = None

    def neighbour_vehicles(self, vehicle, lane_index=None):
        """highway-env's ``Road.neighbour_vehicles`` (same answer, ties included) by bisection along the lane's
        objects sorted once per ``act``."""
        snap = self._fast_act
        if snap is None or self.neighbour_vehicles_connected_lanes:
            return super().neighbour_vehicles(vehicle, lane_index)
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        s_all, svals, rows = snap.lane(lane)
        k = snap.row.get(id(vehicle), -1)
        s = s_all[k] if k >= 0 else lane.local_coordinates(vehicle.position)[0]
        n = len(svals)
        # front: the smallest coordinate >= s; of equal ones highway-env keeps the last in road order
        # (``s_v <= s_front``), i.e. the last of the sorted run; the vehicle itself is skipped
        first = bisect_left(svals, s)
        i, front = first, None
        while i < n:
            j = i
            while j + 1 < n and svals[j + 1] == svals[i]:
                j += 1
            kept = [r for r in rows[i : j + 1] if r != k]
            if kept:
                front = snap.objects[kept[-1]]
                break
            i = j + 1
        # rear: the largest coordinate < s; of equal ones the first in road order (``s_v > s_rear``)
        i, rear = first - 1, None
        if i >= 0:
            while i > 0 and svals[i - 1] == svals[i]:
                i -= 1
            rear = snap.objects[rows[i]]
        return front, rear

    def close_objects_to(self, vehicle, distance, count=None, see_behind=True, sort=True, vehicles_only=False):
        """highway-env's ``Road.close_objects_to`` (the observation's query) with every distance in one pass.

        Same filters, same stable sort by ``abs(lane_distance_to)``, with the distances and lane coordinates
        computed as highway-env does (bitwise); on a straight lane with at most :data:`SCALAR_LANE_OBJECTS` objects
        in plain floats (:func:`_close_rows_scalar`, the same operations).
        """
        lane = getattr(vehicle, "lane", None)
        if lane is None:
            return super().close_objects_to(vehicle, distance, count, see_behind, sort, vehicles_only)
        vs, os_ = self.vehicles, ([] if vehicles_only else self.objects)
        cand = vs + os_
        if not cand:
            return []
        if type(lane) is StraightLane and len(cand) <= SCALAR_LANE_OBJECTS:
            rows = _close_rows_scalar(vehicle, lane, cand, len(vs), distance, see_behind, sort)
            return [cand[k] for k in (rows if count is None else rows[:count])]
        p = np.array([o.position for o in cand], dtype=np.float64).reshape(-1, 2)
        d = p - vehicle.position
        near = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) < distance
        s, _ = lane_coordinates(lane, np.vstack([p, vehicle.position]))
        gap = s[:-1] - s[-1]  # vehicle.lane_distance_to(o), term by term
        ahead = -2 * vehicle.LENGTH < gap
        keep = near.copy()
        keep[: len(vs)] &= ahead[: len(vs)] | bool(see_behind)
        keep[len(vs) :] &= ahead[len(vs) :]
        keep[[k for k, o in enumerate(vs) if o is vehicle]] = False
        rows = np.flatnonzero(keep)
        if sort:
            rows = rows[np.argsort(np.abs(gap[rows]), kind="stable")]
        if count is not None:
            rows = rows[:count]
        return [cand[k] for k in rows]

    def enforce_road_rules(self) -> None:
        """highway-env's rules, its loop, with every pair's conflict answer computed up front (vectorized)."""
        self._fast_conflicts = conflict_matrix(self.vehicles)
        try:
            super().enforce_road_rules()
        finally:
            self._fast_conflicts = None

    def is_conflict_possible(self, v1, v2, horizon: int = CONFLICT_HORIZON, step: float = CONFLICT_STEP) -> bool:
        cached = self._fast_conflicts
        if cached is not None and horizon == CONFLICT_HORIZON and step == CONFLICT_STEP:
            row, matrix = cached
            i, j = row.get(id(v1)), row.get(id(v2))
            if i is not None and j is not None:
                return bool(matrix[i, j])
        return RegulatedRoad.is_conflict_possible(v1, v2, horizon, step)


def _close_rows_scalar(vehicle, lane: StraightLane, cand: list, n_vehicles: int, distance, see_behind: bool,
                       sort: bool) -> list[int]:
    """:meth:`FastTrafficMixin.close_objects_to`'s rows on a straight lane in plain floats: the numpy route's
    operations in its order (``sqrt(dx * dx + dy * dy) < distance``, the gap ``s_o - s_vehicle`` on ``lane``,
    ``-2 * LENGTH < gap`` for obstacles and, unless ``see_behind``, vehicles), the same stable sort by ``|gap|``."""
    x0, y0 = float(lane.start[0]), float(lane.start[1])
    u0, u1 = float(lane.direction[0]), float(lane.direction[1])
    ex, ey = float(vehicle.position[0]), float(vehicle.position[1])
    s_e = (ex - x0) * u0 + (ey - y0) * u1
    limit = -2 * vehicle.LENGTH
    rows, gaps = [], []
    for k, o in enumerate(cand):
        x, y = float(o.position[0]), float(o.position[1])
        dx, dy = x - ex, y - ey
        if not math.sqrt(dx * dx + dy * dy) < distance or (k < n_vehicles and o is vehicle):
            continue
        gap = ((x - x0) * u0 + (y - y0) * u1) - s_e
        if (k < n_vehicles and see_behind) or limit < gap:
            rows.append(k)
            gaps.append(abs(gap))
    if sort:
        rows = [rows[i] for i in sorted(range(len(rows)), key=gaps.__getitem__)]
    return rows


def lane_positions(lane: AbstractLane, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``lane.position(s, 0)`` and ``lane.heading_at(s)`` for an array of longitudinals: (N, 2), (N,).

    highway-env's arithmetic term by term (bitwise equal for straight, sine and circular lanes).
    """
    s = np.asarray(s, dtype=np.float64)
    kind = _kind(lane)
    if kind in ("straight", "sine"):
        lat = np.zeros_like(s)
        if kind == "sine":
            lat = lat + lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
        pos = lane.start + s[:, None] * lane.direction + lat[:, None] * lane.direction_lateral
        head = np.full(s.shape, lane.heading, dtype=np.float64)
        if kind == "sine":
            head = head + np.arctan(lane.amplitude * lane.pulsation * np.cos(lane.pulsation * s + lane.phase))
        return pos, head
    if kind == "circular":
        phi = lane.direction * s / lane.radius + lane.start_phase
        pos = lane.center + (lane.radius - 0.0 * lane.direction) * np.stack([np.cos(phi), np.sin(phi)], axis=1)
        return pos, phi + np.pi / 2 * lane.direction
    pos = np.array([lane.position(x, 0) for x in s], dtype=np.float64).reshape(-1, 2)
    return pos, np.array([lane.heading_at(x) for x in s], dtype=np.float64)


def _route_lane_index(network: RoadNetwork, index, current) -> tuple:
    """A route entry's lane: highway-env's rule for an entry without lane id (keep the current lane's id when the
    road has it, else lane 0)."""
    if index[2] is not None:
        return index
    keep = current[2] < len(network.graph[current[0]][current[1]])
    return index[0], index[1], current[2] if keep else 0


def _route_walk(vehicle, times) -> list[tuple[AbstractLane, float]]:
    """For each time, the lane of ``vehicle.route`` reached at constant speed and the longitudinal on it: highway-env's
    ``position_heading_along_route`` walk (``s0 + speed * t``, minus each passed lane's length in turn)."""
    net = vehicle.road.network
    s0 = vehicle.lane.local_coordinates(vehicle.position)[0]
    route = vehicle.route or [vehicle.lane_index]
    lanes = [net.get_lane(_route_lane_index(net, route[0], vehicle.lane_index))]
    out = []
    for t in times:
        x, seg = s0 + vehicle.speed * t, 0
        while seg < len(route) - 1 and x > lanes[seg].length:
            x -= lanes[seg].length
            seg += 1
            if seg == len(lanes):
                lanes.append(net.get_lane(_route_lane_index(net, route[seg], vehicle.lane_index)))
        out.append((lanes[seg], x))
    return out


def route_prediction(vehicle, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """highway-env's ``ControlledVehicle.predict_trajectory_constant_speed(times)`` for all times at once.

    Along ``vehicle.route`` (or its lane) at constant speed: the longitudinal ``s0 + speed * t`` walks down the
    route lane by lane, subtracting each lane's length in turn (highway-env's ``position_heading_along_route``,
    same arithmetic), then the lanes give position and heading. Returns positions (T, 2) and headings (T,).
    """
    pos, head = predictions([vehicle], np.asarray(times, dtype=np.float64))
    return pos[0], head[0]


def predictions(vehicles: list, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every vehicle's ``predict_trajectory_constant_speed(times)``, once each: positions (N, T, 2), headings (N, T).

    highway-env's controlled vehicles by the route walk, then one :func:`lane_positions` per lane for all the
    vehicles and times on it; any other class by its own method.
    """
    n, nt = len(vehicles), len(times)
    pos = np.empty((n * nt, 2))
    head = np.empty(n * nt)
    on_lane: dict = {}  # id(lane) -> (lane, flat indices, longitudinals)
    for k, v in enumerate(vehicles):
        if type(v).predict_trajectory_constant_speed is ControlledVehicle.predict_trajectory_constant_speed:
            for ti, (lane, x) in enumerate(_route_walk(v, times)):
                group = on_lane.setdefault(id(lane), (lane, [], []))
                group[1].append(k * nt + ti)
                group[2].append(x)
        else:
            p, h = v.predict_trajectory_constant_speed(times)
            pos[k * nt : (k + 1) * nt] = p
            head[k * nt : (k + 1) * nt] = h
    for lane, rows, xs in on_lane.values():
        pos[rows], head[rows] = lane_positions(lane, np.array(xs, dtype=np.float64))
    return pos.reshape(n, nt, 2), head.reshape(n, nt)


def conflict_matrix(vehicles: list, horizon: int = CONFLICT_HORIZON, step: float = CONFLICT_STEP):
    """``RegulatedRoad.is_conflict_possible(vehicles[i], vehicles[j])`` for every ordered pair ``i < j``.

    Returns ``(row, matrix)``: ``row`` maps ``id(vehicle)`` to its index, ``matrix[i, j]`` the answer (upper
    triangle; the answer depends on the order through ``v1.LENGTH`` in highway-env's pre-check). The
    predictions are made once per vehicle (:func:`predictions`); the pre-check ``|p2 - p1| <= v1.LENGTH`` runs
    over all pairs and times at once (bitwise the same distance as ``np.linalg.norm``), then
    :func:`rectangles_intersect` (highway-env's rectangle test, vectorized) over the pairs and times it keeps.
    """
    n = len(vehicles)
    row = {id(v): k for k, v in enumerate(vehicles)}
    matrix = np.zeros((n, n), dtype=bool)
    if n < 2:
        return row, matrix
    times = np.arange(step, horizon, step)
    pos, head = predictions(vehicles, times)
    length = np.array([v.LENGTH for v in vehicles], dtype=np.float64)
    width = np.array([v.WIDTH for v in vehicles], dtype=np.float64)
    d = pos[None, :, :, :] - pos[:, None, :, :]  # d[i, j] = p_j - p_i, as highway-env's position_2 - position_1
    dist = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
    near = dist <= length[:, None, None]
    near &= np.triu(np.ones((n, n), dtype=bool), 1)[:, :, None]
    i, j, t = np.nonzero(near)
    if i.size:
        hit = rectangles_intersect(
            (pos[i, t], 1.5 * length[i], 0.9 * width[i], head[i, t]),
            (pos[j, t], 1.5 * length[j], 0.9 * width[j], head[j, t]),
        )
        matrix[i[hit], j[hit]] = True
    return row, matrix


#: Margin of the vectorized rectangle test, m: a corner this close to an edge is decided by highway-env's own
#: ``utils.rotated_rectangles_intersect`` (numpy's 2 x 2 products there may differ from elementwise ones by ulps).
RECTANGLE_MARGIN = 1e-9


def _corners_inside(rect1, rect2) -> tuple[np.ndarray, np.ndarray]:
    """highway-env's ``has_corner_inside(rect1, rect2)`` for K rectangle pairs: (surely, maybe), each (K,).

    The 9 points of ``utils.rect_corners(..., include_midpoints=True, include_center=True)`` of rect1, rotated and
    tested in rect2's frame as ``utils.point_in_rotated_rectangle`` does; ``surely`` where one point is inside by
    more than :data:`RECTANGLE_MARGIN`, ``maybe`` where one is within it of an edge (then highway-env decides).
    """
    (c1, l1, w1, a1), (c2, l2, w2, a2) = rect1, rect2
    hl, hw = (l1 / 2)[:, None], (w1 / 2)[:, None]
    zero = np.zeros_like(hl)
    px = np.hstack([-hl, -hl, hl, hl, zero, -hl, hl, zero, zero])
    py = np.hstack([-hw, hw, hw, -hw, zero, zero, zero, -hw, hw])
    c, s = np.cos(a1)[:, None], np.sin(a1)[:, None]
    x = c * px - s * py + c1[:, 0:1] - c2[:, 0:1]
    y = s * px + c * py + c1[:, 1:2] - c2[:, 1:2]
    c, s = np.cos(a2)[:, None], np.sin(a2)[:, None]
    u, v = c * x - s * y, s * x + c * y  # highway-env's rotation.dot(point - center)
    m = RECTANGLE_MARGIN
    bl, bw = (l2 / 2)[:, None], (w2 / 2)[:, None]
    inside = (np.abs(u) <= bl - m) & (np.abs(v) <= bw - m)
    outside = (np.abs(u) > bl + m) | (np.abs(v) > bw + m)
    surely = inside.any(axis=1)
    return surely, ~surely & ~outside.all(axis=1)


def rectangles_intersect(rect1, rect2) -> np.ndarray:
    """highway-env's ``utils.rotated_rectangles_intersect(rect1, rect2)`` for K pairs of rectangles given as arrays
    ``(centers (K, 2), lengths (K,), widths (K,), angles (K,))``: (K,) bool, the same answers.

    Decided by the vectorized corner test where no corner is within :data:`RECTANGLE_MARGIN` of an edge, by
    highway-env's function otherwise.
    """
    sure12, maybe12 = _corners_inside(rect1, rect2)
    sure21, maybe21 = _corners_inside(rect2, rect1)
    out = sure12 | sure21
    for k in np.flatnonzero(~out & (maybe12 | maybe21)):
        out[k] = utils.rotated_rectangles_intersect(
            tuple(a[k] for a in rect1), tuple(a[k] for a in rect2)
        )
    return out


def _default_collisions(o) -> bool:
    t = type(o)
    return t.handle_collisions is RoadObject.handle_collisions and t._is_colliding is RoadObject._is_colliding


def collision_candidates(vehicles: list, objects: list, dt: float) -> list[tuple[int, int]]:
    """The pairs ``(i, k)`` for which highway-env's ``Road.step`` calls ``vehicles[i].handle_collisions(other_k)``
    and that call can do anything, in its order (``other_k`` = ``(vehicles + objects)[k]``, ``k > i``).

    A pair is dropped only where highway-env's ``handle_collisions`` returns before any effect: neither checks
    collisions, one is not collidable, or the centres are farther than its spherical pre-check radius
    ``(diag_i + diag_k) / 2 + speed_i * dt`` (plus :data:`COLLISION_SLACK`). Up to
    :data:`SCALAR_COLLISION_PAIRS` pairs are tested in a plain loop, more over all pairs at once (the same answers).
    """
    others = vehicles + objects
    n, m = len(vehicles), len(others)
    if n == 0 or m < 2:
        return []
    if n * m <= SCALAR_COLLISION_PAIRS:
        return _collision_candidates_scalar(vehicles, others, dt)
    p = np.array([o.position for o in others], dtype=np.float64).reshape(-1, 2)
    check = np.array([bool(o.check_collisions) for o in others])
    coll = np.array([bool(o.collidable) for o in others])
    diag = np.array([o.diagonal for o in others], dtype=np.float64)
    default = np.array([_default_collisions(o) for o in others])
    speed = np.array([v.speed for v in vehicles], dtype=np.float64)
    d = p[None, :, :] - p[:n, None, :]
    dist = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
    radius = (diag[:n, None] + diag[None, :]) / 2 + speed[:, None] * dt + COLLISION_SLACK
    keep = (check[:n, None] | check[None, :]) & coll[:n, None] & coll[None, :] & (dist <= radius)
    keep |= ~(default[:n, None] & default[None, :])  # overridden collision code: always ask it
    keep &= np.arange(m)[None, :] > np.arange(n)[:, None]
    return list(zip(*(a.tolist() for a in np.nonzero(keep))))


#: Most ``vehicles x (vehicles + objects)`` for which :func:`collision_candidates` loops in plain floats (the few
#: vehicles of a junction or a merge: cheaper than its two dozen numpy calls).
SCALAR_COLLISION_PAIRS = 1200


def _collision_candidates_scalar(vehicles: list, others: list, dt: float) -> list[tuple[int, int]]:
    """:func:`collision_candidates` by a loop over the pairs: the same tests and the same IEEE operations in the
    same order (``sqrt(dx * dx + dy * dy) <= (diag_i + diag_k) / 2 + speed_i * dt + slack``), so the same pairs,
    in the same order."""
    pts = [(float(o.position[0]), float(o.position[1])) for o in others]
    check = [bool(o.check_collisions) for o in others]
    coll = [bool(o.collidable) for o in others]
    diag = [float(o.diagonal) for o in others]
    default = [_default_collisions(o) for o in others]
    out = []
    for i, v in enumerate(vehicles):
        xi, yi = pts[i]
        reach = float(v.speed) * dt
        for k in range(i + 1, len(others)):
            if not (default[i] and default[k]):  # overridden collision code: always ask it
                out.append((i, k))
            elif (check[i] or check[k]) and coll[i] and coll[k]:
                dx, dy = pts[k][0] - xi, pts[k][1] - yi
                if math.sqrt(dx * dx + dy * dy) <= (diag[i] + diag[k]) / 2 + reach + COLLISION_SLACK:
                    out.append((i, k))
    return out


#: Margin of :func:`surely_apart`, m: a separation on an axis counts only above it (the plain-float projections
#: differ from highway-env's polygon arithmetic by far less, ~1e-10 m at 10 km from the origin).
SEPARATION_MARGIN = 1e-6


def _rectangle_default(o) -> bool:
    """``o``'s polygon, velocity and collision test are highway-env's own (a rectangle moving at ``speed``)."""
    t = type(o)
    return (
        t.polygon is RoadObject.polygon
        and t.velocity in (RoadObject.velocity, Vehicle.velocity)
        and t.direction is RoadObject.direction
        and _default_collisions(o)
    )


def surely_apart(a, b, dt: float) -> bool:
    """True only where highway-env's ``a.handle_collisions(b, dt)`` is sure to do nothing: one of the rectangles'
    4 edge normals separates them, now and after ``dt`` at constant velocity, by more than
    :data:`SEPARATION_MARGIN` (then ``utils.are_polygons_intersecting`` finds that axis too, and answers
    ``intersecting = will_intersect = False``). False (ask highway-env) otherwise, or where a size is not
    positive or a value not finite.

    Plain floats: each rectangle's projection is its centre's +- half length and half width along the axis,
    the displacement ``speed * dt * direction`` widens ``a``'s interval as highway-env's does.

    >>> from highway_env.road.road import Road
    >>> from highway_env.vehicle.kinematics import Vehicle
    >>> road = Road(RoadNetwork.straight_road_network(lanes=2))
    >>> a, b = Vehicle(road, [0.0, 0.0], 0.0, 20.0), Vehicle(road, [0.0, 4.0], 0.0, 20.0)
    >>> surely_apart(a, b, 1 / 15), surely_apart(a, Vehicle(road, [4.0, 0.0], 0.0, 10.0), 1 / 15)
    (True, False)
    """
    la, wa, lb, wb = a.LENGTH / 2, a.WIDTH / 2, b.LENGTH / 2, b.WIDTH / 2
    if not (la > 0 and wa > 0 and lb > 0 and wb > 0):
        return False
    ca, sa = math.cos(a.heading), math.sin(a.heading)
    cb, sb = math.cos(b.heading), math.sin(b.heading)
    dx, dy = float(b.position[0] - a.position[0]), float(b.position[1] - a.position[1])
    ra, rb = a.speed * dt, b.speed * dt
    vx, vy = ra * ca - rb * cb, ra * sa - rb * sb  # displacement_a - displacement_b
    m = SEPARATION_MARGIN
    for nx, ny in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        ha = la * abs(nx * ca + ny * sa) + wa * abs(ny * ca - nx * sa)  # a's half extent along the axis
        hb = lb * abs(nx * cb + ny * sb) + wb * abs(ny * cb - nx * sb)
        c = nx * dx + ny * dy  # b's centre, a's at 0
        gap = abs(c) - ha - hb
        if not gap > m:
            continue
        vp = nx * vx + ny * vy  # a's interval grows by vp towards its side
        min_a, max_a = (-ha + vp, ha) if vp < 0 else (-ha, ha + vp)
        swept = (c - hb) - max_a if c > 0 else min_a - (c + hb)
        if swept > m:
            return True
    return False


def _noop() -> None:
    pass


#: Vehicle ``step`` methods that end with ``on_state_update`` and read no other vehicle's lane: for these the
#: closest-lane update can wait until every vehicle has moved, and be made for all of them at once.
_DEFERRABLE_STEPS = (Vehicle.step, IDMVehicle.step)


def _defers_lane_update(v) -> bool:
    t = type(v)
    return t.step in _DEFERRABLE_STEPS and t.on_state_update is Vehicle.on_state_update


class _FastStepRoad(Road):
    """``Road.step``: the closest lanes of all vehicles in one pass, the collision loop reduced to the pairs that
    can collide."""

    def step(self, dt: float) -> None:
        batch = isinstance(self.network, FastRoadNetwork) and not self.record_history
        deferred = []
        for vehicle in self.vehicles:
            if batch and _defers_lane_update(vehicle):
                vehicle.on_state_update = _noop  # this step's lane update, made below for all at once
                try:
                    vehicle.step(dt)
                finally:
                    del vehicle.on_state_update
                deferred.append(vehicle)
            else:
                vehicle.step(dt)
        if deferred:
            pos = np.array([v.position for v in deferred], dtype=np.float64)
            head = np.array([v.heading for v in deferred], dtype=np.float64)
            for v, index in zip(deferred, self.network.closest_lane_indexes(pos, head)):
                v.lane_index = index
                v.lane = self.network.get_lane(index)
        others = self.vehicles + self.objects
        plain: dict = {}  # id -> highway-env's own rectangle (surely_apart may decide for it)
        for i, k in collision_candidates(self.vehicles, self.objects, dt):
            v, o = self.vehicles[i], others[k]
            if _plain_rectangle(plain, v) and _plain_rectangle(plain, o) and surely_apart(v, o, dt):
                continue  # highway-env's handle_collisions would return without any effect
            v.handle_collisions(o, dt)


def _plain_rectangle(memo: dict, o) -> bool:
    hit = memo.get(id(o))
    if hit is None:
        hit = memo[id(o)] = _rectangle_default(o)
    return hit


class FastRoad(FastTrafficMixin, _FastStepRoad):
    """highway-env's ``Road`` with the fast traffic paths."""


class FastRegulatedRoad(FastTrafficMixin, RegulatedRoad, _FastStepRoad):
    """highway-env's ``RegulatedRoad`` (the junction) with the fast traffic paths."""


_FAST_CLASSES: dict[type, type] = {Road: FastRoad, RegulatedRoad: FastRegulatedRoad}


def fast_road_class(base: type) -> type:
    """The fast subclass of a highway-env ``Road`` class (made once per class)."""
    if base in _FAST_CLASSES.values():
        return base
    if base not in _FAST_CLASSES:
        _FAST_CLASSES[base] = type(f"Fast{base.__name__}", (FastTrafficMixin, base, _FastStepRoad), {})
    return _FAST_CLASSES[base]


def install_fast_traffic(road: Road) -> Road:
    """Switch one road (and its network) to the fast traffic paths, in place; returns the road.

    Only the classes change: the road's vehicles, objects, network graph and random generator are the same
    objects, so the episode continues exactly where it was.

    >>> net = RoadNetwork.straight_road_network(lanes=2)
    >>> road = install_fast_traffic(Road(network=net))
    >>> type(road).__name__, type(road.network).__name__
    ('FastRoad', 'FastRoadNetwork')
    """
    if not isinstance(road, Road):
        raise TypeError(f"install_fast_traffic: expected a highway-env Road, got {type(road).__name__}")
    road.__class__ = fast_road_class(type(road))
    if type(road.network) is RoadNetwork:
        road.network.__class__ = FastRoadNetwork
    install_lane_coordinates(road.network)
    return road
