"""The per-step state of a simvis env: scene -> true visibility -> perception, computed once per step.

:func:`build_state` is the whole pipeline; :class:`SimvisState` is what observation, ``info`` and rendering
read. Keeping it out of the env class means the env only decides *when* to build it (once per simulation tick)
and the pipeline can be read, tested and reused on its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import simvis

from .perception import PerceivedRows, PerceptionContext, run_perception
from .scene import (
    Scene,
    ego_to_world,
    scene_boxes,
    scene_objects,
    sensor_origin,
    velocity_to_ego,
    velocity_to_world,
)
from .vehicles import simvis_id


@dataclass(frozen=True)
class SimvisState:
    """The scene, true visibility and perception answer of one step (shared by observe, info and render).

    Attributes
    ----------
    tick
        The env's simulation tick this state belongs to.
    scene
        :class:`envs.scene.Scene` in the ego frame.
    objects
        The road objects of the scene's rows.
    index
        ``simvis_id -> row``.
    visibility
        (N,) true visibility (0 beyond range).
    in_range
        (N,) bool, nearest ground-plane point within ``perception_range``.
    listed
        (N,) bool, rows the perception mode lists.
    perceived
        (N,) the visibility the perception mode reports (the observation's column).
    perceived_boxes, perceived_velocity
        (N, 7) and (N, 2), the perceived boxes and velocities in the ego frame.
    perceived_position_world, perceived_velocity_world, perceived_heading_world
        The same in highway-env's world frame (what the Kinematics observation is built from).
    identity
        True when the perception mode reports true states (``oracle``, ``occluded``).
    """

    tick: int
    scene: Scene
    objects: list
    index: dict
    visibility: np.ndarray
    in_range: np.ndarray
    listed: np.ndarray
    perceived: np.ndarray
    perceived_boxes: np.ndarray
    perceived_velocity: np.ndarray
    perceived_position_world: np.ndarray
    perceived_velocity_world: np.ndarray
    perceived_heading_world: np.ndarray
    identity: bool

    def row(self, obj) -> int:
        """The row of a road object, -1 if it is not in the scene."""
        return self.index.get(simvis_id(obj), -1)

    def is_listed(self, obj) -> bool:
        """Whether perception lists ``obj``; objects outside the scene (landmarks) follow highway-env."""
        r = self.row(obj)
        return True if r < 0 else bool(self.listed[r])

    def observed_visibility(self, obj) -> float:
        """The visibility reported for ``obj`` (1 for objects outside the scene)."""
        r = self.row(obj)
        return 1.0 if r < 0 else float(self.perceived[r])

    def listed_ids(self) -> set:
        """simvis ids of the listed rows."""
        return set(self.scene.ids[self.listed].tolist())


def near_distance(boxes: np.ndarray) -> np.ndarray:
    """Ground-plane distance from the sensor axis to the nearest point of each box's bounding circle, metres.

    Culling by this, not by the centre, keeps a truck centred just past the range that can still hide a car
    inside it.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    return np.hypot(boxes[:, 0], boxes[:, 1]) - 0.5 * np.hypot(boxes[:, 3], boxes[:, 4])


def true_visibility(
    boxes: np.ndarray, occluders: np.ndarray, origin: np.ndarray, in_range: np.ndarray, config: dict
) -> np.ndarray:
    """True visibility of the in-range rows from the sensor; 0 for the others.

    A box that contains the sensor (the ego inside a crash partner) counts as certainly sensed, visibility 1,
    and blocks nothing (``simvis.visibility(contains_sensor="one")``, the core's one policy).
    """
    vis = np.zeros(len(boxes))
    idx = np.flatnonzero(in_range)
    if len(idx) == 0:
        return vis
    occ = occluders[near_distance(occluders) <= config["perception_range"]] if len(occluders) else occluders
    vis[idx] = simvis.visibility(
        boxes[idx],
        origin,
        method=config["visibility_method"],
        resolution_deg=config["visibility_resolution_deg"],
        occluders=occ if len(occ) else None,
        contains_sensor="one",
    )
    return vis


def build_state(
    env,
    *,
    tick: int,
    perception_config: dict,
    rng: np.random.Generator | None,
    memory: dict,
    time: float,
) -> SimvisState:
    """Scene, true visibility and the perception answer of the env's current step.

    Parameters
    ----------
    env
        An unwrapped simvis env.
    tick
        Its simulation tick (stored on the state, for caching).
    perception_config
        The perception mode's validated config.
    rng, memory, time
        The episode's perception generator, the mode's per-episode memory, seconds since reset.
    """
    cfg = env.config
    objects = scene_objects(env)
    scene = scene_boxes(env, objects)
    origin = sensor_origin(env)
    in_range = near_distance(scene.boxes) <= cfg["perception_range"]
    vis = true_visibility(scene.boxes, scene.occluders, origin, in_range, cfg)
    vel_world = np.array([o.velocity for o in objects], dtype=np.float64).reshape(-1, 2)
    ctx = PerceptionContext(
        env=env,
        scene=scene,
        visibility=vis,
        in_range=in_range,
        origin=origin,
        min_visibility=float(cfg["min_visibility"]),
        config=perception_config,
        velocity=velocity_to_ego(env, vel_world),
        time=float(time),
        dt=1.0 / float(cfg["policy_frequency"]),
        rng=rng,
        memory=memory,
    )
    rows: PerceivedRows = run_perception(cfg["perception"], ctx)
    if rows.identity:
        pos_w = np.array([o.position for o in objects], dtype=np.float64).reshape(-1, 2)
        head_w = np.array([o.heading for o in objects], dtype=np.float64)
        pvel_w = vel_world
    else:
        pos_w, head_w = ego_to_world(env, rows.boxes[:, :2], rows.boxes[:, 6])
        pvel_w = velocity_to_world(env, rows.velocity)
    return SimvisState(
        tick=tick,
        scene=scene,
        objects=objects,
        index={int(i): r for r, i in enumerate(scene.ids)},
        visibility=vis,
        in_range=in_range,
        listed=rows.listed,
        perceived=rows.visibility,
        perceived_boxes=rows.boxes,
        perceived_velocity=rows.velocity,
        perceived_position_world=pos_w,
        perceived_velocity_world=pvel_w,
        perceived_heading_world=head_w,
        identity=rows.identity,
    )
