"""``simvis/cutout-v0``: the cut-out test of Euro NCAP's AEB / ACC protocols, with view-blocking leads.

Layout (highway-env's straight 3-lane road, highway-fast's 5 Hz dynamics, only the ego checks collisions):

* the ego drives in the middle lane at highway speed behind a **view-blocking lead**, a van or a truck 2.8-4 m high
  (:class:`CutOutVehicle`), at a drawn time headway;
* ahead of the lead, in the same lane, stands a **stopped vehicle** or the **tail of a jam** (1-3 stopped cars),
  centred in the lane by default (``hazard_offset`` m toward the cut-out side, e.g. a car half on the lane line);
* with ``hazard_probability`` < 1 the stopped vehicles are there only in that share of episodes (drawn last at
  reset, so an episode without them is the same scene minus the jam); without them the lead never cuts out, and
  staying behind it is safe -- the default 1.0 is the protocol's test, where every episode hides a hazard and
  leaving the lead's lane at once is right without looking;
* the lead cruises without braking for it (the stopped vehicle is ignored until the cut) and changes to a drawn
  side lane when its time-to-collision with the stopped vehicle falls below a drawn threshold (1.5-4 s), keeping
  its speed and drifting over with a drawn lateral time constant (1-1.6 s; highway-env's cars use 0.6 s) -- the
  cut-out;
* both adjacent lanes carry traffic (no MOBIL, drawn gaps, each lane a drawn 2-8 m/s slower than the lead, so
  the ego has no reason to overtake before the cut), with a gap left where the lead cuts in, so
  an evasive lane change of the ego can itself go into space the lead hid.

The ego is highway-env's MDP vehicle with braking capped at ``ego_max_braking`` (6 m/s^2). Every randomized number
is drawn from ``env.simvis_rng`` at reset and reported in ``info["scenario"]`` (floats; ``hazard_id`` is the
``simvis_id`` of the stopped vehicle the ego meets first, -1 in an episode without one, ``hazard_present`` 1 or 0,
``lead_id`` that of the lead, ``cutout_time`` the time the lead started its lane change, -1 before).
"""

from __future__ import annotations

import numpy as np
from highway_env.road.lane import AbstractLane
from highway_env.vehicle.kinematics import Vehicle

from envs.config import ConfigKey
from envs.core import SimvisHighwayEnvFast
from envs.episode import ScenarioFacts
from envs.vehicles import (
    LengthAwareIDMVehicle,
    parse_vehicle_mix,
    set_size,
    simvis_id,
)
from simvis.classes import VAN

from .common import ScenarioMixin, add_lane_vehicle, draw, grid_speed, make_ego, traffic_size
from .schema import highway_scenario_keys, scenario_number, scenario_range, target_speed_range

#: The lead is a van (``simvis.classes.VAN``: its length and width, a drawn height) below the van's tallest
#: height, else a truck of this (length, width), m: a rigid truck, shorter than ``simvis.classes.TRUCK``'s lorry.
LEAD_TRUCK_SIZE = (11.0, 2.5)
#: Stopped vehicles of the jam: car size (length, width, height) and bumper gap between them, metres.
STOPPED_CAR = (4.6, 1.9, 1.5)
JAM_GAP = 2.5

EGO_LANE = 1
EGO_START = 200.0  # m along the road



def _check_lanes(v: object, cfg: dict, kind: str) -> None:
    if v != 3:
        raise ValueError(f"config key 'lanes_count': the cut-out scene has 3 lanes, got {v!r}")


#: The cut-out's config keys: defaults, bounds, docs (docs/scenarios.md's table) and checks, in one table.
CUTOUT_KEYS: tuple[ConfigKey, ...] = (
    ConfigKey("lanes_count", 3, "highway-env's key: the scene needs 3 lanes", _check_lanes),
    *highway_scenario_keys(14, "s: the ego meets the stopped vehicle within ~10 s"),
    scenario_range("cutout_ttc", [1.5, 4.0], (0.5, 10.0),
                   "the lead's TTC to the stopped car at which it starts its lane change, s"),
    scenario_range("cruise_time", [2.0, 4.0], (0.0, 10.0),
                   "time from the start to the cut-out, s (places the stopped car)"),
    target_speed_range("speed", [20.0, 30.0], (5.0, 40.0),
                       "ego and lead speed, m/s, drawn among the ego's target speeds in the range (so an IDLE ego "
                       "holds it; a range holding none of them is refused)"),
    scenario_range("lead_headway", [0.6, 1.2], (0.3, 5.0), "ego-to-lead bumper time gap at the start, s"),
    scenario_range("lead_height", [2.8, 4.0], (1.0, 5.0),
                   f"lead height, m (a van, `simvis.classes.VAN`, below {VAN.height[1]:g} m, else a truck)"),
    scenario_range("cutout_lateral_time", [1.0, 1.6], (0.2, 3.0),
                   "the lead's lateral time constant (highway-env's cars: 0.6 s), s"),
    scenario_range("hazard_offset", [0.0, 0.0], (-1.5, 1.5), "stopped car's lateral offset toward the cut-out side, m"),
    scenario_range("jam_length", [1, 3], (1, 6), "number of stopped cars"),
    scenario_range("adjacent_speed", [-8.0, -2.0], (-30.0, 30.0),
                   "adjacent lane speed relative to the lead, m/s (one draw per lane)"),
    scenario_range("adjacent_gap", [15.0, 40.0], (5.0, 200.0), "bumper gaps of the adjacent traffic, m"),
    scenario_number("hazard_probability", 1.0, (0.0, 1.0), "share of episodes with the stopped car(s)"),
)


class CutOutVehicle(LengthAwareIDMVehicle):
    """A lead that ignores the stopped vehicle ahead and changes lane at a set time-to-collision with it.

    Before the cut it cruises at ``target_speed`` in its lane, no MOBIL and no braking for ``hazard``. When
    ``(gap to hazard) / (closing speed) <= cutout_ttc`` (bumper gap, checked every frame) it sets its target lane
    to ``cut_lane_index`` and from then on follows only that lane's traffic with IDM (no braking for the hazard
    while it swerves, as in the test protocol). Deterministic: nothing random after construction.
    """

    def __init__(self, road, position, heading=0.0, speed=0.0, **kwargs) -> None:
        super().__init__(road, position, heading, speed, **kwargs)
        self.enable_lane_change = False
        self.hazard: Vehicle | None = None
        self.cutout_ttc = 0.0
        self.cut_lane_index = None
        self.cut_started = False
        self.cut_frame = -1
        self.frames = 0

    def hazard_ttc(self) -> float:
        """Bumper-gap time-to-collision with the hazard along the lead's lane, s (inf when not closing)."""
        if self.hazard is None:
            return np.inf
        lane = self.road.network.get_lane(self.lane_index)
        gap = (
            lane.local_coordinates(self.hazard.position)[0]
            - lane.local_coordinates(self.position)[0]
            - 0.5 * (self.LENGTH + self.hazard.LENGTH)
        )
        closing = self.speed - self.hazard.speed
        return max(gap, 0.0) / closing if closing > 1e-6 else np.inf

    def act(self, action=None) -> None:
        if self.crashed:
            return
        self.frames += 1
        if not self.cut_started and self.hazard_ttc() <= self.cutout_ttc:
            self.cut_started = True
            self.cut_frame = self.frames
            self.target_lane_index = self.cut_lane_index
        # Only the target lane's traffic counts (before the cut: the own lane, minus the ignored hazard).
        front, rear = self.road.neighbour_vehicles(self, self.target_lane_index)
        if front is self.hazard:
            front = None
        acc = float(np.clip(self.acceleration(self, front, rear), -self.ACC_MAX, self.ACC_MAX))
        steering = float(np.clip(self.steering_control(self.target_lane_index), -self.MAX_STEERING_ANGLE,
                                 self.MAX_STEERING_ANGLE))
        Vehicle.act(self, {"steering": steering, "acceleration": acc})


class SimvisCutOutEnv(ScenarioMixin, SimvisHighwayEnvFast):
    """Euro NCAP-style cut-out with a view-blocking lead (module docstring)."""

    SCENARIO = ScenarioFacts(has_goal=False, has_junction=False, conflict_lanes=(("0", "1", 0), ("0", "1", 2)))

    SCENARIO_KEYS = CUTOUT_KEYS

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        # 10 rows, and vehicles behind the ego too (highway-env's default see_behind=False hides every follower
        # from the planner, which then changes lanes in front of cars it was never shown).
        cfg["observation"] = {**cfg["observation"], "vehicles_count": 10, "see_behind": True}
        return cfg

    # ---------------------------------------------------------------- scene
    def _create_vehicles(self) -> None:
        rng = self.simvis_rng
        r = self.scenario_ranges
        road = self.road
        net = road.network
        lane_w = AbstractLane.DEFAULT_WIDTH
        speed = grid_speed(rng, r["speed"], self.config["action"].get("target_speeds"))
        headway = draw(rng, r["lead_headway"])
        height = draw(rng, r["lead_height"])
        ttc = draw(rng, r["cutout_ttc"])
        lateral_time = draw(rng, r["cutout_lateral_time"])
        offset = draw(rng, r["hazard_offset"])
        cruise = draw(rng, r["cruise_time"])
        n_jam = int(rng.integers(int(r["jam_length"][0]), int(r["jam_length"][1]) + 1))
        side = 1 if rng.uniform() < 0.5 else -1  # +1: the lead cuts out to the right (lane 2)

        ego_lane = ("0", "1", EGO_LANE)
        ego = make_ego(self, ego_lane, EGO_START, speed, self.config["ego_max_braking"])
        self.controlled_vehicles = [ego]
        road.vehicles.append(ego)

        cls = "van" if height < VAN.height[1] else "truck"
        length, width = (VAN.length[0], VAN.width[0]) if cls == "van" else LEAD_TRUCK_SIZE
        s_lead = EGO_START + 0.5 * (ego.LENGTH + length) + headway * speed
        lane = net.get_lane(ego_lane)
        lead = CutOutVehicle(road, lane.position(s_lead, 0.0), lane.heading_at(s_lead), speed)
        set_size(lead, length, width, height, cls)
        lead.target_speed = speed
        lead.cutout_ttc = ttc
        lead.cut_lane_index = ("0", "1", EGO_LANE + side)
        lead.KP_LATERAL = 1.0 / lateral_time  # a van / truck drifts over more slowly than highway-env's 0.6 s
        road.vehicles.append(lead)

        # The stopped vehicle(s): the tail at the lead's TTC after cruising, the rest of the jam queued in front.
        s_tail = s_lead + 0.5 * length + speed * (ttc + cruise) + 0.5 * STOPPED_CAR[0]
        jam = []
        for k in range(n_jam):
            s = s_tail + k * (STOPPED_CAR[0] + JAM_GAP)
            v = Vehicle(road, lane.position(s, side * offset), lane.heading_at(s), 0.0)
            set_size(v, *STOPPED_CAR, "car")
            jam.append(v)
            road.vehicles.append(v)
        lead.hazard = jam[0]

        # Adjacent lanes: IDM traffic without lane changes, with a gap where the lead will cut in.
        mix = parse_vehicle_mix(self.config["vehicle_mix"])
        t_cut = cruise
        lead_at_cut = s_lead + speed * t_cut
        for lane_id in (EGO_LANE - 1, EGO_LANE + 1):
            adj = net.get_lane(("0", "1", lane_id))
            v_lane = max(speed + draw(rng, r["adjacent_speed"]), 0.0)
            s = EGO_START - 120.0 + draw(rng, r["adjacent_gap"])
            while s < s_tail + 150.0:
                size = traffic_size(mix, rng)
                ln = size[1]
                v_i = max(v_lane + float(rng.uniform(-1.0, 1.0)), 0.0)
                keep = True
                if lane_id == EGO_LANE + side:  # leave room for the lead's cut-in
                    at_cut = s + v_i * t_cut
                    keep = not (lead_at_cut - length - 25.0 < at_cut < lead_at_cut + length + 15.0)
                if abs(s - EGO_START) < 0.5 * (ln + ego.LENGTH) + 2.0:
                    keep = False  # never start overlapping the ego's flank
                if keep:
                    add_lane_vehicle(road, adj, s, v_i, size)
                s += ln + draw(rng, r["adjacent_gap"])
        # Drawn last so that the rest of the scene does not depend on it; no draw at 1.0 (the default's episodes
        # stay those of every earlier release).
        p_hazard = float(self.config["hazard_probability"])
        present = p_hazard >= 1.0 or bool(rng.uniform() < p_hazard)
        if not present:
            for v in jam:
                road.vehicles.remove(v)
            jam, lead.hazard = [], None
        self.only_ego_checks_collisions(ego)
        self._lead, self._jam = lead, jam
        self.scenario = {
            "speed": speed, "lead_headway": headway, "lead_height": height, "lead_length": length,
            "cutout_ttc": ttc, "cutout_lateral_time": lateral_time, "hazard_offset": offset, "cruise_time": cruise, "jam_length": float(len(jam)), "cut_side": float(side),
            "hazard_present": float(present),
            "lane_width": lane_w,
        }

    def _reset(self) -> None:
        super()._reset()
        self.scenario["lead_id"] = float(simvis_id(self._lead))
        self.scenario["hazard_id"] = float(simvis_id(self._jam[0])) if self._jam else -1.0
        self.scenario["cutout_time"] = -1.0

    def _simulate(self, action=None) -> None:
        super()._simulate(action)
        if self._lead.cut_started and self.scenario["cutout_time"] < 0:
            self.scenario["cutout_time"] = self._lead.cut_frame / float(self.config["simulation_frequency"])
