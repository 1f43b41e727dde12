"""One reward for every PPO arm: safety first, then progress, then comfort.

highway-env's own rewards (-5 per collision, up to +1 per step for speed, gamma 0.8 in its examples) rank a
policy that crashes in half its episodes above IDM+MOBIL at the intersection, because a crash also ends the
episode early and so costs only a few steps of speed. Here, per policy step ``t`` of an episode with a nominal
horizon of ``H`` policy steps and a reference speed ``v_ref``::

    r_t =  progress_weight * clip(speed_t / v_ref, 0, 1) / H              (only while on the road, not crashed)
         - comfort_weight  * min(|speed_t - speed_{t-1}| / (comfort_accel * dt), 1) / H
         + arrival_bonus   * [the ego arrived in this step]
         - collision_penalty * [the ego crashed in this step]

Progress and comfort sum to at most ``progress_weight`` (= 1) over a whole episode, so one collision
(``collision_penalty`` = 10 by default) outweighs any amount of progress: a 1 % change in the collision rate is
worth 10 % of a full episode's progress. ``collision_penalty`` is the knob of the study's Pareto sweep; every arm
(visibility off / on / constant, any perception) is trained with the same :class:`RewardConfig`.

The reward is a pure function of the env's ``info`` (``info["crashed"]``, ``info["speed"]``, the arrival flag
``info["arrived"]`` or highway-env's ``info["rewards"]["arrived_reward"]``, ``info["rewards"]["on_road_reward"]``)
and of a :class:`RewardScale` read once from the env (:func:`reward_scale`), so recorded episodes can be scored
without the env (:func:`episode_return`). :class:`SafetyReward` applies it as a gymnasium wrapper.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, fields

import gymnasium as gym
import numpy as np

from .params import check_number

__all__ = ["RewardConfig", "RewardScale", "SafetyReward", "arrived_flag", "episode_return", "reward_scale", "step_reward"]


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the safety-first reward (module docstring).

    Parameters
    ----------
    collision_penalty : float
        Subtracted once, in the step the ego crashes (default 10: ten full episodes of progress).
    progress_weight : float
        Progress at ``v_ref`` for a whole nominal episode is worth this much (default 1).
    arrival_bonus : float
        Added once when the ego arrives (intersection exit, ...), so an early arrival is not a loss of progress.
    comfort_weight : float
        Weight of the speed-change penalty (default 0.1 of progress).
    comfort_accel : float
        A speed change of this many m/s^2 between policy steps costs the full comfort weight (default 3).

    Examples
    --------
    >>> RewardConfig(collision_penalty=20.0).collision_penalty
    20.0
    >>> RewardConfig(collision_penalty=-1)
    Traceback (most recent call last):
    ...
    ValueError: RewardConfig.collision_penalty must be >= 0, got -1
    """

    collision_penalty: float = 10.0
    progress_weight: float = 1.0
    arrival_bonus: float = 1.0
    comfort_weight: float = 0.1
    comfort_accel: float = 3.0

    def __post_init__(self) -> None:
        for f in fields(self):
            check_number("RewardConfig", f.name, getattr(self, f.name), low_open=f.name == "comfort_accel")

    @classmethod
    def from_dict(cls, d: Mapping) -> RewardConfig:
        unknown = sorted(set(d) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"RewardConfig: unknown key(s) {unknown}; known: {[f.name for f in fields(cls)]}")
        return cls(**d)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class RewardScale:
    """What the reward needs to know about an env: reference speed (m/s), nominal horizon (policy steps), step (s).

    Examples
    --------
    >>> RewardScale(v_ref=9.0, horizon=13, dt=1.0).horizon
    13
    """

    v_ref: float
    horizon: int
    dt: float

    def __post_init__(self) -> None:
        check_number("RewardScale", "v_ref", self.v_ref, low_open=True)
        check_number("RewardScale", "dt", self.dt, low_open=True)
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, np.integer)) or self.horizon < 1:
            raise ValueError(f"RewardScale.horizon must be an integer >= 1, got {self.horizon!r}")


def reward_scale(env) -> RewardScale:
    """The :class:`RewardScale` of a (possibly wrapped) highway-env / simvis env.

    ``v_ref``: the largest meta-action target speed (highway-env's ``action_type.target_speeds``), else the top of
    ``config["reward_speed_range"]``. ``horizon``: ``duration * policy_frequency``, else the ``TimeLimit``'s
    ``max_episode_steps`` (an env without a ``duration``). ``dt``: ``1 / policy_frequency``.
    """
    u = env.unwrapped
    cfg = u.config
    speeds = getattr(getattr(u, "action_type", None), "target_speeds", None)
    if speeds is not None and len(speeds):
        v_ref = float(np.max(speeds))
    elif "reward_speed_range" in cfg:
        v_ref = float(cfg["reward_speed_range"][1])
    else:
        raise ValueError(f"{type(u).__name__}: no target_speeds and no reward_speed_range to scale progress by")
    freq = float(cfg["policy_frequency"])
    if cfg.get("duration"):
        horizon = int(round(float(cfg["duration"]) * freq))
    else:
        limit = getattr(getattr(env, "spec", None), "max_episode_steps", None)
        if not limit:
            raise ValueError(f"{type(u).__name__}: no config['duration'] and no TimeLimit: the horizon is unknown")
        horizon = int(limit)
    return RewardScale(v_ref=v_ref, horizon=max(1, horizon), dt=1.0 / freq)


def arrived_flag(info: Mapping) -> bool:
    """Whether the step's info says the ego arrived: ``info["arrived"]``, which every simvis env sets (its own goal
    test, :mod:`envs.episode`); an info without it (a hand-made one) has not arrived."""
    return bool(info.get("arrived", False))


def _on_road(info: Mapping) -> bool:
    return bool(info.get("rewards", {}).get("on_road_reward", True))


def step_reward(
    info: Mapping, prev_speed: float | None, scale: RewardScale, cfg: RewardConfig, *, was_crashed: bool = False,
    had_arrived: bool = False,
) -> tuple[float, dict]:
    """The reward of one policy step from its ``info``; returns ``(reward, terms)``.

    ``prev_speed``: the ego speed after the previous step (None at the first step: no comfort term).
    ``was_crashed`` / ``had_arrived``: the state before this step, so each event counts once.

    Examples
    --------
    >>> s, c = RewardScale(v_ref=10.0, horizon=10, dt=1.0), RewardConfig()
    >>> r, terms = step_reward({"crashed": False, "speed": 10.0}, 10.0, s, c)
    >>> round(r, 3), terms["progress"]
    (0.1, 0.1)
    >>> step_reward({"crashed": True, "speed": 10.0}, 10.0, s, c)[0]
    -10.0
    """
    speed = float(info["speed"])
    crashed = bool(info["crashed"])
    terms = {"progress": 0.0, "comfort": 0.0, "arrival": 0.0, "collision": 0.0}
    if crashed:
        if not was_crashed:
            terms["collision"] = -cfg.collision_penalty
    elif _on_road(info):
        terms["progress"] = cfg.progress_weight * min(max(speed / scale.v_ref, 0.0), 1.0) / scale.horizon
    if prev_speed is not None and not crashed:
        jolt = abs(speed - float(prev_speed)) / (cfg.comfort_accel * scale.dt)
        terms["comfort"] = -cfg.comfort_weight * min(jolt, 1.0) / scale.horizon
    if not crashed and not had_arrived and arrived_flag(info):
        terms["arrival"] = cfg.arrival_bonus
    return float(sum(terms.values())), terms


def episode_return(
    infos: Iterable[Mapping], scale: RewardScale, cfg: RewardConfig, gamma: float = 1.0, start_speed: float | None = None,
) -> float:
    """The (discounted, ``gamma``) return of one recorded episode: the ``info`` of each of its steps in order.

    ``start_speed``: the ego speed at reset (``info["speed"]`` of ``reset``), for the first comfort term.

    Examples
    --------
    >>> s = RewardScale(v_ref=10.0, horizon=4, dt=1.0)
    >>> steady = [{"crashed": False, "speed": 10.0}] * 4
    >>> round(episode_return(steady, s, RewardConfig(), start_speed=10.0), 6)
    1.0
    >>> crash = [{"crashed": False, "speed": 10.0}, {"crashed": True, "speed": 10.0}]
    >>> round(episode_return(crash, s, RewardConfig(), start_speed=10.0), 6)
    -9.75
    """
    total, discount = 0.0, 1.0
    prev, crashed, arrived = start_speed, False, False
    for info in infos:
        r, _ = step_reward(info, prev, scale, cfg, was_crashed=crashed, had_arrived=arrived)
        total += discount * r
        discount *= gamma
        prev = float(info["speed"])
        crashed = crashed or bool(info["crashed"])
        arrived = arrived or arrived_flag(info)
    return total


class SafetyReward(gym.Wrapper):
    """Gymnasium wrapper that replaces the env's reward by :func:`step_reward` (terms in ``info["reward_terms"]``).

    The env's own reward stays in ``info["env_reward"]``.
    """

    def __init__(self, env: gym.Env, cfg: RewardConfig | None = None) -> None:
        super().__init__(env)
        self.reward_config = cfg or RewardConfig()
        self.scale = reward_scale(env)
        self._prev: float | None = None
        self._crashed = False
        self._arrived = False

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        if "arrived" not in info:
            raise ValueError(f"SafetyReward needs a simvis env (its info['arrived'] says when the ego arrived), got "
                             f"{type(self.env.unwrapped).__name__}")
        self.scale = reward_scale(self.env)  # a reset may carry a new config
        self._prev = float(info["speed"]) if "speed" in info else None
        self._crashed = self._arrived = False
        return obs, info

    def step(self, action):
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        r, terms = step_reward(info, self._prev, self.scale, self.reward_config,
                               was_crashed=self._crashed, had_arrived=self._arrived)
        self._prev = float(info["speed"])
        self._crashed = self._crashed or bool(info["crashed"])
        self._arrived = self._arrived or arrived_flag(info)
        info = dict(info)
        info["env_reward"] = float(env_reward)
        info["reward_terms"] = terms
        return obs, r, terminated, truncated, info
