"""simvis agents: rule-based and PPO planners, safety metrics, statistics and the planner study.

* :mod:`agents.rule_based` -- ``IDMMobilPlanner`` ("idm-mobil"), ``CreepIDMPlanner`` ("idm-creep") and
  ``VisibilityAwarePlanner`` ("visibility-rule"), driving from the observation only.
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
from .rule_based import IDMMobilPlanner, VisibilityAwarePlanner, make_planner  # noqa: E402

__all__ = ["EpisodeLog", "IDMMobilPlanner", "VisibilityAwarePlanner", "episode_metrics", "make_planner"]
