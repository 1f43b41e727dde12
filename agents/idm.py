"""Longitudinal control of the rule planners: IDM to the leader the observation lists, on the ego's lanes ahead.

:class:`IDMLongitudinal` holds rules 1-3 of :mod:`agents.rule_based` (leader search, IDM acceleration, the
conflict check along the route) and the map reading they share: the driving lane, the lanes ahead on the route,
which listed objects lie in a lane, a lane's leader and follower. It is the base of the rule planners;
:class:`agents.lane_drop.LaneDropRule` (rule 7) and :class:`agents.mobil.MobilLaneChoice` (rule 5) build on it
and :class:`agents.rule_based.IDMMobilPlanner` composes them. The lane-drop hooks here (:meth:`lane_drop`,
:meth:`_lane_end_rows`, :meth:`_lane_end_mask`, :meth:`_lane_end_gap`, :meth:`lane_end_cap`) say "no lane drop";
the lane-drop rule overrides them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .metrics import footprints_overlap
from .observation import Perceived, decode, kinematics_settings
from .params import check_number_fields

__all__ = ["IDMLongitudinal", "IDMParams", "idm_acceleration"]


@dataclass(frozen=True)
class IDMParams:
    """Parameters of the IDM + MOBIL ego (metres, seconds, m/s, m/s^2). Defaults: highway-env's IDMVehicle."""

    a_max: float = 3.0
    b_comfort: float = 5.0
    s0: float = 5.0
    time_gap: float = 1.5
    delta: float = 4.0
    b_safe: float = 2.0
    a_threshold: float = 0.2
    conflict_horizon: float = 3.0
    conflict_margin: float = 1.0
    lane_margin: float = 0.5
    #: Below this speed [m/s] the ego is waiting: gap acceptance (doubled conflict horizon) and start-up (rule 6).
    standstill_speed: float = 1.0
    #: Deceleration [m/s^2] at which the ego plans its stop at the end of a dropping lane (rule 7): the lane end
    #: becomes an IDM leader once its bumper gap minus the jam gap is within ``v^2 / (2 lane_end_decel)``.
    lane_end_decel: float = 5.0
    #: Listed objects slower than ``stationary_speed`` [m/s] whose centre lies within ``lane_end_zone`` [m] of the
    #: end of a dropping lane are that lane's end (highway-env's lane-end obstacle), not IDM leaders (rule 7).
    lane_end_zone: float = 3.0
    stationary_speed: float = 0.5
    #: Rule 7's gap choice beside a dropping lane: how far ahead [s] the ego looks for getting ahead of a faster
    #: follower, and how long [s] a lane change needs before the lane's end.
    merge_lookahead: float = 8.0
    lane_change_time: float = 1.5
    #: MOBIL's safety limit [m/s^2] for a lane change out of a dropping lane, which is mandatory (rule 7): the
    #: value of MOBIL's paper (Kesting, Treiber, Helbing 2007: b_safe = 4) instead of highway-env's discretionary 2.
    b_safe_mandatory: float = 4.0

    #: Fields that divide or set a scale: they must be > 0; every other field must be >= 0.
    _POSITIVE = ("a_max", "b_comfort", "delta", "lane_end_decel")

    def __post_init__(self) -> None:
        check_number_fields(self, positive=self._POSITIVE)


def idm_acceleration(v: float, v0: float, gap: float, v_lead: float | None, p: IDMParams,
                     time_gap: float | None = None, s0: float | None = None) -> float:
    """IDM acceleration [m/s^2] at speed ``v`` with a bumper ``gap`` [m] to a leader at ``v_lead`` (None: free road)."""
    v0 = max(v0, 0.1)
    free = p.a_max * (1.0 - (max(v, 0.0) / v0) ** p.delta)
    if v_lead is None:
        return free
    tg = p.time_gap if time_gap is None else time_gap
    jam = p.s0 if s0 is None else s0
    dv = v - v_lead
    s_star = jam + max(0.0, v * tg + v * dv / (2.0 * np.sqrt(p.a_max * p.b_comfort)))
    return free - p.a_max * (s_star / max(gap, 0.1)) ** 2


class IDMLongitudinal:
    """IDM to the listed leader on the ego's lanes ahead, and the conflict check along its route (rules 1-3).

    ``env``: the (possibly wrapped) simvis env it drives; used for the observation's decoding settings, the ego's
    own state, the map and the action indices -- never for other vehicles (:mod:`agents.planner`).
    """

    def __init__(self, env, params: IDMParams | None = None) -> None:
        self.env = env
        self.p = params or IDMParams()
        self._settings = None

    # -- public ---------------------------------------------------------------------------------------------
    def reset(self) -> None:
        self._settings = None

    def perceive(self, obs) -> Perceived:
        """The objects one observation (the array the env returned) lists, decoded in the world frame."""
        unwrapped = self.env.unwrapped
        if self._settings is None:
            self._settings = kinematics_settings(unwrapped)
        ego = unwrapped.vehicle
        return decode(obs, self._settings, ego.position, ego.velocity)

    @staticmethod
    def target_speeds(ego) -> np.ndarray:
        """The ego's meta-action target speeds [m/s] (its current speed for an ego without them); IDM's desired
        speed is their maximum."""
        return np.asarray(getattr(ego, "target_speeds", [ego.speed]), float)

    def speed_cap(self, unwrapped, ego, perceived: Perceived) -> float:
        """The highest target speed allowed now [m/s] (IDM+MOBIL: none, ``inf``; the creep rules cap it near an
        intersection). ``unwrapped``: the unwrapped env, ``ego``: its ego vehicle, ``perceived``: what the
        observation lists."""
        return np.inf

    @staticmethod
    def driving_lane(ego):
        """The lane the ego drives on: its target lane where that lies on another road than ``ego.lane_index``
        (the closest lane: inside a junction the straight and the turning lanes overlap, and the closest one may
        not be on the route, which would send the conflict check and the leader search down the wrong arm), else
        ``ego.lane_index`` (during a lane change: the lane it is still on)."""
        li = ego.lane_index
        tli = getattr(ego, "target_lane_index", None) or li
        return tli if tuple(tli[:2]) != tuple(li[:2]) else li

    def _route_path(self, unwrapped, ego, speed: float, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ego positions (K, 2) and headings (K,) at ``times`` driving its lane / route at constant ``speed``."""
        lanes = self._lanes_ahead(unwrapped, ego, self.driving_lane(ego), depth=3)
        s0 = lanes[0][0].local_coordinates(ego.position)[0]
        pos = np.zeros((times.size, 2))
        head = np.zeros(times.size)
        for k, t in enumerate(times):
            s = s0 + speed * t
            for j, (lane, offset) in enumerate(lanes):
                last = j == len(lanes) - 1
                if s - offset <= lane.length or last:
                    pos[k] = lane.position(s - offset, 0.0)
                    head[k] = lane.heading_at(s - offset)
                    break
        # Start from where the ego really is (it may be off the lane centre during a lane change).
        pos += np.asarray(ego.position, float) - pos[0]
        return pos, head

    def _no_conflict(self, ego, perceived: Perceived, speed: float) -> bool:
        if len(perceived) == 0:
            return True
        unwrapped = self.env.unwrapped
        # Gap acceptance: starting from (nearly) standstill needs a clear path for twice the horizon.
        horizon = self.p.conflict_horizon * (2.0 if ego.speed < self.p.standstill_speed and speed > 0 else 1.0)
        times = np.arange(0.0, horizon + 1e-9, 0.25)
        path, head = self._route_path(unwrapped, ego, speed, times)
        oth = perceived.xy[None] + times[:, None, None] * perceived.vxy[None]  # (K, N, 2)
        ego_size = np.array([ego.LENGTH + 2 * self.p.conflict_margin, ego.WIDTH + self.p.conflict_margin])
        overlap = footprints_overlap(
            path, head, ego_size, oth, np.broadcast_to(perceived.heading, (times.size, len(perceived))),
            np.stack([perceived.length, perceived.width], -1)[None],
        )  # (K, N): footprints overlap at that time
        # Vehicles behind the ego in its lane are the followers' business (a rear-end from behind is not avoided
        # by braking): ignore objects whose centre is behind the ego's rear and within its lane corridor.
        d = np.array([np.cos(ego.heading), np.sin(ego.heading)])
        rel = perceived.xy - ego.position
        lon = rel @ d
        lat = rel @ np.array([-d[1], d[0]])
        behind = (lon < -0.5 * ego.LENGTH) & (np.abs(lat) < 2.0)
        # The end of a dropping lane on the way is rule 7's business (an IDM leader once the ego must stop for it).
        ignore = behind | self._lane_end_mask(unwrapped, ego, perceived)
        return not bool(np.any(overlap[:, ~ignore]))

    # -- lanes ----------------------------------------------------------------------------------------------
    def _lanes_ahead(self, unwrapped, ego, lane_index, depth: int = 2) -> list:
        """(lane, offset) pairs: the lane and, on a route, the next ones; offset = s at which that lane starts."""
        return [(lane, offset) for _, lane, offset in self._lanes_ahead_idx(unwrapped, ego, lane_index, depth)]

    def _lanes_ahead_idx(self, unwrapped, ego, lane_index, depth: int = 2) -> list:
        """(index, lane, offset) triples of :meth:`_lanes_ahead`. A dropping lane (rule 7) has no next lane: nothing
        drives on past its end."""
        net = unwrapped.road.network
        lane = net.get_lane(lane_index)
        out = [(tuple(lane_index), lane, 0.0)]
        route = list(getattr(ego, "route", None) or [])
        cur, offset = lane_index, float(lane.length)
        for _ in range(depth - 1):
            if self.lane_drop(unwrapped, cur):
                break
            try:
                nxt = net.next_lane(cur, route=route, position=out[-1][1].position(out[-1][1].length, 0.0))
            except (KeyError, IndexError, ValueError):
                break
            if nxt is None or nxt == cur:
                break
            nl = net.get_lane(nxt)
            out.append((tuple(nxt), nl, offset))
            offset += float(nl.length)
            cur = nxt
        return out

    def _in_lane(self, lane, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Longitudinal coordinates on ``lane`` and whether each object is within the lane corridor."""
        if len(xy) == 0:
            return np.zeros(0), np.zeros(0, bool)
        sr = np.array([lane.local_coordinates(p) for p in xy], dtype=float)
        half = 0.5 * float(lane.width_at(0.0)) + self.p.lane_margin
        inside = (np.abs(sr[:, 1]) <= half) & (sr[:, 0] >= -5.0) & (sr[:, 0] <= lane.length + 5.0)
        return sr[:, 0], inside

    def _neighbours(self, unwrapped, ego, perceived: Perceived, lane_index, s_ego_override: float | None = None):
        """Leader and follower (indices into ``perceived`` or None) and their bumper gaps on ``lane_index``.

        On a dropping lane (rule 7) only that lane is searched, and its lane-end objects are not leaders."""
        lanes = self._lanes_ahead_idx(unwrapped, ego, lane_index)
        lane0 = lanes[0][1]
        s_ego = lane0.local_coordinates(ego.position)[0] if s_ego_override is None else s_ego_override
        lead, lead_gap, foll, foll_gap = None, np.inf, None, np.inf
        for li, lane, offset in lanes:
            s, inside = self._in_lane(lane, perceived.xy)
            if self.lane_drop(unwrapped, li):
                inside = inside & ~self._lane_end_rows(lane, perceived, s, inside)
            for i in np.flatnonzero(inside):
                ds = s[i] + offset - s_ego
                half = 0.5 * (ego.LENGTH + perceived.length[i])
                if ds >= 0:
                    if ds - half < lead_gap:
                        lead, lead_gap = int(i), ds - half
                elif offset == 0.0 and -ds - half < foll_gap:
                    foll, foll_gap = int(i), -ds - half
        return lead, lead_gap, foll, foll_gap

    # -- IDM ------------------------------------------------------------------------------------------------
    def leader_terms(self, perceived: Perceived, lead: int, gap: float) -> tuple[float, float, float, float]:
        """IDM terms for following the listed object ``lead`` of ``perceived`` at bumper ``gap`` [m].

        Returns ``(gap, leader speed, time gap, jam gap)``; the visibility-aware planner adapts them (V1, V4).
        """
        return gap, float(perceived.speed[lead]), self.p.time_gap, self.p.s0

    def _leader_acceleration(self, perceived: Perceived, v: float, v0: float, lead: int | None, gap: float,
                             opening_time: float = 0.0) -> float:
        """IDM acceleration to the listed object ``lead`` at bumper ``gap`` (free road if None), through
        :meth:`leader_terms`; the gap is first widened by what a faster leader opens in ``opening_time`` s."""
        if lead is None:
            return idm_acceleration(v, v0, np.inf, None, self.p)
        g, vl, tg, s0 = self.leader_terms(perceived, lead, gap)
        g += max(vl - v, 0.0) * opening_time
        return idm_acceleration(v, v0, g, vl, self.p, tg, s0)

    def _lane_acceleration(self, unwrapped, ego, perceived: Perceived, lane_index, v: float, v0: float,
                           lane_end: str = "never") -> float:
        """IDM acceleration on ``lane_index`` to its leader; with ``lane_end="always"`` (MOBIL's incentive: the
        lane has to be left) also to the end of a dropping lane as a stopped leader. The longitudinal control
        stops for a lane end through :meth:`lane_end_cap` instead (rule 7)."""
        lead, gap, _, _ = self._neighbours(unwrapped, ego, perceived, lane_index)
        a = self._leader_acceleration(perceived, v, v0, lead, gap)
        end = None if lane_end == "never" else self._lane_end_gap(unwrapped, ego, perceived, lane_index)
        if end is not None:
            a = min(a, idm_acceleration(v, v0, end, 0.0, self.p))
        return a

    # -- lane-drop hooks (no lane drop; agents.lane_drop.LaneDropRule overrides them) -----------------------
    @staticmethod
    def lane_drop(unwrapped, lane_index) -> bool:
        """Whether ``lane_index`` is a dropping lane: never, here."""
        return False

    def _lane_end_rows(self, lane, perceived: Perceived, s: np.ndarray, inside: np.ndarray) -> np.ndarray:
        """Which listed objects are the end of the dropping ``lane``: none, here."""
        return np.zeros(len(perceived), bool)

    def _lane_end_mask(self, unwrapped, ego, perceived: Perceived) -> np.ndarray:
        """Which listed objects are the end of a dropping lane on the ego's way: none, here."""
        return np.zeros(len(perceived), bool)

    def _lane_end_gap(self, unwrapped, ego, perceived: Perceived, lane_index) -> float | None:
        """Bumper gap to the end of a dropping ``lane_index``: None, here."""
        return None

    def lane_end_cap(self, unwrapped, ego, perceived: Perceived) -> float:
        """The target-speed cap for the end of a dropping lane: none (``inf``), here."""
        return np.inf
