"""PPO runs for the study's arms: find the trained runs of an arm, train the missing ones.

Runs live in ``<ppo_dir>/<env>-<visibility>-<perception>-s<seed>`` (``agents.ppo.PPOConfig.name``). A run serves
an arm only if its env id and exact env config (scenario config, perception, visibility) match the arm's
(:func:`agents.study.backends.run_serves_arm`).
"""

from __future__ import annotations

import json
from pathlib import Path

from agents.ppo import read_run_config

from .backends import run_serves_arm
from .grid import SCENARIO_CONFIG, Arm


def ppo_run_dir(root: Path, scenario: str, visibility: str, perception: str, seed: int) -> Path:
    """The directory of one PPO run of the study."""
    return Path(root) / f"{scenario.split('/')[-1]}-{visibility}-{perception}-s{seed}"


def find_or_train(root: Path, scenario: str, visibility: str, perception: str, seeds: int, steps: int,
                  n_envs: int = 1, progress: bool = True, log: list | None = None,
                  overrides: dict | None = None, env_extra: dict | None = None) -> Arm | None:
    """The PPO arm of (scenario, visibility, perception) with a run per training seed ``0 .. seeds - 1``.

    A missing run is trained for ``steps`` env steps (``steps <= 0``: left out); a run that exists but does not
    serve the arm raises ``ValueError`` with the reason. None when no run is found or trained. ``overrides``:
    further ``PPOConfig`` fields of the runs trained here (the quick size evaluates the curve on 1 episode);
    ``env_extra``: the scenario's study-wide env config (default :data:`SCENARIO_CONFIG`'s entry).
    """
    from agents.ppo import PPOConfig, PPORun

    extra = dict(SCENARIO_CONFIG.get(scenario, {}) if env_extra is None else env_extra)
    runs = []
    for seed in range(int(seeds)):
        d = ppo_run_dir(root, scenario, visibility, perception, seed)
        probe = Arm(scenario, "ppo", visibility, perception, (str(d),), env_extra=json.dumps(extra, sort_keys=True))
        if not (d / "model.zip").exists():
            if steps <= 0:
                continue
            fields = {"env_id": scenario, "visibility": visibility, "perception": perception, "seed": seed,
                      "steps": steps, "n_envs": max(1, int(n_envs)),
                      "vec_backend": "subproc" if n_envs > 1 else "dummy", "env_extra": extra}
            cfg = PPOConfig(**{**fields, **(overrides or {})})
            print(f"training PPO {cfg.name} ({steps} steps, {cfg.n_envs} envs) in {d}", flush=True)
            run = PPORun.train(cfg, d, resume=True, progress=progress)
            if log is not None:
                log.append({"run": str(d), **(run.last_session or {})})
        why = run_serves_arm(read_run_config(d), probe)
        if why:
            raise ValueError(f"PPO run {d} cannot serve arm {probe.name} on {scenario}: {why}")
        runs.append(str(d))
    return Arm(scenario, "ppo", visibility, perception, tuple(runs), env_extra=probe.env_extra) if runs else None


def ppo_arms(root: Path, scenarios: list[str], specs: list[tuple[str, str]], seeds: int, steps: int,
             n_envs: int = 1, progress: bool = True, log: list | None = None,
             overrides: dict | None = None, env_extra: dict | None = None) -> list[Arm]:
    """The PPO arms of a study; ``ValueError`` naming the folder searched when none is found and none trained.

    ``env_extra``: per-scenario env config ``{scenario: dict}`` (default :data:`SCENARIO_CONFIG`)."""
    arms = []
    for sc in scenarios:
        for vis, per in specs:
            arm = find_or_train(root, sc, vis, per, seeds, steps, n_envs, progress, log, overrides,
                                (env_extra or {}).get(sc))
            if arm is not None:
                arms.append(arm)
    if not arms and scenarios and specs and seeds > 0:
        wanted = ", ".join(ppo_run_dir(root, sc, v, p, 0).name for sc in scenarios for v, p in specs)
        raise ValueError(f"no PPO run found in {Path(root).resolve()} (looked for {wanted} and their other seeds) "
                         "and --ppo-steps 0 trains none: train them (scripts/train_ppo.py), point --ppo-dir at "
                         "them, or leave ppo out of --planners")
    return arms
