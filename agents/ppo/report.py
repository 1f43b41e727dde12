"""The learning-curve table of a folder of PPO runs (one row per run and evaluation), and one plot per env."""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path

from simvis.io import write_atomic, write_json_atomic

from .curve import plot_curves, read_curve
from .run import read_run_config

__all__ = ["find_runs", "summarize_runs"]


def find_runs(root: str | os.PathLike) -> list[Path]:
    """Every PPO run directory (a ``config.json`` with ``ppo_config``) under ``root``, sorted."""
    root = Path(root)
    runs = sorted(p.parent for p in root.rglob("config.json") if "ppo_config" in read_run_config(p.parent))
    if not runs:
        raise ValueError(f"no PPO runs (config.json with ppo_config) under {root.resolve()}")
    return runs


def summarize_runs(root: str | os.PathLike, out: str | os.PathLike | None = None) -> dict:
    """Collect the curves of the runs under ``root``; write ``summary.md``, ``summary.json`` and per-env
    ``curves-<env>.png`` into ``out`` (default ``root``). Returns the summary dict."""
    root = Path(root)
    out = Path(out) if out is not None else root
    runs = []
    for d in find_runs(root):
        raw = read_run_config(d)
        cfg = raw["ppo_config"]
        sessions = raw.get("sessions", [])
        rates = [s["steps_per_s"] for s in sessions if s.get("steps_per_s")]
        runs.append({
            "run": str(d.relative_to(root)), "env_id": cfg["env_id"], "arm": f"vis={cfg['visibility']} {cfg['perception']}",
            "seed": cfg["seed"], "budget": cfg["steps"], "trained_steps": raw.get("trained_steps", 0),
            "finished": (d / "model.zip").exists() and raw.get("trained_steps", 0) >= cfg["steps"],
            "compute_s": raw.get("compute_s", 0.0), "steps_per_s": rates, "curve": read_curve(d / "curve.csv"),
        })
    lines = ["| env | arm (visibility, perception) | seed | steps | eval collision rate | eval arrival rate | "
             "eval timeout rate | eval return | finished |", "|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        for row in r["curve"]:
            lines.append(f"| {r['env_id'].split('/')[-1]} | {r['arm']} | {r['seed']} | {row['step']} | "
                         f"{row['collision_rate']:.2f} | {row['arrival_rate']:.2f} | {row['timeout_rate']:.2f} | "
                         f"{row['mean_return']:.2f} | {'yes' if r['finished'] else 'no'} |")
    total = sum(r["compute_s"] for r in runs)
    rates = [x for r in runs for x in r["steps_per_s"]]
    lines += ["", f"{len(runs)} runs, {sum(r['trained_steps'] for r in runs)} env steps, "
              f"{total / 3600:.2f} h of training wall time; training steps/s per session: "
              f"{', '.join(f'{x:.1f}' for x in rates) or 'n/a'}. Evaluation: {runs[0]['curve'][0]['episodes'] if runs[0]['curve'] else 0} "
              "held-out episodes per point (seeds 5,000,000...)."]
    summary = {"runs": runs, "compute_s": total}
    write_atomic(out / "summary.md", lambda f: f.write("\n".join(lines) + "\n"))
    write_json_atomic(out / "summary.json", summary)
    by_env: dict[str, dict] = defaultdict(dict)
    for r in runs:
        by_env[r["env_id"]][f"{r['arm']} s{r['seed']}"] = r["curve"]
    for env_id, curves in by_env.items():
        plot_curves(out / f"curves-{env_id.split('/')[-1]}.png", curves, title=env_id)
    return summary
