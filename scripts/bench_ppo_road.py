"""PPO training steps/s of the road-visibility arms against the column arms (issue 30), at the first rung's settings.

    python scripts/bench_ppo_road.py [--steps 512] [--repeats 1] [--arms off,on,road,both,road-constant]

Each arm trains ``--steps`` env steps from scratch (no warm start, no evaluation) on simvis/intersection-fast-v0,
calibrated, with the first rung's network and PPO settings (ego-attention 64, heads 64 x 64, n_steps 256, 10 epochs,
learning rate 1e-4, one in-process env, one torch thread), arms alternating over ``--repeats``. steps/s is the run's
own account (``config.json`` session ``steps_per_s``: wall time of the session without evaluations). Then the
trained model's learning-curve evaluation (``PPORun.evaluate_now``) on ``--eval-episodes`` held-out episodes is
timed: what one evaluation of the 200-episode validation set costs is 200 / 'eval episodes/s'. Prints a table
and writes results/ppo/bench_ppo_road.json (medians, with the 1-minute load before and after each run); a non-empty
output is refused without ``--overwrite``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from simvis.io import write_json_atomic
from simvis.outputs import HelpFormatter

ENV = "simvis/intersection-fast-v0"


def main(argv: list[str] | None = None) -> int:
    from agents.ppo import PPOConfig, PPORun
    from agents.reward import RewardConfig

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--steps", type=int, default=512, help="env steps per run (whole rollouts of 256)")
    ap.add_argument("--repeats", type=int, default=1, help="runs per arm")
    ap.add_argument("--arms", default="off,on,road,both,road-constant", help="visibility arms, comma-separated")
    ap.add_argument("--eval-episodes", type=int, default=5, help="held-out episodes of the timed evaluation")
    ap.add_argument("--out", type=Path, default=Path("results/ppo/bench_ppo_road.json"), help="JSON written")
    ap.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    a = ap.parse_args(argv)
    if a.out.exists() and a.out.stat().st_size and not a.overwrite:
        sys.exit(f"{a.out}: exists and is not empty; pass --overwrite to replace it")
    arms = [s.strip() for s in a.arms.split(",") if s.strip()]
    base = dict(env_id=ENV, perception="calibrated", seed=0, steps=a.steps, env_extra={"duration": 40},
                reward=RewardConfig(collision_penalty=3.0), learning_rate=1e-4, ent_coef=0.0,
                policy="ego-attention", net_arch=(64, 64), eval_every=0, checkpoint_every=10**9)
    try:
        configs = {arm: PPOConfig(**base, visibility=arm, eval_episodes=max(a.eval_episodes, 1)) for arm in arms}
    except ValueError as e:
        sys.exit(f"--arms: {e}")
    runs: dict = {arm: [] for arm in arms}
    if a.eval_episodes < 0:
        sys.exit(f"--eval-episodes: must be >= 0, got {a.eval_episodes}")
    try:
        for r in range(a.repeats):
            for arm in arms:
                with tempfile.TemporaryDirectory() as tmp:
                    load0 = os.getloadavg()[0]
                    run = PPORun.train(configs[arm], Path(tmp) / "run", progress=False)
                    s = run.last_session
                    t = time.perf_counter()
                    row = PPORun.load(run.run_dir).evaluate_now(run.model, run.trained_steps + 1, None) \
                        if a.eval_episodes else {}
                    eval_s = time.perf_counter() - t
                    runs[arm].append({"repeat": r, "steps": run.trained_steps, "steps_per_s": s["steps_per_s"],
                                      "eval_episodes": row.get("episodes"), "eval_s": round(eval_s, 1),
                                      "eval_episodes_per_s": round(row["episodes"] / eval_s, 3) if row else None,
                                      "eval_mean_steps": row.get("mean_steps"),
                                      "wall_s": s["wall_s"], "load_before": round(load0, 2),
                                      "load_after": round(os.getloadavg()[0], 2)})
    except KeyboardInterrupt:
        print("interrupted: the finished runs are written", file=sys.stderr)
    rows = []
    print("| arm | runs | training steps/s (median) | eval episodes/s (median) | load 1 min (before-after) |\n"
          "|---|---|---|---|---|")
    for arm in arms:
        if not runs[arm]:
            continue
        med = statistics.median(x["steps_per_s"] for x in runs[arm])
        loads = [x["load_before"] for x in runs[arm]] + [x["load_after"] for x in runs[arm]]
        ev = [x["eval_episodes_per_s"] for x in runs[arm] if x["eval_episodes_per_s"] is not None]
        ev_med = statistics.median(ev) if ev else None
        rows.append({"arm": arm, "runs": len(runs[arm]), "median_steps_per_s": med,
                     "median_eval_episodes_per_s": ev_med})
        print(f"| {arm} | {len(runs[arm])} | {med:.2f} | {'-' if ev_med is None else f'{ev_med:.3f}'} | "
              f"{min(loads):.1f}-{max(loads):.1f} |")
    write_json_atomic(a.out, {"env_id": ENV, "settings": {k: str(v) for k, v in base.items()}, "table": rows,
                              "runs": runs, "cpu_count": os.cpu_count()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
