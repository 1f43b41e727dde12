"""The env of one study arm: its config (visibility column, perception, target speeds) and its construction.

Below both :mod:`agents.ppo` (training, learning curves) and :mod:`agents.study` (evaluation), so an arm's env is
built in one place. Scenario facts (junction or not, target speeds) come from the env (:mod:`envs.episode`), time
limits from its configured ``duration`` (:func:`envs.make`).
"""

from __future__ import annotations

import envs

#: The study's visibility-column arms: the envs' ``visibility_feature`` values (``envs.VISIBILITY_COLUMNS``), one
#: spelling in both layers.
VISIBILITY_MODES = envs.VISIBILITY_COLUMNS
#: The arms that add road visibility to the observation (``road_visibility_observation``, docs/envs.md "Road
#: visibility"): name -> (the visibility column's arm, ``road_visibility_constant``). The observation becomes a
#: Dict ``{"kinematics", "road_visibility"}``.
ROAD_VISIBILITY_ARMS = {"road": ("off", False), "both": ("on", False), "road-constant": ("off", True)}
#: Every visibility arm an env can be built for.
ARMS = (*VISIBILITY_MODES, *ROAD_VISIBILITY_ARMS)

__all__ = ["ARMS", "ROAD_VISIBILITY_ARMS", "VISIBILITY_MODES", "env_config", "has_junction", "make_env"]


def has_junction(env_id: str) -> bool:
    """Whether ``env_id`` has an intersection approach (the env's :class:`envs.ScenarioFacts`).

    >>> has_junction("simvis/left-turn-v0"), has_junction("simvis/cutout-v0")
    (True, False)
    """
    return envs.scenario_facts(env_id).has_junction


def env_config(env_id: str, visibility: str, perception: str, extra: dict | None = None) -> dict:
    """The env config of one study arm: ``visibility`` in :data:`ARMS` (the column's on / off / constant, or a
    road-visibility arm of :data:`ROAD_VISIBILITY_ARMS`), ``perception`` a mode name.

    A scenario without a junction drives with its facts' target speeds (``envs.HIGHWAY_TARGET_SPEEDS``); a
    junction keeps its own.

    Examples
    --------
    >>> env_config("simvis/intersection-v0", "constant", "calibrated")
    {'visibility_feature': 'constant', 'perception': 'calibrated'}
    >>> env_config("simvis/left-turn-v0", "on", "oracle")  # a junction: its own target speeds
    {'visibility_feature': 'on', 'perception': 'oracle'}
    >>> env_config("simvis/cutout-v0", "off", "oracle")["action"]["target_speeds"]
    [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0]
    >>> env_config("simvis/intersection-fast-v0", "road-constant", "calibrated")
    {'visibility_feature': 'off', 'perception': 'calibrated', 'road_visibility_observation': True, 'road_visibility_constant': True}
    """
    if visibility not in ARMS:
        raise ValueError(f"visibility must be one of {list(ARMS)}, got {visibility!r}")
    if not isinstance(perception, str) or not perception:
        raise ValueError(f"perception must be a mode name ('oracle', 'occluded', ...), got {perception!r}")
    column, constant = ROAD_VISIBILITY_ARMS.get(visibility, (visibility, None))
    cfg: dict = {"visibility_feature": column, "perception": perception}
    if constant is not None:
        cfg["road_visibility_observation"] = True
        if constant:
            cfg["road_visibility_constant"] = True
    facts = envs.scenario_facts(env_id)
    if not facts.has_junction:
        cfg["action"] = {"type": "DiscreteMetaAction", "target_speeds": list(facts.target_speeds)}
    cfg.update(extra or {})
    return cfg


def make_env(env_id: str, config: dict):
    """One simvis env of an arm: :func:`envs.make` (its ``TimeLimit`` follows the configured ``duration``)."""
    return envs.make(env_id, config)
