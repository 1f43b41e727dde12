"""The simvis envs: highway-env's highway, highway-fast, merge and intersection with 3D boxes and visibility.

Everything simvis adds lives in :class:`SimvisEnvMixin`, put in front of highway-env's env classes. Per step:
``_simulate`` runs highway-env, then the first of observe / info / render computes the scene
(:func:`envs.scene.scene_boxes`), the true visibility of every object within ``perception_range`` from the
sensor (``simvis.visibility``, with the static occluders), and the perception mode's answer; all three use that
one cached state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env import utils
from highway_env.envs.common.action import action_factory
from highway_env.envs.highway_env import HighwayEnv, HighwayEnvFast
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.merge_env import MergeEnv
from highway_env.vehicle.behavior import IDMVehicle
from shapely.geometry import Polygon

import simvis
from simvis.boxes import points_in_boxes, validate_boxes

from .config import check_simvis, parse_occluder_spec, simvis_defaults, validate_update
from .observation import SimvisKinematicObservation
from .occluders import build_occluders
from .perception import PerceptionContext, resolve_perception_config, run_perception
from .scene import Scene, scene_boxes, scene_objects, sensor_origin
from .vehicles import DEFAULT_HEIGHT, parse_vehicle_mix, sample_sizes, set_size

#: Salt mixed into the reset seed for simvis's own random numbers (vehicle sizes, parked trucks), so that
#: highway-env's traffic RNG (``env.np_random``) is never touched: same seed, same traffic as bare highway-env.
_SEED_SALT = 0x51A5

#: Re-draws of a new vehicle's size when it would overlap a neighbour on its lane at reset.
_SIZE_RETRIES = 10


@dataclass
class SimvisState:
    """The per-step scene, visibility and perception answer (shared by observe, info and render)."""

    tick: int
    scene: Scene
    objects: list
    index: dict  # id(object) -> row
    visibility: np.ndarray  # (N,) true visibility (0 beyond range)
    in_range: np.ndarray  # (N,) bool
    listed: np.ndarray  # (N,) bool
    perceived: np.ndarray  # (N,) visibility reported in the observation

    def row(self, obj) -> int:
        return self.index.get(id(obj), -1)

    def is_listed(self, obj) -> bool:
        r = self.index.get(id(obj))
        return True if r is None else bool(self.listed[r])  # not a scene object (landmark): highway-env's

    def observed_visibility(self, obj) -> float:
        r = self.index.get(id(obj))
        return 1.0 if r is None else float(self.perceived[r])


class SimvisEnvMixin:
    """Adds 3D vehicles, occluders, visibility, perception, rich info and visibility rendering to an env."""

    SIMVIS_KIND = "highway"

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        self._simvis_rng = None
        self._simvis_next_id = 1
        self._simvis_tick = 0
        self._simvis_cache: SimvisState | None = None
        self._simvis_hidden_ids: set = set()
        self._simvis_collision = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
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

    # deprecated spelling of ``static_occluders`` (kept until every caller has moved)
    simvis_occluders_world = static_occluders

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
        super().configure(update)
        check_simvis(self.config)
        self._simvis_mix = parse_vehicle_mix(self.config["vehicle_mix"])
        self._simvis_occluder_spec = parse_occluder_spec(self.config, self.SIMVIS_KIND)
        self._simvis_perception_config = resolve_perception_config(
            self.config["perception"], self.config["perception_config"]
        )

    def define_spaces(self) -> None:
        obs_cfg = dict(self.config["observation"])
        if obs_cfg.get("type") != "Kinematics":
            return super().define_spaces()
        obs_cfg.pop("type")
        self.observation_type = SimvisKinematicObservation(
            self, visibility_feature=self.config["visibility_feature"], **obs_cfg
        )
        self.action_type = action_factory(self, self.config["action"])
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()

    # ---------------------------------------------------------------- episode
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._simvis_rng = np.random.default_rng(np.random.SeedSequence([int(seed), _SEED_SALT]))
        elif self._simvis_rng is None:
            self._simvis_rng = np.random.default_rng()
        self._simvis_next_id = 1
        self._simvis_hidden_ids = set()
        self._simvis_collision = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
        return super().reset(seed=seed, options=options)

    def _reset(self) -> None:
        super()._reset()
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
        crashed_before = self._crashed_now()
        super()._simulate(action)
        self._simvis_tick += 1
        self._find_collision(crashed_before)

    def _simvis_adopt(self, at_reset: bool = False) -> None:
        """Give every new road object an id, a class and a 3D size (ego: 5 x 2 x 1.5 m 'car', id 0)."""
        ego = self.vehicle
        for v in self.road.vehicles:
            if hasattr(v, "simvis_id"):
                continue
            if v is ego or v in self.controlled_vehicles:
                v.simvis_id = 0 if v is ego else self._new_id()
                v.simvis_class, v.simvis_height = "car", DEFAULT_HEIGHT
                continue
            v.simvis_id = self._new_id()
            if not hasattr(v, "simvis_class"):  # sized by hand (envs.vehicles.set_size): keep it
                self._simvis_size(v, at_reset)
        for o in self.road.objects:
            if not hasattr(o, "simvis_id"):
                o.simvis_id = self._new_id()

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
            v.simvis_class, v.simvis_height = "car", DEFAULT_HEIGHT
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
        objects = scene_objects(self)
        scene = scene_boxes(self, objects)
        n = len(objects)
        origin = sensor_origin(self)
        dist = np.hypot(scene.boxes[:, 0], scene.boxes[:, 1])
        in_range = dist <= self.config["perception_range"]
        vis = np.zeros(n)
        idx = np.flatnonzero(in_range)
        if len(idx):
            inside = points_in_boxes(origin[None], scene.boxes[idx])[:, 0]
            vis[idx[inside]] = 1.0  # touching the sensor (a crash): certainly sensed; left out of the scene
            sel = idx[~inside]
            occ = scene.occluders
            if len(occ):
                near = np.hypot(occ[:, 0], occ[:, 1]) - 0.5 * np.hypot(occ[:, 3], occ[:, 4])
                occ = occ[near <= self.config["perception_range"]]
                if len(occ):
                    occ = occ[~points_in_boxes(origin[None], occ)[:, 0]]
            if len(sel):
                vis[sel] = simvis.visibility(
                    scene.boxes[sel],
                    origin,
                    method=self.config["visibility_method"],
                    resolution_deg=self.config["visibility_resolution_deg"],
                    occluders=occ if len(occ) else None,
                )
        ctx = PerceptionContext(
            env=self,
            scene=scene,
            visibility=vis,
            in_range=in_range,
            origin=origin,
            min_visibility=float(self.config["min_visibility"]),
            config=self._simvis_perception_config,
        )
        listed, perceived = run_perception(self.config["perception"], ctx)
        self._simvis_cache = SimvisState(
            tick=self._simvis_tick,
            scene=scene,
            objects=objects,
            index={id(o): i for i, o in enumerate(objects)},
            visibility=vis,
            in_range=in_range,
            listed=listed,
            perceived=perceived,
        )
        return self._simvis_cache

    # ---------------------------------------------------------------- info
    def _info(self, obs, action=None) -> dict:
        info = super()._info(obs, action)
        st = self.simvis_state()
        rows = np.flatnonzero(st.in_range)
        objs = [st.objects[i] for i in rows]
        boxes = st.scene.boxes[rows]
        row_index = getattr(self.observation_type, "last_row_index", {})
        vel = np.array([o.velocity for o in objs]).reshape(-1, 2)
        c, s = np.cos(self.vehicle.heading), np.sin(self.vehicle.heading)
        hidden = ~st.listed[rows]
        info["vehicles"] = {
            "id": st.scene.ids[rows],
            "class": st.scene.classes[rows].astype(object),  # object dtype: gymnasium's checker compares it
            "visibility": st.visibility[rows],
            "hidden": hidden,
            "obs_row": np.array([row_index.get(id(o), -1) for o in objs], dtype=np.int64),
            "x": boxes[:, 0],
            "y": boxes[:, 1],
            "heading": boxes[:, 6],
            "vx": c * vel[:, 0] + s * vel[:, 1],
            "vy": -(-s * vel[:, 0] + c * vel[:, 1]),
            "speed": np.array([float(getattr(o, "speed", 0.0)) for o in objs]),
            "lane_index": [o.lane_index for o in objs],
            "lane": np.array([o.lane_index[2] if o.lane_index else -1 for o in objs], dtype=np.int64),
            "length": boxes[:, 3],
            "width": boxes[:, 4],
            "height": boxes[:, 5],
            "distance": np.hypot(boxes[:, 0], boxes[:, 1]),
        }
        ego = self.vehicle
        info["ego"] = {
            "lane_index": ego.lane_index,
            "lane": ego.lane_index[2] if ego.lane_index else -1,
            "speed": float(ego.speed),
            "position": np.array(ego.position, dtype=np.float64),
            "heading": float(ego.heading),
        }
        ids, was_hidden = self._simvis_collision
        info["collision_ids"] = ids  # (0,) or (1,): the object the ego hit in this step
        info["collision_hidden"] = was_hidden  # whether it was hidden from the previous observation
        self._simvis_hidden_ids = set(st.scene.ids[rows][hidden].tolist())
        return info

    def _crashed_now(self) -> set:
        return {id(o) for o in list(self.road.vehicles) + list(self.road.objects) if getattr(o, "crashed", False)}

    def _find_collision(self, crashed_before: set) -> None:
        """After a step in which the ego crashed: its partner is the nearest object that crashed in that step."""
        ego = self.vehicle
        self._simvis_collision = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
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
        pid = int(getattr(partner, "simvis_id", -1))
        self._simvis_collision = (
            np.array([pid], dtype=np.int64),
            np.array([pid in self._simvis_hidden_ids], dtype=bool),
        )

    # ---------------------------------------------------------------- render
    def render(self):
        if self.render_mode is not None and self.viewer is None:
            from .render import SimvisViewer

            self.viewer = SimvisViewer(self)
        return super().render()


class SimvisHighwayEnv(SimvisEnvMixin, HighwayEnv):
    """highway-env's ``highway-v0`` with 3D vehicles, visibility and occlusion-aware perception."""

    SIMVIS_KIND = "highway"


class SimvisHighwayEnvFast(SimvisEnvMixin, HighwayEnvFast):
    """highway-env's ``highway-fast-v0`` (no collisions between non-ego vehicles) with simvis's additions."""

    SIMVIS_KIND = "highway"


class SimvisMergeEnv(SimvisEnvMixin, MergeEnv):
    """highway-env's ``merge-v0`` with simvis's additions."""

    SIMVIS_KIND = "merge"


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
