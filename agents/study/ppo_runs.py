"""PPO runs for the study's arms: find the trained runs of an arm, train the missing ones.

Runs live in ``<ppo_dir>/<env>-<visibility>-<perception>-s<seed>`` (``agents.ppo.PPOConfig.name``; runs behind
a lane-change guard, the ``ppo-guard`` arms, in ``...-<perception>-guard-<veto>-s<seed>``; ego-attention runs, the
``ppo-attn`` arms, in ``...-<perception>-attn-s<seed>``; runs warm-started from a rule planner, a part's
``ppo_warm_start``, with ``-bc-<planner>`` before the seed). A run serves an arm only if its env id and exact env
config (scenario config, perception, visibility) match the arm's, it was trained behind a guard exactly when the
arm is ``ppo-guard`` and its policy is the arm's (:func:`agents.study.backends.run_serves_arm`), and it was
warm-started from the part's planner (or not at all, as the part says).

The Pareto sweep of PPO is over its training reward's collision penalty: each penalty's runs live in their own
directory (several ``ppo_dir``), and an arm whose runs were trained with a penalty other than the default
(:class:`agents.reward.RewardConfig`) carries it as its parameter, ``ppo|vis=on|calibrated|collision_penalty=3``:
one family, one line on the Pareto plot.
"""

from __future__ import annotations

import json
from pathlib import Path

from agents.ppo import BEST_MODEL, read_run_config, run_name

from .backends import run_collision_penalty, run_serves_arm
from .grid import PPO_PLANNER_POLICY, Arm, scenario_config


def ppo_run_dir(root: Path, scenario: str, visibility: str, perception: str, seed: int,
                guard: str | None = None, planner: str = "ppo", warm_start: str | None = None) -> Path:
    """The directory of one PPO run of the study (``guard``: the veto action of a run behind the lane-change
    guard, None for the bare arms; ``planner``: the learned planner, whose policy layer is in the name;
    ``warm_start``: the rule planner the run was cloned from, None for runs from scratch)."""
    return Path(root) / run_name(scenario, visibility, perception, seed, guard, warm_start, PPO_PLANNER_POLICY[planner])


def penalty_params(run_configs: list[dict], where: str) -> tuple[tuple[str, float], ...]:
    """The arm parameters of PPO runs: ``(("collision_penalty", p),)`` unless ``p`` is the default; the runs of
    one arm must share it (``ValueError`` naming ``where`` otherwise)."""
    from agents.reward import RewardConfig

    penalties = sorted({run_collision_penalty(c) for c in run_configs})
    if len(penalties) > 1:
        raise ValueError(f"{where}: the PPO runs of one arm were trained with different collision penalties "
                         f"{penalties}; put each penalty's runs in its own --ppo-dir")
    if not penalties or penalties[0] == RewardConfig().collision_penalty:
        return ()
    return (("collision_penalty", penalties[0]),)


def find_or_train(root: Path, scenario: str, visibility: str, perception: str, seeds: int, steps: int,
                  n_envs: int = 1, progress: bool = True, log: list | None = None,
                  overrides: dict | None = None, env_extra: dict | None = None,
                  guard: str | None = None, planner: str | None = None, warm_start: str | None = None,
                  ppo_model: str = "final") -> Arm | None:
    """The PPO arm of (scenario, visibility, perception) with a run per training seed ``0 .. seeds - 1``;
    with ``guard`` (a veto action) the ``ppo-guard`` arm, whose runs train behind the lane-change guard;
    ``planner``: the learned planner (default ``ppo``, or ``ppo-guard`` with a guard; ``ppo-attn``: ego-attention
    runs); ``warm_start``: the runs were (or are trained) warm-started from this rule planner; ``ppo_model``:
    ``"best"`` evaluates each run's ``best.zip`` (checked to be its curve's best evaluation) instead of its final
    model.

    A missing run is trained for ``steps`` env steps (``steps <= 0``: left out); a run that exists but does not
    serve the arm raises ``ValueError`` with the reason. None when no run is found or trained. ``overrides``:
    further ``PPOConfig`` fields of the runs trained here (the quick size evaluates the curve on 1 episode);
    ``env_extra``: the scenario's study-wide env config (default :func:`agents.study.grid.scenario_config`).
    """
    from agents.ppo import PPOConfig, PPORun

    extra = dict(scenario_config(scenario) if env_extra is None else env_extra)
    planner = planner or ("ppo-guard" if guard else "ppo")
    if (planner == "ppo-guard") != bool(guard):
        raise ValueError(f"{planner}: a lane-change guard's veto goes with the ppo-guard arms only, got guard={guard!r}")
    runs = []
    for seed in range(int(seeds)):
        d = ppo_run_dir(root, scenario, visibility, perception, seed, guard, planner, warm_start)
        probe = Arm(scenario, planner, visibility, perception, (str(d),), env_extra=json.dumps(extra, sort_keys=True))
        # a run committed with the one model its table uses (best.zip, no model.zip) serves its best-model arm
        has_model = (d / "model.zip").exists() or (ppo_model == "best" and (d / BEST_MODEL).exists())
        if not has_model:
            if steps <= 0:
                continue
            fields = {"env_id": scenario, "visibility": visibility, "perception": perception, "seed": seed,
                      "steps": steps, "n_envs": max(1, int(n_envs)),
                      "vec_backend": "subproc" if n_envs > 1 else "dummy", "env_extra": extra,
                      "lane_change_guard": guard, "policy": PPO_PLANNER_POLICY[planner], "warm_start": warm_start}
            cfg = PPOConfig(**{**fields, **(overrides or {})})
            print(f"training PPO {cfg.name} ({steps} steps, {cfg.n_envs} envs) in {d}", flush=True)
            run = PPORun.train(cfg, d, resume=True, progress=progress)
            if log is not None:
                log.append({"run": str(d), **(run.last_session or {})})
        why = run_serves_arm(read_run_config(d), probe)
        cloned = (read_run_config(d).get("ppo_config") or {}).get("warm_start")
        if not why and cloned != warm_start:
            why = f"warm-started from {cloned!r}, the part's PPO runs from {warm_start!r}"
        if not why and ppo_model == "best":
            from agents.ppo import best_model_step

            try:
                best_model_step(d)
            except ValueError as e:
                why = str(e)
        if why:
            raise ValueError(f"PPO run {d} cannot serve arm {probe.name} on {scenario}: {why}")
        runs.append(str(d))
    if not runs:
        return None
    params = penalty_params([read_run_config(r) for r in runs], f"{root} ({visibility}, {perception})")
    return Arm(scenario, planner, visibility, perception, tuple(runs), params=params, env_extra=probe.env_extra,
               ppo_model=ppo_model)


def ppo_arms(root: Path | str | list, scenarios: list[str], specs: list[tuple[str, str]], seeds: int, steps: int,
             n_envs: int = 1, progress: bool = True, log: list | None = None,
             overrides: dict | None = None, env_extra: dict | None = None,
             guard: str | None = None, planner: str | None = None, warm_start: str | None = None,
             ppo_model: str = "final") -> list[Arm]:
    """The PPO arms of a study; ``ValueError`` naming the folder searched when none is found and none trained.
    ``guard``: the ``ppo-guard`` arms instead, runs behind the lane-change guard with this veto action;
    ``planner``, ``warm_start`` and ``ppo_model`` as in :func:`find_or_train`.

    ``root``: one directory of runs, or several (a list, or a comma-separated string): the collision-penalty
    sweep, one directory per penalty (missing runs are trained in the first only). ``env_extra``: per-scenario
    env config ``{scenario: dict}`` (default :data:`SCENARIO_CONFIG`)."""
    roots = [Path(r) for r in (root.split(",") if isinstance(root, str) else root if isinstance(root, list)
                               else [root]) if str(r).strip()]
    arms: list[Arm] = []
    for i, r in enumerate(roots):
        for sc in scenarios:
            for vis, per in specs:
                arm = find_or_train(r, sc, vis, per, seeds, steps if i == 0 else 0, n_envs, progress, log,
                                    overrides, (env_extra or {}).get(sc), guard, planner, warm_start, ppo_model)
                if arm is None:
                    continue
                twin = next((a for a in arms if (a.scenario, a.name) == (arm.scenario, arm.name)), None)
                if twin is not None:
                    raise ValueError(f"PPO arm {arm.name} on {sc} is served by two directories, {twin.ppo_runs[0]} "
                                     f"and {arm.ppo_runs[0]}: each --ppo-dir must hold another collision penalty")
                arms.append(arm)
    if not arms and scenarios and specs and seeds > 0:
        wanted = ", ".join(ppo_run_dir(roots[0], sc, v, p, 0, guard, planner or ("ppo-guard" if guard else "ppo"),
                                       warm_start).name for sc in scenarios for v, p in specs)
        raise ValueError(f"no PPO run found in {', '.join(str(r.resolve()) for r in roots)} (looked for {wanted} "
                         "and their other seeds) and --ppo-steps 0 trains none: train them (scripts/train_ppo.py), "
                         "point --ppo-dir at them, or leave ppo out of --planners")
    return arms
