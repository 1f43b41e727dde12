"""The typed, frozen configuration of one PPO run (SB3's manner): env arm, reward, observation, PPO, budget."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from ..arm_env import ARMS, VISIBILITY_MODES
from ..lane_change_guard import VETO_ACTIONS
from ..reward import RewardConfig

#: Training seeds must stay below this; the vectorised envs' first resets use ``seed * 1000 + rank``.
TRAIN_SEED_LIMIT = 1_000
#: First evaluation seed of the study (test set). Learning-curve evaluations use :data:`VALIDATION_SEED_BASE`.
EVAL_SEED_BASE = 10_000_000
#: First held-out seed of the learning-curve evaluations: disjoint from training and from the study's test seeds.
VALIDATION_SEED_BASE = 5_000_000
#: First seed of the warm start's demonstration episodes (:mod:`agents.ppo.warm_start`): above every training reset,
#: below the held-out and test seeds. Each training seed has a block of :data:`DEMO_EPISODE_LIMIT` of them.
DEMO_SEED_BASE = 2_000_000
DEMO_EPISODE_LIMIT = 1_000

VEC_BACKENDS = ("dummy", "subproc")
#: The policy's input layer: an MLP over the flattened rows, or ego-attention over them (:mod:`agents.ppo.attention`).
POLICIES = ("mlp", "ego-attention")
#: The run-name tag of each policy (:func:`run_name`); the MLP, the first policy, has none.
POLICY_TAGS = {"mlp": "", "ego-attention": "attn"}

__all__ = [
    "DEMO_EPISODE_LIMIT", "DEMO_SEED_BASE", "EVAL_SEED_BASE", "POLICIES", "PPOConfig", "TRAIN_SEED_LIMIT", "VALIDATION_SEED_BASE", "VEC_BACKENDS", "VISIBILITY_MODES",
    "check_train_seed",
]


def check_train_seed(seed: int) -> int:
    """``seed`` as an int if it is a valid training seed (in ``[0, TRAIN_SEED_LIMIT)``), else ValueError."""
    if isinstance(seed, bool) or int(seed) != seed or not 0 <= seed < TRAIN_SEED_LIMIT:
        raise ValueError(f"training seed must be an integer in [0, {TRAIN_SEED_LIMIT}), got {seed!r}")
    return int(seed)


def _bad(name: str, value: Any, want: str) -> ValueError:
    return ValueError(f"PPOConfig.{name} must be {want}, got {value!r}")


def _int(name: str, value: Any, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise _bad(name, value, f"an integer >= {low}")


def _float(name: str, value: Any, low: float, high: float, low_open: bool = True) -> None:
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
    if not ok or not (low < value if low_open else low <= value) or value > high:
        raise _bad(name, value, f"a number in {'(' if low_open else '['}{low:g}, {high:g}]")


def run_name(env_id: str, visibility: str, perception: str, seed: int, lane_change_guard: str | None = None,
             warm_start: str | None = None, policy: str = "mlp") -> str:
    """A run's directory name (:attr:`PPOConfig.name`): ``<env>-<visibility>-<perception>-s<seed>``, with, before
    the seed, ``-guard-<veto>`` for a run behind a lane-change guard, ``-attn`` for an ego-attention policy and
    ``-bc-<planner>`` for a run warm-started by behaviour cloning.

    >>> run_name("simvis/cutout-v0", "on", "calibrated", 2, "SLOWER")
    'cutout-v0-on-calibrated-guard-slower-s2'
    >>> run_name("simvis/intersection-fast-v0", "off", "calibrated", 0, warm_start="idm-mobil")
    'intersection-fast-v0-off-calibrated-bc-idm-mobil-s0'
    >>> run_name("simvis/intersection-fast-v0", "on", "calibrated", 1, policy="ego-attention")
    'intersection-fast-v0-on-calibrated-attn-s1'
    """
    guard = f"-guard-{lane_change_guard.lower()}" if lane_change_guard else ""
    tag = POLICY_TAGS[policy]
    net = f"-{tag}" if tag else ""
    bc = f"-bc-{warm_start}" if warm_start else ""
    return f"{env_id.split('/')[-1]}-{visibility}-{perception}{guard}{net}{bc}-s{seed}"


@dataclass(frozen=True)
class PPOConfig:
    """Everything one PPO run depends on; ``config.json`` of a run is :meth:`to_dict`.

    Parameters
    ----------
    env_id : str
        A simvis env id (``simvis/intersection-v0``, ``simvis/highway-fast-v0``, ``simvis/cutout-v0``, ...).
    visibility : {"on", "off", "constant", "road", "both", "road-constant"}
        The observation's visibility column (the env's ``visibility_feature``, the same word), or a road-visibility
        arm (``agents.arm_env.ROAD_VISIBILITY_ARMS``: road visibility without the column, with it, or its constant
        "all visible" control without it): the observation is then a Dict ``{"kinematics", "road_visibility"}``
        (SB3's ``MultiInputPolicy``, :mod:`agents.ppo.road_features`). Part of the run's name, as every arm.
    perception : str
        The env's perception mode (``oracle``, ``occluded``, ``calibrated``, ...).
    seed : int
        Training seed in [0, 1000).
    steps : int
        Total environment steps of the run (a resumed run continues up to it).
    n_envs : int
        Parallel envs per rollout.
    vec_backend : {"dummy", "subproc"}
        In-process envs, or one forkserver subprocess per env.
    env_extra : dict
        Extra env config keys (merged over the arm's config).
    reward : RewardConfig
        The safety-first reward (:mod:`agents.reward`), the same for every arm.
    frame_stack : int
        Observations stacked for the policy (1: the current one only).
    lane_change_guard : {None, "SLOWER", "IDLE"}
        Replace a lane change that fails MOBIL's safety test on the perceived objects by this action
        (:mod:`agents.lane_change_guard`); None: no guard. Part of the env, so of the run's name (``-guard``).
    warm_start : str or None
        A rule planner (``"idm-mobil"``, a name of ``agents.rule_based.make_planner``) cloned into the fresh policy
        and value head before PPO (:mod:`agents.ppo.warm_start`); None: PPO from scratch. Part of the run's name
        (``-bc-<planner>``).
    warm_start_episodes, warm_start_epochs, warm_start_rounds : int
        The planner's demonstration episodes, the cloning's passes over the data, and the DAgger rounds after it
        (each ``warm_start_episodes`` episodes driven by the clone and labelled by the planner; at most
        ``DEMO_EPISODE_LIMIT`` episodes in all).
    learning_rate, n_steps, batch_size, n_epochs, gamma, gae_lambda, clip_range, ent_coef : float / int
        stable-baselines3 PPO hyper-parameters (``n_steps`` per env per rollout).
    policy : {"mlp", "ego-attention"}
        The policy's input layer: the rows flattened into the MLP (SB3's ``MlpPolicy``), or ego-attention over the
        rows (:class:`agents.ppo.attention.EgoAttentionExtractor`, shared by the policy and value heads). Part of the
        run's name (``-attn``).
    attention_dim, attention_heads : int
        The ego-attention's row embedding width and heads (``attention_dim`` a multiple of ``attention_heads``);
        unused by ``"mlp"``.
    net_arch : tuple of int
        Hidden layers of the policy and value MLPs (after the ego-attention, with ``policy="ego-attention"``).
    checkpoint_every : int
        Atomic checkpoint every this many env steps.
    eval_every : int
        Learning-curve evaluation every this many env steps (0: only at the end).
    eval_episodes : int
        Held-out episodes per evaluation (seeds ``VALIDATION_SEED_BASE + i``).
    torch_threads : int
        Torch threads of the learner.

    Examples
    --------
    >>> cfg = PPOConfig(env_id="simvis/intersection-v0", visibility="off", perception="oracle", steps=1000)
    >>> cfg.gamma, cfg.reward.collision_penalty
    (0.97, 10.0)
    >>> PPOConfig.from_dict(cfg.to_dict()) == cfg
    True
    >>> PPOConfig(gamma=1.5)
    Traceback (most recent call last):
    ...
    ValueError: PPOConfig.gamma must be a number in (0, 1], got 1.5
    """

    env_id: str = "simvis/intersection-v0"
    visibility: str = "on"
    perception: str = "occluded"
    seed: int = 0
    steps: int = 20_000
    n_envs: int = 1
    vec_backend: str = "dummy"
    env_extra: dict = field(default_factory=dict)
    reward: RewardConfig = field(default_factory=RewardConfig)
    frame_stack: int = 1
    lane_change_guard: str | None = None
    warm_start: str | None = None
    warm_start_episodes: int = 200
    warm_start_epochs: int = 30
    warm_start_rounds: int = 0
    learning_rate: float = 3e-4
    n_steps: int = 256
    batch_size: int = 64
    n_epochs: int = 10
    gamma: float = 0.97
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.01
    policy: str = "mlp"
    attention_dim: int = 64
    attention_heads: int = 2
    net_arch: tuple[int, ...] = (128, 128)
    checkpoint_every: int = 2048
    eval_every: int = 10_000
    eval_episodes: int = 20
    torch_threads: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.env_id, str) or not self.env_id.startswith("simvis/"):
            raise _bad("env_id", self.env_id, "a simvis env id ('simvis/...')")
        if self.visibility not in ARMS:
            raise _bad("visibility", self.visibility, f"one of {list(ARMS)}")
        if not isinstance(self.perception, str) or not self.perception:
            raise _bad("perception", self.perception, "a perception mode name ('oracle', 'calibrated', ...)")
        try:
            check_train_seed(self.seed)
        except (TypeError, ValueError):
            raise _bad("seed", self.seed, f"an integer in [0, {TRAIN_SEED_LIMIT})") from None
        for name, low in (("steps", 1), ("n_envs", 1), ("frame_stack", 1), ("n_steps", 2), ("batch_size", 2),
                          ("n_epochs", 1), ("checkpoint_every", 1), ("eval_every", 0), ("eval_episodes", 1),
                          ("torch_threads", 1), ("warm_start_episodes", 1), ("warm_start_epochs", 1),
                          ("warm_start_rounds", 0), ("attention_dim", 1), ("attention_heads", 1)):
            _int(name, getattr(self, name), low)
        if self.lane_change_guard is not None and self.lane_change_guard not in VETO_ACTIONS:
            raise _bad("lane_change_guard", self.lane_change_guard, f"None or one of {list(VETO_ACTIONS)}")
        if self.warm_start is not None:
            from ..rule_based import LAZY_PLANNERS, PLANNERS

            known = sorted(set(PLANNERS) | set(LAZY_PLANNERS))
            if self.warm_start not in known:
                raise _bad("warm_start", self.warm_start, f"None or a rule planner name, one of {known}")
            total = self.warm_start_episodes * (1 + self.warm_start_rounds)
            if total > DEMO_EPISODE_LIMIT:
                raise _bad("warm_start_episodes", self.warm_start_episodes,
                           f"at most {DEMO_EPISODE_LIMIT} episodes with the DAgger rounds "
                           f"(warm_start_episodes * (1 + warm_start_rounds) = {total})")
        if self.policy not in POLICIES:
            raise _bad("policy", self.policy, f"one of {list(POLICIES)}")
        if self.attention_dim % self.attention_heads:
            raise _bad("attention_dim", self.attention_dim, f"a multiple of attention_heads ({self.attention_heads})")
        if self.vec_backend not in VEC_BACKENDS:
            raise _bad("vec_backend", self.vec_backend, f"one of {list(VEC_BACKENDS)}")
        if not isinstance(self.env_extra, Mapping):
            raise _bad("env_extra", self.env_extra, "a dict of env config keys")
        if isinstance(self.reward, Mapping):
            object.__setattr__(self, "reward", RewardConfig.from_dict(self.reward))
        if not isinstance(self.reward, RewardConfig):
            raise _bad("reward", self.reward, "a RewardConfig")
        _float("learning_rate", self.learning_rate, 0.0, 1.0)
        _float("gamma", self.gamma, 0.0, 1.0)
        _float("gae_lambda", self.gae_lambda, 0.0, 1.0, low_open=False)
        _float("clip_range", self.clip_range, 0.0, 1.0)
        _float("ent_coef", self.ent_coef, 0.0, 1.0, low_open=False)
        arch = self.net_arch
        if isinstance(arch, (str, bytes)) or not hasattr(arch, "__iter__") or not arch or any(
            isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in arch
        ):
            raise _bad("net_arch", arch, "a non-empty sequence of positive integers")
        object.__setattr__(self, "net_arch", tuple(arch))
        object.__setattr__(self, "env_extra", dict(self.env_extra))
        if self.batch_size > self.n_steps * self.n_envs:
            raise _bad("batch_size", self.batch_size, f"<= n_steps * n_envs = {self.n_steps * self.n_envs}")

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict:
        """A JSON-ready dict (``reward`` nested, ``net_arch`` a list)."""
        d = asdict(self)
        d["net_arch"] = list(self.net_arch)
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> PPOConfig:
        """The config of a dict (``config.json``); unknown keys are an error naming them."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"PPOConfig: unknown key(s) {unknown}; known: {sorted(known)}")
        return cls(**dict(d))

    def replace(self, **changes) -> PPOConfig:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    @property
    def rollout_steps(self) -> int:
        """Env steps per rollout (``n_steps * n_envs``): PPO learns in whole rollouts."""
        return self.n_steps * self.n_envs

    @property
    def name(self) -> str:
        """The run's directory name (:func:`run_name`)."""
        return run_name(self.env_id, self.visibility, self.perception, self.seed, self.lane_change_guard,
                        self.warm_start, self.policy)

    #: Fields that may change when a run is resumed (budget, bookkeeping, parallelism, evaluation: it does not
    #: touch training, and each curve row records its own episode count); all others must match.
    RESUMABLE_CHANGES = ("steps", "n_envs", "vec_backend", "checkpoint_every", "eval_every", "eval_episodes",
                         "torch_threads")
