"""Occlusion scenarios: envs in which what decides the outcome is hidden for part of the episode.

Each entry maps a gymnasium id to its entry point; ``envs/__init__.py`` registers them with the others.
docs/scenarios.md describes each scenario, its config keys and what is randomized.
"""

from __future__ import annotations

#: gymnasium id -> "module:Class" of the occlusion scenarios.
SCENARIO_IDS: dict[str, str] = {
    "simvis/cutout-v0": "envs.scenarios.cutout:SimvisCutOutEnv",
    "simvis/occluded-merge-v0": "envs.scenarios.merge:SimvisOccludedMergeEnv",
    "simvis/left-turn-v0": "envs.scenarios.left_turn:SimvisLeftTurnEnv",
    "simvis/intersection-fast-v0": "envs.scenarios.intersection_fast:SimvisIntersectionFastEnv",
}
