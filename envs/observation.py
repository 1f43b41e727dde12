"""highway-env's Kinematics observation, filtered by a perception mode, with an optional visibility column.

Rows are exactly highway-env's (ego first, then the nearest objects within ``PERCEPTION_DISTANCE`` sorted by
lane distance, normalised and clipped the same way) except that objects the perception mode does not list are
skipped (the next listed one moves up), and:

* ``vehicles_count=1`` gives the ego row only (highway-env returns every vehicle there);
* road obstacles' missing columns (``heading``, ``long_off``, ...) are the obstacle's heading and 0, not NaN;
* three extra features may be listed in ``features``: ``length``, ``width``, ``height`` (metres, not normalised
  unless given a ``features_range``).

With ``visibility_feature`` ``"on"`` or ``"constant"`` the last column is ``visibility``: 1 for the ego row, the
perceived visibility (``"on"``) or 1 (``"constant"``) for listed objects, 0 on padding rows (which are all zeros, as
in highway-env); ``"off"``: no column (:data:`envs.config.VISIBILITY_COLUMNS`).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from highway_env import utils
from highway_env.envs.common.observation import KinematicObservation
from highway_env.road.lane import AbstractLane
from highway_env.vehicle.kinematics import Vehicle

from .config import visibility_column
from .scene import object_height
from .vehicles import simvis_id

#: The keys of highway-env's ``Vehicle.to_dict``, grouped by the property each group is read from.
_POSITION_KEYS = frozenset({"x", "y"})
_VELOCITY_KEYS = frozenset({"vx", "vy"})
_DIRECTION_KEYS = frozenset({"cos_h", "sin_h"})
_DESTINATION_KEYS = frozenset({"cos_d", "sin_d"})
_OFFSET_KEYS = frozenset({"long_off", "lat_off", "ang_off"})
_VEHICLE_DICT_KEYS = frozenset({"presence", "heading"}) | _POSITION_KEYS | _VELOCITY_KEYS | _DIRECTION_KEYS | (
    _DESTINATION_KEYS | _OFFSET_KEYS
)


def _key(obj) -> int:
    return simvis_id(obj, id(obj))


class SimvisKinematicObservation(KinematicObservation):
    """Kinematics rows of the listed objects plus an optional last column ``visibility``."""

    def __init__(self, env, visibility_feature: str = "on", flatten: bool = False, **kwargs) -> None:
        super().__init__(env, **kwargs)
        #: ``"on"``, ``"off"`` or ``"constant"`` (:data:`envs.config.VISIBILITY_COLUMNS`).
        self.visibility_feature = visibility_column(visibility_feature)
        #: Objects of the last observation's rows 1.. (after the ego), in row order.
        self.last_rows: list = []
        #: ``simvis_id -> row`` of the last observation (rows 1..; the ego is row 0).
        self.last_row_index: dict = {}

    @property
    def n_columns(self) -> int:
        return len(self.features) + (0 if self.visibility_feature == "off" else 1)

    def space(self) -> spaces.Space:
        shape = (self.vehicles_count, self.n_columns)
        low = np.full(shape, -np.inf, dtype=np.float32)
        high = np.full(shape, np.inf, dtype=np.float32)
        if self.visibility_feature != "off":
            low[:, -1], high[:, -1] = 0.0, 1.0
        return spaces.Box(low=low, high=high, shape=shape, dtype=np.float32)

    def _default_ranges(self) -> dict:
        side_lanes = self.env.road.network.all_side_lanes(self.observer_vehicle.lane_index)
        return {
            "x": [-5.0 * Vehicle.MAX_SPEED, 5.0 * Vehicle.MAX_SPEED],
            "y": [-AbstractLane.DEFAULT_WIDTH * len(side_lanes), AbstractLane.DEFAULT_WIDTH * len(side_lanes)],
            "vx": [-2 * Vehicle.MAX_SPEED, 2 * Vehicle.MAX_SPEED],
            "vy": [-2 * Vehicle.MAX_SPEED, 2 * Vehicle.MAX_SPEED],
        }

    def _feature_dict(self, obj, origin=None, observe_intentions: bool = True) -> dict:
        """highway-env's ``obj.to_dict(origin, observe_intentions)``, the entries the observed features read.

        For highway-env's own ``Vehicle.to_dict`` (on ``obj`` and ``origin``) the entries are read from the same
        properties and combined with the same arithmetic (``x - origin.x``, ...), so each value is bitwise
        to_dict's; entries no feature reads (``destination_direction``, ``lane_offset``, the origin's whole dict
        per row) are not computed. Any other ``to_dict`` (road obstacles, overrides) is called as it is.
        tests/test_fast_traffic_observation.py checks both paths give the same observations.
        """
        if type(obj).to_dict is not Vehicle.to_dict or (
            origin is not None and type(origin).to_dict is not Vehicle.to_dict
        ):
            return obj.to_dict(origin, observe_intentions=observe_intentions)
        wanted = self._vehicle_feature_keys
        d: dict = {}
        if "presence" in wanted:
            d["presence"] = 1
        if wanted & _POSITION_KEYS:
            d["x"], d["y"] = obj.position[0], obj.position[1]
        if wanted & _VELOCITY_KEYS:
            v = obj.velocity
            d["vx"], d["vy"] = v[0], v[1]
        if "heading" in wanted:
            d["heading"] = obj.heading
        if wanted & _DIRECTION_KEYS:
            u = obj.direction
            d["cos_h"], d["sin_h"] = u[0], u[1]
        if wanted & _DESTINATION_KEYS:
            if observe_intentions:
                u = obj.destination_direction
                d["cos_d"], d["sin_d"] = u[0], u[1]
            else:
                d["cos_d"] = d["sin_d"] = 0
        if wanted & _OFFSET_KEYS:
            off = obj.lane_offset
            d["long_off"], d["lat_off"], d["ang_off"] = off[0], off[1], off[2]
        if origin is not None:  # highway-env: d[key] -= origin_vehicle.to_dict()[key] for x, y, vx, vy
            if "x" in d:
                d["x"] -= origin.position[0]
                d["y"] -= origin.position[1]
            if "vx" in d:
                v = origin.velocity
                d["vx"] -= v[0]
                d["vy"] -= v[1]
        return d

    @property
    def _vehicle_feature_keys(self) -> frozenset:
        return frozenset(self.features) & _VEHICLE_DICT_KEYS

    def _perceived_dict(self, state, obj, origin, r: int | None = None) -> dict:
        """highway-env's feature dict of ``obj``, with the pose and motion perception reports for it (``r``: its
        state row, looked up when not given)."""
        d = self._feature_dict(obj, origin, self.observe_intentions)
        if r is None:
            r = state.row(obj)
        if state.identity or r < 0:
            return d
        x, y = state.perceived_position_world[r]
        vx, vy = state.perceived_velocity_world[r]
        h = float(state.perceived_heading_world[r])
        if origin is not None:
            x, y = x - origin.position[0], y - origin.position[1]
            vx, vy = vx - origin.velocity[0], vy - origin.velocity[1]
        d.update(x=x, y=y, vx=vx, vy=vy, heading=h, cos_h=np.cos(h), sin_h=np.sin(h))
        return d

    def _row(self, obj, d: dict, state=None, r: int | None = None) -> list[float]:
        if state is None or state.identity:
            r = -1
        elif r is None:
            r = state.row(obj)
        out = []
        for f in self.features:
            if f in d:
                out.append(float(d[f]))
            elif f == "height":
                out.append(object_height(obj) if r < 0 else float(state.perceived_boxes[r, 5]))
            elif f in ("length", "width"):
                if r >= 0:
                    out.append(float(state.perceived_boxes[r, 3 if f == "length" else 4]))
                else:
                    out.append(float(obj.LENGTH if f == "length" else obj.WIDTH))
            elif f == "heading":
                out.append(float(obj.heading))
            else:
                out.append(0.0)
        return out

    def observe(self) -> np.ndarray:
        shape = (self.vehicles_count, self.n_columns)
        if not self.env.road:
            return np.zeros(shape, dtype=np.float32)
        state = self.env.simvis_state()
        ego = self.observer_vehicle
        candidates = self.env.road.close_objects_to(
            ego,
            self.env.PERCEPTION_DISTANCE,
            count=None,
            see_behind=self.see_behind,
            sort=self.order == "sorted",
            vehicles_only=not self.include_obstacles,
        )
        # each candidate's state row looked up once (state.is_listed / observed_visibility read it the same way)
        picked = [(o, r) for o, r in ((o, state.row(o)) for o in candidates) if r < 0 or state.listed[r]]
        picked = picked[: self.vehicles_count - 1]
        rows = [o for o, _ in picked]
        self.last_rows = rows
        origin = ego if not self.absolute else None
        data = [self._row(ego, self._feature_dict(ego))]
        data += [self._row(o, self._perceived_dict(state, o, origin, r), state, r) for o, r in picked]
        feats = np.array(data, dtype=np.float64)
        if self.normalize:
            if not self.features_range:
                self.features_range = self._default_ranges()
            for feature, f_range in self.features_range.items():
                if feature in self.features:
                    j = self.features.index(feature)
                    feats[:, j] = utils.lmap(feats[:, j], [f_range[0], f_range[1]], [-1, 1])
                    if self.clip:
                        feats[:, j] = np.clip(feats[:, j], -1, 1)
        obs = np.zeros(shape, dtype=np.float64)
        obs[: len(data), : len(self.features)] = feats
        if self.visibility_feature != "off":
            obs[0, -1] = 1.0
            if self.visibility_feature == "on":
                obs[1 : len(data), -1] = [1.0 if r < 0 else float(state.perceived[r]) for _, r in picked]
            else:
                obs[1 : len(data), -1] = 1.0
        if self.order == "shuffled":
            perm = np.arange(self.vehicles_count - 1)
            self.env.np_random.shuffle(perm)
            obs[1:] = obs[1:][perm]
            padded = rows + [None] * (self.vehicles_count - 1 - len(rows))
            self.last_rows = [padded[i] for i in perm if padded[i] is not None]
            self.last_row_index = {_key(padded[i]): k + 1 for k, i in enumerate(perm) if padded[i] is not None}
        else:
            self.last_row_index = {_key(o): k + 1 for k, o in enumerate(rows)}
        return obs.astype(np.float32)


#: Columns of the road-visibility observation, one row per lane of the road network.
ROAD_VISIBILITY_COLUMNS = ("present", "distance", "hidden_downstream", "hidden_upstream")


class RoadVisibilityObservation:
    """The Kinematics observation and road visibility, as a Dict ``{"kinematics", "road_visibility"}``.

    ``road_visibility`` is ``(road_visibility_lanes, 4)`` float32 in [0, 1], one row per lane of the road network
    in the network's own (fixed) order, columns :data:`ROAD_VISIBILITY_COLUMNS`, distances over
    ``perception_range`` and clipped to 1:

    * ``present``: 1 for a lane with probes within range;
    * ``distance``: from the ego to the lane's centre line (at the ego's projection on it, clamped to the lane);
    * ``hidden_downstream``: along the lane from the ego's projection to the nearest hidden stretch ahead in the
      lane's direction (0: the projection is hidden, 1: nothing hidden in range);
    * ``hidden_upstream``: the same against the lane's direction: where traffic toward the ego's projection
      (a conflict point when the lane crosses the ego's path) could come from unseen.

    A lane of the network beyond range is ``[0, 1, 0, 0]`` (hidden everywhere; ``[0, 1, 1, 1]`` under
    ``road_visibility_constant``); rows past the network's lanes are 0. Other attributes are the Kinematics
    observation's (``features``, ``last_row_index``, ...).
    """

    def __init__(self, env, kinematics: SimvisKinematicObservation) -> None:
        self.env = env
        self.kinematics = kinematics

    def __getattr__(self, name: str):
        kinematics = self.__dict__.get("kinematics")
        if kinematics is None:  # mid-copy or mid-unpickle: nothing to delegate to yet
            raise AttributeError(name)
        return getattr(kinematics, name)

    @property
    def n_lanes(self) -> int:
        return int(self.env.config["road_visibility_lanes"])

    def space(self) -> spaces.Space:
        road = spaces.Box(0.0, 1.0, shape=(self.n_lanes, len(ROAD_VISIBILITY_COLUMNS)), dtype=np.float32)
        return spaces.Dict({"kinematics": self.kinematics.space(), "road_visibility": road})

    def observe(self) -> dict:
        kin = self.kinematics.observe()
        road = np.zeros((self.n_lanes, len(ROAD_VISIBILITY_COLUMNS)), dtype=np.float32)
        if self.env.road:
            road[:] = road_visibility_rows(self.env, self.n_lanes)
        return {"kinematics": kin, "road_visibility": road}


def road_visibility_rows(env, n_lanes: int) -> np.ndarray:
    """The ``road_visibility`` rows of :class:`RoadVisibilityObservation` for an env's current step, (n_lanes, 4).

    Raises
    ------
    ValueError
        The road network has more lanes than ``road_visibility_lanes``.
    """
    rv = env.road_visibility()
    cfg = env.config
    reach = float(cfg["perception_range"])
    network = env.road.network
    lanes = [((a, b, i), lane) for a, tos in network.graph.items() for b, ls in tos.items() for i, lane in enumerate(ls)]
    if len(lanes) > n_lanes:
        raise ValueError(f"config key 'road_visibility_lanes': the road network has {len(lanes)} lanes, more than "
                         f"{n_lanes} rows")
    out = np.zeros((n_lanes, len(ROAD_VISIBILITY_COLUMNS)))
    ego = np.asarray(env.vehicle.position, dtype=np.float64)
    far = 1.0 if rv.constant else 0.0
    for k, (index, lane) in enumerate(lanes):
        lv = rv.lane(index)
        if lv is None:
            out[k] = (0.0, 1.0, far, far)
            continue
        s_e = float(np.clip(lane.local_coordinates(ego)[0], 0.0, lane.length))
        dist = float(np.hypot(*(ego - lane.position(s_e, 0.0))))
        down = up = reach
        for a, b in lv.stretches:
            if b > s_e:
                down = min(down, max(a - s_e, 0.0))
            if a < s_e:
                up = min(up, max(s_e - b, 0.0))
        out[k] = (1.0, dist / reach, down / reach, up / reach)
    return np.clip(out, 0.0, 1.0)
