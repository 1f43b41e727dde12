"""simvis agents: rule-based and PPO planners, safety metrics, statistics and the planner study.

* :mod:`agents.rule_based` -- ``IDMMobilPlanner`` ("idm-mobil") and ``VisibilityAwarePlanner``
  ("visibility-rule"), driving from the observation only.
* :mod:`agents.ppo` -- PPO training (stable-baselines3) with atomic checkpoints and resume; ``PPOPolicy``.
* :mod:`agents.rollout` -- ``record_episode(env, policy, seed)`` -> :class:`agents.metrics.EpisodeLog`.
* :mod:`agents.metrics` -- per-episode safety metrics (plain functions over a log).
* :mod:`agents.stats` -- Wilson, bootstrap, McNemar, Wilcoxon, Holm.
* :mod:`agents.study` -- the grid of arms, parallel / Ray execution, summaries, tables and plots.

See docs/study.md.
"""

from .metrics import EpisodeLog, episode_metrics
from .rule_based import IDMMobilPlanner, VisibilityAwarePlanner, make_planner

__all__ = ["EpisodeLog", "IDMMobilPlanner", "VisibilityAwarePlanner", "episode_metrics", "make_planner"]
