"""Occlusion scenarios: envs in which what decides the outcome is hidden for part of the episode.

Each entry maps a gymnasium id to its entry point; ``envs/__init__.py`` registers them with the others.
"""

from __future__ import annotations

#: gymnasium id -> "module:Class" of the occlusion scenarios.
SCENARIO_IDS: dict[str, str] = {}
