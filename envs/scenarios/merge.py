"""``simvis/occluded-merge-v0``: the ego enters the highway from the on-ramp; a barrier along the ramp hides the
main road until the ramp's last stretch.

Road: highway-env's ``merge-v0`` (two main lanes, an on-ramp ``j -> k -> b`` joining an 80 m acceleration lane
``b -> c`` that ends at an obstacle), 5 Hz simulation and policy, only the ego checks collisions. Scenario:

* the **ego** starts on the ramp at a drawn position and speed (highway-env's MDP vehicle, braking capped at
  ``ego_max_braking``);
* a **barrier** (a noise wall, a static occluder ``barrier_height`` m high) runs between the ramp and the main
  road from the start of the road to a drawn ``barrier_end`` (x, m); the acceleration lane starts at x = 230 m, so
  the wall ends 18-50 m before it and the ego sees the main road behind it only over the last stretch;
* **main-road traffic** on both lanes (IDM, no lane changes) at drawn lane speeds and bumper gaps (the density);
  lane 1 (next to the ramp) is laid out around its *conflict vehicle*, the one that will be ``conflict_gap`` m
  behind the ego when the ego reaches the acceleration lane (at the ego's initial target speed) -- the car a
  merging ego without sight of the main road cuts in front of.

``info["scenario"]`` holds the drawn numbers and ``hazard_id`` (the conflict vehicle's ``simvis_id``). Episodes end
at a collision, at x > 370 m (highway-env's merge end) or after ``duration`` seconds (merge-v0 never truncates).
"""

from __future__ import annotations

import numpy as np
from highway_env.road.lane import AbstractLane
from highway_env.vehicle.kinematics import Vehicle

from envs.core import SimvisMergeEnv
from envs.vehicles import DEFAULT_HEIGHT, LengthAwareIDMVehicle, parse_vehicle_mix, sample_sizes, set_size

from .common import EGO_MAX_BRAKING, ScenarioMixin, draw, make_ego

#: x where the acceleration lane starts (highway-env's merge: 150 m straight ramp + 80 m converging part).
MERGE_START = 230.0
#: The barrier: start x, lateral centre (world y; the main road's edge is y = 6), thickness, metres.
BARRIER_START = 0.0
BARRIER_Y = 6.45
BARRIER_THICKNESS = 0.4

MERGE_DEFAULTS = {
    "duration": 20,
    "simulation_frequency": 5,
    "policy_frequency": 5,
    "action": {"type": "DiscreteMetaAction", "target_speeds": [0, 5, 10, 15, 20, 25, 30]},
    "ego_max_braking": EGO_MAX_BRAKING,
    "ego_start": [60.0, 110.0],
    "ramp_speed": [12.0, 20.0],
    "barrier_end": [180.0, 212.0],
    "barrier_height": [2.0, 3.5],
    "main_speed": [24.0, 32.0],
    "main_gap": [12.0, 45.0],
    "conflict_gap": [10.0, 50.0],
}


class SimvisOccludedMergeEnv(ScenarioMixin, SimvisMergeEnv):
    """On-ramp merge behind a barrier that hides the main road until the last stretch (module docstring)."""

    SCENARIO_NUMBERS = {"ego_max_braking": (0.5, 20.0)}
    SCENARIO_RANGES = {
        "ego_start": (0.0, 150.0),
        "ramp_speed": (0.0, 40.0),
        "barrier_end": (0.0, 213.0),  # further on, the wall would cut the converging ramp
        "barrier_height": (0.1, 10.0),
        "main_speed": (0.0, 40.0),
        "main_gap": (3.0, 300.0),
        "conflict_gap": (-20.0, 200.0),
    }

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(MERGE_DEFAULTS)
        cfg["observation"] = {**cfg["observation"], "vehicles_count": 10}
        return cfg

    def _is_truncated(self) -> bool:
        return self.time >= self.config["duration"]

    def _make_vehicles(self) -> None:
        rng = self.simvis_rng
        r = self.scenario_ranges
        road = self.road
        s_ego = draw(rng, r["ego_start"])
        v_ego = draw(rng, r["ramp_speed"])
        ego = make_ego(self, ("j", "k", 0), s_ego, v_ego, self.config["ego_max_braking"])
        road.vehicles.append(ego)
        self.vehicle = ego
        self.barrier = (draw(rng, r["barrier_end"]), draw(rng, r["barrier_height"]))

        # When the ego reaches the acceleration lane, driving at its initial target speed.
        x_ego = float(ego.position[0])
        t_merge = (MERGE_START - x_ego) / max(float(ego.target_speed), 1.0)
        speeds = [draw(rng, r["main_speed"]) for _ in range(2)]
        conflict_gap = draw(rng, r["conflict_gap"])
        mix = parse_vehicle_mix(self.config["vehicle_mix"])
        conflict = None
        for lane_id in (0, 1):
            v_lane = speeds[lane_id]
            if lane_id == 1:  # anchor: the conflict vehicle's start x, then neighbours both ways at drawn gaps
                x_anchor = MERGE_START - conflict_gap - 0.5 * ego.LENGTH - v_lane * t_merge
            else:
                x_anchor = draw(rng, (0.0, 40.0))
            placed = self._lane_traffic(lane_id, x_anchor, v_lane, r["main_gap"], mix, rng)
            if lane_id == 1:
                conflict = placed.get("anchor")
        for v in road.vehicles:
            if v is not ego:
                v.check_collisions = False
        self._conflict = conflict
        self.scenario = {
            "ego_start": s_ego, "ramp_speed": v_ego, "barrier_end": self.barrier[0],
            "barrier_height": self.barrier[1], "main_speed_0": speeds[0], "main_speed_1": speeds[1],
            "conflict_gap": conflict_gap,
        }

    def _lane_traffic(self, lane_id: int, x_anchor: float, speed: float, gap_range, mix, rng) -> dict:
        """IDM vehicles on main lane ``lane_id`` at ``x_anchor`` and at drawn bumper gaps before and after it."""
        road = self.road
        placed = {}
        xs = [(x_anchor, True)]
        x = x_anchor
        while x < 400.0:
            x += draw(rng, gap_range) + 6.0
            xs.append((x, False))
        x = x_anchor
        while x > 0.0:
            x -= draw(rng, gap_range) + 6.0
            xs.append((x, False))
        for x, anchor in xs:
            if not 5.0 <= x <= 440.0:
                continue
            seg = ("a", "b", lane_id) if x < 230.0 else ("b", "c", lane_id) if x < 310.0 else ("c", "d", lane_id)
            lane = road.network.get_lane(seg)
            s = lane.local_coordinates(np.array([x, 0.0]))[0]
            if mix is None:
                c, ln, wd, ht = "car", Vehicle.LENGTH, Vehicle.WIDTH, DEFAULT_HEIGHT
            else:
                c, ln, wd, ht = sample_sizes(mix, rng)
            if anchor:  # the conflict vehicle is a car: a truck would be seen over the barrier
                c, ln, wd, ht = "car", 4.6, 1.9, 1.5
            v_i = max(speed + float(rng.uniform(-1.0, 1.0)), 0.0) if not anchor else speed
            v = LengthAwareIDMVehicle(road, lane.position(s, 0.0), lane.heading_at(s), v_i)
            set_size(v, ln, wd, ht, c)
            v.target_speed = v_i
            v.enable_lane_change = False
            road.vehicles.append(v)
            if anchor:
                placed["anchor"] = v
        return placed

    def make_static_occluders(self) -> np.ndarray:
        end, height = self.barrier
        wall = np.array([[
            0.5 * (BARRIER_START + end), BARRIER_Y, 0.5 * height,
            end - BARRIER_START, BARRIER_THICKNESS, height, 0.0,
        ]])
        return np.concatenate([super().make_static_occluders(), wall], axis=0)

    def _reset(self) -> None:
        super()._reset()
        self.scenario["hazard_id"] = float(self._conflict.simvis_id) if self._conflict is not None else -1.0
        self.scenario["lane_width"] = AbstractLane.DEFAULT_WIDTH
