"""``simvis/occluded-merge-v0``: the ego enters the highway from an on-ramp; a barrier between the ramp and the
main road hides the main road until the ramp's last stretch, the acceleration lane.

Road (built here, shaped like highway-env's ``merge-v0``): two main lanes (y = 0 and 4 m, from x = -400 m); an on-ramp: 150 m
straight at y = 14.5, an 80 m converging sine part down to y = 8 (x = 230), then a straight stretch beside the
main road up to the drawn ``merge_start`` (x, m), where the 80 m acceleration lane ``("b", "c", 2)`` begins; it
ends at an obstacle. The main lanes' ``b -> c`` segment starts at x = 10 m, so a vehicle coming up behind the
merging ego is on the same lane segment (planners looking for the new follower find it). 5 Hz simulation and
policy; only the ego checks collisions.

* the **ego** starts on the ramp at a drawn position and speed (highway-env's MDP vehicle, braking capped at
  ``ego_max_braking``);
* a **barrier** (a concrete wall on the line between main lane 1 and the ramp, ``barrier_height`` m high, a
  static occluder) runs from x = 0 to ``barrier_gap`` m before the acceleration lane: while the ego is beside it
  the main road next to and behind it is hidden; from the acceleration lane on the view opens backwards as the
  ego moves on;
* **main-road traffic** on both lanes (IDM, no lane changes) at drawn lane speeds and time headways (density);
  lane 1 is laid out around its *conflict vehicle*, the car that will be ``conflict_gap`` m (bumper to bumper)
  behind the ego when the ego reaches the acceleration lane (at the ego's initial target speed).

``info["scenario"]`` holds the drawn numbers and ``hazard_id`` (the conflict vehicle's ``simvis_id``). Episodes end
at a collision, 60 m past the acceleration lane's end, or after ``duration`` seconds.
"""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.road.lane import LineType, SineLane, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Obstacle

from envs.config import ConfigKey
from envs.core import SimvisMergeEnv
from envs.episode import ScenarioFacts
from envs.vehicles import (
    parse_vehicle_mix,
    simvis_id,
)

from .common import ScenarioMixin, add_lane_vehicle, draw, grid_speed, make_ego, traffic_size
from .schema import highway_scenario_keys, scenario_number, scenario_range, target_speed_range

#: The observation's normalisation ranges (m, m/s, ego-relative): highway-env's defaults (x +-5, vx and vy +-2 times
#: ``Vehicle.MAX_SPEED``) except y, which highway-env sets once at reset from the ego's own road: +-4 m on the
#: one-lane ramp, which clipped both main lanes (4-14.5 m away) onto one line, so a planner took lane 0's cars for
#: lane 1's and saw half the gaps there are. +-16 m spans the ramp and both main lanes.
OBSERVATION_RANGE = {"x": [-5 * Vehicle.MAX_SPEED, 5 * Vehicle.MAX_SPEED], "y": [-16, 16],
                     "vx": [-2 * Vehicle.MAX_SPEED, 2 * Vehicle.MAX_SPEED],
                     "vy": [-2 * Vehicle.MAX_SPEED, 2 * Vehicle.MAX_SPEED]}

#: Ramp geometry (highway-env's merge): straight part length, converging part length, ramp y, metres.
RAMP_STRAIGHT = 150.0
RAMP_CONVERGE = 80.0
RAMP_Y = 14.5
ACCEL_LANE = 80.0
MAIN_START = 10.0  # x where the main lanes' b -> c segment starts
MAIN_BEGIN = -400.0  # x where the main lanes begin (room for traffic that reaches the merge with the ego)
#: Lane speed limits, m/s (highway-env's IDM clips its target speed to them; StraightLane's default is 20).
MAIN_SPEED_LIMIT = 40.0
RAMP_SPEED_LIMIT = 30.0
AFTER = 150.0  # main road after the acceleration lane, m
#: The ego has arrived (the episode ends) this far past the acceleration lane's end, m.
EXIT_AFTER = 60.0
#: The barrier: lateral centre (world y, on the line between main lane 1 and the ramp), thickness, metres.
BARRIER_Y = 6.0
BARRIER_THICKNESS = 0.3
#: The conflict vehicle's size: a car (a truck would be seen over the barrier).
CONFLICT_CAR = (4.6, 1.9, 1.5)
#: Each main-road vehicle but the conflict car cruises at its lane's drawn speed plus a uniform draw in
#: [-SPEED_JITTER, SPEED_JITTER] m/s (its IDM target speed).
SPEED_JITTER = 1.0

#: The occluded merge's config keys: defaults, bounds, docs (docs/scenarios.md's table) and checks, in one table.
MERGE_KEYS: tuple[ConfigKey, ...] = (
    *highway_scenario_keys(20, "s"),
    scenario_range("ego_start", [60.0, 110.0], (0.0, RAMP_STRAIGHT), "ego position on the straight ramp, m"),
    target_speed_range("ramp_speed", [15.0, 15.0], (0.0, 40.0),
                       "ego speed, m/s, among its target speeds in the range (a slow ramp entry, 11-17 m/s below "
                       "the main road; a range holding none of them is refused)"),
    scenario_range("merge_start", [235.0, 260.0], (RAMP_STRAIGHT + RAMP_CONVERGE, 400.0),
                   "x where the acceleration lane starts, m"),
    scenario_number("accel_lane_length", ACCEL_LANE, (20.0, 500.0),
                    "length of the acceleration lane (highway-env's merge: 80 m), m"),
    scenario_range("barrier_gap", [0.0, 4.0], (0.0, 100.0), "the barrier ends this far before the acceleration lane, m"),
    scenario_range("barrier_height", [2.0, 3.5], (0.1, 10.0), "m"),
    scenario_range("main_speed", [26.0, 32.0], (0.0, 40.0), "speed of each main lane, m/s (one draw per lane)"),
    scenario_range("main_headway", [2.5, 6.0], (0.5, 20.0), "time headways of the main traffic, s (the density)"),
    scenario_range("conflict_gap", [0.0, 12.0], (-20.0, 200.0),
                   "bumper gap of the conflict car behind the ego at the acceleration lane, m"),
)

class SimvisOccludedMergeEnv(ScenarioMixin, SimvisMergeEnv):
    """On-ramp merge behind a barrier that hides the main road until the last stretch (module docstring)."""

    SCENARIO = ScenarioFacts(has_goal=True, has_junction=False,
                             conflict_lanes=(("a", "b", 1), ("b", "c", 1), ("c", "d", 1)))

    SCENARIO_KEYS = MERGE_KEYS

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        # 10 rows, and vehicles behind the ego too (highway-env's default see_behind=False hides every follower
        # from the planner, which then changes lanes in front of cars it was never shown).
        cfg["observation"] = {**cfg["observation"], "vehicles_count": 10, "see_behind": True,
                              "features_range": OBSERVATION_RANGE}
        return cfg

    def _rewards(self, action) -> dict:
        """merge-v0's reward terms; its altruistic term divides by each merging controlled vehicle's target speed,
        which is 0 for an ego waiting at the end of the acceleration lane: here a zero target counts as 0.1 m/s."""
        ego = self.vehicle
        return {
            "collision_reward": ego.crashed,
            "right_lane_reward": ego.lane_index[2] / 1,
            "high_speed_reward": utils.lmap(ego.speed, self.config["reward_speed_range"], [0, 1]),
            "lane_change_reward": action in [0, 2],
            "merging_speed_reward": sum(
                (v.target_speed - v.speed) / utils.not_zero(v.target_speed, 0.1)
                for v in self.road.vehicles
                if v.lane_index == ("b", "c", 2) and isinstance(v, ControlledVehicle)
            ),
        }

    def _is_truncated(self) -> bool:
        return self.time >= self.config["duration"]

    def road_user_speed_bound(self) -> float:
        """The fastest main-road vehicle's IDM target speed: the top of ``main_speed`` plus ``SPEED_JITTER`` (32 + 1
        m/s by default, below the main lanes' 40 m/s limit). highway-env's IDM accelerates toward its target speed
        and never past it, and only the ego drives on the ramp."""
        return float(self.scenario_ranges["main_speed"][1]) + SPEED_JITTER

    def ego_arrived(self) -> bool:
        """Past the acceleration lane's end by ``EXIT_AFTER`` m: the ego has merged."""
        return bool(self.vehicle.position[0] > self.merge_start + self.accel_length + EXIT_AFTER)

    def _is_terminated(self) -> bool:
        return bool(self.vehicle.crashed or self.ego_arrived())

    # ---------------------------------------------------------------- road
    def _make_road(self) -> None:
        rng = self.simvis_rng
        r = self.scenario_ranges
        self.merge_start = draw(rng, r["merge_start"])
        self.accel_length = float(self.config["accel_lane_length"])
        x0, x1 = self.merge_start, self.merge_start + self.accel_length
        net = RoadNetwork()
        c, s, n = LineType.CONTINUOUS_LINE, LineType.STRIPED, LineType.NONE
        w = StraightLane.DEFAULT_WIDTH
        for i, lt in enumerate(([c, s], [n, c])):
            net.add_lane("a", "b", StraightLane([MAIN_BEGIN, i * w], [MAIN_START, i * w], line_types=lt,
                                                     speed_limit=MAIN_SPEED_LIMIT))
            net.add_lane("b", "c", StraightLane([MAIN_START, i * w], [x1, i * w], line_types=[lt[0], s],
                                                     speed_limit=MAIN_SPEED_LIMIT))
            net.add_lane("c", "d", StraightLane([x1, i * w], [x1 + AFTER, i * w], line_types=lt,
                                                     speed_limit=MAIN_SPEED_LIMIT))
        amplitude = 0.5 * (RAMP_Y - 2 * w)
        ljk = StraightLane([0.0, RAMP_Y], [RAMP_STRAIGHT, RAMP_Y], line_types=[c, c], forbidden=True,
                           speed_limit=RAMP_SPEED_LIMIT)
        lkm = SineLane(
            ljk.position(RAMP_STRAIGHT, -amplitude), ljk.position(RAMP_STRAIGHT + RAMP_CONVERGE, -amplitude),
            amplitude, 2 * np.pi / (2 * RAMP_CONVERGE), np.pi / 2, line_types=[c, c], forbidden=True,
            speed_limit=RAMP_SPEED_LIMIT,
        )
        end_converge = lkm.position(RAMP_CONVERGE, 0.0)
        lmb = StraightLane(end_converge, [x0, end_converge[1]], line_types=[c, c], forbidden=True,
                           speed_limit=RAMP_SPEED_LIMIT)
        lbc = StraightLane([x0, end_converge[1]], [x1, end_converge[1]], line_types=[n, c], forbidden=True,
                           speed_limit=RAMP_SPEED_LIMIT)
        net.add_lane("j", "k", ljk)
        net.add_lane("k", "m", lkm)
        net.add_lane("m", "b", lmb)
        net.add_lane("b", "c", lbc)
        road = Road(network=net, np_random=self.np_random, record_history=self.config["show_trajectories"])
        road.objects.append(Obstacle(road, lbc.position(self.accel_length, 0.0)))
        self.road = road

    # ---------------------------------------------------------------- traffic
    def _make_vehicles(self) -> None:
        rng = self.simvis_rng
        r = self.scenario_ranges
        road = self.road
        s_ego = draw(rng, r["ego_start"])
        v_ego = grid_speed(rng, r["ramp_speed"], self.config["action"].get("target_speeds"))
        ego = make_ego(self, ("j", "k", 0), s_ego, v_ego, self.config["ego_max_braking"])
        road.vehicles.append(ego)
        self.vehicle = ego
        gap = draw(rng, r["barrier_gap"])
        self.barrier = (self.merge_start - gap, draw(rng, r["barrier_height"]))

        # When the ego reaches the acceleration lane (ramp length along the path, at its initial target speed).
        path = self._ramp_length_to(self.merge_start) - s_ego
        t_merge = path / max(float(ego.target_speed), 1.0)
        speeds = [draw(rng, r["main_speed"]) for _ in range(2)]
        conflict_gap = draw(rng, r["conflict_gap"])
        mix = parse_vehicle_mix(self.config["vehicle_mix"])
        conflict = None
        for lane_id in (0, 1):
            v_lane = speeds[lane_id]
            if lane_id == 1:  # anchor: the conflict vehicle, neighbours both ways at drawn headways
                x_anchor = self.merge_start - conflict_gap - 0.5 * (ego.LENGTH + CONFLICT_CAR[0]) - v_lane * t_merge
            else:
                x_anchor = draw(rng, (0.0, 40.0))
            placed = self._lane_traffic(lane_id, x_anchor, v_lane, r["main_headway"], mix, rng, lane_id == 1)
            if lane_id == 1:
                conflict = placed
        self.only_ego_checks_collisions(ego)
        self._conflict = conflict
        self.scenario = {
            "ego_start": s_ego, "ramp_speed": v_ego, "merge_start": self.merge_start, "barrier_end": self.barrier[0],
            "barrier_height": self.barrier[1], "main_speed_0": speeds[0], "main_speed_1": speeds[1],
            "conflict_gap": conflict_gap, "merge_time": t_merge,
        }

    def _ramp_length_to(self, x: float) -> float:
        net = self.road.network
        return (net.get_lane(("j", "k", 0)).length + net.get_lane(("k", "m", 0)).length
                + (x - (RAMP_STRAIGHT + RAMP_CONVERGE)))

    def _lane_traffic(self, lane_id: int, x_anchor: float, speed: float, headway_range, mix, rng, anchored: bool):
        """IDM vehicles on main lane ``lane_id`` around ``x_anchor`` at drawn time headways; returns the anchor car
        (the conflict vehicle) when ``anchored``."""
        road = self.road
        x_end = self.merge_start + self.accel_length + AFTER - 10.0
        xs = [x_anchor]
        x = x_anchor
        while x < x_end:
            x += 8.0 + speed * draw(rng, headway_range)
            xs.append(x)
        x = x_anchor
        while x > MAIN_BEGIN:
            x -= 8.0 + speed * draw(rng, headway_range)
            xs.append(x)
        anchor = None
        for k, x in enumerate(xs):
            if not MAIN_BEGIN + 2.0 <= x <= x_end:
                continue
            seg = ("a", "b", lane_id) if x < MAIN_START else (
                ("b", "c", lane_id) if x < self.merge_start + self.accel_length else ("c", "d", lane_id))
            lane = road.network.get_lane(seg)
            s = lane.local_coordinates(np.array([x, lane_id * 4.0]))[0]
            is_anchor = anchored and k == 0
            size = ("car", *CONFLICT_CAR) if is_anchor else traffic_size(mix, rng)
            v_i = speed if is_anchor else max(speed + float(rng.uniform(-SPEED_JITTER, SPEED_JITTER)), 0.0)
            v = add_lane_vehicle(road, lane, s, v_i, size)
            if is_anchor:
                anchor = v
        return anchor

    def make_static_occluders(self) -> np.ndarray:
        end, height = self.barrier
        wall = np.array([[0.5 * end, BARRIER_Y, 0.5 * height, end, BARRIER_THICKNESS, height, 0.0]])
        return np.concatenate([super().make_static_occluders(), wall], axis=0)

    def _reset(self) -> None:
        super()._reset()
        self.scenario["hazard_id"] = float(simvis_id(self._conflict)) if self._conflict is not None else -1.0
