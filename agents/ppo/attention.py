"""Ego-attention over the observed vehicles: a policy input layer for SB3 (``PPOConfig(policy="ego-attention")``).

An MLP over the flattened Kinematics rows sees vehicle ``j`` only through its row slot, and the slot of one vehicle
changes as the order by distance changes; it must learn the same response to a crossing car once per slot. At the
intersection a 64 x 64 MLP cloned IDM+MOBIL's decisions to only 78 % held-out agreement (docs/ppo.md, "A warm
start"). Leurent and Mercat ("Social attention for autonomous decision-making in dense traffic", 2019) replace it,
on highway-env's own intersection, with *ego-attention*:

1. every row (a vehicle, or the ego) is embedded by one shared MLP, from its features and their difference from the
   ego's (the intersection's rows are absolute positions: this puts relative position and speed one linear layer
   away);
2. the ego's embedding is the query of a multi-head attention over every embedding (padding rows masked out);
3. the policy and value heads read the ego's embedding and the attention's output.

The layer is invariant to the order of the vehicle rows, and it does not care how many are present. The
visibility column, where the arm has one, is a per-vehicle feature like any other.

With a frame stack (``frame_stack = k > 1``) a row of one frame is not the same vehicle as the same row of the
frame before (rows are sorted by distance), so each (frame, row) is a token of its own, with its age as one more
feature (0 for the newest frame, 1 for the oldest); the query is the newest frame's ego row.
"""

from __future__ import annotations

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from .config import POLICIES

__all__ = ["EgoAttentionExtractor", "policy_kwargs"]


class EgoAttentionExtractor(BaseFeaturesExtractor):
    """SB3 features extractor: ego-attention over the rows of a ``(k, vehicles, features)`` observation.

    Parameters
    ----------
    observation_space : gymnasium.spaces.Box
        The stacked observation, shape ``(k, vehicles, features)`` (:class:`agents.frame_stack.FrameStack`); row 0
        of each frame is the ego, all-zero rows are padding.
    embed_dim : int
        Width of the shared row embedding and of the attention (the features are ``2 * embed_dim`` wide: the
        ego's embedding, then the attention's output).
    heads : int
        Attention heads; ``embed_dim`` must be a multiple of it.

    Examples
    --------
    >>> import numpy as np, torch
    >>> space = gym.spaces.Box(-1, 1, shape=(1, 4, 3), dtype=np.float32)
    >>> ext = EgoAttentionExtractor(space, embed_dim=8, heads=2)
    >>> obs = torch.zeros(2, 1, 4, 3); obs[:, 0, :2] = 0.5  # the ego and one vehicle, two padding rows
    >>> ext(obs).shape
    torch.Size([2, 16])
    """

    def __init__(self, observation_space: gym.spaces.Box, embed_dim: int = 64, heads: int = 2) -> None:
        shape = tuple(observation_space.shape)
        if len(shape) != 3:
            raise ValueError(f"ego-attention needs a (frames, vehicles, features) observation, got shape {shape}")
        for name, v in (("embed_dim", embed_dim), ("heads", heads)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"ego-attention: {name} must be an integer >= 1, got {v!r}")
        if embed_dim % heads:
            raise ValueError(f"ego-attention: embed_dim ({embed_dim}) must be a multiple of heads ({heads})")
        super().__init__(observation_space, features_dim=2 * embed_dim)
        self.frames, self.rows, self.columns = shape
        inputs = 2 * self.columns + (1 if self.frames > 1 else 0)
        self.embed = nn.Sequential(nn.Linear(inputs, embed_dim), nn.ReLU(), nn.Linear(embed_dim, embed_dim), nn.ReLU())
        self.attention = nn.MultiheadAttention(embed_dim, heads, batch_first=True)
        # a token's age, appended as a feature when there are several frames: 1 oldest .. 0 newest
        age = torch.linspace(1.0, 0.0, self.frames) if self.frames > 1 else torch.zeros(1)
        self.register_buffer("age", age.view(1, self.frames, 1, 1), persistent=False)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        b = obs.shape[0]
        padding = (obs == 0).all(dim=-1)  # (B, k, V): all-zero rows are padding (highway-env's zeros)
        padding[:, -1, 0] = False  # the newest ego row is the query: it is never masked
        relative = obs - obs[:, -1:, :1]  # each row minus the newest ego row
        x = torch.cat([obs, relative], dim=-1)
        if self.frames > 1:
            x = torch.cat([x, self.age.expand(b, self.frames, self.rows, 1)], dim=-1)
        tokens = self.embed(x.reshape(b, self.frames * self.rows, -1))
        ego = tokens[:, (self.frames - 1) * self.rows: (self.frames - 1) * self.rows + 1]
        seen, _ = self.attention(ego, tokens, tokens, key_padding_mask=padding.reshape(b, -1), need_weights=False)
        return torch.cat([ego[:, 0], seen[:, 0]], dim=1)


def policy_kwargs(policy: str, net_arch, attention_dim: int = 64, attention_heads: int = 2) -> dict:
    """SB3 ``policy_kwargs`` of a :class:`agents.ppo.PPOConfig`'s ``policy``: ``"mlp"`` (the flattened rows) or
    ``"ego-attention"`` (:class:`EgoAttentionExtractor`, then the ``net_arch`` MLP heads).

    >>> policy_kwargs("mlp", (64, 64))
    {'net_arch': [64, 64]}
    >>> sorted(policy_kwargs("ego-attention", (64,)))
    ['features_extractor_class', 'features_extractor_kwargs', 'net_arch']
    """
    kwargs: dict = {"net_arch": list(net_arch)}
    if policy == "ego-attention":
        kwargs["features_extractor_class"] = EgoAttentionExtractor
        kwargs["features_extractor_kwargs"] = {"embed_dim": int(attention_dim), "heads": int(attention_heads)}
    elif policy not in POLICIES:
        raise ValueError(f"policy must be one of {list(POLICIES)}, got {policy!r}")
    return kwargs
