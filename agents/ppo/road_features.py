"""The policy's input layer for a road-visibility arm (``PPOConfig(visibility="road" | "both" | "road-constant")``).

Such an arm observes a Dict ``{"kinematics": (k, vehicles, features), "road_visibility": (k, lanes, 4)}``
(:class:`agents.frame_stack.FrameStack` of ``envs.observation.RoadVisibilityObservation``). SB3 then needs its
``MultiInputPolicy``; :class:`RoadAttentionExtractor` is its features extractor: the ego-attention of
:class:`agents.ppo.attention.EgoAttentionExtractor` over the Kinematics rows, unchanged, concatenated with a small
MLP over the flattened road-visibility block. The road-visibility rows are lanes in the road network's fixed order
(one row is always the same lane), so a flat MLP over them does not have the row-slot problem ego-attention solves
for vehicles, and the block is small (intersection: 24 lanes x 4 columns).

With ``policy="mlp"`` a Dict observation goes to SB3's own ``CombinedExtractor`` (every key flattened).

:func:`policy_setup` is what :func:`agents.ppo.run.new_model` asks: the SB3 policy name and ``policy_kwargs`` for
a config and the env's observation space. :func:`stack_observations`, :func:`concat_observations`,
:func:`as_tensor` and :func:`take` let the warm start's demonstrations hold either an array or a Dict of arrays.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from .attention import EgoAttentionExtractor, policy_kwargs

__all__ = ["ROAD_KEY", "KINEMATICS_KEY", "RoadAttentionExtractor", "as_tensor", "concat_observations",
           "policy_setup", "stack_observations", "take"]

KINEMATICS_KEY = "kinematics"
ROAD_KEY = "road_visibility"


class RoadAttentionExtractor(BaseFeaturesExtractor):
    """SB3 features extractor of a Dict observation: ego-attention over ``"kinematics"``, an MLP over
    ``"road_visibility"``, concatenated (``2 * embed_dim + road_dim`` features).

    Parameters
    ----------
    observation_space : gymnasium.spaces.Dict
        ``{"kinematics": Box (k, vehicles, features), "road_visibility": Box (k, lanes, columns)}``.
    embed_dim, heads : int
        The ego-attention's (:class:`agents.ppo.attention.EgoAttentionExtractor`).
    road_dim : int
        Width of the road-visibility MLP's two layers (its output).

    Examples
    --------
    >>> space = gym.spaces.Dict({"kinematics": gym.spaces.Box(-1, 1, (1, 4, 3), np.float32),
    ...                          "road_visibility": gym.spaces.Box(0, 1, (1, 5, 4), np.float32)})
    >>> ext = RoadAttentionExtractor(space, embed_dim=8, heads=2, road_dim=6)
    >>> obs = {"kinematics": torch.zeros(2, 1, 4, 3), "road_visibility": torch.ones(2, 1, 5, 4)}
    >>> obs["kinematics"][:, 0, 0] = 0.5  # the ego row
    >>> ext(obs).shape
    torch.Size([2, 22])
    """

    def __init__(self, observation_space: gym.spaces.Dict, embed_dim: int = 64, heads: int = 2,
                 road_dim: int = 32) -> None:
        if not isinstance(observation_space, gym.spaces.Dict) or set(observation_space.spaces) != {KINEMATICS_KEY,
                                                                                                  ROAD_KEY}:
            raise ValueError(f"road-visibility extractor: needs a Dict observation with keys "
                             f"{[KINEMATICS_KEY, ROAD_KEY]}, got {observation_space}")
        if isinstance(road_dim, bool) or not isinstance(road_dim, int) or road_dim < 1:
            raise ValueError(f"road-visibility extractor: road_dim must be an integer >= 1, got {road_dim!r}")
        road_inputs = int(np.prod(observation_space[ROAD_KEY].shape))
        attention = EgoAttentionExtractor(observation_space[KINEMATICS_KEY], embed_dim=embed_dim, heads=heads)
        super().__init__(observation_space, features_dim=attention.features_dim + road_dim)
        self.attention = attention
        self.road = nn.Sequential(nn.Flatten(), nn.Linear(road_inputs, road_dim), nn.ReLU(),
                                  nn.Linear(road_dim, road_dim), nn.ReLU())

    def forward(self, obs: dict) -> torch.Tensor:
        return torch.cat([self.attention(obs[KINEMATICS_KEY]), self.road(obs[ROAD_KEY])], dim=1)


def policy_setup(policy: str, net_arch, attention_dim: int, attention_heads: int,
                 observation_space: gym.Space) -> tuple[str, dict]:
    """The SB3 policy name and ``policy_kwargs`` of a config's ``policy`` on ``observation_space``: ``"MlpPolicy"``
    and :func:`agents.ppo.attention.policy_kwargs` for a Box, ``"MultiInputPolicy"`` for a Dict (ego-attention
    there is :class:`RoadAttentionExtractor`).

    >>> box = gym.spaces.Box(-1, 1, (1, 4, 3), np.float32)
    >>> policy_setup("mlp", (64,), 64, 2, box)
    ('MlpPolicy', {'net_arch': [64]})
    >>> d = gym.spaces.Dict({"kinematics": box, "road_visibility": gym.spaces.Box(0, 1, (1, 5, 4), np.float32)})
    >>> name, kw = policy_setup("ego-attention", (64,), 64, 2, d)
    >>> name, kw["features_extractor_class"].__name__
    ('MultiInputPolicy', 'RoadAttentionExtractor')
    """
    kwargs = policy_kwargs(policy, net_arch, attention_dim, attention_heads)
    if not isinstance(observation_space, gym.spaces.Dict):
        return "MlpPolicy", kwargs
    if policy == "ego-attention":
        kwargs["features_extractor_class"] = RoadAttentionExtractor
    return "MultiInputPolicy", kwargs


# ---------------------------------------------------------------------- observations as arrays or Dicts of arrays
def stack_observations(items: list):
    """``np.stack`` of a list of observations; of Dicts, key by key.

    >>> stack_observations([{"a": np.zeros(2)}, {"a": np.ones(2)}])["a"].shape
    (2, 2)
    """
    if items and isinstance(items[0], dict):
        return {k: np.stack([o[k] for o in items]) for k in items[0]}
    return np.stack(items)


def concat_observations(parts: list):
    """``np.concatenate`` of stacked observations; of Dicts, key by key."""
    if parts and isinstance(parts[0], dict):
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return np.concatenate(parts)


def as_tensor(obs, device):
    """``torch.as_tensor`` of stacked observations; of Dicts, key by key (what SB3's policies take)."""
    if isinstance(obs, dict):
        return {k: torch.as_tensor(v, device=device) for k, v in obs.items()}
    return torch.as_tensor(obs, device=device)


def take(obs, index):
    """Rows ``index`` of stacked observations (tensors or arrays); of Dicts, key by key."""
    if isinstance(obs, dict):
        return {k: v[index] for k, v in obs.items()}
    return obs[index]
