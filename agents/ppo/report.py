"""The learning-curve table of a folder of PPO runs (one row per run and evaluation), and one plot per env."""

from __future__ import annotations

import json
import os
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np

from simvis.io import write_atomic, write_json_atomic

from ..frame_stack import newest_frame
from ..stats import seed_mean_interval
from .config import PPOConfig
from .curve import evaluate, plot_curves, read_curve, validation_seeds
from .plateau import PLATEAU_MARGIN, PLATEAU_WINDOW, plateau_check
from .run import PPORun, read_run_config
from .train_env import make_train_env

__all__ = ["evaluate_run", "find_runs", "planner_reference", "reference_config", "reference_key", "seed_level_curve",
           "summarize_runs"]


def _evaluate_in(config: PPOConfig, build, episodes: int) -> dict:
    """:func:`agents.ppo.curve.evaluate` on the first ``episodes`` held-out seeds, in ``config``'s training env
    (wrappers included); ``build(env) -> (policy, reset)`` makes the policy for that env. Adds
    ``mean_discounted_return`` under ``config.gamma``, the objective PPO maximises."""
    env = make_train_env(config, monitor=False)
    try:
        policy, reset = build(env)
        return evaluate(policy, env, validation_seeds(episodes), reset=reset, gamma=config.gamma)
    finally:
        env.close()


def reference_config(config: PPOConfig, visibility: str = "off", episodes: int | None = None,
                     env_extra: dict | None = None) -> PPOConfig:
    """The config a rule planner's reference row runs in beside the runs of ``config``: the same env, perception,
    reward and held-out seeds (the first ``episodes``, default the run's ``eval_episodes``), ``env_extra`` merged
    over the env config, the planner's column ``visibility``, no lane-change guard (a rule planner checks its own
    lane changes) and training seed 0 (evaluation does not use it)."""
    return replace(config, visibility=visibility, seed=0, lane_change_guard=None,
                   eval_episodes=config.eval_episodes if episodes is None else episodes,
                   env_extra={**config.env_extra, **(env_extra or {})})


def reference_key(planner: str, config: PPOConfig) -> str:
    """The identity of a reference row (:func:`reference_config`'s output run by ``planner``): one row per key."""
    vis = "" if config.visibility == "off" else f"|vis={config.visibility}"
    return (f"{planner}|{config.env_id}|{config.perception}|{json.dumps(config.env_extra, sort_keys=True)}|"
            f"{config.eval_episodes}|collision_penalty={config.reward.collision_penalty:g}{vis}")


def planner_reference(config: PPOConfig, planner: str = "idm-mobil") -> dict:
    """A rule planner (``agents.rule_based``) evaluated like a learning-curve point of ``config``: same env,
    perception, reward and held-out seeds, so its row can stand beside the PPO curves."""
    from ..rule_based import make_planner

    def build(env):
        pol = make_planner(planner, env)
        # the planner decodes the env's own observation: the newest frame of the stack
        return (lambda obs: pol(newest_frame(obs))), pol.reset

    return {"planner": planner, **_evaluate_in(config, build, config.eval_episodes)}


def evaluate_run(run_dir: str | os.PathLike, episodes: int, lane_change_guard: str | None = None,
                 env_extra: dict | None = None) -> dict:
    """A run's final model on the first ``episodes`` held-out seeds of its curve, in its own env except for the
    lane-change guard (``agents.lane_change_guard``: None or a veto action), which this call sets: a policy
    trained without the guard evaluated behind one, or the reverse; and ``env_extra``, env config merged over the
    run's own (a policy evaluated on a variant of the scene it was trained on, e.g. ``{"hazard_probability":
    0.5}`` for the cut-out). Returns the curve's columns plus the run's name, trained steps, the guard and the
    env config changes."""
    run = PPORun.load(run_dir)
    extra = dict(env_extra or {})
    cfg = replace(run.config, lane_change_guard=lane_change_guard, env_extra={**run.config.env_extra, **extra})
    res = _evaluate_in(cfg, lambda env: (run.predict, None), episodes)
    return {"run": run.config.name, "trained_steps": run.trained_steps,
            "trained_with_guard": run.config.lane_change_guard, "lane_change_guard": lane_change_guard,
            "env_extra": extra, **res}


def seed_level_curve(curves: dict[int, list[dict]], key: str = "collision_rate") -> list[dict]:
    """An arm's learning curve with the training seed as the unit: at each step that every run of the arm has
    evaluated, the runs' values of ``key`` (one per seed), their mean with a t interval over the seeds
    (:func:`agents.stats.seed_mean_interval`), and the change from each run's first evaluation (step 0: the
    warm-started clone before PPO's first update, or the untrained policy), paired by run, with its interval.

    ``curves``: seed -> that run's curve rows (``step`` and ``key`` per row). Arms of one run get no rows.

    >>> rows = seed_level_curve({0: [{"step": 0, "collision_rate": 0.3}, {"step": 10, "collision_rate": 0.2}],
    ...                          1: [{"step": 0, "collision_rate": 0.4}, {"step": 10, "collision_rate": 0.2}]})
    >>> [(r["step"], r["values"], round(r["mean"], 2), round(r["change"], 2)) for r in rows]
    [(0, [0.3, 0.4], 0.35, 0.0), (10, [0.2, 0.2], 0.2, -0.15)]
    """
    if len(curves) < 2:
        return []
    seeds = sorted(curves)
    by_step = [{row["step"]: float(row[key]) for row in curves[s]} for s in seeds]
    steps = sorted(set.intersection(*(set(d) for d in by_step)))
    if not steps:
        return []
    first = steps[0]
    out = []
    for step in steps:
        values = [d[step] for d in by_step]
        ci = seed_mean_interval(values)
        change = seed_mean_interval([d[step] - d[first] for d in by_step])
        out.append({"step": step, "seeds": seeds, "values": values, "mean": ci["mean"], "lo": ci["lo"],
                    "hi": ci["hi"], "from_step": first, "change": change["mean"], "change_lo": change["lo"],
                    "change_hi": change["hi"]})
    return out


def find_runs(root: str | os.PathLike) -> list[Path]:
    """Every PPO run directory (a ``config.json`` with ``ppo_config``) under ``root``, sorted."""
    root = Path(root)
    runs = sorted(p.parent for p in root.rglob("config.json") if "ppo_config" in read_run_config(p.parent))
    if not runs:
        raise ValueError(f"no PPO runs (config.json with ppo_config) under {root.resolve()}")
    return runs


def summarize_runs(root: str | os.PathLike, out: str | os.PathLike | None = None,
                   reference: str | None = None) -> dict:
    """Collect the curves of the runs under ``root``; write ``summary.md``, ``summary.json`` and per-env
    ``curves-<env>.png`` into ``out`` (default ``root``). Returns the summary dict.

    ``reference``: a rule planner (``"idm-mobil"``) evaluated once per (env, perception) on the runs' held-out
    seeds (:func:`planner_reference`), kept in ``out/reference.json`` and listed under the table.
    """
    root = Path(root)
    out = Path(out) if out is not None else root
    runs = []
    for d in find_runs(root):
        raw = read_run_config(d)
        cfg = raw["ppo_config"]
        sessions = raw.get("sessions", [])
        rates = [s["steps_per_s"] for s in sessions if s.get("steps_per_s")]
        runs.append({
            "run": str(d.relative_to(root)), "env_id": cfg["env_id"], "arm": f"vis={cfg['visibility']} {cfg['perception']}"
                   + (f" guard={cfg['lane_change_guard']}" if cfg.get("lane_change_guard") else "")
                   + (f" bc={cfg['warm_start']}" if cfg.get("warm_start") else ""),
            "seed": cfg["seed"], "budget": cfg["steps"], "trained_steps": raw.get("trained_steps", 0),
            "finished": (d / "model.zip").exists() and raw.get("trained_steps", 0) >= cfg["steps"],
            "compute_s": raw.get("compute_s", 0.0), "steps_per_s": rates, "curve": read_curve(d / "curve.csv"),
        })
    lines = ["| env | arm (visibility, perception) | seed | steps | episodes | eval collision rate | eval arrival rate | "
             "eval timeout rate | eval mean speed (m/s) | eval return | finished |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        for row in r["curve"]:
            lines.append(f"| {r['env_id'].split('/')[-1]} | {r['arm']} | {r['seed']} | {row['step']} | {row['episodes']} | "
                         f"{row['collision_rate']:.2f} | {row['arrival_rate']:.2f} | {row['timeout_rate']:.2f} | "
                         f"{row['mean_speed']:.1f} | {row['mean_return']:.2f} | {'yes' if r['finished'] else 'no'} |")
    total = sum(r["compute_s"] for r in runs)
    rates = [x for r in runs for x in r["steps_per_s"]]
    speed = (f"median {np.median(rates):.1f} ({min(rates):.1f}-{max(rates):.1f}) over {len(rates)} sessions"
             if rates else "n/a")
    counts = sorted({row["episodes"] for r in runs for row in r["curve"]})
    episodes = "-".join(str(c) for c in counts[:: max(len(counts) - 1, 1)]) if counts else "0"
    lines += ["", f"{len(runs)} runs, {sum(r['trained_steps'] for r in runs)} env steps, "
              f"{total / 3600:.2f} h of training wall time; training steps/s per session: {speed}. "
              f"Evaluation: {episodes} held-out episodes per point (seeds 5,000,000...; the count of each point in "
              "its row)."]
    arm_seeds: dict[tuple[str, str], dict[int, list[dict]]] = defaultdict(dict)  # (env, arm) -> seed -> curve
    for r in runs:
        arm_seeds[(r["env_id"], r["arm"])][int(r["seed"])] = r["curve"]
    seed_level = {key: seed_level_curve(c) for key, c in sorted(arm_seeds.items())}
    if any(seed_level.values()):
        lines += ["", "Per arm with the training seed as the unit (arms of two or more runs; the steps every run of "
                  "the arm has evaluated): the runs' validation collision rates, their mean with a 95 % t interval "
                  "over the seeds, and the change from each run's first evaluation (the clone before PPO's first "
                  "update, where the run was warm-started), paired by run:", "",
                  "| env | arm | step | seeds | collision rate by seed | mean [95 %, seeds as the unit] | "
                  "change from step 0 [95 %] |", "|---|---|---|---|---|---|---|"]
        for (env_id, arm), rows in seed_level.items():
            for q in rows:
                lines.append(f"| {env_id.split('/')[-1]} | {arm} | {q['step']} | {len(q['seeds'])} | "
                             + ", ".join(f"{v:.3f}" for v in q["values"])
                             + f" | {q['mean']:.3f} [{q['lo']:.3f}, {q['hi']:.3f}] | "
                             + (f"{q['change']:+.3f} [{q['change_lo']:+.3f}, {q['change_hi']:+.3f}]"
                                if q["step"] != q["from_step"] else "-") + " |")
    plateaus = {key: plateau_check(list(curves.values())) for key, curves in sorted(arm_seeds.items())}
    lines += ["", f"Plateau check per arm (`agents.ppo.plateau`): per run the newest {PLATEAU_WINDOW} evaluations "
              f"against the {PLATEAU_WINDOW} before them, seeds pooled; flat when the 95 % interval of the change in "
              f"collision rate (Newcombe) lies inside +-{PLATEAU_MARGIN:.2f}:", "",
              "| env | arm | runs | steps of the last window | collision rate, previous -> last | change [95 %] | "
              "mean speed, previous -> last | flat |", "|---|---|---|---|---|---|---|---|"]
    for (env_id, arm), p in plateaus.items():
        if p["flat"] is None:
            lines.append(f"| {env_id.split('/')[-1]} | {arm} | {p['runs']} | - | - | - | - | not yet: {p['reason']} |")
            continue
        lines.append(f"| {env_id.split('/')[-1]} | {arm} | {p['runs']} | {p['steps_last'][0]}-{p['steps_last'][1]} | "
                     f"{p['previous']:.3f} -> {p['last']:.3f} ({p['n_previous']} / {p['n_last']} episodes) | "
                     f"{p['diff']:+.3f} [{p['lo']:+.3f}, {p['hi']:+.3f}] | {p['speed_previous']:.1f} -> "
                     f"{p['speed_last']:.1f} m/s | {'yes' if p['flat'] else 'no'} |")
    refs = {}
    if reference:
        ref_path = out / "reference.json"
        refs = json.loads(ref_path.read_text()) if ref_path.exists() else {}
        for d in find_runs(root):
            cfg = reference_config(PPOConfig.from_dict(read_run_config(d)["ppo_config"]))
            key = reference_key(reference, cfg)
            if key not in refs:
                refs[key] = planner_reference(cfg, reference)
                write_json_atomic(ref_path, refs)
        lines += ["", "Reference on the same held-out seeds, env and reward:", "",
                  "| planner | env | perception | episodes | collision rate | arrival rate | timeout rate | mean speed | "
                  "return |", "|---|---|---|---|---|---|---|---|---|"]
        for key, r in sorted(refs.items()):
            name, env_id, perception = key.split("|")[:3]
            lines.append(f"| {name} | {env_id.split('/')[-1]} | {perception} | {r['episodes']} | "
                         f"{r['collision_rate']:.2f} | {r['arrival_rate']:.2f} | {r['timeout_rate']:.2f} | "
                         f"{r['mean_speed']:.1f} | {r['mean_return']:.2f} |")
    summary = {"runs": runs, "compute_s": total, "reference": refs,
               "seed_level": {f"{env_id}|{arm}": rows for (env_id, arm), rows in seed_level.items() if rows},
               "plateau": {f"{env_id}|{arm}": p for (env_id, arm), p in plateaus.items()}}
    write_atomic(out / "summary.md", lambda f: f.write("\n".join(lines) + "\n"))
    write_json_atomic(out / "summary.json", summary)
    by_env: dict[str, dict] = defaultdict(dict)
    for r in runs:
        by_env[r["env_id"]][f"{r['arm']} s{r['seed']}"] = r["curve"]
    for env_id, curves in by_env.items():
        plot_curves(out / f"curves-{env_id.split('/')[-1]}.png", curves, title=env_id)
    return summary
