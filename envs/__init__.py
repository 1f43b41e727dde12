"""simvis envs: highway-env traffic as 3D boxes, visibility as an observation feature, occlusion-aware perception.

``import envs`` registers with gymnasium (docs/envs.md has every config key and its default):

* ``simvis/highway-v0``      -- highway-env's ``highway-v0``
* ``simvis/highway-fast-v0`` -- highway-env's ``highway-fast-v0``
* ``simvis/merge-v0``        -- highway-env's ``merge-v0``
* ``simvis/intersection-v0`` -- highway-env's ``intersection-v0`` (corner buildings on by default)

Every id registers the ``TimeLimit`` of its default ``duration``; every env sets ``info["outcome"]`` and
``info["arrived"]`` and carries its scenario facts (:mod:`envs.episode`); :func:`make` builds an env whose time
limit follows its configured ``duration``.

Public helpers: :func:`scene_boxes` (the scene as simvis boxes in the ego frame), :func:`sensor_origin`,
:func:`perceived_objects`, :func:`register_perception` (plug in a perception mode).
"""

from __future__ import annotations

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-env's own ids, needed by gymnasium 1.x)

from simvis.packages import warn_if_shadowed

from . import calibrated  # noqa: F401  (registers perception="calibrated")
from .config import VISIBILITY_COLUMNS, visibility_column
from .episode import (
    HIGHWAY_TARGET_SPEEDS,
    OUTCOMES,
    ScenarioFacts,
    default_episode_steps,
    episode_steps,
    make,
    scenario_facts,
)
from .perception import (
    Perception,
    PerceptionContext,
    available_perceptions,
    register_perception,
    unregister_perception,
)
from .scenarios import SCENARIO_IDS
from .scene import Scene, scene_boxes, scene_objects, sensor_origin, world_to_ego

ENV_IDS = {
    "simvis/highway-v0": "envs.core:SimvisHighwayEnv",
    "simvis/highway-fast-v0": "envs.core:SimvisHighwayEnvFast",
    "simvis/merge-v0": "envs.core:SimvisMergeEnv",
    "simvis/intersection-v0": "envs.core:SimvisIntersectionEnv",
    **SCENARIO_IDS,
}

#: The bare highway-env id each simvis id wraps.
BARE_IDS = {
    "simvis/highway-v0": "highway-v0",
    "simvis/highway-fast-v0": "highway-fast-v0",
    "simvis/merge-v0": "merge-v0",
    "simvis/intersection-v0": "intersection-v0",
}


def perceived_objects(env) -> list:
    """The highway-env road objects the ego's perception mode lists this step (for planners that drive on
    highway-env vehicle objects, e.g. an IDM/MOBIL ego restricted to what it can see)."""
    st = env.unwrapped.simvis_state()
    return [o for o, listed in zip(st.objects, st.listed) if listed]


def _register() -> None:
    """Register every simvis id with the ``TimeLimit`` of its default ``duration`` (docs/envs.md "Episodes")."""
    from gymnasium.envs.registration import WrapperSpec, load_env_creator

    check = (WrapperSpec("DurationCheck", "envs.episode:DurationCheck", {}),)
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gym.registry:
            steps = default_episode_steps(load_env_creator(entry_point))
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=steps, additional_wrappers=check)


warn_if_shadowed("agents")  # simvis registers its ids: a user's own agents/ hiding simvis's is said here, in one line
_register()

__all__ = [
    "BARE_IDS",
    "ENV_IDS",
    "HIGHWAY_TARGET_SPEEDS",
    "OUTCOMES",
    "ScenarioFacts",
    "default_episode_steps",
    "episode_steps",
    "make",
    "scenario_facts",
    "Perception",
    "PerceptionContext",
    "Scene",
    "available_perceptions",
    "perceived_objects",
    "register_perception",
    "scene_boxes",
    "scene_objects",
    "unregister_perception",
    "sensor_origin",
    "VISIBILITY_COLUMNS",
    "visibility_column",
    "world_to_ego",
]
