"""simvis agents: rule-based and PPO planners, safety metrics, statistics and the planner study.

* :class:`Planner` (:mod:`agents.planner`) -- the planner protocol: ``reset()`` and ``planner(obs) -> action``,
  built by a factory ``f(env, **params)`` registered with ``agents.rule_based.register_planner``.
* :mod:`agents.rule_based` -- ``IDMMobilPlanner`` ("idm-mobil"), ``CreepIDMPlanner`` ("idm-creep") and
  ``VisibilityAwarePlanner`` ("visibility-rule"), driving from the observation only; IDM+MOBIL is composed of
  :mod:`agents.idm` (longitudinal IDM), :mod:`agents.mobil` (lane choice) and :mod:`agents.lane_drop`.
* :mod:`agents.arm_env` -- the env of one study arm (config and construction), shared by PPO and the study.
* :mod:`agents.ppo` -- PPO training (stable-baselines3) with atomic checkpoints and resume; ``PPOPolicy``.
* :mod:`agents.rollout` -- ``record_episode(env, policy, seed)`` -> :class:`agents.metrics.EpisodeLog`.
* :mod:`agents.metrics` -- per-episode outcomes and safety metrics (plain functions over a log), including the
  last avoidable decision.
* :mod:`agents.stats` -- Wilson, bootstrap, McNemar (and its power), Wilcoxon, Holm, Newcombe, Kaplan-Meier.
* :mod:`agents.study` -- the grid of arms, execution backends, statistics, outputs, PPO runs, parts.

See docs/study.md.
"""

from simvis.packages import refuse_shadowed

refuse_shadowed("envs")  # before anything imports envs: a user's own envs/ would be mixed in silently

from .metrics import EpisodeLog, episode_metrics  # noqa: E402
from .planner import Planner, PlannerFactory  # noqa: E402
from .rule_based import IDMMobilPlanner, VisibilityAwarePlanner, make_planner, register_planner  # noqa: E402

__all__ = ["EpisodeLog", "IDMMobilPlanner", "Planner", "PlannerFactory", "VisibilityAwarePlanner", "episode_metrics",
           "make_planner", "register_planner"]
