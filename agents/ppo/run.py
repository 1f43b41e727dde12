"""One PPO run in SB3's manner: ``PPORun.train(config, run_dir)``, ``PPORun.load(run_dir)``, ``.predict(obs)``.

A run directory holds::

    run_dir/
      config.json     -- {"ppo_config": PPOConfig.to_dict(), "env_config": the exact env config, "sessions": [...],
                         "trained_steps", "compute_s", "versions"}; every training session appends its steps, wall
                         time, training steps/s (wall time without evaluations), updated at each checkpoint
      model.zip       -- the final model (atomic)
      best.zip        -- the model of the curve's best evaluation (:func:`agents.ppo.curve.best_row`: highest mean
                         return on the held-out seeds), saved when that evaluation is made (atomic);
                         ``PPORun.load(run_dir, best=True)`` loads it
      checkpoints/    -- ppo_<steps>.zip every ``checkpoint_every`` steps and at an interrupt (atomic)
      curve.csv       -- learning curve: held-out evaluations every ``eval_every`` steps (atomic)
      curve.png       -- the same, plotted (with ``warm_start``, point 0 is the cloned policy; the cloning is a
                         session of kind "warm-start", :mod:`agents.ppo.warm_start`)
      tb/             -- TensorBoard (``tensorboard --logdir run_dir/tb``; eval/* scalars are the curve)

``--resume`` (``resume=True``) continues from the newest checkpoint (or, where ``checkpoints/`` is absent -- a fresh
clone keeps only the committed ``model.zip`` -- from ``model.zip``, which holds the optimiser state and step count
too): the step count, the TensorBoard run and the curve (rows after the checkpoint's step are dropped: they are re-made by the resumed training). Ctrl-C saves a
checkpoint and raises :class:`TrainingInterrupted` ("interrupted at step N; rerun with --resume").
"""

from __future__ import annotations

import io
import json
import logging
import os
import re
import time
from collections.abc import Sequence
from pathlib import Path

from simvis.io import write_atomic, write_json_atomic
from simvis.outputs import interrupted as interrupt_of

from ..frame_stack import ObsStack, normalize
from .config import PPOConfig
from .curve import best_row, evaluate, plot_curves, read_curve, validation_seeds, write_curve
from .train_env import env_config, make_train_env, make_vec_env

#: This module's logger (the ``simvis`` tree: scripts configure it, the library never prints).
log = logging.getLogger(f"simvis.{__name__}")

__all__ = ["BEST_MODEL", "PPORun", "TrainingInterrupted", "atomic_save", "best_model_step", "latest_checkpoint",
           "new_model", "resume_point"]

#: A run's best model so far, beside its final ``model.zip``.
BEST_MODEL = "best.zip"


class TrainingInterrupted(Exception):
    """Training stopped by Ctrl-C after saving a checkpoint at ``step``."""

    def __init__(self, step: int, run_dir: Path) -> None:
        super().__init__(f"interrupted at step {step}; rerun with --resume")
        self.step = int(step)
        self.run_dir = Path(run_dir)


def atomic_save(model, path: str | os.PathLike) -> Path:
    """Save an SB3 model to ``path`` (a .zip) atomically (``simvis.io.write_atomic``)."""
    buf = io.BytesIO()
    model.save(buf)
    return write_atomic(path, lambda f: f.write(buf.getvalue()), mode="wb")


def latest_checkpoint(run_dir: str | os.PathLike) -> tuple[Path, int] | None:
    """The newest ``checkpoints/ppo_<steps>.zip`` of a run and its step count, or None."""
    best = None
    for p in (Path(run_dir) / "checkpoints").glob("ppo_*.zip"):
        m = re.fullmatch(r"ppo_(\d+)\.zip", p.name)
        if m and (best is None or int(m.group(1)) > best[1]):
            best = (p, int(m.group(1)))
    return best


def resume_point(run_dir: str | os.PathLike) -> tuple[Path, int] | None:
    """Where ``--resume`` continues a run: its newest checkpoint, else its ``model.zip`` (with the steps saved in
    it), else None.

    Checkpoints are local (not committed); the final ``model.zip`` of every finished session is, so a run trained in
    parts across machines continues from the last finished part.
    """
    ck = latest_checkpoint(run_dir)
    if ck is not None:
        return ck
    model = Path(run_dir) / "model.zip"
    if model.exists() and (Path(run_dir) / "config.json").exists():
        return model, saved_steps(model)
    return None


def saved_steps(model_zip: str | os.PathLike | bytes, name: str | None = None) -> int:
    """The env steps an SB3 model file was trained for (its own ``num_timesteps``: config.json may be ahead of it
    while a session is running). ``model_zip``: the file, or its bytes (then ``name`` names it in errors)."""
    import zipfile

    source = io.BytesIO(model_zip) if isinstance(model_zip, bytes) else model_zip
    try:
        with zipfile.ZipFile(source) as z:
            return int(json.loads(z.read("data"))["num_timesteps"])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as e:
        raise ValueError(f"{name or model_zip}: not a stable-baselines3 model file ({e})") from None


def best_model_step(run_dir: str | os.PathLike) -> int:
    """The step of a run's ``best.zip``, checked against its curve: ``ValueError`` (naming the file) where the run
    has no ``best.zip`` or the model is not the curve's best evaluation (:func:`agents.ppo.curve.best_row`)."""
    path = Path(run_dir) / BEST_MODEL
    if not path.exists():
        raise ValueError(f"{path}: no such model (a run keeps a best model once a learning-curve evaluation has "
                         "run: eval_every > 0)")
    step = saved_steps(path)
    best = best_row(read_curve(Path(run_dir) / "curve.csv"))
    if best is None or best["step"] != step:
        raise ValueError(f"{path}: a model of step {step}, but the best evaluation of "
                         f"{Path(run_dir) / 'curve.csv'} is at step {best['step'] if best else None}")
    return step


def _drop_stale_best(run_dir: Path, rows: list[dict]) -> None:
    """On resume: a ``best.zip`` from an evaluation the resumed curve dropped (made after the checkpoint it
    resumes from) is no longer the curve's best; remove it, so a later evaluation makes the right one."""
    path = run_dir / BEST_MODEL
    if not path.exists():
        return
    best = best_row(rows)
    if best is None or saved_steps(path) != best["step"]:
        log.warning("%s: its evaluation (step %d) was dropped with the rows after the checkpoint; removed (the next "
                    "evaluation that beats the curve saves a new one)", path, saved_steps(path))
        path.unlink()


def new_model(config: PPOConfig, vec, tensorboard_log: str | None = None):
    """A fresh SB3 PPO model of ``config`` on the vectorised env ``vec`` (what a new run starts from)."""
    from stable_baselines3 import PPO

    from .road_features import policy_setup

    # a road-visibility arm observes a Dict: SB3's MultiInputPolicy (agents.ppo.road_features)
    policy, kwargs = policy_setup(config.policy, config.net_arch, config.attention_dim, config.attention_heads,
                                  vec.observation_space)
    return PPO(
        policy, vec, learning_rate=config.learning_rate, n_steps=config.n_steps,
        batch_size=config.batch_size, n_epochs=config.n_epochs, gamma=config.gamma,
        gae_lambda=config.gae_lambda, clip_range=config.clip_range, ent_coef=config.ent_coef,
        policy_kwargs=kwargs,
        tensorboard_log=tensorboard_log,
        seed=config.seed, device="cpu", verbose=0,
    )


def read_run_config(run_dir: str | os.PathLike) -> dict:
    """The ``config.json`` of a run directory (a clear error if it is not one)."""
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise ValueError(f"{run_dir}: no config.json (not a PPO run directory of simvis)")
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}:{e.lineno}: not valid JSON ({e.msg})") from None
    if not isinstance(raw, dict) or not isinstance(raw.get("ppo_config"), dict):
        raise ValueError(f"{path}: no 'ppo_config' object (not a PPO run config of simvis)")
    return raw


def _check_resumable(old: PPOConfig, new: PPOConfig, path: Path) -> None:
    a, b = old.to_dict(), new.to_dict()
    for key in a:
        if key not in PPOConfig.RESUMABLE_CHANGES and a[key] != b[key]:
            raise ValueError(f"--resume: {key} differs from {path} ({a[key]!r} != {b[key]!r})")


def _callbacks(run: PPORun, done: int, startup_s: float, progress: bool, extra: Sequence):
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    cfg = run.config

    class Bookkeeping(BaseCallback):
        """Checkpoints, learning-curve evaluations, rollout timing and the progress bar."""

        def __init__(self) -> None:
            super().__init__()
            self.rollout_s = 0.0  # collecting rollouts, evaluations inside them excluded
            self.eval_s = 0.0  # learning-curve evaluations, the one before training included

        def _on_training_start(self) -> None:
            self.next_ck = (self.num_timesteps // cfg.checkpoint_every + 1) * cfg.checkpoint_every
            every = cfg.eval_every
            # The first point due after the curve's last one: an evaluation cut by Ctrl-C (its checkpoint is
            # saved just before it) is made at the first rollout boundary of the resumed session.
            last = max((r["step"] for r in run.curve), default=self.num_timesteps)
            self.next_eval = (last // every + 1) * every if every else None
            self.bar = None
            if progress:
                from tqdm import tqdm

                # PPO learns in whole rollouts: the run really ends at the next multiple of one rollout.
                rollout = cfg.rollout_steps
                end = self.num_timesteps + -(-(cfg.steps - self.num_timesteps) // rollout) * rollout
                note = f" (whole rollouts of {rollout})" if end != cfg.steps else ""
                self.bar = tqdm(total=end, initial=self.num_timesteps, unit="step", dynamic_ncols=True,
                                mininterval=2.0, desc=f"{cfg.name}{note}")
                self.last = self.num_timesteps

        def _on_rollout_start(self) -> None:
            # Checkpoints and evaluations happen here, between two rollouts: SB3 updates the policy after each
            # rollout, so this is the policy trained on every one of the n steps collected (in _on_step, during
            # the rollout, it would be the policy before the last update, and the run's final model.zip would
            # differ from its curve's last point).
            n = self.num_timesteps
            if n >= self.next_ck:
                atomic_save(self.model, run.run_dir / "checkpoints" / f"ppo_{n}.zip")
                run._write_meta(done, startup_s, self, interrupted=False, closed=False)
                self.next_ck = (n // cfg.checkpoint_every + 1) * cfg.checkpoint_every
            if self.next_eval is not None and n >= self.next_eval:
                self.evaluate(self.model, n, self.logger)
                self.next_eval = (n // cfg.eval_every + 1) * cfg.eval_every
            self.t_roll, self.eval_at_roll = time.perf_counter(), self.eval_s

        def evaluate(self, model, step: int, logger) -> None:
            """A learning-curve point, its time counted in ``eval_s`` (also for the points made outside training)."""
            t = time.perf_counter()
            run.evaluate_now(model, step, logger)
            self.eval_s += time.perf_counter() - t

        def _on_rollout_end(self) -> None:
            self.rollout_s += time.perf_counter() - self.t_roll - (self.eval_s - self.eval_at_roll)

        def _on_step(self) -> bool:
            n = self.num_timesteps
            if self.bar is not None:
                self.bar.update(n - self.last)
                self.last = n
            return True

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    book = Bookkeeping()
    return book, CallbackList([book, *extra])


def _provenance(vec) -> dict:
    """What a session trained on beyond config.json: the git commit of the code and a digest of the env's full
    effective config (its defaults can change in code without ``env_config`` changing)."""
    import hashlib
    import subprocess

    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10,
                              cwd=Path(__file__).resolve().parent).stdout.strip() or None
        # top-level pathspecs (":/"): relative ones would be read from this file's folder and match nothing
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--", ":/envs", ":/agents", ":/simvis"],
                                    capture_output=True,
                                    text=True, timeout=10, cwd=Path(__file__).resolve().parent).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        head, dirty = None, None
    full = vec.get_attr("config", [0])[0] if hasattr(vec, "get_attr") else {}
    digest = hashlib.sha1(json.dumps(full, sort_keys=True, default=str).encode()).hexdigest()[:12]
    return {"git_head": head, "code_dirty": dirty, "env_config_digest": digest}


def _warn_if_env_changed(before: list, now: dict, run_dir: Path) -> None:
    old = next((s.get("env_config_digest") for s in reversed(before) if s.get("env_config_digest")), None)
    if old and old != now["env_config_digest"]:
        import warnings

        warnings.warn(f"{run_dir}: the env's effective config changed since the last session "
                      f"({old} -> {now['env_config_digest']}): the resumed policy sees a different env", stacklevel=3)


class PPORun:
    """A PPO planner and its run directory (module docstring). Make one with :meth:`train` or :meth:`load`."""

    def __init__(self, config: PPOConfig, run_dir: str | os.PathLike, model, meta: dict | None = None) -> None:
        self.config = config
        self.run_dir = Path(run_dir)
        self.model = model
        self.meta = meta or {}
        self._eval_env = None
        self._sessions_before = list(self.meta.get("sessions", []))
        self._provenance: dict = {}
        self._wall_before = float(sum(s.get("wall_s", 0.0) for s in self._sessions_before))
        self._t_session = None

    # ------------------------------------------------------------------ public
    @property
    def trained_steps(self) -> int:
        return int(self.model.num_timesteps)

    @property
    def curve(self) -> list[dict]:
        """The learning curve so far (rows of ``curve.csv``)."""
        return read_curve(self.run_dir / "curve.csv")

    @property
    def last_session(self) -> dict | None:
        s = self.meta.get("sessions", [])
        return s[-1] if s else None

    @classmethod
    def train(
        cls, config: PPOConfig, run_dir: str | os.PathLike, *, resume: bool = False, progress: bool = True,
        callbacks: Sequence = (),
    ) -> PPORun:
        """Train (or with ``resume`` continue) a run up to ``config.steps``; returns the trained run.

        ``callbacks``: extra SB3 callbacks. Ctrl-C: a checkpoint is saved and :class:`TrainingInterrupted` raised.
        """
        import stable_baselines3
        import torch
        from stable_baselines3 import PPO

        if not isinstance(config, PPOConfig):
            raise TypeError(f"config must be a PPOConfig, got {type(config).__name__}")
        run_dir = Path(run_dir)
        cfg_path = run_dir / "config.json"
        meta: dict = {"sessions": []}
        ck = resume_point(run_dir) if resume else latest_checkpoint(run_dir)
        if resume and cfg_path.exists():
            old = read_run_config(run_dir)
            _check_resumable(PPOConfig.from_dict(old["ppo_config"]), config, cfg_path)
            meta["sessions"] = list(old.get("sessions", []))
        elif ck is not None and not resume:
            raise ValueError(f"{run_dir} already holds checkpoints (newest {ck[0].name}): pass resume=True "
                             "(--resume) to continue it, or choose another directory")
        if not resume:
            ck = None
        torch.set_num_threads(config.torch_threads)
        meta["versions"] = {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__}
        t_start = time.perf_counter()
        vec = make_vec_env(config)
        startup_s = time.perf_counter() - t_start
        run = None
        try:
            if ck is not None:
                model = PPO.load(ck[0], env=vec, tensorboard_log=str(run_dir / "tb"), device="cpu")
            else:
                model = new_model(config, vec, tensorboard_log=str(run_dir / "tb"))
                if config.warm_start is not None:
                    from .warm_start import warm_start

                    try:
                        meta["sessions"].append(warm_start(model, config))
                    except BaseException as e:  # nothing is saved yet: --resume starts the run (and its cloning) over
                        if interrupt_of(e) is None:
                            raise
                        raise TrainingInterrupted(0, run_dir) from None
            run = cls(config, run_dir, model, meta)
            run._provenance = _provenance(vec)
            _warn_if_env_changed(run._sessions_before, run._provenance, run_dir)
            done = run.trained_steps
            rows = [r for r in run.curve if r["step"] <= done]  # later rows are re-made by this session
            write_curve(run_dir / "curve.csv", rows)
            _drop_stale_best(run_dir, rows)
            best = best_row(rows)
            if ck is not None and best is not None and best["step"] == done and not (run_dir / BEST_MODEL).exists():
                # the best.zip just dropped was newer than the checkpoint, which is now the curve's best
                atomic_save(model, run_dir / BEST_MODEL)
            run._t_session = time.perf_counter()
            run._write_meta(done, startup_s, book=None, interrupted=False)
            book, cb = _callbacks(run, done, startup_s, progress, callbacks)
            if ck is None and config.warm_start is not None:
                # The clone can be most of a short run's compute: keep it before anything can cut the session
                # (--resume then continues from it, with the cloning's session in config.json).
                atomic_save(model, run_dir / "checkpoints" / "ppo_0.zip")
            remaining = config.steps - done
            interrupted = False
            try:
                if config.eval_every and done == 0 and not any(r["step"] == 0 for r in rows):
                    book.evaluate(model, 0, None)  # point 0; also on resuming a clone whose evaluation was cut
                if remaining > 0:
                    model.learn(total_timesteps=remaining, callback=cb, reset_num_timesteps=ck is None,
                                tb_log_name="ppo", progress_bar=False)
            except BaseException as e:  # Ctrl-C, also where numba loading its cache wraps it in a SystemError
                if interrupt_of(e) is None:
                    raise
                interrupted = True
                if getattr(book, "bar", None) is not None:
                    book.bar.close()
            if not interrupted and (not run.curve or run.curve[-1]["step"] != run.trained_steps):
                book.evaluate(model, run.trained_steps, None)  # the final point, after the last rollout
            atomic_save(model, run_dir / "checkpoints" / f"ppo_{run.trained_steps}.zip")
            if not interrupted:
                run.save()
            run._write_meta(done, startup_s, book=book, interrupted=interrupted)
            if interrupted:
                raise TrainingInterrupted(run.trained_steps, run_dir)
        finally:
            vec.close()
            if run is not None:
                run.close()
        return run

    @classmethod
    def load(cls, run_dir: str | os.PathLike, checkpoint: str | os.PathLike | None = None, *,
             best: bool = False) -> PPORun:
        """A trained run from its directory: its final ``model.zip``, the given checkpoint, or with ``best`` its
        ``best.zip`` (checked to be the curve's best evaluation, :func:`best_model_step`)."""
        from stable_baselines3 import PPO

        raw = read_run_config(run_dir)
        config = PPOConfig.from_dict(raw["ppo_config"])
        if best and checkpoint:
            raise ValueError("PPORun.load: pass a checkpoint or best=True, not both")
        if best:
            best_model_step(run_dir)
        path = Path(checkpoint) if checkpoint else Path(run_dir) / (BEST_MODEL if best else "model.zip")
        if not path.exists():
            raise ValueError(f"{path}: no such model (train the run, or pass a checkpoint)")
        return cls(config, run_dir, PPO.load(path, device="cpu"), raw)

    def predict(self, obs, deterministic: bool = True) -> int:
        """The action for one model input: the stacked observation ``(k, *obs)`` or, with ``frame_stack=1``, a
        raw observation (normalised here). For a policy that stacks by itself use :class:`agents.ppo.PPOPolicy`."""
        a = normalize(obs)
        if isinstance(a, dict):  # a road-visibility arm: each key's shape as the model's Dict space has it
            want = {k: tuple(sp.shape) for k, sp in self.model.observation_space.spaces.items()}
            have = {k: v.shape for k, v in a.items()}
            if self.config.frame_stack == 1 and have.keys() == want.keys() and all(
                    (1, *have[k]) == want[k] for k in want):
                a = {k: v[None] for k, v in a.items()}
            elif have != want:
                raise ValueError(f"predict: observation of shapes {have}, the model takes {want}")
            action, _ = self.model.predict(a, deterministic=deterministic)
            return int(action)
        want = self.model.observation_space.shape
        if a.shape != want:
            if self.config.frame_stack == 1 and (1, *a.shape) == tuple(want):
                a = a[None]
            else:
                raise ValueError(f"predict: observation of shape {a.shape}, the model takes {tuple(want)}")
        action, _ = self.model.predict(a, deterministic=deterministic)
        return int(action)

    def stacker(self) -> ObsStack:
        """A fresh :class:`ObsStack` of this run's ``frame_stack`` (reset it with each episode's first obs)."""
        return ObsStack(self.config.frame_stack)

    def save(self, path: str | os.PathLike | None = None) -> Path:
        """Save the model atomically (default ``run_dir/model.zip``)."""
        return atomic_save(self.model, path or self.run_dir / "model.zip")

    def evaluate_now(self, model, step: int, logger) -> dict:
        """Evaluate ``model`` on the held-out seeds, append the row to the curve (CSV, PNG, TensorBoard)."""
        if self._eval_env is None:
            self._eval_env = make_train_env(self.config, monitor=False)

        def act(obs):
            action, _ = model.predict(obs, deterministic=True)
            return int(action)

        row = {"step": int(step), **evaluate(act, self._eval_env, validation_seeds(self.config.eval_episodes))}
        row["train_wall_s"] = round(self._wall_before + (time.perf_counter() - (self._t_session or time.perf_counter())), 1)
        rows = [r for r in self.curve if r["step"] < step] + [row]
        write_curve(self.run_dir / "curve.csv", rows)
        if best_row(rows) is row:
            atomic_save(model, self.run_dir / BEST_MODEL)
        plot_curves(self.run_dir / "curve.png", {self.config.name: rows}, title=self.config.name)
        if logger is not None:
            for k in ("collision_rate", "arrival_rate", "timeout_rate", "mean_return", "mean_steps", "mean_speed"):
                logger.record(f"eval/{k}", row[k])
        return row

    def close(self) -> None:
        if self._eval_env is not None:
            self._eval_env.close()
            self._eval_env = None

    # ------------------------------------------------------------------ private
    def _write_meta(self, done: int, startup_s: float, book, interrupted: bool, closed: bool = True) -> None:
        """Write config.json; the current session (if ``book``) replaces its earlier record, so a run killed hard
        keeps the account up to its last checkpoint (``closed: false``)."""
        sessions = list(self._sessions_before)
        wall = time.perf_counter() - self._t_session
        steps = self.trained_steps - done
        if book is not None:
            roll, ev = getattr(book, "rollout_s", 0.0), getattr(book, "eval_s", 0.0)
            sessions.append({
                "from_step": int(done), "to_step": self.trained_steps, "wall_s": round(wall, 1),
                "startup_s": round(startup_s, 2), "rollout_s": round(roll, 1), "eval_s": round(ev, 1),
                "steps_per_s": round(steps / (wall - ev), 2) if steps and wall > ev else None,
                "rollout_steps_per_s": round(steps / roll, 2) if steps and roll > 0 else None,
                "n_envs": self.config.n_envs, "vec_backend": self.config.vec_backend,
                "loadavg_1m": round(os.getloadavg()[0], 2), "interrupted": interrupted, "closed": closed,
                **self._provenance,
            })
        self.meta["sessions"] = sessions
        cfg = self.config
        out = {
            "ppo_config": cfg.to_dict(),
            "env_id": cfg.env_id, "visibility": cfg.visibility, "perception": cfg.perception, "seed": cfg.seed,
            "env_config": env_config(cfg.env_id, cfg.visibility, cfg.perception, cfg.env_extra),
            "trained_steps": self.trained_steps, "sessions": sessions,
            "compute_s": round(sum(s["wall_s"] for s in sessions), 1),
            "versions": self.meta.get("versions", {}),
        }
        write_json_atomic(self.run_dir / "config.json", out)
        self.meta.update(out)
