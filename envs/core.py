"""The simvis envs: highway-env's highway, highway-fast, merge and intersection with 3D boxes and visibility.

Everything simvis adds lives in :class:`SimvisEnvMixin`, put in front of highway-env's env classes. Per step:
``_simulate`` runs highway-env, then the first of observe / info / render computes the scene
(:func:`envs.scene.scene_boxes`), the true visibility of every object within ``perception_range`` from the
sensor (``simvis.visibility``, with the static occluders), and the perception mode's answer; all three use that
one cached state.
"""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.envs.common.action import action_factory
from highway_env.envs.highway_env import HighwayEnv, HighwayEnvFast
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.merge_env import MergeEnv
from highway_env.vehicle.behavior import IDMVehicle
from shapely.geometry import Polygon

from simvis.boxes import validate_boxes

from .config import check_simvis, simvis_defaults, validate_update
from .episode import JUNCTION_TARGET_SPEEDS, ScenarioFacts, outcome
from .fast_traffic import install_fast_traffic, scalar_clips
from .info import VehicleTable
from .observation import RoadVisibilityObservation, SimvisKinematicObservation
from .occluders import build_occluders
from .state import SimvisState, build_state
from .vehicles import (
    DEFAULT_HEIGHT,
    sample_sizes,
    set_class,
    set_simvis_id,
    set_size,
    simvis_class,
    simvis_id,
)

#: Salt mixed into the reset seed for simvis's own random numbers (vehicle sizes, parked trucks), so that
#: highway-env's traffic RNG (``env.np_random``) is never touched: same seed, same traffic as bare highway-env.
_SEED_SALT = 0x51A5

#: Re-draws of a new vehicle's size when it would overlap a neighbour on its lane at reset.
_SIZE_RETRIES = 10


class SimvisEnvMixin:
    """Adds 3D vehicles, occluders, visibility, perception, rich info and visibility rendering to an env."""

    SIMVIS_KIND = "highway"
    #: What an episode of this env means (:class:`envs.episode.ScenarioFacts`): agents read it, never the name.
    SCENARIO = ScenarioFacts(has_goal=False, has_junction=False)

    @property
    def road(self):
        """highway-env's road of the episode (None before the first reset)."""
        return self.__dict__.get("road")

    @road.setter
    def road(self, road) -> None:
        # with fast_traffic on the road is fast from its creation, so the reset's own traffic warm-up (the
        # junction simulates its spawned traffic before the first step) runs on the same fast paths
        if road is not None and getattr(self, "config", {}).get("fast_traffic"):
            install_fast_traffic(road)
        self.__dict__["road"] = road

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        self._simvis_rng = None
        self._simvis_next_id = 1
        self._simvis_tick = 0
        self._simvis_cache: SimvisState | None = None
        self._simvis_steps = 0
        self._listed_before: set = set()
        self._perception_rng = None
        self._perception_memory: dict = {}
        self._simvis_collision = (-1, False)
        self._crash_times: dict = {}
        self._static_occluders = np.zeros((0, 7))
        self._frame_callbacks: list = []
        super().__init__(config, render_mode)

    # ---------------------------------------------------------------- public hooks
    @property
    def static_occluders(self) -> np.ndarray:
        """The static occluders of this episode, (M, 7) boxes in highway-env's *world* frame (read-only copy)."""
        return self._static_occluders.copy()

    @static_occluders.setter
    def static_occluders(self, boxes) -> None:
        """Replace this episode's static occluders (world frame), e.g. to build a test scene by hand."""
        self._static_occluders = validate_boxes(boxes, name="static_occluders")
        self._simvis_tick += 1  # the cached state saw the old ones

    @property
    def simvis_rng(self) -> np.random.Generator:
        """simvis's own generator, seeded from the reset seed (never highway-env's traffic RNG).

        Scenario envs draw their randomized parameters from it, so ``reset(seed=s)`` reproduces them.
        """
        return self._simvis_rng

    def make_static_occluders(self) -> np.ndarray:
        """Build this episode's static occluders, world frame, (M, 7); called once per reset after the road and
        vehicles exist. Scenario envs override it (or extend ``super().make_static_occluders()``)."""
        return build_occluders(self, self._simvis_occluder_spec, self.SIMVIS_KIND, self._simvis_rng)

    def add_frame_callback(self, fn):
        """Call ``fn(env)`` after every simulation frame (highway-env's inner loop of ``step``).

        Returns a function that unregisters it. Recorders use this to log at the simulation frequency.
        """
        self._frame_callbacks.append(fn)

        def remove() -> None:
            if fn in self._frame_callbacks:
                self._frame_callbacks.remove(fn)

        return remove

    # ---------------------------------------------------------------- config
    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg["other_vehicles_type"] = "envs.vehicles.LengthAwareIDMVehicle"
        cfg.update(simvis_defaults(cls.SIMVIS_KIND))
        return cfg

    def configure(self, config: dict | None) -> None:
        name = type(self).__name__
        update = validate_update(self.config, config, name)
        merged = {**self.config, **update}
        parsed = check_simvis(merged, self.SIMVIS_KIND)  # before applying: a refused update changes nothing
        if "visibility_feature" in update:  # the config holds the one spelling (an old True / False is read)
            update = {**update, "visibility_feature": parsed["visibility_feature"]}
        super().configure(update)
        self._simvis_mix = parsed.get("vehicle_mix")
        self._simvis_occluder_spec = parsed["occluders"]
        self._simvis_perception_config = parsed["perception_config"]

    def define_spaces(self) -> None:
        obs_cfg = dict(self.config["observation"])
        if obs_cfg.get("type") != "Kinematics":
            return super().define_spaces()
        obs_cfg.pop("type")
        self.observation_type = SimvisKinematicObservation(
            self, visibility_feature=self.config["visibility_feature"], **obs_cfg
        )
        if self.config["road_visibility_observation"]:
            self.observation_type = RoadVisibilityObservation(self, self.observation_type)
        self.action_type = action_factory(self, self.config["action"])
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()

    # ---------------------------------------------------------------- episode
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._simvis_rng = np.random.default_rng(np.random.SeedSequence([int(seed), _SEED_SALT]))
            # perception draws from its own stream: adding a stochastic mode leaves sizes and parked trucks as
            # they were
            self._perception_rng = np.random.default_rng(np.random.SeedSequence([int(seed), _SEED_SALT, 1]))
        elif self._simvis_rng is None:
            self._simvis_rng = np.random.default_rng()
            self._perception_rng = np.random.default_rng()
        self._simvis_next_id = 1
        self._simvis_steps = 0
        self._listed_before = set()
        self._perception_memory = {}
        self._simvis_collision = (-1, False)
        self._crash_times = {}
        return super().reset(seed=seed, options=options)

    def _reset(self) -> None:
        super()._reset()
        if self.config["fast_traffic"]:  # same traffic, vectorized (envs.fast_traffic); the setter did it already
            install_fast_traffic(self.road)  # unless a scenario built its road without assigning self.road
        self._simvis_adopt(at_reset=True)
        self._static_occluders = np.asarray(self.make_static_occluders(), dtype=np.float64).reshape(-1, 7)
        self._hook_road()
        self._simvis_tick += 1

    def _hook_road(self) -> None:
        """Run the frame callbacks after each ``road.step`` of this episode's road (highway-env has no hook)."""
        road = self.road
        step = road.step

        def stepped(dt, *args, **kwargs):
            out = step(dt, *args, **kwargs)
            for fn in list(self._frame_callbacks):
                fn(self)
            return out

        road.step = stepped

    def _simulate(self, action=None) -> None:
        self._simvis_adopt()
        # what the policy saw when it chose this action: a collision partner not listed then was hidden
        self._listed_before = self.simvis_state().listed_ids()
        crashed_before = self._crashed_now()
        if self.config["fast_traffic"]:  # the ego's own action too clips its floats with scalar_clip (same values)
            with scalar_clips():
                super()._simulate(action)
        else:
            super()._simulate(action)
        self._simvis_steps += 1
        self._simvis_tick += 1
        self._find_collision(crashed_before)
        self._clear_crashed()

    def _simvis_adopt(self, at_reset: bool = False) -> None:
        """Give every new road object an id, a class and a 3D size (ego: 5 x 2 x 1.5 m 'car', id 0)."""
        ego = self.vehicle
        for v in self.road.vehicles:
            if simvis_id(v) is not None:
                continue
            if v is ego or v in self.controlled_vehicles:
                set_simvis_id(v, 0 if v is ego else self._new_id())
                set_class(v, "car", DEFAULT_HEIGHT)
                continue
            set_simvis_id(v, self._new_id())
            if simvis_class(v) is None:  # sized by hand (envs.vehicles.set_size): keep it
                self._simvis_size(v, at_reset)
        for o in self.road.objects:
            if simvis_id(o) is None:
                set_simvis_id(o, self._new_id())

    def simvis_refresh(self) -> None:
        """After editing the road by hand (adding, moving vehicles): adopt new objects, drop the cached state.

        A vehicle added with a size already set by :func:`envs.vehicles.set_size` keeps it; others get one drawn
        from ``vehicle_mix``.
        """
        self._simvis_adopt()
        self._simvis_tick += 1

    def _new_id(self) -> int:
        i = self._simvis_next_id
        self._simvis_next_id += 1
        return i

    def _simvis_size(self, v, at_reset: bool) -> None:
        if self._simvis_mix is None:
            set_class(v, "car", DEFAULT_HEIGHT)
            return
        for _ in range(_SIZE_RETRIES):
            cls, length, width, height = sample_sizes(self._simvis_mix, self._simvis_rng)
            set_size(v, length, width, height, cls)
            if not at_reset or not self._overlaps_lane_neighbour(v):
                return
        smallest = min(self._simvis_mix, key=lambda c: c.length[0])
        set_size(v, smallest.length[0], smallest.width[0], smallest.height[0], smallest.name)

    def _overlaps_lane_neighbour(self, v, margin: float = 1.0) -> bool:
        s = v.lane.local_coordinates(v.position)[0]
        for o in self.road.vehicles:
            if o is v or o.lane_index != v.lane_index:
                continue
            so = o.lane.local_coordinates(o.position)[0]
            if abs(so - s) < 0.5 * (o.LENGTH + v.LENGTH) + margin:
                return True
        return False

    # ---------------------------------------------------------------- visibility
    def simvis_state(self) -> SimvisState:
        """The scene, true visibility and perception answer of the current step (computed once per step)."""
        if self._simvis_cache is not None and self._simvis_cache.tick == self._simvis_tick:
            return self._simvis_cache
        self._simvis_cache = build_state(
            self,
            tick=self._simvis_tick,
            perception_config=self._simvis_perception_config,
            rng=self._perception_rng,
            memory=self._perception_memory,
            time=self._simvis_steps / float(self.config["policy_frequency"]),
        )
        return self._simvis_cache

    def road_visibility(self):
        """The road visibility of the current step (:class:`envs.road_visibility.RoadVisibility`): for each lane
        within range, where a road user could stand unseen. Computed on demand (once per step) whatever the
        ``road_visibility`` key."""
        from .road_visibility import env_road_visibility

        return env_road_visibility(self)

    # ---------------------------------------------------------------- episode outcome
    def road_user_speed_bound(self) -> float | None:
        """The highest speed [m/s] a road user other than the ego can drive in this env's config: a scenario
        fact (what the scenario spawns: its speed ranges, not the episode's draws), which planners may read.
        None where the env knows no bound below its lanes' speed limits (highway-env's IDM clips its target
        speed to the lane's limit, so the limit bounds every IDM vehicle once it has settled). Scenario envs that
        draw their traffic's speeds override it."""
        return None

    def ego_arrived(self) -> bool:
        """Whether the ego has reached the scenario's goal (never in a scenario without one); crashed or not."""
        return False

    # ---------------------------------------------------------------- info
    def _info(self, obs, action=None) -> dict:
        info = super()._info(obs, action)
        crashed = bool(self.vehicle.crashed)
        info["arrived"] = bool(not crashed and self.ego_arrived())
        info["outcome"] = outcome(crashed, info["arrived"], bool(self._is_truncated()))
        st = self.simvis_state()
        info["vehicles"] = VehicleTable.from_state(self, st, getattr(self.observation_type, "last_row_index", {}))
        ego = self.vehicle
        info["ego"] = {
            "lane_index": ego.lane_index,
            "lane": ego.lane_index[2] if ego.lane_index else -1,
            "speed": float(ego.speed),
            "position": np.array(ego.position, dtype=np.float64),
            "heading": float(ego.heading),
        }
        partner, was_hidden = self._simvis_collision
        # scalars, not 0-or-1-long arrays: gymnasium's vector envs stack info entries of one shape only
        info["collision_id"] = partner  # simvis id of the object the ego hit in this step, -1 if none
        info["collision_hidden"] = was_hidden  # whether it was not listed in the observation the policy acted on
        if self.config["road_visibility"]:
            info["road_visibility"] = self.road_visibility()
        return info

    def _crashed_now(self) -> set:
        return {id(o) for o in list(self.road.vehicles) + list(self.road.objects) if getattr(o, "crashed", False)}

    def _find_collision(self, crashed_before: set) -> None:
        """After a step in which the ego crashed: its partner is the nearest object that crashed in that step."""
        ego = self.vehicle
        self._simvis_collision = (-1, False)
        if not ego.crashed or id(ego) in crashed_before:
            return
        new = [
            o
            for o in list(self.road.vehicles) + list(self.road.objects)
            if o is not ego and getattr(o, "crashed", False) and id(o) not in crashed_before
        ]
        if not new:
            return
        ego_poly = Polygon(ego.polygon())
        partner = min(new, key=lambda o: ego_poly.distance(Polygon(o.polygon())))
        pid = int(simvis_id(partner, -1))
        self._simvis_collision = (pid, pid not in self._listed_before)

    def _clear_crashed(self) -> None:
        """Remove the other vehicles that crashed without the ego at least ``clear_crashed_after`` s ago.

        A crashed highway-env vehicle brakes to a stop and never moves again; at the junction two NPCs that crashed
        into each other blocked the ego until the horizon. Crash times are taken at the end of the
        policy step in which a vehicle is first seen crashed, so removal is deterministic (``reset(seed=)``
        reproduces it) and only ``road.vehicles`` changes: the remaining vehicles keep their ``simvis_id``. Once a
        controlled vehicle has crashed nothing is removed, so the ego's partner stays on the road and the ego's
        collision is found and attributed as without this rule.
        """
        delay = self.config["clear_crashed_after"]
        if delay is None or any(c.crashed for c in self.controlled_vehicles):
            return
        now = self._simvis_steps / float(self.config["policy_frequency"])
        gone = []
        for v in self.road.vehicles:
            if not v.crashed or v is self.vehicle or v in self.controlled_vehicles:
                continue
            # keyed on the vehicle itself: a vehicle spawned this step has no simvis_id yet, and id(v) is
            # reused by CPython once a vehicle is freed
            since = self._crash_times.setdefault(v, now)
            if now - since >= float(delay) - 1e-9:
                gone.append(v)
        if gone:
            # in place: whoever holds the road's list sees the same list
            self.road.vehicles[:] = [v for v in self.road.vehicles if all(v is not g for g in gone)]
            for g in gone:  # no reference kept to a vehicle that left the road
                del self._crash_times[g]
            self._simvis_tick += 1

    # ---------------------------------------------------------------- render
    def render(self):
        if self.render_mode is not None and self.viewer is None:
            from .render import SimvisViewer

            self.viewer = SimvisViewer(self)
        return super().render()


class SimvisHighwayEnv(SimvisEnvMixin, HighwayEnv):
    """highway-env's ``highway-v0`` with 3D vehicles, visibility and occlusion-aware perception."""

    SIMVIS_KIND = "highway"
    SCENARIO = ScenarioFacts(has_goal=False, has_junction=False)


class SimvisHighwayEnvFast(SimvisEnvMixin, HighwayEnvFast):
    """highway-env's ``highway-fast-v0`` (no collisions between non-ego vehicles) with simvis's additions."""

    SIMVIS_KIND = "highway"
    SCENARIO = ScenarioFacts(has_goal=False, has_junction=False)


#: x [m] past which highway-env's merge ends its episode: the access ramp has been passed (its ``_is_terminated``).
MERGE_EXIT_X = 370.0
#: Seconds after which ``simvis/merge-v0`` truncates (highway-env's merge has no ``duration`` and never does).
MERGE_DURATION = 60


class SimvisMergeEnv(SimvisEnvMixin, MergeEnv):
    """highway-env's ``merge-v0`` with simvis's additions; it arrives past the ramp (x > 370 m, where highway-env
    ends the episode) and truncates after ``duration`` s (60: highway-env's merge never truncates, an ego that
    stops would drive forever)."""

    SIMVIS_KIND = "merge"
    #: the ego drives on main lane 1; the merging traffic comes down the ramp into the acceleration lane
    SCENARIO = ScenarioFacts(has_goal=True, has_junction=False,
                             conflict_lanes=(("j", "k", 0), ("k", "b", 0), ("b", "c", 2)))

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg["duration"] = MERGE_DURATION
        return cfg

    def ego_arrived(self) -> bool:
        return bool(self.vehicle.position[0] > MERGE_EXIT_X)

    def _is_truncated(self) -> bool:
        return self.time >= self.config["duration"]


#: What highway-env's intersection writes on the *class* of the other vehicles (for the whole process).
INTERSECTION_IDM = {"DISTANCE_WANTED": 7.0, "COMFORT_ACC_MAX": 6.0, "COMFORT_ACC_MIN": -3.0}
_MISSING = object()


class SimvisIntersectionEnv(SimvisEnvMixin, IntersectionEnv):
    """highway-env's ``intersection-v0`` with simvis's additions and corner buildings by default.

    highway-env's ``_make_vehicles`` sets ``DISTANCE_WANTED``, ``COMFORT_ACC_MAX`` and ``COMFORT_ACC_MIN`` on the
    other vehicles' *class*, changing every later env of the process. Here the class attributes are restored
    right after, and each intersection vehicle carries the same values as *instance* attributes instead.
    """

    SIMVIS_KIND = "intersection"
    SCENARIO = ScenarioFacts(
        has_goal=True, has_junction=True, target_speeds=JUNCTION_TARGET_SPEEDS,
        conflict_lanes=(("o1", "ir1", 0), ("o2", "ir2", 0), ("o3", "ir3", 0)), approach_nodes=("o", "ir"),
    )

    def ego_arrived(self) -> bool:
        return bool(self.has_arrived(self.vehicle))

    def _make_vehicles(self, n_vehicles: int = 10) -> None:
        cls = utils.class_from_path(self.config["other_vehicles_type"])
        saved = {k: cls.__dict__.get(k, _MISSING) for k in INTERSECTION_IDM}
        try:
            super()._make_vehicles(n_vehicles)
        finally:
            for k, v in saved.items():
                if v is _MISSING:
                    if k in cls.__dict__:
                        delattr(cls, k)
                else:
                    setattr(cls, k, v)

    def _spawn_vehicle(self, *args, **kwargs):
        vehicle = super()._spawn_vehicle(*args, **kwargs)
        if vehicle is not None:
            if isinstance(vehicle, IDMVehicle):
                for k, v in INTERSECTION_IDM.items():
                    setattr(vehicle, k, v)
            if self._simvis_rng is not None:
                self._simvis_adopt()
        return vehicle
