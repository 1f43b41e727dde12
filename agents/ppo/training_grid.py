"""A grid of PPO runs (arms x seeds), trained serially, in a process pool or as Ray jobs (local or RAY_ADDRESS).

(Formerly ``agents.ppo.grid``, a look-alike of the study's ``agents.study.grid``; that module remains as an import
shim.)"""

from __future__ import annotations

import itertools
import os
from collections.abc import Sequence
from pathlib import Path

from .config import PPOConfig

GRID_BACKENDS = ("serial", "process", "ray")

__all__ = ["GRID_BACKENDS", "grid_configs", "train_grid", "train_one"]


def grid_configs(base: PPOConfig, arms: Sequence[tuple[str, str]], seeds: Sequence[int]) -> list[PPOConfig]:
    """One config per (``(visibility, perception)`` arm, seed), everything else from ``base``.

    Examples
    --------
    >>> cfgs = grid_configs(PPOConfig(), [("off", "oracle"), ("on", "calibrated")], [0, 1])
    >>> [c.name for c in cfgs][:2]
    ['intersection-v0-off-oracle-s0', 'intersection-v0-off-oracle-s1']
    """
    if not arms or not seeds:
        raise ValueError(f"empty grid: arms={list(arms)!r}, seeds={list(seeds)!r}")
    return [base.replace(visibility=v, perception=p, seed=int(s)) for (v, p), s in itertools.product(arms, seeds)]


def train_one(config: dict, run_dir: str, resume: bool = True, progress: bool = False) -> dict:
    """Train one run of a grid (a plain-dict config, so any backend can ship it); its summary row."""
    from .run import PPORun

    cfg = PPOConfig.from_dict(config)
    run = PPORun.train(cfg, run_dir, resume=resume, progress=progress)  # Ctrl-C: TrainingInterrupted stops the grid
    last = run.curve[-1] if run.curve else {}
    return {
        "run": str(run_dir), "name": cfg.name, "trained_steps": run.trained_steps,
        "compute_s": run.meta.get("compute_s"), "steps_per_s": (run.last_session or {}).get("steps_per_s"),
        **{f"eval_{k}": last.get(k) for k in ("collision_rate", "arrival_rate", "mean_return")},
    }


def train_grid(
    configs: Sequence[PPOConfig], root: str | os.PathLike, backend: str = "serial", workers: int = 1,
    resume: bool = True, progress: bool = False,
) -> list[dict]:
    """Train every config into ``root/<config.name>``; returns one summary row per run, in the configs' order.

    ``backend="ray"`` submits one Ray task per run (``num_cpus = n_envs``) to the cluster at ``RAY_ADDRESS``
    or to a local Ray with ``workers`` CPUs.
    """
    if backend not in GRID_BACKENDS:
        raise ValueError(f"backend must be one of {list(GRID_BACKENDS)}, got {backend!r}")
    if not configs:
        raise ValueError(f"empty grid: no runs to train under {root}")
    names = [c.name for c in configs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"grid: runs share a directory name {dup}")
    root = Path(root)
    jobs = [(c.to_dict(), str(root / c.name)) for c in configs]
    if backend == "serial":
        return [train_one(c, d, resume, progress) for c, d in jobs]
    if backend == "process":
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=max(1, workers), mp_context=mp.get_context("spawn")) as ex:
            futs = [ex.submit(train_one, c, d, resume, False) for c, d in jobs]
            return [f.result() for f in futs]
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs ray: pip install 'ray[default]'") from None
    if not ray.is_initialized():
        if os.environ.get("RAY_ADDRESS"):  # a running cluster: ship this checkout as the working dir
            ray.init(log_to_driver=False, runtime_env={"working_dir": str(Path(__file__).resolve().parents[2]),
                                                     "excludes": [".venv", ".git", "results", "runs", "data"]})
        else:
            ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False)
    futures = [ray.remote(num_cpus=PPOConfig.from_dict(c).n_envs)(train_one).remote(c, d, resume, False)
               for c, d in jobs]
    return ray.get(futures)
