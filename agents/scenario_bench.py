"""Measure the occlusion scenarios: IDM+MOBIL under ``oracle`` and ``occluded`` perception, seeded episodes.

Per (scenario, perception) arm, over the same episode seeds:

* **collision rate** with its Wilson 95 % interval (statsmodels' ``proportion_confint``);
* **hidden-hazard share**: the share of episodes whose collision partner was hidden from the ego's perception at
  the *last avoidable decision* -- the last policy step from which braking at 6 m/s^2 would still have avoided
  the collision (:func:`agents.metrics.last_avoidable_decision`, recorded with
  :func:`agents.rollout.record_episode`). Episodes without a collision have no conflict partner and count as no
  hidden hazard, so this share is at most the collision rate;
* **CPU seconds per episode** (``time.process_time`` around the recorded episode: env, planner and recorder).

The bar (issue 9): under ``occluded`` a hidden-hazard share >= 25 %, a collision rate >= twice the oracle's, and
<= 1.5 s CPU per IDM+MOBIL episode. :func:`bar` checks it per scenario.
"""

from __future__ import annotations

import os
import time

import gymnasium as gym
import numpy as np
from statsmodels.stats.proportion import proportion_confint

import envs  # noqa: F401  (registers the ids)

from .metrics import last_avoidable_decision
from .rollout import record_episode
from .rule_based import make_planner

SCENARIOS = ("simvis/cutout-v0", "simvis/occluded-merge-v0", "simvis/left-turn-v0", "simvis/intersection-fast-v0")
PERCEPTIONS = ("oracle", "occluded")
SEED_BASE = 9_000_000
"""Episode seeds are ``SEED_BASE + i``: away from the training and study seeds."""

BAR_HIDDEN_SHARE = 0.25
BAR_RATE_RATIO = 2.0
BAR_CPU_S = 1.5


def run_episode(env, planner, seed: int) -> dict:
    """One recorded IDM+MOBIL episode: outcome, hidden-hazard flag and CPU seconds, as a flat dict."""
    t0 = time.process_time()
    log = record_episode(env, planner, seed)
    cpu = time.process_time() - t0
    lad = last_avoidable_decision(log)
    collided = bool(log.crashed.any())
    return {
        "seed": int(seed),
        "collided": collided,
        "partner": None if log.partner is None else int(log.partner),
        "lad_status": lad["status"],
        "hidden_hazard": bool(lad["status"] == "avoidable" and lad["partner_hidden"]),
        "partner_visibility": lad["partner_visibility"],
        "steps": int(log.meta["steps"]),
        "cpu_s": float(cpu),
    }


def run_arm(env_id: str, perception: str, n_episodes: int, seed_base: int = SEED_BASE,
            planner: str = "idm-mobil", progress=None) -> list[dict]:
    """``n_episodes`` seeded episodes of one (scenario, perception) arm; ``progress(i)`` after each, if given."""
    env = gym.make(env_id, config={"perception": perception})
    pl = make_planner(planner, env)
    rows = []
    for i in range(int(n_episodes)):
        rows.append(run_episode(env, pl, seed_base + i))
        if progress is not None:
            progress(i)
    env.close()
    return rows


def summarize_arm(rows: list[dict]) -> dict:
    """Rates with Wilson 95 % intervals and CPU statistics of one arm's episode rows."""
    n = len(rows)
    if n == 0:
        raise ValueError("summarize_arm: no episodes")
    k = sum(r["collided"] for r in rows)
    h = sum(r["hidden_hazard"] for r in rows)
    cpu = np.array([r["cpu_s"] for r in rows])
    status = {}
    for r in rows:
        status[r["lad_status"]] = status.get(r["lad_status"], 0) + 1

    def ci(x: int) -> list[float]:
        lo, hi = proportion_confint(x, n, alpha=0.05, method="wilson")
        return [float(lo), float(hi)]

    return {
        "episodes": n,
        "collisions": int(k),
        "collision_rate": k / n,
        "collision_ci95": ci(k),
        "hidden_hazard": int(h),
        "hidden_hazard_share": h / n,
        "hidden_hazard_ci95": ci(h),
        "lad_status": status,
        "cpu_s_median": float(np.median(cpu)),
        "cpu_s_mean": float(cpu.mean()),
        "cpu_s_max": float(cpu.max()),
        "steps_mean": float(np.mean([r["steps"] for r in rows])),
    }


def bar(arms: dict) -> dict:
    """The issue's bar for one scenario, from its ``{"oracle": summary, "occluded": summary}``."""
    occ, ora = arms["occluded"], arms["oracle"]
    ratio = np.inf if ora["collision_rate"] == 0 and occ["collision_rate"] > 0 else (
        occ["collision_rate"] / ora["collision_rate"] if ora["collision_rate"] > 0 else float("nan"))
    cpu = max(occ["cpu_s_mean"], ora["cpu_s_mean"])
    out = {
        "hidden_share_ok": occ["hidden_hazard_share"] >= BAR_HIDDEN_SHARE,
        "rate_ratio": None if not np.isfinite(ratio) else float(ratio),
        "rate_ratio_ok": bool(ratio >= BAR_RATE_RATIO) if not np.isnan(ratio) else False,
        "cpu_ok": cpu <= BAR_CPU_S,
    }
    out["met"] = bool(out["hidden_share_ok"] and out["rate_ratio_ok"] and out["cpu_ok"])
    return out


def table(results: dict) -> str:
    """Markdown table of ``results["scenarios"]`` (one row per scenario and perception)."""
    lines = [
        "| scenario | perception | episodes | collision rate [95 % CI] | hidden-hazard share [95 % CI] | "
        "CPU s/episode (median, mean) | bar |",
        "|---|---|---|---|---|---|---|",
    ]
    for env_id, sc in results["scenarios"].items():
        for perc in PERCEPTIONS:
            a = sc["arms"][perc]
            cr, hh = a["collision_ci95"], a["hidden_hazard_ci95"]
            b = sc["bar"]
            mark = ""
            if perc == "occluded":
                ratio = "inf" if b["rate_ratio"] is None else f"{b['rate_ratio']:.1f}"
                mark = (f"{'met' if b['met'] else 'not met'}: hidden {'ok' if b['hidden_share_ok'] else 'short'}, "
                        f"ratio {ratio} {'ok' if b['rate_ratio_ok'] else 'short'}, "
                        f"CPU {'ok' if b['cpu_ok'] else 'over'}")
            lines.append(
                f"| {env_id} | {perc} | {a['episodes']} | {a['collision_rate']:.1%} [{cr[0]:.1%}, {cr[1]:.1%}] | "
                f"{a['hidden_hazard_share']:.1%} [{hh[0]:.1%}, {hh[1]:.1%}] | "
                f"{a['cpu_s_median']:.2f}, {a['cpu_s_mean']:.2f} | {mark} |"
            )
    return "\n".join(lines)


def machine() -> dict:
    """Load and CPU count, to read the CPU figures against."""
    return {"loadavg": list(os.getloadavg()), "cpu_count": os.cpu_count()}


def run(scenarios=SCENARIOS, perceptions=PERCEPTIONS, n_episodes: int = 200, seed_base: int = SEED_BASE,
        cache_dir=None, log=print) -> dict:
    """Run every (scenario, perception) arm and summarize; with ``cache_dir`` each finished arm is stored there
    (JSON, atomically) and reused, so an interrupted run resumes where it stopped."""
    import json
    from pathlib import Path

    from simvis.io import write_json_atomic

    out = {"scenarios": {}, "episodes": {}}
    for env_id in scenarios:
        arms, rows_by = {}, {}
        for perc in perceptions:
            path = None
            if cache_dir is not None:
                path = Path(cache_dir) / f"{env_id.replace('/', '_')}-{perc}-{n_episodes}-{seed_base}.json"
            if path is not None and path.exists():
                rows = json.loads(path.read_text())
                log(f"{env_id} {perc}: {len(rows)} episodes from {path}")
            else:
                t0 = time.perf_counter()
                rows = run_arm(env_id, perc, n_episodes, seed_base)
                log(f"{env_id} {perc}: {n_episodes} episodes in {time.perf_counter() - t0:.0f} s wall")
                if path is not None:
                    write_json_atomic(path, rows)
            arms[perc] = summarize_arm(rows)
            rows_by[perc] = rows
        sc = {"arms": arms}
        if "oracle" in arms and "occluded" in arms:
            sc["bar"] = bar(arms)
        out["scenarios"][env_id] = sc
        out["episodes"][env_id] = rows_by
    return out
