#!/usr/bin/env python
"""Evaluate trained PPO runs on their held-out seeds, with and without the lane-change guard.

    python scripts/evaluate_ppo.py --runs results/ppo/cutout/cutout-v0-on-calibrated-s{0,1,2} --episodes 50 \\
        --guards none,SLOWER,IDLE --out results/ppo/cutout/guard_posthoc.json

    python scripts/evaluate_ppo.py --runs results/ppo/cutout/cutout-v0-on-calibrated-s{0,1,2} --episodes 50 \
        --guards none --env-extra '{"hazard_probability": 0.5}' --reference idm-mobil,visibility-calibrated:on

Each run's final ``model.zip`` drives its own env on the first ``--episodes`` seeds of its learning curve; only the
lane-change guard (``agents.lane_change_guard``) is set per ``--guards`` entry ("none": no guard), and
``--env-extra`` (JSON) is merged over the run's env config (a variant of the scene it was trained on).
``--reference``: rule planners (``agents.rule_based``, ``name[:visibility]``, the column off unless given) on the
same seeds, env and reward, one row per planner and distinct env and perception of the runs. Prints one row per run and guard and writes them as JSON (atomically).
docs/ppo.md, "A lane-change guard".
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import json  # noqa: E402

from agents.lane_change_guard import VETO_ACTIONS  # noqa: E402
from agents.ppo import (  # noqa: E402
    VISIBILITY_MODES,
    PPORun,
    evaluate_run,
    planner_reference,
    reference_config,
    reference_key,
)
from agents.rule_based import LAZY_PLANNERS, PLANNERS  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, check_outputs_or_exit, run_main  # noqa: E402


def parse_guards(text: str) -> list[str | None]:
    guards = [g.strip() for g in text.split(",") if g.strip()]
    bad = [g for g in guards if g != "none" and g not in VETO_ACTIONS]
    if not guards or bad:
        raise SystemExit(f"--guards: expected a comma-separated list of none, {', '.join(VETO_ACTIONS)}; got {text!r}")
    return [None if g == "none" else g for g in guards]


def parse_references(text: str) -> list[tuple[str, str]]:
    """``"idm-mobil,visibility-calibrated:on"`` -> ``[("idm-mobil", "off"), ("visibility-calibrated", "on")]``."""
    out = []
    for item in (t.strip() for t in text.split(",") if t.strip()):
        name, _, vis = item.partition(":")
        vis = vis or "off"
        if name not in PLANNERS and name not in LAZY_PLANNERS:
            raise SystemExit(f"--reference: unknown planner {name!r} in {text!r}; known: "
                             f"{', '.join(sorted(set(PLANNERS) | set(LAZY_PLANNERS)))}")
        if vis not in VISIBILITY_MODES:
            raise SystemExit(f"--reference: visibility {vis!r} of {name!r} is not one of {', '.join(VISIBILITY_MODES)}")
        out.append((name, vis))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--runs", nargs="+", required=True, help="PPO run directories (with model.zip)")
    ap.add_argument("--episodes", type=int, default=50, help="held-out episodes per run and guard")
    ap.add_argument("--guards", default="none,SLOWER", help="comma-separated: none, SLOWER, IDLE")
    ap.add_argument("--env-extra", default="{}", help="env config merged over each run's, as JSON")
    ap.add_argument("--reference", default="", help="comma-separated rule planners on the same seeds, each "
                    "name[:visibility] (e.g. idm-mobil,visibility-calibrated:on)")
    ap.add_argument("--out", type=Path, help="JSON file for the rows")
    a = ap.parse_args(argv)
    check_outputs_or_exit(ap, files=[a.out])  # before any work: a bad output is one line
    guards = parse_guards(a.guards)
    try:
        env_extra = json.loads(a.env_extra)
    except json.JSONDecodeError as e:
        raise SystemExit(f"--env-extra: not JSON ({e.msg} at column {e.colno}): {a.env_extra!r}") from None
    if not isinstance(env_extra, dict):
        raise SystemExit(f"--env-extra: expected a JSON object, got {a.env_extra!r}")
    references_wanted = parse_references(a.reference)
    if a.episodes < 1:
        raise SystemExit(f"--episodes must be >= 1, got {a.episodes}")
    for d in a.runs:
        if not (Path(d) / "model.zip").is_file():
            raise SystemExit(f"--runs: {d} has no model.zip")
    rows = []
    print("| run | trained steps | guard | episodes | collision rate | arrival rate | mean speed m/s | mean return | "
          "discounted return |")
    print("|---|---|---|---|---|---|---|---|---|")
    for d in a.runs:
        for g in guards:
            r = evaluate_run(d, a.episodes, g, env_extra)
            rows.append(r)
            print(f"| {r['run']} | {r['trained_steps']} | {g or 'none'} | {r['episodes']} | {r['collision_rate']:.2f} | "
                  f"{r['arrival_rate']:.2f} | {r['mean_speed']:.1f} | {r['mean_return']:.2f} | "
                  f"{r['mean_discounted_return']:.3f} |", flush=True)
    references, seen = [], set()
    for planner, visibility in references_wanted:
        for d in a.runs:
            cfg = reference_config(PPORun.load(d).config, visibility, a.episodes, env_extra)
            if reference_key(planner, cfg) in seen:
                continue
            seen.add(reference_key(planner, cfg))
            r = {"env_id": cfg.env_id, "perception": cfg.perception, "visibility": visibility,
                 "env_extra": cfg.env_extra, **planner_reference(cfg, planner)}
            references.append(r)
            print(f"| {planner} (vis={visibility}, {cfg.perception}) | - | none | {r['episodes']} | "
                  f"{r['collision_rate']:.2f} | {r['arrival_rate']:.2f} | {r['mean_speed']:.1f} | "
                  f"{r['mean_return']:.2f} | {r['mean_discounted_return']:.3f} |", flush=True)
    if a.out is not None:
        write_json_atomic(a.out, {"episodes": a.episodes, "guards": [g or "none" for g in guards],
                                  "env_extra": env_extra, "rows": rows, "references": references})
    return 0


if __name__ == "__main__":
    run_main(main, "evaluate_ppo.py")  # a bad value or Ctrl-C: one line, not a traceback
