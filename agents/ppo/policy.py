"""A trained PPO run as the study's policy: ``obs -> action``, deterministic, stacking frames by itself."""

from __future__ import annotations

import os

from .run import PPORun, read_run_config


class PPOPolicy:
    """A trained PPO planner as a policy ``obs -> action`` (deterministic), loaded from a run directory.

    ``reset()`` starts a new episode (the frame stack is refilled from the next observation); the study's
    rollout calls it at every reset. ``best``: the run's ``best.zip`` (the curve's best evaluation) instead of its
    final ``model.zip``.
    """

    name = "ppo"

    def __init__(self, run_dir: str | os.PathLike, best: bool = False) -> None:
        self.config = read_run_config(run_dir)
        self.run = PPORun.load(run_dir, best=best)
        self.model = self.run.model
        self._stack = self.run.stacker()
        self._fresh = True

    def reset(self) -> None:
        self._fresh = True

    def __call__(self, obs) -> int:
        x = self._stack.reset(obs) if self._fresh else self._stack.push(obs)
        self._fresh = False
        return self.run.predict(x)
