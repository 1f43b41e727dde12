"""``simvis/left-turn-v0``: an unprotected left turn at the intersection, oncoming through traffic hidden behind
oncoming vehicles waiting to turn left, and parked vehicles near the corners.

Road: highway-env's 4-way intersection with simvis's corner buildings (``simvis/intersection-v0``), 5 Hz simulation
and policy, only the ego checks collisions, no random spawning. Scenario:

* the **ego** approaches from the south (``o0``) and turns left to the west exit (``o1``); highway-env's MDP vehicle
  (target speeds 0 / 4.5 / 9 m/s), braking capped at ``ego_max_braking``;
* **oncoming left-turners** (2-3, drawn from ``turner_classes``: car 1.5 m, van 2.8 m, truck 3.8 m high) queue
  beside the oncoming through lane, the first one waiting inside the intersection (front 5-6.5 m north of the
  centre), the others behind it: between the ego and the oncoming through lane. They are
  static boxes (occluders, not road users): highway-env's approaches have a single lane, so a queued road user
  would block the through traffic;
* **oncoming through traffic**: a stream of cars (IDM, drawn speed and headways) from the north going straight
  south, laid out around a *conflict car* that would reach the ego's path ``conflict_offset`` s after the ego
  (driving on at its initial speed) -- hidden behind the waiting turners from the ego's approach;
* **parked vehicles** (static occluders: vans / trucks) on the curbs next to the corners, ``parked_count`` of them
  drawn per episode: the randomized occlusion level of the cross streets and the oncoming approach.

``info["scenario"]`` holds the drawn numbers and ``hazard_id`` (the conflict car's ``simvis_id``).
"""

from __future__ import annotations

import numpy as np
from highway_env.road.lane import AbstractLane

from envs.config import ConfigKey
from envs.core import INTERSECTION_IDM, SimvisIntersectionEnv
from envs.episode import JUNCTION_TARGET_SPEEDS, ScenarioFacts
from envs.vehicles import LengthAwareIDMVehicle, set_size, simvis_id
from simvis.classes import VAN

from .common import ScenarioMixin, draw, make_ego
from .schema import ego_max_braking_key, highway_key, scenario_range

#: A van of ``simvis.classes.VAN`` at its lowest height; a rigid truck 10 m long (shorter than the lorry
#: ``simvis.classes.TRUCK``), m.
_VAN = (VAN.length[0], VAN.width[0], VAN.height[0])
_RIGID_TRUCK = (10.0, 2.5, 3.8)
#: Waiting left-turner sizes (length, width, height) by class.
TURNER_SIZES = {"car": (4.6, 1.9, 1.5), "van": _VAN, "truck": _RIGID_TRUCK}
#: Parked vehicle sizes (length, width, height): vans and trucks.
PARKED_SIZES = {"van": _VAN, "truck": _RIGID_TRUCK}
THROUGH_CAR = (4.6, 1.9, 1.5)
#: The ego's path: south approach, left turn to the west exit.
EGO_ROUTE = ("o0", "ir0", "o1")
ONCOMING_IN = ("o2", "ir2", 0)
ONCOMING_STRAIGHT = ("ir2", "il0", 0)
#: The queued oncoming turners: the first one's front bumper this far north of the centre (inside the box, where
#: it waits for a gap; the stop line is at 11 m), their lateral centre (world x): right beside the through lane
#: (x in [-4, 0]; a 2.5 m wide truck reaches 0.4 m into the through cars' footprint -- a static box, it does not
#: stop them), clear of the ego's left-turn arc.
TURNER_FRONT = 5.0
POCKET_X = -0.3



def _check_turner_classes(classes: object, cfg: dict, kind: str) -> None:
    if (not isinstance(classes, dict) or not classes or set(classes) - set(TURNER_SIZES)
            or not all(isinstance(w, (int, float)) and not isinstance(w, bool) and w >= 0 for w in classes.values())
            or sum(classes.values()) <= 0):
        raise ValueError(
            f"config key 'turner_classes': expected a dict of weights >= 0 (summing > 0) over "
            f"{sorted(TURNER_SIZES)}, got {classes!r}"
        )


#: The left turn's config keys: defaults, bounds, docs (docs/scenarios.md's table) and checks, in one table.
LEFT_TURN_KEYS: tuple[ConfigKey, ...] = (
    highway_key("duration", 15, "s"),
    highway_key("simulation_frequency", 5, "Hz"),
    highway_key("policy_frequency", 5, "Hz"),
    highway_key("spawn_probability", 0.0, "highway-env's key: no random spawning"),
    highway_key("initial_vehicle_count", 0, "highway-env's key: the scenario places every road user"),
    highway_key("destination", "o1", "highway-env's key: the west exit (a left turn)"),
    ego_max_braking_key(),
    scenario_range("ego_start", [78.0, 88.0], (0.0, 95.0),
                   "ego position on its 100 m approach (12-22 m before the stop line), m"),
    scenario_range("ego_speed", [9.0, 9.0], (0.0, 9.0), "m/s"),
    scenario_range("turner_count", [2, 3], (0, 6), "queued oncoming left-turners"),
    ConfigKey("turner_classes", {"car": 0.1, "van": 0.4, "truck": 0.5},
              "class weights of the turners (sizes: `envs.scenarios.left_turn.TURNER_SIZES`)", _check_turner_classes),
    scenario_range("through_speed", [7.0, 10.0], (1.0, 10.0), "oncoming through speed, m/s (the lanes' limit is 10)"),
    scenario_range("through_headway", [2.5, 5.0], (0.5, 30.0), "time headways of the through stream, s"),
    scenario_range("conflict_offset", [-1.0, 1.0], (-10.0, 10.0),
                   "arrival of the conflict car at the ego's path relative to the ego, s"),
    scenario_range("parked_count", [0, 4], (0, 8), "parked vans / trucks at the corners"),
)

class SimvisLeftTurnEnv(ScenarioMixin, SimvisIntersectionEnv):
    """Unprotected left turn behind waiting oncoming left-turners (module docstring)."""

    SCENARIO = ScenarioFacts(has_goal=True, has_junction=True, target_speeds=JUNCTION_TARGET_SPEEDS,
                             conflict_lanes=(ONCOMING_IN, ONCOMING_STRAIGHT), approach_nodes=("o", "ir"))

    SCENARIO_KEYS = LEFT_TURN_KEYS

    # ---------------------------------------------------------------- vehicles
    def _make_vehicles(self, n_vehicles: int = 0) -> None:
        rng = self.simvis_rng
        r = self.scenario_ranges
        road = self.road
        net = road.network
        s_ego = draw(rng, r["ego_start"])
        v_ego = draw(rng, r["ego_speed"])
        ego = make_ego(self, EGO_ROUTE[:2] + (0,), s_ego, v_ego, self.config["ego_max_braking"])
        ego.plan_route_to(self.config["destination"])
        ego.speed_index = ego.speed_to_index(v_ego)
        ego.target_speed = ego.index_to_speed(ego.speed_index)
        road.vehicles.append(ego)
        self.controlled_vehicles = [ego]

        # Oncoming left-turners queued in a turn pocket beside the oncoming through lane (static boxes: highway-env's
        # approaches have one lane, so they cannot be road users without blocking the through lane).
        classes = self.config["turner_classes"]
        names = sorted(classes)
        p = np.array([classes[k] for k in names], float)
        p /= p.sum()
        n_turn = int(rng.integers(int(r["turner_count"][0]), int(r["turner_count"][1]) + 1))
        y_front = -(TURNER_FRONT + draw(rng, (0.0, 1.5)))  # the first one waits in the box, the others behind it
        turner_boxes, turner_heights = [], []
        for _ in range(n_turn):
            cls = names[int(rng.choice(len(names), p=p))]
            length, width, height = TURNER_SIZES[cls]
            y = y_front - 0.5 * length
            turner_boxes.append([POCKET_X, y, 0.5 * height, length, width, height, np.pi / 2])
            turner_heights.append(height)
            y_front = y - 0.5 * length - draw(rng, (1.5, 3.0))
        self._turner_boxes = np.array(turner_boxes, float).reshape(-1, 7)

        # Oncoming through traffic around the conflict car.
        ego_lane = net.get_lane(EGO_ROUTE[:2] + (0,))
        ego_arc = net.get_lane(("ir0", "il1", 0))
        s_conf_ego, x_conf = _arc_crossing(ego_arc, x=-AbstractLane.DEFAULT_WIDTH / 2)
        t_ego = (ego_lane.length - s_ego + s_conf_ego) / max(float(ego.target_speed), 0.5)
        v_thr = draw(rng, r["through_speed"])
        offset = draw(rng, r["conflict_offset"])
        inc = net.get_lane(ONCOMING_IN)
        straight = net.get_lane(ONCOMING_STRAIGHT)
        s_conf_thr = straight.local_coordinates(x_conf)[0]  # along the straight lane
        # distance the conflict car must cover to the crossing point, at its speed, offset in time
        d = v_thr * (t_ego + offset)
        s0 = inc.length + s_conf_thr - d  # its position on the incoming lane (may be negative: then not placed)
        conflict = None
        s_list = [s0]
        s = s0
        while True:
            s -= THROUGH_CAR[0] + v_thr * draw(rng, r["through_headway"])
            if s < 0:
                break
            s_list.append(s)
        s = s0
        while True:
            s += THROUGH_CAR[0] + v_thr * draw(rng, r["through_headway"])
            if s > inc.length - 2.0:
                break
            s_list.insert(0, s)
        for s in s_list:
            if not 0.0 <= s <= inc.length:
                continue
            v = LengthAwareIDMVehicle(road, inc.position(s, 0.0), inc.heading_at(s), v_thr)
            set_size(v, *THROUGH_CAR, "car")
            v.plan_route_to("o0")
            v.target_speed = v_thr
            for k, val in INTERSECTION_IDM.items():
                setattr(v, k, val)
            road.vehicles.append(v)
            if s == s0:
                conflict = v
        self.only_ego_checks_collisions(ego)
        self._conflict = conflict
        self._parked_count = int(rng.integers(int(r["parked_count"][0]), int(r["parked_count"][1]) + 1))
        self.scenario = {
            "ego_start": s_ego, "ego_speed": v_ego, "turner_count": float(n_turn),
            "turner_height": float(max(turner_heights)) if turner_heights else 0.0,
            "through_speed": v_thr, "conflict_offset": offset, "parked_count": float(self._parked_count),
        }

    def make_static_occluders(self) -> np.ndarray:
        """Corner buildings (the config's occluders), the queued oncoming turners, and ``parked_count`` parked vans /
        trucks at the corners."""
        rng = self.simvis_rng
        w = AbstractLane.DEFAULT_WIDTH
        # Curb spots just outside the corners: (x, y, heading) in the world frame, parked along each arm.
        spots = []
        for sx in (-1, 1):
            for sy in (-1, 1):
                spots.append((sx * (w + 1.5), sy * 20.0, np.pi / 2))  # along the north / south arms
                spots.append((sx * 20.0, sy * (w + 1.5), 0.0))  # along the east / west arms
        order = rng.permutation(len(spots))[: self._parked_count]
        boxes = []
        for k in order:
            x, y, h = spots[int(k)]
            cls = "van" if rng.uniform() < 0.5 else "truck"
            length, width, height = PARKED_SIZES[cls]
            # pull the vehicle away from the corner by half its length
            dx, dy = (0.0, np.sign(y) * 0.5 * length) if h else (np.sign(x) * 0.5 * length, 0.0)
            boxes.append([x + dx, y + dy, 0.5 * height, length, width, height, h])
        parked = np.array(boxes, float).reshape(-1, 7)
        return np.concatenate([super().make_static_occluders(), self._turner_boxes, parked], axis=0)

    def _reset(self) -> None:
        super()._reset()
        self.scenario["hazard_id"] = float(simvis_id(self._conflict)) if self._conflict is not None else -1.0


def _arc_crossing(arc, x: float, n: int = 400) -> tuple[float, np.ndarray]:
    """Arc length along ``arc`` where it crosses the world line ``x`` = const, and the crossing point (2,)."""
    s = np.linspace(0.0, arc.length, n)
    pts = np.array([arc.position(si, 0.0) for si in s])
    k = int(np.argmin(np.abs(pts[:, 0] - x)))
    return float(s[k]), pts[k]
