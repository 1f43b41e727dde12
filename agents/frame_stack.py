"""The PPO policy's input: the last ``k`` observations, oldest first, clipped to the normalised range.

A vehicle that just went behind a truck drops out of the current observation; with ``k > 1`` the policy still
sees it in the frames before. The simvis Kinematics observation is already normalised by highway-env
(``features_range``, ``normalize=True``) to [-1, 1] except the visibility column in [0, 1]; :func:`normalize`
clips what falls outside (the absolute ego row far down the road, an unnormalised size column), so no input
ever leaves [-1, 1].

:class:`ObsStack` is the one implementation: the training wrapper :class:`FrameStack` and the evaluation policy
(``agents.ppo.PPOPolicy``) both use it, so training and evaluation feed the network the same arrays.

A Dict observation (``road_visibility_observation``: ``{"kinematics", "road_visibility"}``) is stacked key by key:
each key's last ``k`` arrays, ``(k, *shape)``; :func:`newest_frame` gives a rule planner the newest Kinematics frame.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["FrameStack", "ObsStack", "newest_frame", "normalize"]

#: Every input of the policy lies in [-CLIP, CLIP].
CLIP = 1.0


def normalize(obs) -> np.ndarray:
    """The observation as float32, NaN -> 0, clipped to [-1, 1].

    Examples
    --------
    >>> normalize([[0.5, 3.0, float("nan")]]).tolist()
    [[0.5, 1.0, 0.0]]
    """
    if isinstance(obs, dict):
        return {k: normalize(v) for k, v in obs.items()}
    a = np.nan_to_num(np.asarray(obs, dtype=np.float32), nan=0.0, posinf=CLIP, neginf=-CLIP)
    return np.clip(a, -CLIP, CLIP)


def newest_frame(stacked):
    """The newest Kinematics frame of a stacked observation: what a rule planner decodes (the Kinematics rows of
    a Dict observation's ``"kinematics"`` key).

    >>> newest_frame(np.arange(4).reshape(2, 2)).tolist()
    [2, 3]
    >>> newest_frame({"kinematics": np.arange(4).reshape(2, 2), "road_visibility": np.zeros((2, 1))}).tolist()
    [2, 3]
    """
    return stacked["kinematics"][-1] if isinstance(stacked, dict) else stacked[-1]


def _shape(a) -> tuple | dict:
    return {k: v.shape for k, v in a.items()} if isinstance(a, dict) else a.shape


class ObsStack:
    """The last ``k`` normalised observations, stacked on a new first axis, oldest first (shape ``(k, *obs)``).

    At reset the stack is filled with ``k`` copies of the first observation (the policy has seen nothing else).

    Examples
    --------
    >>> s = ObsStack(3)
    >>> s.reset(np.zeros((1, 2)))[:, 0, 0].tolist()
    [0.0, 0.0, 0.0]
    >>> s.push(np.full((1, 2), 0.5))[:, 0, 0].tolist()
    [0.0, 0.0, 0.5]
    >>> s.push(np.full((1, 2), 0.25))[:, 0, 0].tolist()
    [0.0, 0.5, 0.25]
    """

    def __init__(self, k: int) -> None:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
            raise ValueError(f"frame_stack must be an integer >= 1, got {k!r}")
        self.k = int(k)
        self._frames: np.ndarray | None = None

    def reset(self, obs):
        o = normalize(obs)
        if isinstance(o, dict):
            self._frames = {k: np.repeat(v[None], self.k, axis=0) for k, v in o.items()}
            return {k: v.copy() for k, v in self._frames.items()}
        self._frames = np.repeat(o[None], self.k, axis=0)
        return self._frames.copy()

    def push(self, obs):
        if self._frames is None:
            return self.reset(obs)
        o = normalize(obs)
        have = {k: v.shape[1:] for k, v in self._frames.items()} if isinstance(self._frames, dict) else \
            self._frames.shape[1:]
        if _shape(o) != have:
            raise ValueError(f"observation shape {_shape(o)} differs from the stack's {have}")
        if isinstance(o, dict):
            self._frames = {k: np.concatenate([v[1:], o[k][None]], axis=0) for k, v in self._frames.items()}
            return {k: v.copy() for k, v in self._frames.items()}
        self._frames = np.concatenate([self._frames[1:], o[None]], axis=0)
        return self._frames.copy()


class FrameStack(gym.ObservationWrapper):
    """Gymnasium wrapper: observations become :class:`ObsStack` arrays ``(k, *obs_shape)`` in [-1, 1]."""

    def __init__(self, env: gym.Env, k: int = 1) -> None:
        super().__init__(env)
        self.stack = ObsStack(k)
        space = env.observation_space
        if isinstance(space, spaces.Dict):
            self.observation_space = spaces.Dict({
                key: spaces.Box(-CLIP, CLIP, shape=(self.stack.k, *sub.shape), dtype=np.float32)
                for key, sub in space.spaces.items()})
        else:
            shape = (self.stack.k, *space.shape)
            self.observation_space = spaces.Box(-CLIP, CLIP, shape=shape, dtype=np.float32)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self.stack.reset(obs), info

    def observation(self, observation):
        return self.stack.push(observation)
