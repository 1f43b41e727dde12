"""The highway-env scene as 3D boxes in the ego frame of simvis.

Frames. highway-env's world frame has ``x`` along the road and ``y`` pointing to the *right* of the traffic
(down on its screen: lane index grows to the right), headings turning from ``+x`` towards ``+y``. simvis's ego
frame (``simvis.boxes``) is right-handed: origin on the ground under the sensor, ``x`` along the ego heading,
``y`` to the ego's *left*, ``z`` up. So lateral coordinates and headings change sign on the way in: a vehicle
one lane to the right of the ego (lane index + 1) has ``y < 0``. The sensor sits at ``(0, 0, sensor_height)``
above the ego's centre.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from highway_env.vehicle.objects import Obstacle

from simvis.boxes import wrap_angle

from .vehicles import DEFAULT_HEIGHT, OBSTACLE_HEIGHT, simvis_class, simvis_height, simvis_id

#: Class name of highway-env's road obstacles (``road.objects`` that are solid).
OBSTACLE_CLASS = "obstacle"


class Scene(NamedTuple):
    """The scene seen from the ego, ego excluded. Unpacks as ``boxes, ids, classes, occluders = scene``.

    Attributes:
        boxes: (N, 7) float64, rows ``[x, y, z, dx, dy, dz, heading]`` in the ego frame (metres, radians):
            every other vehicle on the road, then highway-env's solid road obstacles.
        ids: (N,) int64, ids stable over an episode (the ego is 0, others count up in order of appearance).
        classes: (N,) str, the vehicle class (``car``, ``truck``, ``motorcycle``, ..., ``obstacle``).
        occluders: (M, 7) float64, static occluders (buildings, parked trucks) in the ego frame: they block sight
            but are not tracked objects.
    """

    boxes: np.ndarray
    ids: np.ndarray
    classes: np.ndarray
    occluders: np.ndarray


def scene_objects(env) -> list:
    """The road objects described by :func:`scene_boxes`, in its row order (vehicles, then solid obstacles)."""
    env = env.unwrapped
    ego = env.vehicle
    objs = [v for v in env.road.vehicles if v is not ego]
    objs += [o for o in env.road.objects if isinstance(o, Obstacle) and o.solid]
    return objs


def world_to_ego(env, xy: np.ndarray, heading: np.ndarray | None = None):
    """World (highway-env) positions (K, 2) and headings (K,) into the ego frame: (K, 2) and (K,)."""
    ego = env.unwrapped.vehicle
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    d = np.asarray(xy, dtype=np.float64).reshape(-1, 2) - ego.position
    out = np.stack([c * d[:, 0] + s * d[:, 1], -(-s * d[:, 0] + c * d[:, 1])], axis=1)
    if heading is None:
        return out
    return out, wrap_angle(ego.heading - np.asarray(heading, dtype=np.float64))


def _boxes_of(env, objs: list) -> np.ndarray:
    n = len(objs)
    boxes = np.zeros((n, 7))
    if n == 0:
        return boxes
    pos = np.array([o.position for o in objs], dtype=np.float64)
    head = np.array([o.heading for o in objs], dtype=np.float64)
    xy, h = world_to_ego(env, pos, head)
    boxes[:, :2] = xy
    boxes[:, 3] = [o.LENGTH for o in objs]
    boxes[:, 4] = [o.WIDTH for o in objs]
    boxes[:, 5] = [object_height(o) for o in objs]
    boxes[:, 2] = boxes[:, 5] / 2
    boxes[:, 6] = h
    return boxes


def object_height(o) -> float:
    """Height of a road object in metres: its simvis height (:func:`envs.vehicles.simvis_height`), else 1 m for
    obstacles, 1.5 m for vehicles."""
    h = simvis_height(o)
    if h is not None:
        return h
    return OBSTACLE_HEIGHT if isinstance(o, Obstacle) else DEFAULT_HEIGHT


def _class(o) -> str:
    c = simvis_class(o)
    if c is not None:
        return c
    return OBSTACLE_CLASS if isinstance(o, Obstacle) else "car"


def occluders_to_ego(env, world: np.ndarray) -> np.ndarray:
    """Static occluder boxes from the world frame (highway-env's y and heading) into the ego frame, (M, 7)."""
    out = np.array(world, dtype=np.float64).reshape(-1, 7)
    if len(out):
        xy, h = world_to_ego(env, out[:, :2], out[:, 6])
        out[:, :2] = xy
        out[:, 6] = h
    return out


def scene_boxes(env, objects: list | None = None) -> Scene:
    """The scene around the ego of a (possibly wrapped) highway-env env as simvis boxes, ego excluded.

    Works on simvis envs (real sizes, classes, occluders) and on bare highway-env envs (5 x 2 x 1.5 m cars,
    ids = index in ``road.vehicles``, no occluders). Rows follow :func:`scene_objects` (or ``objects`` if given).
    """
    u = env.unwrapped
    objs = scene_objects(u) if objects is None else objects
    boxes = _boxes_of(u, objs)
    ids = np.array(
        [simvis_id(o, i + 1) for i, o in enumerate(objs)], dtype=np.int64
    )
    classes = np.array([_class(o) for o in objs], dtype=object).astype(str) if objs else np.zeros(0, dtype=str)
    occ = occluders_to_ego(u, getattr(u, "static_occluders", np.zeros((0, 7))))
    return Scene(boxes, ids, classes, occ)


def sensor_origin(env) -> np.ndarray:
    """The sensor position in the ego frame, ``(0, 0, sensor_height)`` (metres); 1.8 m on bare envs."""
    return np.array([0.0, 0.0, float(env.unwrapped.config.get("sensor_height", 1.8))])


def ego_to_world(env, xy: np.ndarray, heading: np.ndarray | None = None):
    """The inverse of :func:`world_to_ego`: ego-frame positions (K, 2) and headings (K,) into the world frame."""
    ego = env.unwrapped.vehicle
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    # world_to_ego is d -> (R(-h) d) with y flipped; undo the flip, then rotate by +h
    ex, ey = p[:, 0], -p[:, 1]
    out = np.stack([c * ex - s * ey, s * ex + c * ey], axis=1) + ego.position
    if heading is None:
        return out
    return out, wrap_angle(ego.heading - np.asarray(heading, dtype=np.float64))


def velocity_to_ego(env, velocity: np.ndarray) -> np.ndarray:
    """World-frame velocities (K, 2) into the ego frame (rotation and the y flip, no translation)."""
    ego = env.unwrapped.vehicle
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    v = np.asarray(velocity, dtype=np.float64).reshape(-1, 2)
    return np.stack([c * v[:, 0] + s * v[:, 1], s * v[:, 0] - c * v[:, 1]], axis=1)


def velocity_to_world(env, velocity: np.ndarray) -> np.ndarray:
    """Ego-frame velocities (K, 2) into the world frame (the inverse of :func:`velocity_to_ego`)."""
    ego = env.unwrapped.vehicle
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    v = np.asarray(velocity, dtype=np.float64).reshape(-1, 2)
    return np.stack([c * v[:, 0] + s * v[:, 1], s * v[:, 0] - c * v[:, 1]], axis=1)
