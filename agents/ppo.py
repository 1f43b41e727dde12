"""PPO planners (stable-baselines3) on the simvis envs: config, vectorised training, atomic checkpoints, resume.

A run directory holds::

    run_dir/
      config.json         -- the exact env id, env config, PPO hyper-parameters, seed and step budget
      model.zip           -- the final model (written atomically)
      checkpoints/        -- ppo_<steps>.zip every ``checkpoint_every`` steps (atomic), the newest resumes
      tb/                 -- TensorBoard logs (``tensorboard --logdir run_dir/tb``)

Training seeds: the vectorised envs' first resets use ``seed * 1000 + rank`` and continue on each env's own RNG
chain; evaluation seeds of the study start at :data:`EVAL_SEED_BASE`, so they never coincide with a training
seed (:func:`check_train_seed`).
"""

from __future__ import annotations

import io
import json
import os
import re
import time
from pathlib import Path

import numpy as np

from simvis.io import write_atomic

#: First evaluation seed of the study; training seeds must stay below ``TRAIN_SEED_LIMIT``.
EVAL_SEED_BASE = 10_000_000
TRAIN_SEED_LIMIT = 1_000

#: Meta-action target speeds for the ego on highway and merge (m/s): highway-env's [20, 25, 30] leaves the ego no
#: way to follow a vehicle slower than 20 m/s; every arm of the study (rule-based and PPO) uses this list.
HIGHWAY_TARGET_SPEEDS = [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0]

VISIBILITY_MODES = {"on": True, "off": False, "constant": "constant"}

#: PPO hyper-parameters (highway-env's highway-fast example, smaller network for 2 CPU cores).
DEFAULT_PPO = {
    "learning_rate": 5e-4,
    "n_steps": 256,
    "batch_size": 64,
    "n_epochs": 10,
    "gamma": 0.8,
    "net_arch": [128, 128],
}


def check_train_seed(seed: int) -> int:
    if int(seed) != seed or not 0 <= seed < TRAIN_SEED_LIMIT:
        raise ValueError(f"training seed must be an integer in [0, {TRAIN_SEED_LIMIT}), got {seed!r}")
    return int(seed)


def env_config(env_id: str, visibility: str, perception: str, extra: dict | None = None) -> dict:
    """The env config of one study arm: ``visibility`` in {on, off, constant}, ``perception`` a mode name."""
    if visibility not in VISIBILITY_MODES:
        raise ValueError(f"visibility must be one of {sorted(VISIBILITY_MODES)}, got {visibility!r}")
    if not isinstance(perception, str) or not perception:
        raise ValueError(f"perception must be a mode name ('oracle', 'occluded', ...), got {perception!r}")
    cfg: dict = {"visibility_feature": VISIBILITY_MODES[visibility], "perception": perception}
    if "intersection" not in env_id:
        cfg["action"] = {"type": "DiscreteMetaAction", "target_speeds": list(HIGHWAY_TARGET_SPEEDS)}
    cfg.update(extra or {})
    return cfg


#: highway-env's merge never truncates (it ends past x = 370 m): an ego that stops would drive forever. Every env
#: made here is cut after this many policy steps if the env has no time limit of its own.
MERGE_MAX_STEPS = 60


def make_env(env_id: str, config: dict):
    """One simvis env (``import envs`` registers the ids); merge gets a ``TimeLimit`` of ``MERGE_MAX_STEPS``."""
    import gymnasium as gym

    import envs  # noqa: F401

    env = gym.make(env_id, config=config)
    if "merge" in env_id:
        env = gym.wrappers.TimeLimit(env, max_episode_steps=MERGE_MAX_STEPS)
    return env


def _env_fn(env_id: str, config: dict):
    def _make():
        from stable_baselines3.common.monitor import Monitor

        return Monitor(make_env(env_id, config))

    return _make


def make_vec_env(env_id: str, config: dict, n_envs: int, seed: int, subprocess: bool = True):
    """``n_envs`` copies in subprocesses (``SubprocVecEnv``, one per core) or in-process (``DummyVecEnv``)."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns = [_env_fn(env_id, config) for _ in range(n_envs)]
    vec = SubprocVecEnv(fns, start_method="spawn") if subprocess and n_envs > 1 else DummyVecEnv(fns)
    vec.seed(seed * 1000)
    return vec


def atomic_save(model, path: str | os.PathLike) -> Path:
    """Save an SB3 model to ``path`` (a .zip) atomically (``simvis.io.write_atomic``)."""
    buf = io.BytesIO()
    model.save(buf)
    return write_atomic(path, lambda f: f.write(buf.getvalue()), mode="wb")


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write text atomically (``simvis.io.write_atomic``)."""
    return write_atomic(path, lambda f: f.write(text))


def latest_checkpoint(run_dir: str | os.PathLike) -> tuple[Path, int] | None:
    """The newest ``checkpoints/ppo_<steps>.zip`` of a run and its step count, or None."""
    ck = Path(run_dir) / "checkpoints"
    best = None
    for p in ck.glob("ppo_*.zip"):
        m = re.fullmatch(r"ppo_(\d+)\.zip", p.name)
        if m and (best is None or int(m.group(1)) > best[1]):
            best = (p, int(m.group(1)))
    return best


def _callbacks(run_dir: Path, checkpoint_every: int, total: int, progress: bool):
    from stable_baselines3.common.callbacks import BaseCallback

    class Checkpoint(BaseCallback):
        """Atomic checkpoint every ``checkpoint_every`` environment steps."""

        def __init__(self) -> None:
            super().__init__()
            self.next = None

        def _on_training_start(self) -> None:
            self.next = (self.num_timesteps // checkpoint_every + 1) * checkpoint_every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next:
                atomic_save(self.model, run_dir / "checkpoints" / f"ppo_{self.num_timesteps}.zip")
                self.next += checkpoint_every
            return True

    class Progress(BaseCallback):
        """tqdm progress bar over the total step budget, with the env steps per second."""

        def _on_training_start(self) -> None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=self.num_timesteps, unit="step", dynamic_ncols=True, mininterval=2.0)
            self.last = self.num_timesteps

        def _on_step(self) -> bool:
            self.bar.update(self.num_timesteps - self.last)
            self.last = self.num_timesteps
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    class Rate(BaseCallback):
        """Measures environment steps per second of wall time (rollouts and updates together)."""

        def _on_training_start(self) -> None:
            self.t0 = time.perf_counter()
            self.s0 = self.num_timesteps

        def _on_step(self) -> bool:
            return True

        def rate(self) -> float:
            dt = time.perf_counter() - self.t0
            return (self.num_timesteps - self.s0) / dt if dt > 0 else float("nan")

    cbs = [Checkpoint(), Rate()]
    if progress:
        cbs.append(Progress())
    return cbs


def train(
    env_id: str,
    visibility: str,
    perception: str,
    seed: int,
    steps: int,
    run_dir: str | os.PathLike,
    n_envs: int | None = None,
    resume: bool = False,
    checkpoint_every: int = 2048,
    ppo: dict | None = None,
    env_extra: dict | None = None,
    progress: bool = True,
    subprocess: bool = True,
    torch_threads: int = 1,
) -> dict:
    """Train (or resume) one PPO planner; returns the saved config dict (also in ``run_dir/config.json``).

    ``steps`` is the total budget: a resumed run continues from its newest checkpoint up to ``steps``.
    """
    import stable_baselines3
    import torch
    from stable_baselines3 import PPO

    seed = check_train_seed(seed)
    if int(steps) != steps or steps <= 0:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    run_dir = Path(run_dir)
    n_envs = int(n_envs or os.cpu_count() or 1)
    hp = {**DEFAULT_PPO, **(ppo or {})}
    unknown = set(hp) - set(DEFAULT_PPO)
    if unknown:
        raise ValueError(f"unknown PPO hyper-parameter(s) {sorted(unknown)}; known: {sorted(DEFAULT_PPO)}")
    cfg_env = env_config(env_id, visibility, perception, env_extra)
    config = {
        "env_id": env_id,
        "env_config": cfg_env,
        "visibility": visibility,
        "perception": perception,
        "seed": seed,
        "steps": int(steps),
        "n_envs": n_envs,
        "ppo": hp,
        "versions": {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__},
    }
    cfg_path = run_dir / "config.json"
    if resume and cfg_path.exists():
        old = json.loads(cfg_path.read_text())
        for key in ("env_id", "visibility", "perception", "seed", "env_config", "ppo"):
            if old.get(key) != json.loads(json.dumps(config[key])):
                raise ValueError(
                    f"--resume: {key} differs from the run's config.json ({old.get(key)!r} != {config[key]!r})"
                )
    torch.set_num_threads(max(1, int(torch_threads)))
    vec = make_vec_env(env_id, cfg_env, n_envs, seed, subprocess=subprocess)
    try:
        ck = latest_checkpoint(run_dir) if resume else None
        if ck is not None:
            model = PPO.load(ck[0], env=vec, tensorboard_log=str(run_dir / "tb"), device="cpu")
            done = model.num_timesteps
        else:
            model = PPO(
                "MlpPolicy", vec, learning_rate=hp["learning_rate"], n_steps=hp["n_steps"],
                batch_size=hp["batch_size"], n_epochs=hp["n_epochs"], gamma=hp["gamma"],
                policy_kwargs={"net_arch": list(hp["net_arch"])}, tensorboard_log=str(run_dir / "tb"),
                seed=seed, device="cpu", verbose=0,
            )
            done = 0
        atomic_write_text(cfg_path, json.dumps(config, indent=2, sort_keys=True))
        cbs = _callbacks(run_dir, int(checkpoint_every), int(steps), progress)
        remaining = int(steps) - done
        t0 = time.perf_counter()
        if remaining > 0:
            model.learn(
                total_timesteps=remaining, callback=cbs, reset_num_timesteps=ck is None, tb_log_name="ppo",
            )
        wall = time.perf_counter() - t0
        atomic_save(model, run_dir / "model.zip")
        atomic_save(model, run_dir / "checkpoints" / f"ppo_{model.num_timesteps}.zip")
        config["trained_steps"] = int(model.num_timesteps)
        config["last_session"] = {
            "steps": int(model.num_timesteps - done), "wall_s": wall,
            "steps_per_s": cbs[1].rate() if remaining > 0 else None,
        }
        atomic_write_text(cfg_path, json.dumps(config, indent=2, sort_keys=True))
    finally:
        vec.close()
    return config


class PPOPolicy:
    """A trained PPO planner as a policy ``obs -> action`` (deterministic), loaded from a run directory."""

    name = "ppo"

    def __init__(self, run_dir: str | os.PathLike) -> None:
        from stable_baselines3 import PPO

        run_dir = Path(run_dir)
        cfg_path = run_dir / "config.json"
        if not cfg_path.exists():
            raise ValueError(f"{run_dir}: no config.json (not a PPO run directory of simvis)")
        self.config = json.loads(cfg_path.read_text())
        self.model = PPO.load(run_dir / "model.zip", device="cpu")

    def reset(self) -> None:
        pass

    def __call__(self, obs) -> int:
        action, _ = self.model.predict(np.asarray(obs), deterministic=True)
        return int(action)
