"""PPO planners (stable-baselines3) on the simvis envs, in SB3's manner.

>>> from agents.ppo import PPOConfig, PPORun
>>> cfg = PPOConfig(env_id="simvis/intersection-v0", visibility="on", perception="calibrated", steps=50_000)
>>> cfg.name
'intersection-v0-on-calibrated-s0'

``PPORun.train(cfg, run_dir)`` trains (``resume=True`` continues), ``PPORun.load(run_dir)`` reloads,
``run.predict(obs)`` acts, ``run.save()`` saves atomically; :class:`PPOPolicy` is the study's policy;
:func:`train_grid` trains many runs (serially, in processes, or as Ray jobs); :func:`copy_finished` copies runs out
of a training folder as they stood at their last finished session (:mod:`agents.ppo.publish`);
``PPOConfig(warm_start="idm-mobil")`` clones a rule planner into the policy before PPO (:mod:`agents.ppo.warm_start`);
``PPOConfig(policy="ego-attention")`` attends over the vehicle rows instead of flattening them (:mod:`agents.ppo.attention`). Every arm uses the safety-first
reward of :mod:`agents.reward` and the observation pipeline of :mod:`agents.frame_stack`. docs/ppo.md has it all.

The library never prints and never picks a matplotlib backend: its messages go to the ``simvis.agents.ppo.*``
loggers of the ``simvis`` logger tree (``scripts/train_ppo.py`` configures logging), its figures are drawn on a
bare ``matplotlib.figure.Figure``.

Training seeds: the vectorised envs' first resets use ``seed * 1000 + rank`` and continue on each env's own RNG
chain; learning curves use seeds from :data:`VALIDATION_SEED_BASE`, the study's test seeds start at
:data:`EVAL_SEED_BASE`: the three never coincide.
"""

from __future__ import annotations

from .config import (
    EVAL_SEED_BASE,
    POLICIES,
    TRAIN_SEED_LIMIT,
    VALIDATION_SEED_BASE,
    VEC_BACKENDS,
    VISIBILITY_MODES,
    PPOConfig,
    check_train_seed,
    run_name,
)
from .curve import best_row, evaluate, plot_curves, read_curve, validation_seeds
from .plateau import plateau_check
from .policy import PPOPolicy
from .publish import copy_finished, copy_run
from .report import (
    evaluate_run,
    find_runs,
    planner_reference,
    reference_config,
    reference_key,
    summarize_runs,
)
from .run import (
    BEST_MODEL,
    PPORun,
    TrainingInterrupted,
    atomic_save,
    best_model_step,
    latest_checkpoint,
    read_run_config,
    resume_point,
)
from .train_env import (
    HIGHWAY_TARGET_SPEEDS,
    env_config,
    has_junction,
    make_env,
    make_train_env,
    make_vec_env,
)
from .training_grid import GRID_BACKENDS, grid_configs, train_grid

__all__ = [
    "BEST_MODEL", "best_model_step", "best_row", "EVAL_SEED_BASE", "GRID_BACKENDS", "POLICIES", "HIGHWAY_TARGET_SPEEDS", "has_junction", "PPOConfig", "PPOPolicy", "PPORun",
    "TRAIN_SEED_LIMIT", "TrainingInterrupted", "VALIDATION_SEED_BASE", "VEC_BACKENDS", "VISIBILITY_MODES", "atomic_save", "run_name",
    "check_train_seed", "copy_finished", "copy_run", "env_config", "evaluate", "evaluate_run", "find_runs", "grid_configs", "latest_checkpoint", "make_env",
    "resume_point",
    "make_train_env", "make_vec_env", "planner_reference", "reference_config", "reference_key", "plateau_check", "plot_curves", "read_curve", "read_run_config", "summarize_runs", "train_grid",
    "validation_seeds",
]
