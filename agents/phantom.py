"""A planner that plans against the worst-case hidden road user: ``"worst-case-hidden"``.

Per-object visibility describes only the objects perception has listed; the hazards of the occlusion scenarios
are not listed until it is too late. This planner reads the *road's* visibility instead
(``env.unwrapped.road_visibility()``, :mod:`envs.road_visibility`: per lane, which stretches could hold a road
user unseen) and plans so that a hypothetical road user -- a *phantom* -- standing or driving at the edge of what
it sees could never force a collision. It reads only that map, the map's lanes and the perceived objects (the
observation, as every rule planner), never the truth.

:class:`WorstCaseHiddenPlanner` is IDM + MOBIL (:class:`agents.rule_based.IDMMobilPlanner`) for the visible
traffic; the phantom rules only take options away (an action is never bolder than IDM + MOBIL's):

1. **Own lane ahead (assured clear distance).** A stopped phantom stands at the first hidden probe ahead along the
   ego's route (its rear half a probe length before the probe's centre). A candidate target speed is kept only if
   the ego can stop ``stop_margin`` metres behind it: :func:`stopping_distance` (the policy period with the ego's
   speed lag toward the candidate, ``reaction_time`` at that speed, then ``comfort_decel``) is at most the
   distance to it.
2. **Conflicting lanes.** A lane conflicts with the ego's route where the ego's footprint, driven along the
   route, comes within ``conflict_distance`` of the lane's centre line (:func:`route_conflicts`: geometry of
   the road network only, no names; lanes
   of the route's own roads, lanes leaving a node of the route -- their traffic shares the ego's approach or
   branches off ahead of it -- and lanes into the start of the ego's lane are not conflicts, lanes merging into
   the route ahead are). Its phantom stands at the hidden probe nearest the conflict zone on that lane or
   upstream of it (through the lanes that lead into it, up to ``lookahead`` m), and drives toward the zone at
   the lane's *speed bound* plus ``phantom_speed_margin``. A candidate target speed is kept if the ego can stop
   ``stop_margin`` before the zone (1.'s stopping distance) **or** it has left the zone ``clear_margin_s``
   before the phantom's front can reach it (:func:`clearing_time`). Once the ego cannot stop before the zone any
   more (its footprint is in it, or ``v^2 / (2 comfort_decel)`` exceeds the distance), that conflict is
   *committed*: it no longer restricts, the ego clears it as IDM + MOBIL drives. With ``phantom_decel`` > 0
   (the tuned default: 4) the phantom is a road user that brakes once it sees the ego (sight is mutual): one
   that could stop before the zone after ``reaction_time`` at ``phantom_decel`` does not restrict. The pure worst
   case (``phantom_decel=0``) never crossed the junction or turned left in tuning: no position from which the ego
   can still stop sees far enough past the corner buildings or the queued left-turners.
   **Perceived leaders** (``leader_accel``; set-based occlusion reasoning, Orzechowski et al. 2018, Koschi &
   Althoff): a hidden road user cannot overtake a perceived one ahead of it on its single-lane path to the zone.
   A phantom behind a perceived road user arrives no sooner than that road user's rear can reach the zone (or
   the end of its lane, where it may turn off the path), accelerating from its perceived speed at most at
   ``leader_accel`` up to its lane's speed bound (:func:`reach_time`), plus the phantom's own way from there.
3. **Approach and creep.** Approaching a zone it may not enter yet is allowed at any speed from which it can stop
   before it (2.); within ``creep_distance`` of such a zone the target speed is at most ``creep_speed`` (at least
   the lowest non-zero target speed: the ego must be able to move). So it creeps toward the point where sight
   opens, never past the point where it can still stop; as soon as the map shows the conflict lane clear far
   enough for 2.'s clearing test, it goes.
4. **Lane changes** (MOBIL's choice, and rule 7's mandatory merge out of a dropping lane): refused unless rule 1
   holds on the target lane at the ego's speed, and a phantom at the nearest hidden probe behind the ego on the
   target lane (or upstream of it), driving at that lane's speed bound plus the margin, could stop behind the
   ego after ``reaction_time`` at ``comfort_decel`` (the ego keeping its speed), with ``stop_margin`` to spare.
   A phantom beside the ego refuses it.

**Speed bound.** A lane's speed bound is its speed limit, or the scenario's bound on its road users' speeds where
that is lower (``env.unwrapped.road_user_speed_bound()``: a fact of what the scenario spawns, not of the episode's
draws; the occluded merge's traffic cruises at 26-33 m/s on 40 m/s main lanes). highway-env's IDM clips its target
speed to the lane's limit, so the limit bounds every IDM vehicle where the env knows nothing tighter.

The action is IDM + MOBIL's if it passes the rules; else the fastest longitudinal candidate that passes and is
not faster than IDM + MOBIL's; else ``SLOWER``.

**Control.** With the constant "all visible" map nothing is hidden, no rule restricts, and the planner *is*
IDM + MOBIL: the same actions on the same seeds (tests/test_phantom.py). Lanes the map does not list impose
nothing: the map itself marks what lies beyond perception range as hidden.

Parameters: :class:`HiddenRoadUserParams`; tuning on training seeds: :mod:`agents.phantom_tuning`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from functools import lru_cache

import numpy as np

from .observation import Perceived
from .params import check_number_fields
from .rule_based import PLANNERS, IDMMobilPlanner, IDMParams, register_planner


@dataclass(frozen=True)
class HiddenRoadUserParams:
    """Parameters of the worst-case hidden road user rules (module docstring; metres, seconds, m/s, m/s^2)."""

    #: A probe counts as hidden where it is not occupied and its visibility is below this (None: the map's own
    #: ``hidden`` flags, i.e. its threshold). Probes the map marks hidden for another reason (beyond perception
    #: range) stay hidden at any threshold.
    visibility_threshold: float | None = None
    #: A phantom drives at its lane's speed bound (:meth:`WorstCaseHiddenPlanner.speed_bound`) plus this (m/s; may
    #: be negative, floored at 0). Tuned
    #: (docs/planners.md): -2 with ``phantom_decel`` 4; +2 with a phantom that never brakes never crossed the
    #: junction (17 of 20 tuning episodes timed out, the other 3 were hit while waiting).
    phantom_speed_margin: float = -2.0
    #: The ego's reaction time on top of the policy period (s): it travels this long at its speed before braking.
    reaction_time: float = 0.5
    #: The deceleration the ego plans its stops with (m/s^2; below the ego's braking limit, 6 in the scenarios).
    comfort_decel: float = 4.0
    #: Near a zone it may not enter yet (``creep_distance`` m), the target speed is at most this (m/s), but at
    #: least the lowest non-zero target speed.
    creep_speed: float = 4.5
    creep_distance: float = 10.0
    #: A lane conflicts with the route where the ego's footprint along the route comes closer than this to its
    #: centre line (m): half a truck's width (1.25 m) plus 0.75 m. The parallel lane of the opposite direction,
    #: 4 m away, stays 3 m from the ego's side: no conflict.
    conflict_distance: float = 2.0
    #: The ego stops this far before a phantom or a conflict zone (m).
    stop_margin: float = 1.0
    #: The ego's rear must leave a conflict zone this long before the phantom's front can enter it (s).
    clear_margin_s: float = 0.5
    #: A conflicting lane's phantom that sees the ego brakes at this deceleration after ``reaction_time`` (m/s^2;
    #: 0: it never brakes, the pure worst case). Sight is mutual: a phantom that could stop before the zone from
    #: where it may hide does not restrict the ego. Tuned (with ``phantom_speed_margin``).
    phantom_decel: float = 4.0
    #: How far along the route, and upstream of a conflict, the rules look (m).
    lookahead: float = 150.0
    #: Length of a phantom (m): its rear is half of it before a hidden probe's centre, its front half after.
    #: None: the map's probe length (its reference class).
    phantom_length: float | None = None
    #: Rule 2's perceived leaders: a phantom cannot overtake a perceived road user ahead of it on its single-lane
    #: path to the zone, and that road user's rear reaches the zone (or the end of its lane, where it may turn
    #: off the path) no sooner than from its perceived speed accelerating at most at this (m/s^2) up to its lane's
    #: speed bound. Default: highway-env's ``IDMVehicle.ACC_MAX`` (6, what its IDM vehicles are clipped to).
    #: None: perceived road users do not bound the phantoms.
    leader_accel: float | None = 6.0

    #: Fields that must be > 0; the others (but the margin, any finite value) must be >= 0.
    _POSITIVE = ("comfort_decel", "conflict_distance", "lookahead", "leader_accel")

    def __post_init__(self) -> None:
        check_number_fields(self, positive=self._POSITIVE, signed=("phantom_speed_margin",),
                            optional=("visibility_threshold", "phantom_length", "leader_accel"))
        if self.visibility_threshold is not None and self.visibility_threshold > 1.0:
            raise ValueError(f"HiddenRoadUserParams.visibility_threshold must be in [0, 1], "
                             f"got {self.visibility_threshold!r}")


# --------------------------------------------------------------------------------------------- kinematics


def stopping_distance(v: float, target: float, dt: float, tau: float, reaction: float, decel: float) -> float:
    """Distance [m] the ego needs to stop if it now sets ``target`` [m/s] at speed ``v`` for one policy period ``dt``,
    then reacts for ``reaction`` s and brakes at ``decel``.

    During ``dt`` the speed follows highway-env's first-order speed control toward a higher target (time constant
    ``tau``; 0: at once); toward a lower one it is taken as staying at ``v`` (no credit for braking not yet done).

    >>> round(stopping_distance(10.0, 10.0, 0.2, 0.6, 0.5, 5.0), 6)  # 10 * 0.7 + 100 / 10
    17.0
    >>> round(stopping_distance(0.0, 4.5, 0.2, 0.0, 0.0, 4.0), 5)  # at 4.5 at once: 0.9 + 4.5^2 / 8
    3.43125
    """
    if target > v:
        if tau > 0:
            e = np.exp(-dt / tau)
            w = target + (v - target) * e
            d = target * dt - (target - v) * tau * (1.0 - e)
        else:
            w, d = target, target * dt
    else:
        w, d = v, v * dt
    return float(d + w * reaction + w * w / (2.0 * decel))


def clearing_time(v: float, target: float, distance: float, tau: float) -> float:
    """Time [s] to cover ``distance`` [m] from speed ``v`` holding the target speed ``target``: first-order speed
    control toward a higher target (time constant ``tau``), at ``target`` at once toward a lower one (the slower,
    pessimistic case). ``inf`` if it never gets there.

    >>> clearing_time(10.0, 10.0, 25.0, 0.6)
    2.5
    >>> clearing_time(5.0, 0.0, 1.0, 0.6)
    inf
    """
    if distance <= 0:
        return 0.0
    if target <= v or tau <= 0:
        return float(distance / target) if target > 0 else float("inf")
    # x(t) = target t - (target - v) tau (1 - exp(-t / tau)) is increasing: bisect it.
    lo, hi = 0.0, distance / max(v, 1e-9) if v > 0 else distance / target + tau * 10
    while target * hi - (target - v) * tau * (1 - np.exp(-hi / tau)) < distance:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if target * mid - (target - v) * tau * (1 - np.exp(-mid / tau)) < distance:
            lo = mid
        else:
            hi = mid
    return float(hi)


# ------------------------------------------------------------------------------------------------- geometry


@dataclass(frozen=True)
class Conflict:
    """Where lane ``lane_index`` conflicts with the ego's route: route arc ``[route_in, route_out]`` (m, along the
    route's lanes from the start of its first) and the lane's own arc ``[lane_in, lane_out]``."""

    lane_index: tuple
    route_in: float
    route_out: float
    lane_in: float
    lane_out: float


def _lane_points(lane, step: float) -> tuple[np.ndarray, np.ndarray]:
    n = max(int(np.ceil(float(lane.length) / step)), 1)
    s = np.linspace(0.0, float(lane.length), n + 1)
    return s, np.array([lane.position(si, 0.0) for si in s], float)


def route_lanes(u, ego, first, length: float, depth: int = 4) -> list[tuple[tuple, object, float]]:
    """(lane index, lane, offset) along the ego's route in the unwrapped env ``u`` from lane ``first``: the lane and
    the next ones (``next_lane`` with the ego's route) until ``length`` m past the ego or ``depth`` lanes; offset:
    the route arc at which each lane starts. A dropping lane has no next lane (nothing drives on past its end)."""
    net = u.road.network
    lane = net.get_lane(first)
    out = [(tuple(first), lane, 0.0)]
    s_ego = float(lane.local_coordinates(ego.position)[0])
    route = list(getattr(ego, "route", None) or [])
    cur, offset = tuple(first), float(lane.length)
    while len(out) < depth and offset - s_ego < length and not IDMMobilPlanner.lane_drop(u, cur):
        end = out[-1][1].position(out[-1][1].length, 0.0)
        try:
            nxt = net.next_lane(cur, route=route, position=end)
        except (KeyError, IndexError, ValueError):
            break
        nxt = tuple(nxt)
        nl = net.get_lane(nxt)
        if nxt in {li for li, _, _ in out} or np.linalg.norm(nl.position(0.0, 0.0) - end) > 1.0:
            break  # the network's end (next_lane falls back to some lane): not a continuation
        out.append((nxt, nl, offset))
        offset += float(nl.length)
        cur = nxt
    return out


def route_conflicts(net, route: list, conflict_distance: float, ego_size: tuple[float, float] = (5.0, 2.0),
                    step: float = 1.0) -> list[Conflict]:
    """The lanes of the road network ``net`` that conflict with ``route`` (:func:`route_lanes`): the footprint of an
    ego of ``ego_size`` (length, width) driving along the route comes within ``conflict_distance`` of their centre
    line. Lanes on the route's own roads (same from/to nodes: parallel lanes), lanes leaving a node of the route
    (they share the ego's approach, or branch off ahead: their traffic drives away) and lanes into the start of the
    route's first lane (behind the ego: its followers' business) are not conflicts; lanes *entering* a later node
    of the route (merging into it) are. One :class:`Conflict` per lane, for the first contiguous stretch of the
    route near it; its route arcs are those of the ego's *centre* (``route_in``: where its footprint first comes
    within the distance), its lane arcs those of the lane's points within the distance of a footprint there."""
    return list(_route_conflicts(_NetKey(net), tuple(li for li, _, _ in route), float(conflict_distance),
                                 (float(ego_size[0]), float(ego_size[1])), step))


class _NetKey:
    """Hashable by identity, so that a network's conflicts are cached per route."""

    def __init__(self, net) -> None:
        self.net = net

    def __hash__(self) -> int:
        return id(self.net)

    def __eq__(self, other) -> bool:
        return isinstance(other, _NetKey) and other.net is self.net


def _outline(length: float, width: float, step: float = 0.5) -> np.ndarray:
    """Points on the perimeter of a ``length`` x ``width`` rectangle centred at the origin along +x, (M, 2)."""
    hl, hw = 0.5 * length, 0.5 * width
    xs = np.linspace(-hl, hl, max(int(np.ceil(length / step)), 1) + 1)
    ys = np.linspace(-hw, hw, max(int(np.ceil(width / step)), 1) + 1)
    return np.concatenate([np.stack([xs, np.full_like(xs, hw)], 1), np.stack([xs, np.full_like(xs, -hw)], 1),
                           np.stack([np.full_like(ys, hl), ys], 1), np.stack([np.full_like(ys, -hl), ys], 1)])


def _segment_distance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance from each of ``points`` (P, 2) to the polyline ``poly`` (K, 2), exact."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    ap = points[:, None, :] - a[None]
    t = np.clip(np.einsum("pkj,kj->pk", ap, ab) / np.maximum(np.einsum("kj,kj->k", ab, ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab[None], axis=-1).min(axis=1)


@lru_cache(maxsize=256)
def _route_conflicts(key: _NetKey, route: tuple, conflict_distance: float, ego_size: tuple, step: float
                     ) -> tuple[Conflict, ...]:
    net = key.net
    rs, rp, rh = [], [], []
    offset = 0.0
    for li in route:
        lane = net.get_lane(li)
        s, p = _lane_points(lane, step)
        rs.append(s + offset)
        rp.append(p)
        rh.append([lane.heading_at(si) for si in s])
        offset += float(lane.length)
    rs, rp, rh = np.concatenate(rs), np.concatenate(rp), np.concatenate(rh)
    local = _outline(*ego_size)
    c, sn = np.cos(rh)[:, None], np.sin(rh)[:, None]
    outline = rp[:, None, :] + np.stack([c * local[:, 0] - sn * local[:, 1], sn * local[:, 0] + c * local[:, 1]], -1)
    reach = conflict_distance + 0.5 * float(np.hypot(*ego_size))
    roads = {tuple(li[:2]) for li in route}
    nodes = {li[0] for li in route} | {li[1] for li in route}
    out = []
    for a, tos in net.graph.items():
        for b, lanes in tos.items():
            if (a, b) in roads or a in nodes or b == route[0][0]:
                continue
            for k, lane in enumerate(lanes):
                ls, lp = _lane_points(lane, step)
                centre = np.linalg.norm(rp[:, None, :] - lp[None, :, :], axis=-1).min(axis=1)
                cand = np.flatnonzero(centre < reach + step)  # route samples whose footprint can come near
                if cand.size == 0:
                    continue
                d = _segment_distance(outline[cand].reshape(-1, 2), lp).reshape(len(cand), -1).min(axis=1)
                r_idx = cand[d < conflict_distance]
                if r_idx.size == 0:
                    continue
                breaks = np.flatnonzero(np.diff(rs[r_idx]) > 2.0 * step)  # the first contiguous stretch
                r_idx = r_idx[: breaks[0] + 1] if breaks.size else r_idx
                pts = outline[r_idx].reshape(-1, 2)
                near_lane = np.linalg.norm(lp[:, None, :] - pts[None], axis=-1).min(axis=1) < conflict_distance + step
                l_idx = np.flatnonzero(near_lane)
                out.append(Conflict((a, b, k), float(rs[r_idx[0]]), float(rs[r_idx[-1]]),
                                    float(ls[l_idx[0]]), float(ls[l_idx[-1]])))
    return tuple(out)


def predecessors(net, lane_index, tol: float = 1.0) -> list[tuple]:
    """Lanes of ``net`` whose end lies within ``tol`` m of the start of ``lane_index``: the lanes traffic comes from."""
    start = net.get_lane(lane_index).position(0.0, 0.0)
    out = []
    for a, tos in net.graph.items():
        for b, lanes in tos.items():
            if b != lane_index[0]:
                continue
            for k, lane in enumerate(lanes):
                if (a, b, k) != tuple(lane_index) and np.linalg.norm(lane.position(lane.length, 0.0) - start) <= tol:
                    out.append((a, b, k))
    return out


def upstream_lanes(net, lane_index, before: float, lookahead: float, with_into: bool = False):
    """``(lane index, lane, distance, first)`` for ``lane_index`` and the lanes leading into it (:func:`predecessors`,
    depth first), each once, while the distance is below ``lookahead``: ``distance`` [m] runs from the lane's start
    to a reference point on ``lane_index`` at arc ``before`` (for ``lane_index`` itself, ``first``: ``before``).
    ``with_into``: a fifth item, the lane index it leads into on the way to ``lane_index`` (None for that one)."""
    todo, seen = [(tuple(lane_index), None, None)], set()
    while todo:
        li, after, into = todo.pop()  # after: distance from this lane's end to the reference point (None: lane_index)
        if li in seen:
            continue
        seen.add(li)
        lane = net.get_lane(li)
        distance = float(before) if after is None else after + float(lane.length)
        yield (li, lane, distance, after is None, into) if with_into else (li, lane, distance, after is None)
        if distance < lookahead:
            todo.extend((p, distance, li) for p in predecessors(net, li))


def reach_time(distance: float, v: float, accel: float, v_max: float) -> float:
    """Earliest time [s] to cover ``distance`` [m] from speed ``v`` [m/s], accelerating at most at ``accel``
    [m/s^2] up to ``v_max`` (a faster ``v`` is kept); 0 for ``distance`` <= 0.

    >>> reach_time(3.0, 0.0, 6.0, 10.0)  # 3 = 6 t^2 / 2
    1.0
    >>> reach_time(20.0, 10.0, 6.0, 10.0), reach_time(0.0, 0.0, 6.0, 10.0)
    (2.0, 0.0)
    """
    if distance <= 0:
        return 0.0
    v = max(float(v), 0.0)
    top = max(float(v_max), v)
    if top <= 0:
        return float("inf")
    t1 = (top - v) / accel
    d1 = v * t1 + 0.5 * accel * t1 * t1
    if distance <= d1:
        return float((np.sqrt(v * v + 2.0 * accel * distance) - v) / accel)
    return float(t1 + (distance - d1) / top)


# ------------------------------------------------------------------------------------------------ the planner


@dataclass(frozen=True)
class _ConflictState:
    """One conflict ahead that is not committed, this decision: the route distance the ego's centre has to go
    until its footprint enters the zone and until it has left it, and the phantom's earliest arrival there."""

    to_zone: float
    to_clear: float
    t_phantom: float


class WorstCaseHiddenPlanner(IDMMobilPlanner):
    """IDM + MOBIL that plans against the worst-case hidden road user (module docstring, rules 1-4).

    ``env``: the env it drives (``env.unwrapped.road_visibility()`` gives the map every decision); ``params``:
    IDM + MOBIL's; ``hidden``: the phantom rules'.
    """

    name = "worst-case-hidden"

    #: The rules whose condition took an option away, counted per decision (:attr:`rule_counts`).
    RULES = ("own_lane", "conflict", "creep", "lane_change")

    def __init__(self, env, params: IDMParams | None = None, hidden: HiddenRoadUserParams | None = None) -> None:
        super().__init__(env, params)
        self.h = hidden or HiddenRoadUserParams()
        self.rule_counts: dict[str, int] = dict.fromkeys(("decisions", *self.RULES), 0)
        #: The road-visibility map of the last decision (the rules' methods read it; None before the first).
        self.map = None
        #: The perceived road users of the last decision (rule 2's leaders; None: no leaders).
        self.perceived: Perceived | None = None
        self._fired: set = set()
        self._clear = np.inf
        self._conflicts: list[_ConflictState] = []

    def reset(self) -> None:
        super().reset()
        self.rule_counts = dict.fromkeys(("decisions", *self.RULES), 0)

    def road_visibility(self, u):
        """The road-visibility map the planner drives on this decision: the env's (``u.road_visibility()``)."""
        return u.road_visibility()

    def decide(self, unwrapped, ego, perceived: Perceived) -> int:
        """IDM + MOBIL's action, restricted by the phantom rules (module docstring)."""
        u, per = unwrapped, perceived
        self.map = self.road_visibility(u)
        self.perceived = per
        self._fired = set()
        try:
            if self.map.constant:  # nothing is hidden: IDM + MOBIL
                return super().decide(u, ego, per)
            self._clear = self.clear_distance(u, ego)
            self._conflicts = self.conflict_states(u, ego)
            return self._restrict(u, ego, super().decide(u, ego, per))
        finally:
            self.rule_counts["decisions"] += 1
            for r in self._fired:
                self.rule_counts[r] += 1

    # -- the map ------------------------------------------------------------------------------------------
    def hidden_s(self, lane_index, lane=None) -> np.ndarray:
        """Arc positions [m] of the hidden probes of ``lane_index`` on this decision's map. A lane the map does not
        list lies beyond its reach (beyond perception range): hidden all along, given as its two ends."""
        lv = self.map.lane(tuple(lane_index))
        if lv is None:
            lane = lane or self.env.unwrapped.road.network.get_lane(lane_index)
            return np.array([0.0, float(lane.length)])
        hidden = np.asarray(lv.hidden, bool)
        thr = self.h.visibility_threshold
        if thr is not None:
            vis = np.asarray(lv.visibility, float)
            hidden = (~np.asarray(lv.occupied, bool) & (vis < thr)) | ~np.asarray(lv.in_range, bool)
        return np.asarray(lv.s, float)[hidden]

    def phantom_length(self) -> float:
        """Length [m] of a phantom: ``phantom_length``, else the map's probe length."""
        if self.h.phantom_length is not None:
            return float(self.h.phantom_length)
        return float(self.map.probe_size[0])

    def speed_bound(self, lane) -> float:
        """The highest speed [m/s] a road user can drive on ``lane``: its speed limit, or the scenario's bound on
        its road users' speeds where that is lower (``env.unwrapped.road_user_speed_bound()``, a scenario fact:
        the occluded merge draws its traffic at 26-32 m/s on 40 m/s lanes)."""
        limit = float(lane.speed_limit)
        bound = self.env.unwrapped.road_user_speed_bound()
        return limit if bound is None else min(limit, float(bound))

    def phantom_speed(self, lane) -> float:
        """Speed [m/s] of a phantom on ``lane``: :meth:`speed_bound` plus ``phantom_speed_margin``, at least 0."""
        return max(self.speed_bound(lane) + self.h.phantom_speed_margin, 0.0)

    # -- kinematics --------------------------------------------------------------------------------------
    @staticmethod
    def _dt(u) -> float:
        return 1.0 / float(u.config.get("policy_frequency", 1))

    @staticmethod
    def _tau(ego) -> float:
        return float(getattr(type(ego), "TAU_ACC", 0.0))  # highway-env's speed control time constant

    def _stop(self, u, ego, target: float) -> float:
        return stopping_distance(float(ego.speed), float(target), self._dt(u), self._tau(ego), self.h.reaction_time,
                                 self.h.comfort_decel)

    # -- rule 1 -------------------------------------------------------------------------------------------
    def clear_distance(self, u, ego, lane_index=None) -> float:
        """Rule 1: distance [m] from the ego's front to ``stop_margin`` behind the stopped phantom at the first
        hidden probe ahead along its route from ``lane_index`` (default its driving lane); ``inf`` if none."""
        first = self.driving_lane(ego) if lane_index is None else lane_index
        route = route_lanes(u, ego, first, self.h.lookahead)
        s_ego = float(route[0][1].local_coordinates(ego.position)[0])
        half = 0.5 * self.phantom_length()
        for li, lane, offset in route:
            s = self.hidden_s(li, lane) + offset
            s = s[s > s_ego]
            if s.size:
                return float(s.min() - half - (s_ego + 0.5 * ego.LENGTH) - self.h.stop_margin)
        return np.inf

    # -- rule 2 -------------------------------------------------------------------------------------------
    def phantom_arrival(self, u, conflict: Conflict) -> float:
        """Rule 2: the earliest time [s] a phantom hidden on the conflicting lane, or upstream of it within
        ``lookahead``, can reach the conflict zone at its lane's speed bound plus ``phantom_speed_margin``; 0 if a
        hidden probe lies in the zone, ``inf`` if none. With ``phantom_decel`` > 0 only phantoms that could not
        stop before the zone count."""
        half = 0.5 * self.phantom_length()
        best = np.inf
        chain = list(upstream_lanes(u.road.network, conflict.lane_index, conflict.lane_in, self.h.lookahead,
                                    with_into=True))
        leaders = self.leaders(chain)
        into = {li: nxt for li, _, _, _, nxt in chain}
        for li, lane, before, first, _ in chain:
            speed = self.phantom_speed(lane)
            s = self.hidden_s(li, lane)
            if first:
                s = s[s <= conflict.lane_out + half]  # past the zone it drives away
            gap = np.maximum(before - (s + half), 0.0)
            if self.h.phantom_decel > 0:  # rule 2's yielding phantom: one that can stop before the zone does not count
                gap = gap[gap < speed * self.h.reaction_time + speed * speed / (2.0 * self.h.phantom_decel)]
            if not gap.size or speed <= 0:
                continue
            t = gap / speed
            path, cur = set(), li  # the lanes from this one to the conflict lane: its single-lane path
            while cur is not None:
                path.add(cur)
                cur = into[cur]
            for lead_li, rear, exit_, t_exit in leaders:
                if lead_li in path:  # ahead of the phantom on its path: it arrives no sooner than behind it
                    ahead = (rear <= gap) if lead_li == li else np.ones(gap.shape, bool)
                    t = np.where(ahead, np.maximum(t, t_exit + exit_ / speed), t)
            best = min(best, float(t.min()))
        return best

    def leaders(self, chain) -> list[tuple[tuple, float, float, float]]:
        """Rule 2's perceived leaders on the lanes of ``chain`` (:func:`upstream_lanes` ``with_into``): per perceived
        road user whose centre lies on one of them (within half a lane width of its centre line, heading within
        45 degrees of it), ``(lane index, rear, exit, t_exit)``: the distances [m] of its rear and of the point where
        it may leave the phantoms' path (the zone on the conflict lane, else its lane's end) to the zone, and the
        earliest time [s] its rear reaches that point (:func:`reach_time` at ``leader_accel`` up to the lane's
        speed bound). Empty with ``leader_accel=None`` or no perceived road users."""
        per = self.perceived
        if self.h.leader_accel is None or per is None or len(per) == 0:
            return []
        out = []
        speeds = per.speed
        for k in range(len(per)):
            xy = per.xy[k]
            for li, lane, before, first, _ in chain:
                s, lat = (float(x) for x in lane.local_coordinates(xy))
                if not (0.0 <= s <= float(lane.length) and abs(lat) <= 0.5 * float(lane.width_at(s))):
                    continue
                dh = (float(per.heading[k]) - float(lane.heading_at(s)) + np.pi) % (2.0 * np.pi) - np.pi
                if abs(dh) > np.pi / 4:
                    continue
                rear = before - s + 0.5 * float(per.length[k])
                exit_ = 0.0 if first else before - float(lane.length)
                t_exit = reach_time(rear - exit_, float(speeds[k]), self.h.leader_accel, self.speed_bound(lane))
                out.append((li, rear, exit_, t_exit))
                break
        return out

    def conflict_states(self, u, ego) -> list[_ConflictState]:
        """The conflicts ahead that still restrict (rule 2): not committed, a phantom can reach them."""
        route = route_lanes(u, ego, self.driving_lane(ego), self.h.lookahead)
        s_ego = float(route[0][1].local_coordinates(ego.position)[0])
        v = float(ego.speed)
        out = []
        for c in route_conflicts(u.road.network, route, self.h.conflict_distance, (ego.LENGTH, ego.WIDTH)):
            to_zone = c.route_in - s_ego  # the zone's arcs are of the ego's centre
            if c.route_out < s_ego or to_zone > self.h.lookahead:
                continue  # behind the ego, or too far ahead to matter
            if to_zone <= 0 or v * v / (2.0 * self.h.comfort_decel) > to_zone:
                continue  # committed: it cannot stop before the zone any more
            t_phantom = self.phantom_arrival(u, c)
            if np.isfinite(t_phantom):
                out.append(_ConflictState(to_zone, c.route_out - s_ego, t_phantom))
        return out

    # -- the restriction ---------------------------------------------------------------------------------
    def candidates(self, u, ego) -> dict[str, float]:
        """The longitudinal actions and their target speeds [m/s], as IDM + MOBIL forms them."""
        actions = dict(u.action_type.actions_indexes)
        speeds = self.target_speeds(ego)
        v = float(ego.speed)
        idx_now = int(ego.speed_to_index(v)) if hasattr(ego, "speed_to_index") else 0
        cand = {}
        if "SLOWER" in actions:
            cand["SLOWER"] = float(speeds[max(idx_now - 1, 0)])
        cand["IDLE"] = float(speeds[int(getattr(ego, "speed_index", idx_now))]) if speeds.size else v
        if "FASTER" in actions:
            cand["FASTER"] = float(speeds[min(idx_now + 1, speeds.size - 1)])
        return cand

    def admissible(self, u, ego, target: float) -> bool:
        """Whether holding the target speed ``target`` [m/s] for the next policy period passes rules 1-3 on this
        decision's map (call within :meth:`decide`)."""
        ok = True
        stop = self._stop(u, ego, target)
        if stop > self._clear:
            self._fired.add("own_lane")
            ok = False
        speeds = self.target_speeds(ego)
        nonzero = speeds[speeds > 0]
        creep = max(self.h.creep_speed, float(nonzero.min()) if nonzero.size else 0.0)
        v, tau = float(ego.speed), self._tau(ego)
        for c in self._conflicts:
            if clearing_time(v, target, c.to_clear, tau) + self.h.clear_margin_s <= c.t_phantom:
                continue  # its rear leaves the zone before the phantom can arrive
            if stop > c.to_zone - self.h.stop_margin:
                self._fired.add("conflict")
                ok = False
            elif c.to_zone <= self.h.creep_distance and target > creep + 1e-9:
                self._fired.add("creep")
                ok = False
        return ok

    def _restrict(self, u, ego, base: int) -> int:
        """IDM + MOBIL's action ``base`` if it passes the rules, else the fastest passing longitudinal one not
        faster than it, else SLOWER. A lane change keeps its target speed (IDLE's)."""
        actions = dict(u.action_type.actions_indexes)
        name = {i: n for n, i in actions.items()}.get(int(base), "IDLE")
        cand = self.candidates(u, ego)
        base_speed = cand.get(name, cand["IDLE"])
        if self.admissible(u, ego, base_speed):
            return base
        ok = [(s, n) for n, s in cand.items() if s <= base_speed + 1e-9 and self.admissible(u, ego, s)]
        if ok:
            return actions[max(ok)[1]]
        return actions["SLOWER"] if "SLOWER" in actions else actions["IDLE"]

    # -- rule 4 -------------------------------------------------------------------------------------------
    def lane_change_allowed(self, unwrapped, ego, perceived: Perceived, lane_index) -> bool:
        """Rule 4: no lane change unless the ego can stop behind the target lane's phantom ahead and the phantom
        behind it on the target lane could stop behind the ego."""
        u = unwrapped
        if self.map is None or self.map.constant:
            return True
        v = float(ego.speed)
        if self._stop(u, ego, self.candidates(u, ego)["IDLE"]) > self.clear_distance(u, ego, lane_index):
            self._fired.add("lane_change")
            return False
        gap, speed = self.phantom_behind(u, ego, lane_index)
        if np.isfinite(gap):
            dv = max(speed - v, 0.0)
            need = dv * self.h.reaction_time + dv * dv / (2.0 * self.h.comfort_decel) + self.h.stop_margin
            if gap < need:
                self._fired.add("lane_change")
                return False
        return True

    def phantom_behind(self, u, ego, lane_index) -> tuple[float, float]:
        """Rule 4's follower: the bumper gap [m] from the front of the nearest phantom behind the ego on
        ``lane_index`` (or upstream of it, within ``lookahead``) to the ego's rear, and its speed (that lane's
        limit plus the margin); ``(inf, 0)`` if nothing behind is hidden. Negative: it could stand beside the ego."""
        target = tuple(lane_index)
        lane = u.road.network.get_lane(target)
        s_ego = float(lane.local_coordinates(ego.position)[0])
        rear = s_ego - 0.5 * ego.LENGTH
        half = 0.5 * self.phantom_length()
        best, best_speed = np.inf, 0.0
        for li, ln, before, first in upstream_lanes(u.road.network, target, rear, self.h.lookahead):
            s = self.hidden_s(li, ln)
            if first:
                s = s[s <= s_ego + 0.5 * ego.LENGTH + half]  # ahead of the ego's front: rule 1's business
            gaps = before - (s + half)
            if gaps.size and float(gaps.min()) < best:
                best, best_speed = float(gaps.min()), self.phantom_speed(ln)
        return best, best_speed


def make_worst_case_planner(env, idm: IDMParams | None = None, *, params: IDMParams | None = None,
                            hidden: HiddenRoadUserParams | None = None, **fields_) -> WorstCaseHiddenPlanner:
    """The ``"worst-case-hidden"`` planner for ``env``: IDM + MOBIL parameters (``idm=`` or ``params=``), the phantom
    rules' (``hidden=``, with any :class:`HiddenRoadUserParams` field as a keyword on top); an unknown keyword is
    refused by name.

    >>> import gymnasium as gym
    >>> import envs
    >>> env = gym.make("simvis/intersection-fast-v0")
    >>> planner = make_worst_case_planner(env, reaction_time=0.8)
    >>> planner.h.reaction_time, planner.name
    (0.8, 'worst-case-hidden')
    """
    known = {f.name for f in fields(HiddenRoadUserParams)}
    bad = sorted(set(fields_) - known)
    if bad:
        raise ValueError(f"make_worst_case_planner: unknown parameter(s) {bad}; known: {sorted(known)}")
    if idm is not None and params is not None:
        raise ValueError("make_worst_case_planner: give the IDMParams once (idm= or params=), not both")
    base = hidden or HiddenRoadUserParams()
    return WorstCaseHiddenPlanner(env, idm or params, replace(base, **fields_) if fields_ else base)


if WorstCaseHiddenPlanner.name not in PLANNERS:
    register_planner(WorstCaseHiddenPlanner.name, make_worst_case_planner)


__all__ = [
    "Conflict", "HiddenRoadUserParams", "WorstCaseHiddenPlanner", "clearing_time", "make_worst_case_planner",
    "predecessors", "reach_time", "route_conflicts", "route_lanes", "stopping_distance", "upstream_lanes",
]
