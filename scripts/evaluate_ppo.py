#!/usr/bin/env python
"""Evaluate trained PPO runs on their held-out seeds, with and without the lane-change guard.

    python scripts/evaluate_ppo.py --runs results/ppo/cutout/cutout-v0-on-calibrated-s{0,1,2} --episodes 50 \\
        --guards none,SLOWER,IDLE --out results/ppo/cutout/guard_posthoc.json

Each run's final ``model.zip`` drives its own env on the first ``--episodes`` seeds of its learning curve; only the
lane-change guard (``agents.lane_change_guard``) is set per ``--guards`` entry ("none": no guard). Prints one row
per run and guard and writes them as JSON (atomically). docs/ppo.md, "A lane-change guard".
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.lane_change_guard import VETO_ACTIONS  # noqa: E402
from agents.ppo import evaluate_run  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402


def parse_guards(text: str) -> list[str | None]:
    guards = [g.strip() for g in text.split(",") if g.strip()]
    bad = [g for g in guards if g != "none" and g not in VETO_ACTIONS]
    if not guards or bad:
        raise SystemExit(f"--guards: expected a comma-separated list of none, {', '.join(VETO_ACTIONS)}; got {text!r}")
    return [None if g == "none" else g for g in guards]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", nargs="+", required=True, help="PPO run directories (with model.zip)")
    ap.add_argument("--episodes", type=int, default=50, help="held-out episodes per run and guard")
    ap.add_argument("--guards", default="none,SLOWER", help="comma-separated: none, SLOWER, IDLE")
    ap.add_argument("--out", type=Path, help="JSON file for the rows")
    a = ap.parse_args(argv)
    guards = parse_guards(a.guards)
    if a.episodes < 1:
        raise SystemExit(f"--episodes must be >= 1, got {a.episodes}")
    for d in a.runs:
        if not (Path(d) / "model.zip").is_file():
            raise SystemExit(f"--runs: {d} has no model.zip")
    rows = []
    print("| run | trained steps | guard | episodes | collision rate | mean speed m/s | mean return |")
    print("|---|---|---|---|---|---|---|")
    for d in a.runs:
        for g in guards:
            r = evaluate_run(d, a.episodes, g)
            rows.append(r)
            print(f"| {r['run']} | {r['trained_steps']} | {g or 'none'} | {r['episodes']} | {r['collision_rate']:.2f} | "
                  f"{r['mean_speed']:.1f} | {r['mean_return']:.2f} |", flush=True)
    if a.out is not None:
        write_json_atomic(a.out, {"episodes": a.episodes, "guards": [g or "none" for g in guards], "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
