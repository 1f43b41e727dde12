"""Rule-based ego planners that drive from the observation: IDM + MOBIL, and a visibility-aware variant.

Both planners output highway-env's discrete meta-actions (``LANE_LEFT``, ``IDLE``, ``LANE_RIGHT``, ``FASTER``,
``SLOWER``; on the intersection only the longitudinal three) and work on every simvis id.

What they know:

* the ego's own state (position, velocity, lane, route, target speeds): proprioception;
* the map: lanes of the road network and the static occluders of the scene (buildings, parked trucks);
* other road users **only as the observation lists them** (:mod:`agents.observation`). Under
  ``perception="occluded"`` the env drops hidden vehicles from the observation, so these planners do not know
  about them -- that is what makes occlusion matter.

:class:`IDMMobilPlanner` (``"idm-mobil"``)
    1. *Leader*: the nearest listed object ahead whose centre lies within half a lane (+0.5 m) of the ego's lane,
       or of the next lane on its route.
    2. *IDM* acceleration to it (bumper gap, highway-env's parameters: a_max 3, b 5 m/s^2, jam gap 5 m, time gap
       1.5 s, delta 4, desired speed = the ego's highest target speed).
    3. *Conflict check*: each candidate target speed (one slower, the current one, one faster) is kept only if the
       ego's footprint, driving straight at that speed, meets no listed object's footprint (constant velocities)
       within ``conflict_horizon`` seconds -- this is what yields at the intersection and to merging cars.
    4. *Speed choice*: the candidate nearest to ``v + a_IDM * dt_policy`` among those kept (ties: the slower);
       if none is kept, ``SLOWER``.
    5. *MOBIL* (where lane changes exist, not during a lane change):
       change to the adjacent lane with the best incentive ``a_new - a_old > a_threshold`` (politeness 0) if the
       new follower would not brake harder than ``b_safe`` (2 m/s^2), the ego would not either, and the longitudinal
       gaps to the listed objects of that lane are positive.
    6. *Start-up* (``standstill_speed``, 1 m/s): waiting below it, the ego takes ``FASTER`` when IDM's acceleration is
       positive and the first speed step passes the conflict check (gap acceptance, twice the horizon). Without it
       the speed choice of rule 4 never leaves standstill at 5 Hz (``v + a dt`` <= 0.6 m/s rounds to 0 against a
       first step of 4.5-5 m/s), and the left-turn ego stood at the stop line after the stream had gone.
    7. *Dropping lanes* (an acceleration lane: the map's next road has no lane of its index; a road that simply
       ends is none). Listed objects slower than ``stationary_speed`` with their centre within ``lane_end_zone`` of
       its end are the lane's end (highway-env's lane-end obstacle): neither IDM leaders nor conflicts. Instead
       the target speed is capped at ``sqrt(2 lane_end_decel (gap - s0))``, the speed from which braking at
       ``lane_end_decel`` stops ``s0`` before the end: the ego brakes for the end only once it must. Nothing
       drives on past the end (the leader search and the conflict check's path stop there). On the dropping lane
       and on the way into it (the ramp), the acceleration is at most the best, over the lanes beside it that go
       on, of IDM to that lane's leader (the ego matches the main road's speed and keeps a gap it can merge into;
       before the lane change, to the gap that leader will have after ``lane_change_time``, not to the gap
       beside it: a faster car that has just passed pulls away and is no reason to brake). *Gap choice*: while
       that lane's follower is faster than the ego and too close for the safety check, the ego speeds up into
       the gap ahead of it if a forward simulation (IDM free or to that lane's leader, others at constant speed,
       ``merge_lookahead`` s) gets it far enough ahead before the lane's end (``lane_change_time`` of driving
       left); else that follower is the leader at the jam gap (the ego lets it pass and falls in behind it).
       Letting every faster follower pass from the ramp's 15 m/s never ended on ``simvis/occluded-merge-v0``:
       the ego stopped at the lane's end in half the episodes and no gap is acceptable from standstill there.
       The lane change out of a dropping lane is mandatory: its safety limit (new follower's and the ego's
       braking) is ``b_safe_mandatory`` (4 m/s^2, MOBIL's paper) instead of ``b_safe`` (2, highway-env's
       discretionary value). For MOBIL's incentive the end stays a stopped leader (the lane has to be left, and
       no lane change goes back into it). During the lane change out of it: IDM on the target lane.

    The driving lane is the ego's target lane where that lies on another road than ``ego.lane_index`` (inside a
    junction the straight and the turning lanes overlap and the closest one may be off the route).
    Rules 6-7 act only at standstill and on dropping lanes: on ``simvis/cutout-v0`` (no lane drop, no stop) the
    actions are the same as before them (checked on 20 seeds x 2 planners, calibrated perception; again after
    rule 7's gap choice: 20 seeds x 2 planners, 2710 decisions, none changed).

:class:`VisibilityAwarePlanner` (``"visibility-rule"``) adds, on top of the above:
    V1. *Larger gap behind partly visible objects*: for a leader with observed visibility ``v``, the IDM time gap
        is ``T * (1 + gap_gain * (1 - v))`` and the jam gap ``s0 + gap_extra * (1 - v)``.
    V2. *No lane change into occluded space*: a lane change is refused if a listed object with visibility below
        ``low_visibility`` lies in the target lane within ``[-lane_check_back, +lane_check_front]`` metres of the
        ego, or if any point of that stretch of the target lane's centre line lies in the shadow of a listed object
        or static occluder (2D shadows from the sensor, :func:`shadowed`).
    V3. *Slow approach to an occluded intersection*: within ``approach_distance`` metres before the intersection,
        the target speed is capped at ``creep_speed`` (the lowest non-zero target speed) while any point of the last
        ``approach_check`` metres of another incoming lane is shadowed, or a listed object has visibility below
        ``low_visibility``.
    V4. *Phantom behind low-visibility objects*: a listed object with visibility below ``low_visibility`` in the
        ego's lane ahead is treated as possibly hiding a stopped vehicle right in front of it: the IDM leader gap is
        measured to that object's rear minus ``phantom_margin`` metres, at the object's speed or less.

V1, V2 (first part) and V4 read the observation's ``visibility`` column: under ``visibility="constant"`` or
``"off"`` they are inert and only the geometric shadow rules (V2 second part, V3 first part) remain.
``VisibilityParams(column_rules=False)`` keeps only the shadow rules, ``shadow_rules=False`` only the column
rules (the ablations of the study).

:class:`CreepIDMPlanner` (``"idm-creep"``) is IDM + MOBIL with V3's creep applied unconditionally: the control
that tells whether V3's conditions matter at all.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from simvis.boxes import wrap_angle

from .metrics import constant_velocity_ttc, footprints
from .observation import Perceived, decode, kinematics_settings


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
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise ValueError(f"IDMParams.{f.name} must be a finite number, got {v!r}")
            if v < 0 or (v == 0 and f.name in self._POSITIVE):
                need = "> 0" if f.name in self._POSITIVE else ">= 0"
                raise ValueError(f"IDMParams.{f.name} must be {need}, got {v!r}")


@dataclass(frozen=True)
class VisibilityParams:
    """Extra parameters of the visibility-aware rules (see the module docstring)."""

    low_visibility: float = 0.4
    gap_gain: float = 1.0
    gap_extra: float = 5.0
    lane_check_back: float = 20.0
    lane_check_front: float = 25.0
    approach_distance: float = 30.0
    approach_check: float = 30.0
    phantom_margin: float = 2.0
    sample_step: float = 2.0
    shadow_rules: bool = True
    column_rules: bool = True

    def __post_init__(self) -> None:
        if not (self.shadow_rules or self.column_rules):
            raise ValueError("VisibilityParams: shadow_rules and column_rules both off is plain IDM+MOBIL; use that")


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


class IDMMobilPlanner:
    """IDM + MOBIL ego driving from the observation (module docstring, rules 1-5).

    ``env``: the (possibly wrapped) simvis or highway-env env it drives; used for the observation's decoding
    settings, the ego's own state, the map and the action indices -- never for other vehicles.
    """

    name = "idm-mobil"

    def __init__(self, env, params: IDMParams | None = None) -> None:
        self.env = env
        self.p = params or IDMParams()
        self._settings = None

    # -- public ---------------------------------------------------------------------------------------------
    def reset(self) -> None:
        self._settings = None

    def __call__(self, obs) -> int:
        return self.act(obs)

    def act(self, obs) -> int:
        """The meta-action index for one observation (the array the env returned)."""
        u = self.env.unwrapped
        return self.decide(u, u.vehicle, self.perceive(obs))

    # -- decision -------------------------------------------------------------------------------------------
    def _actions(self, u) -> dict:
        return dict(u.action_type.actions_indexes)

    def decide(self, u, ego, per: Perceived) -> int:
        """The meta-action index from an already decoded observation ``per`` (the unwrapped env ``u`` gives the
        map, the ego's own state and the action table). Planners that build their own belief over the
        observation (``agents.calibrated_planner``) call this on it."""
        actions = self._actions(u)
        dt = 1.0 / float(u.config.get("policy_frequency", 1))
        speeds = self.target_speeds(ego)
        v = float(ego.speed)
        v0 = float(speeds.max())
        lane = self.driving_lane(ego)
        a_lon = self._lane_acceleration(u, ego, per, lane, v, v0)
        drop = self._drop_ahead(u, ego)
        if drop is not None:
            a_lon = min(a_lon, self._merge_acceleration(u, ego, per, v, v0, drop))
        # MOBIL
        if "LANE_LEFT" in actions and "LANE_RIGHT" in actions and ego.lane_index == ego.target_lane_index:
            choice = self._mobil(u, ego, per, v, v0, a_lon)
            if choice is not None:
                return actions[choice]
        # Longitudinal: candidate target speeds reachable with one action.
        idx_now = int(ego.speed_to_index(v)) if hasattr(ego, "speed_to_index") else 0
        cand = {}
        if "SLOWER" in actions:
            cand["SLOWER"] = speeds[max(idx_now - 1, 0)]
        cand["IDLE"] = speeds[int(getattr(ego, "speed_index", idx_now))] if speeds.size else v
        if "FASTER" in actions:
            cand["FASTER"] = speeds[min(idx_now + 1, speeds.size - 1)]
        cap = min(self.speed_cap(u, ego, per), self.lane_end_cap(u, ego, per))
        safe = {
            k: s for k, s in cand.items()
            if (s <= cap + 1e-6 or k == "SLOWER") and self._no_conflict(ego, per, s)
        }
        if not safe:
            return actions["SLOWER"] if "SLOWER" in actions else actions["IDLE"]
        # Rule 6, start-up: waiting with IDM asking to go and the first speed step accepted by gap acceptance, go.
        # (From standstill v + a dt can never round to the first non-zero target speed when a_max dt is below half
        # its step -- 5 Hz: 0.6 m/s against 2.25-2.5 m/s -- so without this the ego waits forever on a clear road.)
        if v < self.p.standstill_speed and a_lon > 0 and "FASTER" in safe and safe["FASTER"] > v + 1e-6:
            return actions["FASTER"]
        want = v + a_lon * dt
        best = min(safe.items(), key=lambda kv: (abs(kv[1] - want), kv[1]))
        return actions[best[0]]

    def speed_cap(self, u, ego, per: Perceived) -> float:
        """The highest target speed allowed now [m/s] (IDM+MOBIL: none, ``inf``; the creep rules cap it near an
        intersection). ``u``: the unwrapped env, ``ego``: its ego vehicle, ``per``: what the observation lists."""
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

    def _route_path(self, u, ego, speed: float, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ego positions (K, 2) and headings (K,) at ``times`` driving its lane / route at constant ``speed``."""
        lanes = self._lanes_ahead(u, ego, self.driving_lane(ego), depth=3)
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

    def _no_conflict(self, ego, per: Perceived, speed: float) -> bool:
        if len(per) == 0:
            return True
        u = self.env.unwrapped
        # Gap acceptance: starting from (nearly) standstill needs a clear path for twice the horizon.
        horizon = self.p.conflict_horizon * (2.0 if ego.speed < self.p.standstill_speed and speed > 0 else 1.0)
        times = np.arange(0.0, horizon + 1e-9, 0.25)
        path, head = self._route_path(u, ego, speed, times)
        oth = per.xy[None] + times[:, None, None] * per.vxy[None]  # (K, N, 2)
        ego_size = np.array([ego.LENGTH + 2 * self.p.conflict_margin, ego.WIDTH + self.p.conflict_margin])
        overlap = constant_velocity_ttc(
            path, np.zeros_like(path), head, ego_size,
            oth, np.zeros_like(oth), np.broadcast_to(per.heading, (times.size, len(per))),
            np.stack([per.length, per.width], -1)[None],
        ) == 0.0  # (K, N): footprints overlap at that time
        # Vehicles behind the ego in its lane are the followers' business (a rear-end from behind is not avoided
        # by braking): ignore objects whose centre is behind the ego's rear and within its lane corridor.
        d = np.array([np.cos(ego.heading), np.sin(ego.heading)])
        rel = per.xy - ego.position
        lon = rel @ d
        lat = rel @ np.array([-d[1], d[0]])
        behind = (lon < -0.5 * ego.LENGTH) & (np.abs(lat) < 2.0)
        # The end of a dropping lane on the way is rule 7's business (an IDM leader once the ego must stop for it).
        ignore = behind | self._lane_end_mask(u, ego, per)
        return not bool(np.any(overlap[:, ~ignore]))

    def _lane_end_mask(self, u, ego, per: Perceived) -> np.ndarray:
        """Which listed objects are the end of a dropping lane on the ego's way (rule 7)."""
        mask = np.zeros(len(per), bool)
        for li, lane, _ in self._lanes_ahead_idx(u, ego, self.driving_lane(ego), depth=3):
            if self.lane_drop(u, li):
                s, inside = self._in_lane(lane, per.xy)
                mask |= self._lane_end_rows(lane, per, s, inside)
        return mask

    # -- lanes ----------------------------------------------------------------------------------------------
    def _lanes_ahead(self, u, ego, lane_index, depth: int = 2) -> list:
        """(lane, offset) pairs: the lane and, on a route, the next ones; offset = s at which that lane starts."""
        return [(lane, offset) for _, lane, offset in self._lanes_ahead_idx(u, ego, lane_index, depth)]

    def _lanes_ahead_idx(self, u, ego, lane_index, depth: int = 2) -> list:
        """(index, lane, offset) triples of :meth:`_lanes_ahead`. A dropping lane (rule 7) has no next lane: nothing
        drives on past its end."""
        net = u.road.network
        lane = net.get_lane(lane_index)
        out = [(tuple(lane_index), lane, 0.0)]
        route = list(getattr(ego, "route", None) or [])
        cur, offset = lane_index, float(lane.length)
        for _ in range(depth - 1):
            if self.lane_drop(u, cur):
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

    def _neighbours(self, u, ego, per: Perceived, lane_index, s_ego_override: float | None = None):
        """Leader and follower (indices into ``per`` or None) and their bumper gaps on ``lane_index``.

        On a dropping lane (rule 7) only that lane is searched, and its lane-end objects are not leaders."""
        lanes = self._lanes_ahead_idx(u, ego, lane_index)
        lane0 = lanes[0][1]
        s_ego = lane0.local_coordinates(ego.position)[0] if s_ego_override is None else s_ego_override
        lead, lead_gap, foll, foll_gap = None, np.inf, None, np.inf
        for li, lane, offset in lanes:
            s, inside = self._in_lane(lane, per.xy)
            if self.lane_drop(u, li):
                inside = inside & ~self._lane_end_rows(lane, per, s, inside)
            for i in np.flatnonzero(inside):
                ds = s[i] + offset - s_ego
                half = 0.5 * (ego.LENGTH + per.length[i])
                if ds >= 0:
                    if ds - half < lead_gap:
                        lead, lead_gap = int(i), ds - half
                elif offset == 0.0 and -ds - half < foll_gap:
                    foll, foll_gap = int(i), -ds - half
        return lead, lead_gap, foll, foll_gap

    def leader_terms(self, per: Perceived, lead: int, gap: float) -> tuple[float, float, float, float]:
        """IDM terms for following the listed object ``lead`` of ``per`` at bumper ``gap`` [m].

        Returns ``(gap, leader speed, time gap, jam gap)``; the visibility-aware planner adapts them (V1, V4).
        """
        return gap, float(per.speed[lead]), self.p.time_gap, self.p.s0

    def _leader_acceleration(self, per: Perceived, v: float, v0: float, lead: int | None, gap: float,
                             opening_time: float = 0.0) -> float:
        """IDM acceleration to the listed object ``lead`` at bumper ``gap`` (free road if None), through
        :meth:`leader_terms`; the gap is first widened by what a faster leader opens in ``opening_time`` s."""
        if lead is None:
            return idm_acceleration(v, v0, np.inf, None, self.p)
        g, vl, tg, s0 = self.leader_terms(per, lead, gap)
        g += max(vl - v, 0.0) * opening_time
        return idm_acceleration(v, v0, g, vl, self.p, tg, s0)

    def _lane_acceleration(self, u, ego, per: Perceived, lane_index, v: float, v0: float,
                           lane_end: str = "never") -> float:
        """IDM acceleration on ``lane_index`` to its leader; with ``lane_end="always"`` (MOBIL's incentive: the
        lane has to be left) also to the end of a dropping lane as a stopped leader. The longitudinal control
        stops for a lane end through :meth:`lane_end_cap` instead (rule 7)."""
        lead, gap, _, _ = self._neighbours(u, ego, per, lane_index)
        a = self._leader_acceleration(per, v, v0, lead, gap)
        end = None if lane_end == "never" else self._lane_end_gap(u, ego, per, lane_index)
        if end is not None:
            a = min(a, idm_acceleration(v, v0, end, 0.0, self.p))
        return a

    def lane_end_cap(self, u, ego, per: Perceived) -> float:
        """Rule 7's stop: on a dropping lane, the highest target speed from which braking at ``lane_end_decel``
        stops the ego ``s0`` before the lane's end, ``sqrt(2 lane_end_decel (gap - s0))`` (``inf`` elsewhere)."""
        end = self._lane_end_gap(u, ego, per, self.driving_lane(ego))
        if end is None:
            return np.inf
        return float(np.sqrt(2.0 * self.p.lane_end_decel * max(end - self.p.s0, 0.0)))

    # -- lane drops (rule 7) --------------------------------------------------------------------------------
    @staticmethod
    def lane_drop(u, lane_index) -> bool:
        """Whether ``lane_index`` ends while its road goes on with fewer lanes (an acceleration lane): the map says
        so (the next road has no lane of that index); a road that simply ends is no lane drop."""
        _from, _to, _id = lane_index
        nxt = u.road.network.graph.get(_to, {})
        return bool(nxt) and all(int(_id) >= len(lanes) for lanes in nxt.values())

    def _lane_end_rows(self, lane, per: Perceived, s: np.ndarray, inside: np.ndarray) -> np.ndarray:
        """Which listed objects are the end of the dropping ``lane`` (stationary, centre within ``lane_end_zone``
        of its end; ``s``, ``inside``: their coordinates on it, :meth:`_in_lane`)."""
        if len(per) == 0:
            return np.zeros(0, bool)
        return inside & (per.speed < self.p.stationary_speed) & (s >= lane.length - self.p.lane_end_zone)

    def _lane_end_gap(self, u, ego, per: Perceived, lane_index) -> float | None:
        """Bumper gap [m] from the ego to the end of ``lane_index`` if it is a dropping lane (the lane's end, or the
        rear of a lane-end object if nearer), else None."""
        if not self.lane_drop(u, lane_index):
            return None
        lane = u.road.network.get_lane(lane_index)
        end = float(lane.length)
        s, inside = self._in_lane(lane, per.xy)
        for i in np.flatnonzero(self._lane_end_rows(lane, per, s, inside)):
            end = min(end, float(s[i] - 0.5 * per.length[i]))
        return end - float(lane.local_coordinates(ego.position)[0]) - 0.5 * ego.LENGTH

    def _drop_ahead(self, u, ego):
        """The dropping lane the ego drives on or is heading into (the ramp before an acceleration lane), or None."""
        for li, _, _ in self._lanes_ahead_idx(u, ego, self.driving_lane(ego), depth=3):
            if self.lane_drop(u, li):
                return li
        return None

    def _merge_acceleration(self, u, ego, per: Perceived, v: float, v0: float, drop) -> float:
        """Rule 7's gap selection on (or on the way into) the dropping lane ``drop``: the best, over the lanes beside
        it that go on, of IDM to that lane's leader (the ego matches the main road's speed and keeps a gap it can
        merge into); while that lane's follower is faster than the ego and too close for MOBIL's safety check, that
        follower is the leader at the jam gap (the ego lets it pass and falls in behind it instead of racing it to
        the lane's end). During the lane change: the target lane only."""
        if ego.target_lane_index != ego.lane_index and tuple(ego.target_lane_index[:2]) == tuple(ego.lane_index[:2]):
            targets = [ego.target_lane_index]
        else:
            _from, _to, _id = drop
            targets = [(_from, _to, k) for k in (_id - 1, _id + 1)
                       if 0 <= k < len(u.road.network.graph[_from][_to]) and not self.lane_drop(u, (_from, _to, k))]
        best = None
        end = self._lane_end_gap(u, ego, per, drop)
        changing = len(targets) == 1 and targets[0] == ego.target_lane_index
        b_safe = self.p.b_safe_mandatory
        for li in targets:
            lead, lead_gap, foll, foll_gap = self._neighbours(u, ego, per, li)
            # Not yet changing: the gap it will have by the time the ego is in that lane, not the gap beside it.
            a = self._leader_acceleration(per, v, v0, lead, lead_gap,
                                          opening_time=0.0 if changing else self.p.lane_change_time)
            if foll is not None and float(per.speed[foll]) > v:
                vf = float(per.speed[foll])
                if (idm_acceleration(vf, v0, foll_gap, v, self.p) < -b_safe
                        and not self._gap_ahead_reachable(per, v, v0, lead, lead_gap, vf, foll_gap, end)):
                    a = min(a, idm_acceleration(v, v0, self.p.s0, vf, self.p))
            best = a if best is None else max(best, a)
        return idm_acceleration(v, v0, np.inf, None, self.p) if best is None else best

    def _gap_ahead_reachable(self, per: Perceived, v: float, v0: float, lead, lead_gap: float, vf: float,
                             foll_gap: float, end: float | None) -> bool:
        """Rule 7's gap choice: whether the ego, accelerating by IDM (free road, or to the target lane's leader
        ``lead`` at constant speed), gets far enough ahead of the faster follower (speed ``vf``, bumper gap
        ``foll_gap``, constant speed) for MOBIL's safety check (its IDM braking at most ``b_safe``) while
        ``lane_change_time`` seconds of driving still fit before the dropping lane's end (``end``: bumper gap to
        it, None if unknown). If so the ego speeds up into the gap ahead of the follower; if not it lets the
        follower pass and falls in behind it. (Letting every faster follower pass from a low speed never ends: the
        ego entered at 15 m/s, 30 m/s traffic kept coming, and the ego stopped at the lane's end.)"""
        p = self.p
        dt = 0.25
        vl = None if lead is None else float(per.speed[lead])
        gap_f, gap_l, x = float(foll_gap), float(lead_gap), 0.0
        for _ in range(int(p.merge_lookahead / dt)):
            a = idm_acceleration(v, v0, np.inf, None, p)
            if vl is not None:
                a = min(a, idm_acceleration(v, v0, gap_l, vl, p))
            v_new = max(v + a * dt, 0.0)
            step = 0.5 * (v + v_new) * dt
            x += step
            gap_f += step - vf * dt
            if vl is not None:
                gap_l += vl * dt - step
            v = v_new
            if gap_f <= 0.0 or (end is not None and x + v * p.lane_change_time > end - p.s0):
                return False
            if idm_acceleration(vf, v0, gap_f, v, p) >= -p.b_safe_mandatory:
                return True
        return False

    def _lane_change_terms(self, u, ego, per: Perceived, li, v: float, v0: float) -> tuple[float, float] | None:
        """MOBIL's safety terms for moving into lane ``li`` now: the ego's IDM acceleration behind its new leader
        and its new follower's behind the ego (``inf`` without one); None when either bumper gap is under 1 m."""
        lead, lead_gap, foll, foll_gap = self._neighbours(u, ego, per, li)
        if lead_gap <= 1.0 or foll_gap <= 1.0:
            return None
        if lead is None:
            a_new = idm_acceleration(v, v0, np.inf, None, self.p)
        else:
            g, vl, tg, s0 = self.leader_terms(per, lead, lead_gap)
            a_new = idm_acceleration(v, v0, g, vl, self.p, tg, s0)
        a_f = np.inf if foll is None else idm_acceleration(float(per.speed[foll]), v0, foll_gap, v, self.p)
        return a_new, a_f

    def lane_change_safe(self, u, ego, per: Perceived, action: str) -> bool:
        """Whether the lane change ``action`` (``"LANE_LEFT"`` / ``"LANE_RIGHT"``) passes MOBIL's safety test on
        what ``per`` lists: both bumper gaps over 1 m, neither the ego behind its new leader nor its new follower
        behind it braking harder than ``b_safe``. A side lane that does not exist is safe (the env ignores the
        action). ``u``: the unwrapped env, ``ego``: its ego vehicle."""
        li = self._side_lanes(u, ego).get(action)
        if li is None:
            return True
        terms = self._lane_change_terms(u, ego, per, li, float(ego.speed), float(self.target_speeds(ego).max()))
        return terms is not None and min(terms) >= -self.p.b_safe

    @staticmethod
    def target_speeds(ego) -> np.ndarray:
        """The ego's meta-action target speeds [m/s] (its current speed for an ego without them); IDM's desired
        speed is their maximum."""
        return np.asarray(getattr(ego, "target_speeds", [ego.speed]), float)

    def perceive(self, obs) -> Perceived:
        """The objects one observation (the array the env returned) lists, decoded in the world frame."""
        u = self.env.unwrapped
        if self._settings is None:
            self._settings = kinematics_settings(u)
        ego = u.vehicle
        return decode(obs, self._settings, ego.position, ego.velocity)

    def _side_lanes(self, u, ego) -> dict:
        net = u.road.network
        _from, _to, _id = ego.lane_index
        out = {}
        for name, new_id in (("LANE_LEFT", _id - 1), ("LANE_RIGHT", _id + 1)):
            li = (_from, _to, new_id)
            try:
                lane = net.get_lane(li)
            except (KeyError, IndexError):
                continue
            if new_id < 0 or not lane.is_reachable_from(ego.position):
                continue
            out[name] = li
        return out

    def lane_change_allowed(self, u, ego, per: Perceived, lane_index) -> bool:
        """Whether the planner may change into ``lane_index`` given what ``per`` lists (IDM+MOBIL: always; the
        gap checks of MOBIL come first). ``u``: the unwrapped env, ``ego``: its ego vehicle."""
        return True

    def _mobil(self, u, ego, per: Perceived, v: float, v0: float, a_old: float) -> str | None:
        best, best_gain = None, self.p.a_threshold
        b_safe = self.p.b_safe
        if self.lane_drop(u, ego.lane_index):  # rule 7: for the incentive, the lane's end is a stopped leader
            a_old = min(a_old, self._lane_acceleration(u, ego, per, ego.lane_index, v, v0, lane_end="always"))
            b_safe = self.p.b_safe_mandatory  # the lane has to be left: a mandatory lane change
        for name, li in self._side_lanes(u, ego).items():
            terms = self._lane_change_terms(u, ego, per, li, v, v0)
            if terms is None:
                continue
            a_new, a_f = terms
            if a_new < -b_safe or a_f < -b_safe:
                continue
            if self.lane_drop(u, li):  # into a dropping lane: its end counts too (incentive only)
                a_new = min(a_new, idm_acceleration(v, v0, self._lane_end_gap(u, ego, per, li), 0.0, self.p))
            gain = a_new - a_old
            if gain > best_gain and self.lane_change_allowed(u, ego, per, li):
                best, best_gain = name, gain
        return best


# ------------------------------------------------------------------------------------------------ shadows


def _footprint_corners(xy: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    size = np.stack([length, width], -1)
    return footprints(np.asarray(xy, float), np.asarray(heading, float), size)  # (K, 4, 2)


def shadowed(points: np.ndarray, origin: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Which 2D ``points`` (P, 2) lie in the shadow, seen from ``origin`` (2,), of footprints ``corners`` (K, 4, 2).

    A point is shadowed by a footprint when its bearing lies within the footprint's angular extent and it is
    farther from the origin than the footprint's nearest corner (a slightly generous approximation of the true
    shadow, on the cautious side). Points inside a footprint count as shadowed. Returns (P,) bool.
    """
    points = np.asarray(points, float).reshape(-1, 2)
    if corners.size == 0 or points.size == 0:
        return np.zeros(points.shape[0], bool)
    rel_c = corners - origin  # (K, 4, 2)
    centre = rel_c.mean(axis=1)
    base = np.arctan2(centre[:, 1], centre[:, 0])  # (K,)
    ang_c = np.arctan2(rel_c[..., 1], rel_c[..., 0]) - base[:, None]
    ang_c = wrap_angle(ang_c)
    lo, hi = ang_c.min(1), ang_c.max(1)
    near = np.linalg.norm(rel_c, axis=-1).min(1)
    rel_p = points - origin
    ang_p = np.arctan2(rel_p[:, 1], rel_p[:, 0])[None, :] - base[:, None]
    ang_p = wrap_angle(ang_p)
    dist_p = np.linalg.norm(rel_p, axis=-1)[None, :]
    inside = (ang_p >= lo[:, None]) & (ang_p <= hi[:, None]) & (dist_p > near[:, None])
    return inside.any(axis=0)


class VisibilityAwarePlanner(IDMMobilPlanner):
    """IDM + MOBIL plus the visibility rules V1-V4 of the module docstring."""

    name = "visibility-rule"

    #: The rules whose condition is counted per decision (:attr:`rule_counts`).
    RULES = ("V1", "V2a", "V2b", "V3a", "V3b", "V4")

    def __init__(self, env, params: IDMParams | None = None, vis: VisibilityParams | None = None) -> None:
        super().__init__(env, params)
        self.v = vis or VisibilityParams()
        self.rule_counts: dict[str, int] = dict.fromkeys(("decisions", *self.RULES), 0)
        self._fired: set = set()

    def reset(self) -> None:
        super().reset()
        self.rule_counts = dict.fromkeys(("decisions", *self.RULES), 0)

    def act(self, obs) -> int:
        """The action; also counts, per decision, which rules' conditions held (``rule_counts``: a rule that
        holds at every decision is an unconditional rule and needs that control)."""
        self._fired = set()
        action = super().act(obs)
        self.rule_counts["decisions"] += 1
        for r in self._fired:
            self.rule_counts[r] += 1
        return action

    def _occluder_corners(self, u, per: Perceived, exclude: np.ndarray | None = None) -> np.ndarray:
        keep = np.ones(len(per), bool) if exclude is None else ~exclude
        parts = [_footprint_corners(per.xy[keep], per.heading[keep], per.length[keep], per.width[keep])]
        static = static_occluders(u)
        if len(static):
            parts.append(_footprint_corners(static[:, :2], static[:, 6], static[:, 3], static[:, 4]))
        return np.concatenate(parts, axis=0)

    def leader_terms(self, per: Perceived, lead: int, gap: float) -> tuple[float, float, float, float]:
        """V1 + V4: larger time and jam gaps behind a partly visible leader, a phantom margin behind a barely
        visible one (see the module docstring)."""
        if not self.v.column_rules:
            return super().leader_terms(per, lead, gap)
        vis = float(per.visibility[lead])
        tg = self.p.time_gap * (1.0 + self.v.gap_gain * (1.0 - vis))
        s0 = self.p.s0 + self.v.gap_extra * (1.0 - vis)
        vl = float(per.speed[lead])
        if vis < 1.0:
            self._fired.add("V1")
        if vis < self.v.low_visibility:
            self._fired.add("V4")
            # V4: a stopped phantom could sit right in front of a barely visible leader: measure the gap to
            # its rear (minus a margin) and assume the leader's speed at most ... the phantom's (0 would be a stop
            # in free traffic; the leader's own speed is the defensible middle ground).
            gap = max(gap - self.v.phantom_margin, 0.1)
        return gap, vl, tg, s0

    def lane_change_allowed(self, u, ego, per: Perceived, lane_index) -> bool:
        """V2: no lane change next to a barely visible object of the target lane, nor into its shadowed stretch."""
        lane = u.road.network.get_lane(lane_index)
        s_ego = lane.local_coordinates(ego.position)[0]
        s, inside = self._in_lane(lane, per.xy)
        near = inside & (s >= s_ego - self.v.lane_check_back) & (s <= s_ego + self.v.lane_check_front)
        if self.v.column_rules and np.any(near & (per.visibility < self.v.low_visibility)):
            self._fired.add("V2a")
            return False
        if not self.v.shadow_rules:
            return True
        ss = np.arange(s_ego - self.v.lane_check_back, s_ego + self.v.lane_check_front + 1e-9, self.v.sample_step)
        ss = ss[(ss >= 0) & (ss <= lane.length)]
        if ss.size == 0:
            return True
        pts = np.array([lane.position(si, 0.0) for si in ss])
        # Points covered by a listed object of that lane are occupied, not unknown: skip them.
        corners = self._occluder_corners(u, per)
        occupied = np.zeros(len(pts), bool)
        for i in np.flatnonzero(inside):
            occupied |= np.abs(ss - s[i]) <= 0.5 * per.length[i] + 1.0
        shade = shadowed(pts, np.asarray(ego.position, float), corners)
        if np.any(shade & ~occupied):
            self._fired.add("V2b")
            return False
        return True

    # V3
    def speed_cap(self, u, ego, per: Perceived) -> float:
        creep = approach_creep_speed(u, ego, self.v.approach_distance)
        if creep is None:
            return np.inf
        li = ego.lane_index
        if self.v.column_rules and len(per) and np.any(per.visibility < self.v.low_visibility):
            self._fired.add("V3b")
            return creep
        if not self.v.shadow_rules:
            return np.inf
        pts = []
        for (a, b, k) in _incoming_lanes(u):
            if (a, b, k) == li:
                continue
            other = u.road.network.get_lane((a, b, k))
            for si in np.arange(max(other.length - self.v.approach_check, 0.0), other.length, self.v.sample_step):
                pts.append(other.position(si, 0.0))
        if not pts:
            return np.inf
        shade = shadowed(np.array(pts), np.asarray(ego.position, float), self._occluder_corners(u, per))
        if np.any(shade):
            self._fired.add("V3a")
            return creep
        return np.inf


class ShadowRulesPlanner(VisibilityAwarePlanner):
    """The visibility rule with its shadow rules only (V2b, V3a): ``VisibilityParams(column_rules=False)``."""

    name = "visibility-shadow-only"

    def __init__(self, env, params: IDMParams | None = None, vis: VisibilityParams | None = None) -> None:
        super().__init__(env, params, replace(vis or VisibilityParams(), column_rules=False))


class ColumnRulesPlanner(VisibilityAwarePlanner):
    """The visibility rule with its column rules only (V1, V2a, V3b, V4): ``VisibilityParams(shadow_rules=False)``."""

    name = "visibility-column-only"

    def __init__(self, env, params: IDMParams | None = None, vis: VisibilityParams | None = None) -> None:
        super().__init__(env, params, replace(vis or VisibilityParams(), shadow_rules=False))


class CreepIDMPlanner(IDMMobilPlanner):
    """IDM + MOBIL that always creeps into the intersection: the control for rule V3 without any condition.

    Within ``approach_distance`` metres of the junction the target speed is capped at the lowest non-zero target
    speed, whatever it sees -- exactly the cap V3 applies, unconditionally.
    """

    name = "idm-creep"

    def __init__(self, env, params: IDMParams | None = None, vis: VisibilityParams | None = None) -> None:
        super().__init__(env, params)
        self.v = vis or VisibilityParams()

    def speed_cap(self, u, ego, per: Perceived) -> float:
        creep = approach_creep_speed(u, ego, self.v.approach_distance)
        return np.inf if creep is None else creep


def approach_creep_speed(u, ego, approach_distance: float) -> float | None:
    """The creep speed (lowest non-zero target speed) if ``ego`` is on an incoming lane of the intersection within
    ``approach_distance`` metres of its end, else None."""
    li = ego.lane_index
    if not (isinstance(li[0], str) and li[0].startswith("o") and str(li[1]).startswith("ir")):
        return None
    lane = u.road.network.get_lane(li)
    to_go = lane.length - lane.local_coordinates(ego.position)[0]
    if to_go > approach_distance:
        return None
    speeds = np.asarray(getattr(ego, "target_speeds", [0.0]), float)
    nonzero = speeds[speeds > 0]
    return float(nonzero.min()) if nonzero.size else 0.0


def _incoming_lanes(u) -> list:
    """Lane indices of the intersection's incoming lanes (highway-env names: ``o<k> -> ir<k>``)."""
    out = []
    graph = u.road.network.graph
    for a, tos in graph.items():
        for b, lanes in tos.items():
            if str(a).startswith("o") and str(b).startswith("ir"):
                out.extend((a, b, k) for k in range(len(lanes)))
    return out


PLANNERS = {cls.name: cls for cls in (IDMMobilPlanner, CreepIDMPlanner, VisibilityAwarePlanner, ShadowRulesPlanner,
                                      ColumnRulesPlanner)}
"""Rule-based planners by study name: ``name -> factory(env, **kwargs)`` (a class or a function)."""

#: Planners living in their own module, imported (and so registered) on first use.
LAZY_PLANNERS = {"visibility-calibrated": "agents.calibrated_planner",
                 "worst-case-hidden": "agents.phantom"}


def register_planner(name: str, factory, overwrite: bool = False) -> None:
    """Make ``factory(env, **kwargs)`` the planner ``name`` of :func:`make_planner` (and of the study)."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"planner name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise ValueError(f"planner {name!r}: factory must be callable, got {factory!r}")
    if name in PLANNERS and not overwrite and PLANNERS[name] is not factory:
        raise ValueError(f"planner {name!r} is already registered (pass overwrite=True to replace it)")
    PLANNERS[name] = factory


def static_occluders(u) -> np.ndarray:
    """The static occluders (buildings, parked trucks) of the unwrapped env ``u``: (M, 7) world-frame boxes."""
    return np.asarray(u.static_occluders, float).reshape(-1, 7)


def make_planner(name: str, env, **kwargs):
    """A rule-based planner by name (a key of :data:`PLANNERS`: ``"idm-mobil"``, ``"idm-creep"``,
    ``"visibility-rule"``, ``"visibility-shadow-only"``, ``"visibility-column-only"``; or of
    :data:`LAZY_PLANNERS`: ``"visibility-calibrated"``, :mod:`agents.calibrated_planner`) for ``env``.

    ``kwargs`` go to the planner (``params=IDMParams(...)``, ``vis=VisibilityParams(...)``).

    >>> import gymnasium as gym
    >>> import envs
    >>> env = gym.make("simvis/merge-v0", config={"perception": "occluded"})
    >>> planner = make_planner("visibility-rule", env)
    >>> obs, _ = env.reset(seed=0)
    >>> planner(obs) in env.unwrapped.action_type.actions_indexes.values()
    True
    """
    if name not in PLANNERS and name in LAZY_PLANNERS:
        import importlib

        importlib.import_module(LAZY_PLANNERS[name])  # registers itself on import
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; known: {sorted(set(PLANNERS) | set(LAZY_PLANNERS))}")
    return PLANNERS[name](env, **kwargs)


__all__ = [
    "ColumnRulesPlanner", "CreepIDMPlanner", "LAZY_PLANNERS", "register_planner", "IDMMobilPlanner", "IDMParams", "ShadowRulesPlanner",
    "approach_creep_speed", "PLANNERS", "VisibilityAwarePlanner", "VisibilityParams",
    "idm_acceleration", "make_planner", "shadowed", "static_occluders",
]
