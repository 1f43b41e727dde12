"""The env a PPO arm trains on: the arm's env (:mod:`agents.arm_env`), the safety-first reward, the stacked
normalised observation. (Formerly ``agents.ppo.envs``, a name that shadowed the top-level ``envs`` package; that
module remains as an import shim.)"""

from __future__ import annotations

import multiprocessing as mp

from envs import HIGHWAY_TARGET_SPEEDS

from ..arm_env import env_config, has_junction, make_env
from ..frame_stack import FrameStack
from ..lane_change_guard import LaneChangeGuard
from ..reward import SafetyReward
from .config import PPOConfig

#: Modules the forkserver imports once, so each env worker forks ready instead of importing torch/highway-env.
#: SB3's worker loop lives in ``subproc_vec_env`` (importing it imports torch): preloaded, a worker forks ready.
#: Episode statistics come from ``VecMonitor`` in the learner's process, so workers wrap no ``Monitor``.
FORKSERVER_PRELOAD = ["stable_baselines3.common.vec_env.subproc_vec_env", "envs", "agents.reward",
                      "agents.frame_stack", "agents.lane_change_guard", "agents.ppo.train_env"]

__all__ = [
    "HIGHWAY_TARGET_SPEEDS", "env_config", "has_junction", "make_env", "make_train_env", "make_vec_env",
]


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
    running forkserver (spawn re-imports torch and highway-env in every worker; scripts/bench_ppo.py measures
    the start times, results/ppo/bench_ppo_startup.json).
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
