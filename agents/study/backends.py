"""Execution of the study's jobs: one job = (arm, training seed, chunk of evaluation seeds).

Jobs run serially, in a ``ProcessPoolExecutor`` (default, spawned processes) or as Ray tasks (one task per
episode, ``backend="ray"``). A job that fails raises :class:`JobError` in the calling process: one line naming
the arm, the seeds and the cause.
"""

from __future__ import annotations

import os
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import fields

import numpy as np

from simvis.outputs import interrupted

from .grid import PPO_PLANNER_POLICY, PPO_PLANNERS, VISIBILITY_PLANNERS, Arm

BACKENDS = ("serial", "process", "ray")


class JobError(ValueError):
    """A study job failed; the message is one line with the arm, its seeds and the cause."""


def make_env_for(arm: Arm):
    """The evaluation env of an arm (the config its PPO runs must have been trained with)."""
    from agents.arm_env import make_env

    return make_env(arm.scenario, arm.env_config())


def run_serves_arm(run_config: dict, arm: Arm) -> str | None:
    """Why the PPO run with this ``config.json`` cannot serve ``arm``, or None if it can.

    A run serves an arm only if its env id, its exact env config (scenario config, perception, visibility; the
    column's old spelling ``True`` / ``False`` read as ``"on"`` / ``"off"``) equal the arm's, it was trained
    behind a lane-change guard exactly when the arm is ``ppo-guard`` (which
    evaluates it behind the same guard; ``ppo`` arms run the bare env), and its policy input layer is the arm's
    (:data:`agents.study.grid.PPO_PLANNER_POLICY`: ego-attention for ``ppo-attn``, the MLP for the others).
    """
    policy = (run_config.get("ppo_config") or {}).get("policy", "mlp")  # runs before the field: the MLP
    want_policy = PPO_PLANNER_POLICY.get(arm.planner)
    if want_policy is not None and policy != want_policy:
        return f"trained with policy={policy!r}; a {arm.planner} arm evaluates policy={want_policy!r} runs"
    guard = (run_config.get("ppo_config") or {}).get("lane_change_guard")
    if arm.planner == "ppo" and guard is not None:
        return f"trained with lane_change_guard={guard!r}; a ppo arm runs without one (the ppo-guard arms use it)"
    if arm.planner == "ppo-guard" and guard is None:
        return "trained without a lane-change guard; a ppo-guard arm evaluates a policy behind the guard it learned with"
    want = arm.env_config()
    got_id = run_config.get("env_id", (run_config.get("ppo_config") or {}).get("env_id"))
    if got_id != arm.scenario:
        return f"trained on env {got_id!r}, the arm runs {arm.scenario!r}"
    got = run_config.get("env_config")
    if not isinstance(got, dict):
        return "its config.json has no env_config"
    if "visibility_feature" in got:  # runs trained before the one spelling hold True / False: read as on / off
        from envs import visibility_column

        try:
            got = {**got, "visibility_feature": visibility_column(got["visibility_feature"],
                                                                  "config.json env_config 'visibility_feature'")}
        except ValueError as exc:
            return str(exc)
    for key in sorted(set(want) | set(got)):
        if got.get(key) != want.get(key):
            return f"trained with {key}={got.get(key)!r}, the arm wants {key}={want.get(key)!r}"
    return None


def run_collision_penalty(run_config: dict) -> float:
    """The collision penalty a PPO run was trained with (from its ``config.json``)."""
    from agents.reward import RewardConfig

    reward = (run_config.get("ppo_config") or {}).get("reward") or {}
    return float(reward.get("collision_penalty", RewardConfig().collision_penalty))


def planner_kwargs(arm: Arm) -> dict:
    """The parameter objects of a rule arm's planner (``params=IDMParams(...)`` plus ``vis=`` or ``calibrated=``),
    built from ``arm.params``: an unknown name or a bad value raises ``ValueError`` naming the arm, so the study
    can check a sweep before any worker starts."""
    from agents.rule_based import IDMParams, VisibilityParams

    from .grid import PLANNER_NAMES

    if arm.planner not in PLANNER_NAMES:  # a registered planner of the user's: f(env, **params), plain values
        return dict(arm.params)
    idm_keys = {f.name for f in fields(IDMParams)}
    if arm.planner == "visibility-calibrated":
        from agents.calibrated_planner import CalibratedParams

        extra_cls, extra_arg = CalibratedParams, "calibrated"
    elif arm.planner in (*VISIBILITY_PLANNERS, "idm-creep"):
        extra_cls, extra_arg = VisibilityParams, "vis"
    else:
        extra_cls, extra_arg = None, None
    extra_keys = {f.name for f in fields(extra_cls)} if extra_cls else set()
    unknown = sorted({k for k, _ in arm.params} - idm_keys - extra_keys)
    if unknown:
        raise ValueError(f"arm {arm.name}: unknown planner parameter(s) {unknown} for {arm.planner}; known: "
                         f"{sorted(idm_keys | extra_keys)}")
    try:
        kwargs = {"params": IDMParams(**{k: v for k, v in arm.params if k in idm_keys})}
        if extra_cls:
            kwargs[extra_arg] = extra_cls(**{k: v for k, v in arm.params if k in extra_keys})
    except ValueError as e:
        raise ValueError(f"arm {arm.name}: {e}") from None
    return kwargs


def planner_for(arm: Arm, env, run: str | None = None):
    """The policy of an arm: a rule planner with the arm's parameters, or the PPO run ``run`` (checked to match)."""
    if arm.planner in PPO_PLANNERS:
        from agents.ppo import PPOPolicy
        from agents.reward import RewardConfig

        pol = PPOPolicy(run, best=arm.ppo_model == "best")
        why = run_serves_arm(pol.config, arm)
        unknown = sorted({k for k, _ in arm.params} - {"collision_penalty"})
        if unknown:
            raise ValueError(f"arm {arm.name}: a PPO arm's only parameter is its training collision_penalty, "
                             f"got {unknown}")
        want = dict(arm.params).get("collision_penalty", RewardConfig().collision_penalty)
        if not why and run_collision_penalty(pol.config) != want:
            why = f"trained with collision_penalty={run_collision_penalty(pol.config):g}, the arm wants {want:g}"
        if why:
            raise ValueError(f"PPO run {run} cannot serve arm {arm.name} on {arm.scenario}: {why}")
        if arm.planner == "ppo-guard":
            from agents.lane_change_guard import GuardedPolicy

            return GuardedPolicy(pol, env, pol.config["ppo_config"]["lane_change_guard"])
        return pol
    from agents.rule_based import make_planner

    planner = make_planner(arm.planner, env, **planner_kwargs(arm))
    if arm.visibility == "shuffled":
        from agents.observation import kinematics_settings

        return ShuffledColumn(planner, kinematics_settings(env)["features"])
    return planner


class ShuffledColumn:
    """A policy wrapper that permutes the observation's visibility column (its last) among the listed rows.

    The planner gets the same visibility values, but no longer attached to the objects they belong to: the
    control for "the column carries information about *that* object". Seeded from each episode's first
    observation, so every backend shuffles alike.
    """

    def __init__(self, policy, features: list[str]) -> None:
        if not features or features[-1] != "visibility" or "presence" not in features:
            raise ValueError(f"a shuffled column needs 'presence' and a last 'visibility' feature, got {features}")
        self._presence = features.index("presence")
        self.policy = policy
        self.name = f"{getattr(policy, 'name', 'policy')}+shuffled"
        self._rng = None

    def reset(self) -> None:
        self._rng = None
        if hasattr(self.policy, "reset"):
            self.policy.reset()

    def __call__(self, obs) -> int:
        obs = np.array(obs, dtype=np.float64, copy=True)
        if self._rng is None:
            self._rng = np.random.default_rng(zlib.crc32(obs.tobytes()))
        rows = np.flatnonzero(obs[1:, self._presence] > 0.5) + 1  # row 0 is the ego
        obs[rows, -1] = obs[self._rng.permutation(rows), -1]
        return self.policy(obs)


def episode_row(arm: Arm, train_index: int, run: str | None, log, policy=None) -> dict:
    """One row of episodes.csv: the arm, the seed, :func:`agents.metrics.episode_metrics` and, for the visibility
    rules, the share of decisions at which each rule's condition held (``rule_V1`` ...)."""
    from agents.metrics import episode_metrics

    counts = getattr(getattr(policy, "policy", policy), "rule_counts", None)
    rules = {}
    if counts:
        n = max(counts["decisions"], 1)
        rules = {f"rule_{k}": counts[k] / n for k in counts if k != "decisions"}
    return {
        "scenario": arm.scenario, "arm": arm.name, "family": arm.family, "planner": arm.planner,
        "visibility": arm.visibility, "perception": arm.perception,
        "params": ";".join(f"{k}={v!r}" for k, v in arm.params), "env_extra": arm.env_extra,
        "ppo_model": arm.ppo_model, "train_index": train_index, "run": run or "",
        "eval_seed": int(log.meta["seed"]), "steps": log.meta["steps"], "wall_s": log.meta["wall_s"],
        **episode_metrics(log), **rules,
    }


def run_job(job: dict) -> list[dict]:
    """Run the episodes of one job; returns one row (:func:`episode_row`) per evaluation seed."""
    import torch

    from agents.rollout import record_episode

    torch.set_num_threads(1)
    arm = Arm.from_dict(job["arm"])
    env = make_env_for(arm)
    try:
        policy = planner_for(arm, env, job["run"])
        return [episode_row(arm, job["train_index"], job["run"], record_episode(env, policy, seed), policy)
                for seed in job["seeds"]]
    finally:
        env.close()


def _describe(job: dict) -> str:
    arm = job["arm"]
    seeds = job["seeds"]
    span = f"{seeds[0]}..{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    run = f", run {job['run']}" if job.get("run") else ""
    return f"{arm['scenario']} {Arm.from_dict(arm).name}{run}, seeds {span}"


def _run_job_safe(job: dict) -> list[dict] | str:
    """:func:`run_job`, but a failure comes back as a one-line string (workers' tracebacks do not cross)."""
    try:
        return run_job(job)
    except Exception as e:  # noqa: BLE001 - reported to the caller as one line
        if interrupted(e) is not None:  # a Ctrl-C that numba or pickle wrapped: the caller's to handle
            raise
        cause = str(e).strip().splitlines()[0] if str(e).strip() else ""
        return f"job {_describe(job)} failed: {type(e).__name__}: {cause}"


def _check(out):
    if isinstance(out, str):
        raise JobError(out)
    return out


def _start_worker() -> None:
    """Pool initializer: a worker ignores Ctrl-C (the parent stops it) and exits when the parent dies."""
    from simvis.outputs import exit_with_parent

    exit_with_parent()


def run_jobs(jobs: list[dict], backend: str = "process", workers: int | None = None, progress: bool = True,
             on_rows=None) -> list[dict]:
    """Run jobs serially, in a process pool (``workers`` processes, default all cores) or on Ray.

    Returns the rows in job order. ``on_rows(index, rows)``, if given, is called in this process as each job
    finishes (in any order), e.g. to append them to a journal that survives a crash. A failed job raises
    :class:`JobError` at once; Ctrl-C raises ``KeyboardInterrupt`` after stopping the workers.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    workers = int(workers or os.cpu_count() or 1)
    done: dict[int, list[dict]] = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=sum(len(j["seeds"]) for j in jobs), unit="episode", dynamic_ncols=True, mininterval=2.0)

    def finished(index: int, out) -> None:
        done[index] = _check(out)
        if on_rows is not None:
            on_rows(index, done[index])
        if bar:
            bar.update(len(done[index]))

    try:
        if backend == "serial":
            for i, j in enumerate(jobs):
                finished(i, _run_job_safe(j))
        elif backend == "process":
            _run_pool(jobs, workers, finished)
        else:
            _run_ray(jobs, workers, finished)
    finally:
        if bar:
            bar.close()
    return [r for i in range(len(jobs)) for r in done.get(i, [])]


def _run_pool(jobs: list[dict], workers: int, finished) -> None:
    """Spawned worker processes; on a failure or Ctrl-C the workers are stopped at once (not waited for)."""
    import multiprocessing as mp
    from concurrent.futures import as_completed

    before = {p.pid for p in mp.active_children()}
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_start_worker)
    try:
        futures = {ex.submit(_run_job_safe, j): i for i, j in enumerate(jobs)}
        for fut in as_completed(futures):
            finished(futures[fut], fut.result())
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        for p in mp.active_children():  # only this pool's workers: a running job is not waited for
            if p.pid not in before:
                p.terminate()
        raise
    finally:
        ex.shutdown(wait=True)


def _run_ray(jobs: list[dict], workers: int, finished) -> None:
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs ray: pip install 'simvis[ray]'") from None
    if not ray.is_initialized():
        if os.environ.get("RAY_ADDRESS"):  # a running cluster
            ray.init(log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(_run_job_safe)
    # One Ray task per (arm, training seed, evaluation seed): the unit a cluster schedules.
    pending = {}
    for i, j in enumerate(jobs):
        for s in j["seeds"]:
            pending[remote.remote({**j, "seeds": [s]})] = (i, s)
    parts: dict[int, dict[int, list[dict]]] = {}
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                i, s = pending.pop(ref)
                parts.setdefault(i, {})[s] = _check(ray.get(ref))
                if len(parts[i]) == len(jobs[i]["seeds"]):  # a job is finished when all its episodes are
                    finished(i, [r for s in jobs[i]["seeds"] for r in parts[i][s]])
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
