"""A trained PPO run as the study's policy: ``obs -> action``, deterministic, stacking frames by itself."""

from __future__ import annotations

import os

import numpy as np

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
        if "ppo_config" in self.config:
            self.run = PPORun.load(run_dir, best=best)
            self.model = self.run.model
            self._stack = self.run.stacker()
        elif best:
            raise ValueError(f"{run_dir}: a run of the first simvis PPO has no best model")
        else:  # a run of the first simvis PPO (raw observations, no stacking)
            from stable_baselines3 import PPO

            self.run = None
            self.model = PPO.load(os.path.join(run_dir, "model.zip"), device="cpu")
            self._stack = None
        self._fresh = True

    def reset(self) -> None:
        self._fresh = True

    def __call__(self, obs) -> int:
        if self.run is None:
            action, _ = self.model.predict(np.asarray(obs), deterministic=True)
            return int(action)
        x = self._stack.reset(obs) if self._fresh else self._stack.push(obs)
        self._fresh = False
        return self.run.predict(x)
