#!/usr/bin/env python
"""Does knowing what is occluded make a planner safer? The simvis planner study.

    python scripts/compare_planners.py --quick                 # make demo: minutes on 2 cores, tiny sizes
    python scripts/compare_planners.py --full                  # the real study: ~5 days on 2 cores (docs/study.md)
    python scripts/compare_planners.py --episodes 100 --scenarios simvis/highway-fast-v0,simvis/merge-v0 \\
        --ppo-seeds 2 --ppo-steps 20000 --out results/study

Grid: planner {idm-mobil, visibility-rule, ppo} x visibility {off, on, constant} x perception {oracle, occluded,
...} x scenario, where it makes sense (``agents.study.rule_arms`` / ``ppo_arm_specs``). Every arm of a scenario
runs on the same evaluation seeds (10,000,000 + i), disjoint from the PPO training seeds. PPO arms use the runs
found under ``--ppo-dir`` (``<env>-<visibility>-<perception>-s<seed>``); missing ones are trained first with
``--ppo-steps`` (0 = leave PPO out). Writes episodes.csv, summary.json, summary.md and three plots into --out.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents import study  # noqa: E402
from agents.ppo import EVAL_SEED_BASE, train  # noqa: E402

QUICK = {
    "episodes": 4,
    "scenarios": "simvis/highway-fast-v0,simvis/merge-v0,simvis/intersection-v0",
    "ppo_scenarios": "simvis/intersection-v0",
    "ppo_seeds": 1,
    "ppo_steps": 512,
    "ppo_specs": "off:occluded,on:occluded",
}
FULL = {
    "episodes": 200,
    "scenarios": ",".join(study.SCENARIOS),
    "ppo_scenarios": "simvis/highway-fast-v0,simvis/merge-v0,simvis/intersection-v0",
    "ppo_seeds": 5,
    "ppo_steps": 100_000,
    "ppo_specs": "",
}
DEFAULT = {**QUICK, "episodes": 50, "ppo_seeds": 2, "ppo_steps": 8_000, "ppo_specs": ""}


def ppo_run_dir(root: Path, scenario: str, visibility: str, perception: str, seed: int) -> Path:
    return root / f"{scenario.split('/')[-1]}-{visibility}-{perception}-s{seed}"


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help=f"tiny sizes for the demo: {QUICK}")
    size.add_argument("--full", action="store_true",
                      help=f"the real study: {FULL}; cost on 2 cores: ~4,000 rule episodes (~5 h), 60 PPO runs of "
                      "100k steps (~110 h at 15 steps/s), 12,000 PPO episodes (~4 h); see docs/study.md")
    ap.add_argument("--episodes", type=int, help="evaluation episodes per arm (and per PPO training seed)")
    ap.add_argument("--scenarios", help="comma-separated simvis env ids")
    ap.add_argument("--perceptions", default="oracle,occluded",
                    help="comma-separated perception modes (a registered 'detector' mode slots in here)")
    ap.add_argument("--planners", default="idm-mobil,visibility-rule,ppo")
    ap.add_argument("--ppo-scenarios", help="scenarios that get PPO arms")
    ap.add_argument("--ppo-seeds", type=int, help="PPO training seeds per arm")
    ap.add_argument("--ppo-steps", type=int, help="training steps for missing PPO runs (0: do not train)")
    ap.add_argument("--ppo-specs", help="PPO arms as visibility:perception pairs (default: all that make sense)")
    ap.add_argument("--ppo-dir", type=Path, default=Path("runs/ppo"))
    ap.add_argument("--workers", type=int, default=None, help="parallel processes (default: all cores)")
    ap.add_argument("--backend", choices=("process", "serial", "ray"), default="process")
    ap.add_argument("--chunk", type=int, default=None, help="episodes per job (default: spread over workers)")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--add-to", type=Path, nargs="+", default=None,
                    help="merge with the episodes.csv of earlier runs (their arms not re-run here are kept); "
                    "with --planners '' only merges")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    base = QUICK if a.quick else FULL if a.full else DEFAULT
    for k, v in base.items():
        if getattr(a, k) is None:
            setattr(a, k, v)
    if a.out is None:
        a.out = Path("results/demo" if a.quick else "results/study")
    return a


def main(argv=None) -> dict:
    a = parse_args(argv)
    t_start = time.perf_counter()
    workers = int(a.workers or os.cpu_count() or 1)
    scenarios = [s for s in a.scenarios.split(",") if s]
    perceptions = tuple(p for p in a.perceptions.split(",") if p)
    planners = {p for p in a.planners.split(",") if p}
    bad = planners - set(study.PLANNER_NAMES)
    if bad:
        raise ValueError(f"--planners: unknown planner(s) {sorted(bad)}; known: {study.PLANNER_NAMES}")
    arms = [arm for sc in scenarios for arm in study.rule_arms(sc, perceptions) if arm.planner in planners]
    # PPO arms: find or train the runs.
    train_log = []
    if "ppo" in planners and a.ppo_seeds > 0:
        specs = ([tuple(s.split(":")) for s in a.ppo_specs.split(",") if s] if a.ppo_specs
                 else study.ppo_arm_specs(perceptions))
        for sc in [s for s in a.ppo_scenarios.split(",") if s and s in scenarios]:
            for vis, per in specs:
                runs = []
                for seed in range(a.ppo_seeds):
                    d = ppo_run_dir(a.ppo_dir, sc, vis, per, seed)
                    if not (d / "model.zip").exists():
                        if a.ppo_steps <= 0:
                            continue
                        print(f"training PPO {sc} visibility={vis} perception={per} seed={seed} "
                              f"({a.ppo_steps} steps, {workers} envs)", flush=True)
                        cfg = train(sc, vis, per, seed, a.ppo_steps, d, n_envs=workers, resume=True,
                                    progress=not a.no_progress)
                        train_log.append({"run": str(d), **cfg["last_session"]})
                    runs.append(str(d))
                if runs:
                    arms.append(study.Arm(sc, "ppo", vis, per, tuple(runs)))
    units = sum(max(1, len(arm.ppo_runs)) for arm in arms)  # (arm, training seed) pairs
    splits = max(1, -(-2 * workers // max(1, units)))  # at least ~2 jobs per worker
    chunk = a.chunk or max(1, -(-a.episodes // splits))
    jobs = study.make_jobs(arms, a.episodes, chunk) if arms else []
    n_eps = sum(len(j["seeds"]) for j in jobs)
    size_note = (f"{'QUICK (pipeline check, far too small for conclusions): ' if a.quick else ''}"
                 f"{len(arms)} arms over {len(scenarios)} scenario(s), {a.episodes} evaluation episodes per arm "
                 f"and training seed, {n_eps} episodes in all, seeds {EVAL_SEED_BASE}..{EVAL_SEED_BASE + a.episodes - 1}, "
                 f"backend {a.backend} with {workers} workers")
    print(size_note, flush=True)
    t_eval = time.perf_counter()
    rows = study.run_jobs(jobs, backend=a.backend, workers=workers, progress=not a.no_progress)
    eval_wall = time.perf_counter() - t_eval
    for earlier in a.add_to or []:
        old_rows, old_arms = study.read_episodes(earlier / "episodes.csv")
        fresh = {(arm.scenario, arm.name) for arm in arms}
        kept = [arm for arm in old_arms if (arm.scenario, arm.name) not in fresh]
        rows = [r for r in old_rows if (r["scenario"], r["arm"]) not in fresh] + rows
        arms = kept + arms
        per_arm = sorted({sum(1 for r in rows if (r["scenario"], r["arm"]) == (arm.scenario, arm.name)) for arm in arms})
        size_note = (f"{len(arms)} arms over {len({arm.scenario for arm in arms})} scenario(s), "
                     f"{'/'.join(map(str, per_arm))} evaluation episodes per arm, {len(rows)} episodes in all "
                     f"(this invocation ran {n_eps}; merged from earlier runs up to {earlier})")
    summary = study.summarize(rows, arms)
    meta = {
        "size": size_note, "quick": bool(a.quick), "full": bool(a.full), "episodes_per_arm": a.episodes,
        "scenarios": scenarios, "perceptions": list(perceptions), "eval_seed_base": EVAL_SEED_BASE,
        "ppo": {"seeds": a.ppo_seeds, "steps_if_trained": a.ppo_steps, "trained_now": train_log},
        "timing": study.timing(rows), "eval_wall_s": eval_wall, "total_wall_s": time.perf_counter() - t_start,
        "workers": workers, "backend": a.backend, "host": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "note": "highway-fast-v0 switches off collisions between non-ego vehicles (the ego's are all checked)",
    }
    header = (f"# simvis planner study\n\n{size_note}. Intervals: Wilson 95 % for rates, bootstrap 95 % for means "
              f"(hierarchical over PPO training seeds)."
              + (f" Evaluation wall time {eval_wall:.0f} s." if n_eps else ""))
    paths = study.write_outputs(rows, summary, a.out, header, meta)
    print(study.summary_markdown(summary, header))
    print(json.dumps({"timing": meta["timing"], "total_wall_s": round(meta["total_wall_s"], 1),
                      "out": {k: str(v) for k, v in paths.items()}}, default=str, indent=1))
    return {"summary": summary, "rows": rows, "meta": meta, "paths": paths}


if __name__ == "__main__":
    main()
