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
    2. *IDM* acceleration to it (bumper gap; :class:`agents.idm.IDMParams`, whose defaults are highway-env's
       IDMVehicle's; desired speed = the ego's highest target speed).
    3. *Conflict check*: each candidate target speed (one slower, the current one, one faster) is kept only if the
       ego's footprint, driving straight at that speed, meets no listed object's footprint (constant velocities)
       within ``conflict_horizon`` seconds -- this is what yields at the intersection and to merging cars.
    4. *Speed choice*: the candidate nearest to ``v + a_IDM * dt_policy`` among those kept (ties: the slower);
       if none is kept, ``SLOWER``.
    5. *MOBIL* (where lane changes exist, not during a lane change):
       change to the adjacent lane with the best incentive ``a_new - a_old > a_threshold`` (politeness 0) if the
       new follower would not brake harder than ``b_safe``, the ego would not either, and the longitudinal
       gaps to the listed objects of that lane are positive.
    6. *Start-up* (``standstill_speed``): waiting below it, the ego takes ``FASTER`` when IDM's acceleration is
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
       braking) is ``b_safe_mandatory`` (MOBIL's paper's value) instead of ``b_safe`` (highway-env's
       discretionary one). For MOBIL's incentive the end stays a stopped leader (the lane has to be left, and
       no lane change goes back into it). During the lane change out of it: IDM on the target lane.

    The driving lane is the ego's target lane where that lies on another road than ``ego.lane_index`` (inside a
    junction the straight and the turning lanes overlap and the closest one may be off the route).
    Rules 6-7 act only at standstill and on dropping lanes, so on a road with neither (``simvis/cutout-v0``) the
    actions are those of rules 1-5 (docs/planners.md, "Rule planners", has the check).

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

from dataclasses import dataclass, replace

import numpy as np

from envs import scenario_facts
from simvis.boxes import wrap_angle

from .idm import IDMLongitudinal, IDMParams, idm_acceleration
from .lane_drop import LaneDropRule
from .metrics import footprints
from .mobil import MobilLaneChoice
from .observation import Perceived
from .params import check_number_fields
from .planner import PlannerFactory


@dataclass(frozen=True)
class VisibilityParams:
    """Extra parameters of the visibility-aware rules (see the module docstring); numbers are checked as every
    parameter class's (:func:`agents.params.check_number_fields`).

    >>> VisibilityParams(low_visibility=-0.1)
    Traceback (most recent call last):
    ...
    ValueError: VisibilityParams.low_visibility must be >= 0, got -0.1
    """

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
        check_number_fields(self, positive=("sample_step",), skip=("shadow_rules", "column_rules"))
        if not (self.shadow_rules or self.column_rules):
            raise ValueError("VisibilityParams: shadow_rules and column_rules both off is plain IDM+MOBIL; use that")


class IDMMobilPlanner(LaneDropRule, MobilLaneChoice):
    """IDM + MOBIL ego driving from the observation (module docstring, rules 1-7).

    Composed of its concepts: longitudinal IDM and the conflict check (:class:`agents.idm.IDMLongitudinal`),
    MOBIL's lane choice (:class:`agents.mobil.MobilLaneChoice`) and the lane-drop rule
    (:class:`agents.lane_drop.LaneDropRule`); :meth:`decide` combines them into one meta-action.

    ``env``: the (possibly wrapped) simvis env it drives; used for the observation's decoding settings, the ego's
    own state, the map and the action indices -- never for other vehicles (:mod:`agents.planner`).
    """

    name = "idm-mobil"

    def __call__(self, obs) -> int:
        return self.act(obs)

    def act(self, obs) -> int:
        """The meta-action index for one observation (the array the env returned)."""
        unwrapped = self.env.unwrapped
        return self.decide(unwrapped, unwrapped.vehicle, self.perceive(obs))

    # -- decision -------------------------------------------------------------------------------------------
    def _actions(self, unwrapped) -> dict:
        return dict(unwrapped.action_type.actions_indexes)

    def decide(self, unwrapped, ego, perceived: Perceived) -> int:
        """The meta-action index from an already decoded observation ``perceived`` (the unwrapped env ``unwrapped``
        gives the map, the ego's own state and the action table). Planners that build their own belief over the
        observation (``agents.calibrated_planner``) call this on it."""
        actions = self._actions(unwrapped)
        dt = 1.0 / float(unwrapped.config.get("policy_frequency", 1))
        speeds = self.target_speeds(ego)
        v = float(ego.speed)
        v0 = float(speeds.max())
        lane = self.driving_lane(ego)
        a_lon = self._lane_acceleration(unwrapped, ego, perceived, lane, v, v0)
        drop = self._drop_ahead(unwrapped, ego)
        if drop is not None:
            a_lon = min(a_lon, self._merge_acceleration(unwrapped, ego, perceived, v, v0, drop))
        # MOBIL
        if "LANE_LEFT" in actions and "LANE_RIGHT" in actions and ego.lane_index == ego.target_lane_index:
            choice = self._mobil(unwrapped, ego, perceived, v, v0, a_lon)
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
        cap = min(self.speed_cap(unwrapped, ego, perceived), self.lane_end_cap(unwrapped, ego, perceived))
        safe = {
            k: s for k, s in cand.items()
            if (s <= cap + 1e-6 or k == "SLOWER") and self._no_conflict(ego, perceived, s)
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
        #: The visibility rules' parameters (formerly ``self.v``, still readable under that name).
        self.vis_params = vis or VisibilityParams()
        self.rule_counts: dict[str, int] = dict.fromkeys(("decisions", *self.RULES), 0)
        self._fired: set = set()

    def reset(self) -> None:
        super().reset()
        self.rule_counts = dict.fromkeys(("decisions", *self.RULES), 0)

    @property
    def v(self) -> VisibilityParams:
        """The old name of :attr:`vis_params`, kept for code written against it."""
        return self.vis_params

    def act(self, obs) -> int:
        """The action; also counts, per decision, which rules' conditions held (``rule_counts``: a rule that
        holds at every decision is an unconditional rule and needs that control)."""
        self._fired = set()
        action = super().act(obs)
        self.rule_counts["decisions"] += 1
        for r in self._fired:
            self.rule_counts[r] += 1
        return action

    def _occluder_corners(self, unwrapped, perceived: Perceived, exclude: np.ndarray | None = None) -> np.ndarray:
        keep = np.ones(len(perceived), bool) if exclude is None else ~exclude
        parts = [_footprint_corners(perceived.xy[keep], perceived.heading[keep], perceived.length[keep],
                                    perceived.width[keep])]
        static = static_occluders(unwrapped)
        if len(static):
            parts.append(_footprint_corners(static[:, :2], static[:, 6], static[:, 3], static[:, 4]))
        return np.concatenate(parts, axis=0)

    def leader_terms(self, perceived: Perceived, lead: int, gap: float) -> tuple[float, float, float, float]:
        """V1 + V4: larger time and jam gaps behind a partly visible leader, a phantom margin behind a barely
        visible one (see the module docstring)."""
        if not self.vis_params.column_rules:
            return super().leader_terms(perceived, lead, gap)
        vis = float(perceived.visibility[lead])
        tg = self.p.time_gap * (1.0 + self.vis_params.gap_gain * (1.0 - vis))
        s0 = self.p.s0 + self.vis_params.gap_extra * (1.0 - vis)
        vl = float(perceived.speed[lead])
        if vis < 1.0:
            self._fired.add("V1")
        if vis < self.vis_params.low_visibility:
            self._fired.add("V4")
            # V4: a stopped phantom could sit right in front of a barely visible leader: measure the gap to
            # its rear (minus a margin) and assume the leader's speed at most ... the phantom's (0 would be a stop
            # in free traffic; the leader's own speed is the defensible middle ground).
            gap = max(gap - self.vis_params.phantom_margin, 0.1)
        return gap, vl, tg, s0

    def lane_change_allowed(self, unwrapped, ego, perceived: Perceived, lane_index) -> bool:
        """V2: no lane change next to a barely visible object of the target lane, nor into its shadowed stretch."""
        lane = unwrapped.road.network.get_lane(lane_index)
        s_ego = lane.local_coordinates(ego.position)[0]
        s, inside = self._in_lane(lane, perceived.xy)
        near = inside & (s >= s_ego - self.vis_params.lane_check_back) & (s <= s_ego + self.vis_params.lane_check_front)
        if self.vis_params.column_rules and np.any(near & (perceived.visibility < self.vis_params.low_visibility)):
            self._fired.add("V2a")
            return False
        if not self.vis_params.shadow_rules:
            return True
        vp = self.vis_params
        ss = np.arange(s_ego - vp.lane_check_back, s_ego + vp.lane_check_front + 1e-9, vp.sample_step)
        ss = ss[(ss >= 0) & (ss <= lane.length)]
        if ss.size == 0:
            return True
        pts = np.array([lane.position(si, 0.0) for si in ss])
        # Points covered by a listed object of that lane are occupied, not unknown: skip them.
        corners = self._occluder_corners(unwrapped, perceived)
        occupied = np.zeros(len(pts), bool)
        for i in np.flatnonzero(inside):
            occupied |= np.abs(ss - s[i]) <= 0.5 * perceived.length[i] + 1.0
        shade = shadowed(pts, np.asarray(ego.position, float), corners)
        if np.any(shade & ~occupied):
            self._fired.add("V2b")
            return False
        return True

    # V3
    def speed_cap(self, unwrapped, ego, perceived: Perceived) -> float:
        creep = approach_creep_speed(unwrapped, ego, self.vis_params.approach_distance)
        if creep is None:
            return np.inf
        li = ego.lane_index
        if (self.vis_params.column_rules and len(perceived)
                and np.any(perceived.visibility < self.vis_params.low_visibility)):
            self._fired.add("V3b")
            return creep
        if not self.vis_params.shadow_rules:
            return np.inf
        pts = []
        for (a, b, k) in _incoming_lanes(unwrapped):
            if (a, b, k) == li:
                continue
            other = unwrapped.road.network.get_lane((a, b, k))
            start = max(other.length - self.vis_params.approach_check, 0.0)
            for si in np.arange(start, other.length, self.vis_params.sample_step):
                pts.append(other.position(si, 0.0))
        if not pts:
            return np.inf
        shade = shadowed(np.array(pts), np.asarray(ego.position, float), self._occluder_corners(unwrapped, perceived))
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
        self.vis_params = vis or VisibilityParams()

    @property
    def v(self) -> VisibilityParams:
        """The old name of :attr:`vis_params`, kept for code written against it."""
        return self.vis_params

    def speed_cap(self, unwrapped, ego, perceived: Perceived) -> float:
        creep = approach_creep_speed(unwrapped, ego, self.vis_params.approach_distance)
        return np.inf if creep is None else creep


def approach_creep_speed(unwrapped, ego, approach_distance: float) -> float | None:
    """The creep speed (lowest non-zero target speed) if ``ego`` is on an incoming lane of the intersection within
    ``approach_distance`` metres of its end, else None."""
    li = ego.lane_index
    if not scenario_facts(unwrapped).is_approach(li):  # the env names its junction's approaches (ScenarioFacts)
        return None
    lane = unwrapped.road.network.get_lane(li)
    to_go = lane.length - lane.local_coordinates(ego.position)[0]
    if to_go > approach_distance:
        return None
    speeds = np.asarray(getattr(ego, "target_speeds", [0.0]), float)
    nonzero = speeds[speeds > 0]
    return float(nonzero.min()) if nonzero.size else 0.0


def _incoming_lanes(unwrapped) -> list:
    """Lane indices of the intersection's incoming lanes (the env's ``ScenarioFacts.approach_nodes``; highway-env's
    names ``o<k> -> ir<k>``)."""
    facts = scenario_facts(unwrapped)
    out = []
    graph = unwrapped.road.network.graph
    for a, tos in graph.items():
        for b, lanes in tos.items():
            if facts.is_approach((a, b, 0)):
                out.extend((a, b, k) for k in range(len(lanes)))
    return out


PLANNERS = {cls.name: cls for cls in (IDMMobilPlanner, CreepIDMPlanner, VisibilityAwarePlanner, ShadowRulesPlanner,
                                      ColumnRulesPlanner)}
"""Rule-based planners by study name: ``name -> factory(env, **kwargs)`` (a class or a function)."""

#: Planners living in their own module, imported (and so registered) on first use.
LAZY_PLANNERS = {"visibility-calibrated": "agents.calibrated_planner",
                 "worst-case-hidden": "agents.phantom"}


def register_planner(name: str, factory: PlannerFactory, overwrite: bool = False) -> None:
    """Make ``factory(env, **kwargs)`` the planner ``name`` of :func:`make_planner` (and of the study).

    The factory returns an :class:`agents.Planner` (``reset()``, ``planner(obs) -> action``); what it may read
    from ``env.unwrapped`` is listed in :mod:`agents.planner`."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"planner name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise ValueError(f"planner {name!r}: factory must be callable, got {factory!r}")
    if name in PLANNERS and not overwrite and PLANNERS[name] is not factory:
        raise ValueError(f"planner {name!r} is already registered (pass overwrite=True to replace it)")
    PLANNERS[name] = factory


def static_occluders(unwrapped) -> np.ndarray:
    """The static occluders (buildings, parked trucks) of the unwrapped env ``unwrapped``: (M, 7) world-frame boxes."""
    return np.asarray(unwrapped.static_occluders, float).reshape(-1, 7)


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
    "IDMLongitudinal", "LaneDropRule", "MobilLaneChoice",
    "ColumnRulesPlanner", "CreepIDMPlanner", "LAZY_PLANNERS", "register_planner", "IDMMobilPlanner", "IDMParams", "ShadowRulesPlanner",
    "approach_creep_speed", "PLANNERS", "VisibilityAwarePlanner", "VisibilityParams",
    "idm_acceleration", "make_planner", "shadowed", "static_occluders",
]
