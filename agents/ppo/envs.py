"""The env of a PPO arm: the study's env config, the safety-first reward, the stacked normalised observation."""

from __future__ import annotations

import multiprocessing as mp

from ..frame_stack import FrameStack
from ..lane_change_guard import LaneChangeGuard
from ..reward import SafetyReward
from .config import VISIBILITY_MODES, PPOConfig

#: Meta-action target speeds for the ego on highway-like scenarios (m/s): highway-env's [20, 25, 30] leaves the ego no
#: way to follow a vehicle slower than 20 m/s; every arm of the study (rule-based and PPO) uses this list.
HIGHWAY_TARGET_SPEEDS = [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0]

#: highway-env's merge never truncates (it ends past x = 370 m): an ego that stops would drive forever. An env
#: made here whose config has no ``duration`` of its own is cut after this many policy steps.
MERGE_MAX_STEPS = 60

#: Scenarios with a junction approach: they keep their own slow target speeds (intersection-v0's [0, 4.5, 9]),
#: the others get :data:`HIGHWAY_TARGET_SPEEDS`.
JUNCTION_SCENARIOS = ("intersection", "left-turn")


def has_junction(env_id: str) -> bool:
    """Whether ``env_id`` has an intersection approach (its ego keeps the junction's target speeds).

    >>> has_junction("simvis/left-turn-v0"), has_junction("simvis/cutout-v0")
    (True, False)
    """
    return any(s in env_id for s in JUNCTION_SCENARIOS)

#: Modules the forkserver imports once, so each env worker forks ready instead of importing torch/highway-env.
#: SB3's worker loop lives in ``subproc_vec_env`` (importing it imports torch): preloaded, a worker forks ready.
#: Episode statistics come from ``VecMonitor`` in the learner's process, so workers wrap no ``Monitor``.
FORKSERVER_PRELOAD = ["stable_baselines3.common.vec_env.subproc_vec_env", "envs", "agents.reward",
                      "agents.frame_stack", "agents.lane_change_guard", "agents.ppo.envs"]

__all__ = [
    "HIGHWAY_TARGET_SPEEDS", "JUNCTION_SCENARIOS", "MERGE_MAX_STEPS", "env_config", "has_junction", "make_env", "make_train_env", "make_vec_env",
]


def env_config(env_id: str, visibility: str, perception: str, extra: dict | None = None) -> dict:
    """The env config of one study arm: ``visibility`` in {on, off, constant}, ``perception`` a mode name.

    Examples
    --------
    >>> env_config("simvis/intersection-v0", "constant", "calibrated")
    {'visibility_feature': 'constant', 'perception': 'calibrated'}
    >>> env_config("simvis/left-turn-v0", "on", "oracle")  # a junction: its own target speeds
    {'visibility_feature': True, 'perception': 'oracle'}
    >>> env_config("simvis/cutout-v0", "off", "oracle")["action"]["target_speeds"]
    [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0]
    """
    if visibility not in VISIBILITY_MODES:
        raise ValueError(f"visibility must be one of {sorted(VISIBILITY_MODES)}, got {visibility!r}")
    if not isinstance(perception, str) or not perception:
        raise ValueError(f"perception must be a mode name ('oracle', 'occluded', ...), got {perception!r}")
    cfg: dict = {"visibility_feature": VISIBILITY_MODES[visibility], "perception": perception}
    if not has_junction(env_id):
        cfg["action"] = {"type": "DiscreteMetaAction", "target_speeds": list(HIGHWAY_TARGET_SPEEDS)}
    cfg.update(extra or {})
    return cfg


def make_env(env_id: str, config: dict):
    """One simvis env (``import envs`` registers the ids); an env without a ``duration`` of its own (highway-env's
    merge) gets a ``TimeLimit`` of :data:`MERGE_MAX_STEPS` policy steps. The occluded merge has its own
    ``duration``, which the study's horizon sets."""
    import gymnasium as gym

    import envs  # noqa: F401

    env = gym.make(env_id, config=config)
    if "duration" not in env.unwrapped.config:
        env = gym.wrappers.TimeLimit(env, max_episode_steps=MERGE_MAX_STEPS)
    return env


def make_train_env(cfg: PPOConfig, monitor: bool = True):
    """The env a PPO run trains and is evaluated on: arm config, the lane-change guard if the config has one,
    :class:`SafetyReward`, :class:`FrameStack`."""
    env = make_env(cfg.env_id, env_config(cfg.env_id, cfg.visibility, cfg.perception, cfg.env_extra))
    if cfg.lane_change_guard is not None:
        env = LaneChangeGuard(env, cfg.lane_change_guard)
    env = FrameStack(SafetyReward(env, cfg.reward), cfg.frame_stack)
    if monitor:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env)
    return env


class _EnvFn:
    """A picklable env factory for the vectorised envs."""

    def __init__(self, cfg: PPOConfig) -> None:
        self.cfg = cfg

    def __call__(self):
        return make_train_env(self.cfg, monitor=False)


def make_vec_env(cfg: PPOConfig, start_method: str = "forkserver"):
    """``cfg.n_envs`` training envs: in-process (``DummyVecEnv``) or one forkserver subprocess each.

    The forkserver imports :data:`FORKSERVER_PRELOAD` once (SB3's worker loop, hence torch, and the envs);
    workers fork from it already initialised, and a second vectorised env of the same process forks from the
    running forkserver (spawn re-imports torch and highway-env in every worker: ~27 s to start 2 workers on the
    shared 2 cores).
    First resets use the seeds ``cfg.seed * 1000 + rank``. ``start_method="spawn"`` is the old way (benchmarks).
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

    fns = [_EnvFn(cfg) for _ in range(cfg.n_envs)]
    if cfg.vec_backend == "subproc" and cfg.n_envs > 1:
        if start_method not in mp.get_all_start_methods():
            raise ValueError(f"start_method must be one of {mp.get_all_start_methods()}, got {start_method!r}")
        if start_method == "forkserver":
            mp.set_forkserver_preload(FORKSERVER_PRELOAD)
        vec = SubprocVecEnv(fns, start_method=start_method)
    else:
        vec = DummyVecEnv(fns)
    vec.seed(cfg.seed * 1000)
    return VecMonitor(vec)
