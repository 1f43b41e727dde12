"""What a PPO run does that its clone does not: per-seed approach (go / wait / creep / never), outcomes, the
cross-tab clone x PPO, the ego-attention by row kind and the road-visibility saliency at the decision steps.

    simvis ppo-behaviour --run results/ppo/intersection-road/<run> --episodes 50 --out runs/behaviour

The run's trained policy (``--model``: its ``best.zip`` where it has one) and its clone (``--clone``, default the
run's ``checkpoints/ppo_0.zip``, saved before PPO's first step) each drive the run's own env on the seeds
``--seed-base + i`` (default 7,000,000..: held out from training, demonstrations, validation and the study).
Writes episodes.csv, steps.csv, behaviour.json and behaviour.md under --out (atomically) and prints the
markdown; a non-empty --out is refused without --force. docs/ppo.md, "What it learned".

    simvis ppo-behaviour --pool runs/behaviour/road-s0 runs/behaviour/road-s1 --out runs/behaviour/road-pooled

``--pool`` pools such folders, one per training seed (:mod:`agents.ppo.behaviour_pool`): per run the share of
go / wait / creep / never and the crash rate of the policy and its clone, their differences with a t interval
over the runs, and the cross-tab of all episodes; writes pooled.md and pooled.json under --out.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from simvis.outputs import HelpFormatter, int_at_least

#: The approach thresholds' flags (``ApproachThresholds`` fields, its defaults).
THRESHOLD_HELP = {"stop_speed": "m/s: below it the ego is stopped", "creep_speed": "m/s: the creep band's top",
                  "creep_s": "s: the shortest creep (consecutive states)"}


def parser() -> argparse.ArgumentParser:
    from agents.ppo.behaviour import BEHAVIOUR_SEED_BASE, CLONE_CHECKPOINT, ApproachThresholds

    d = ApproachThresholds()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--run", type=Path, help="a PPO run folder (config.json, model.zip); or --pool")
    ap.add_argument("--pool", type=Path, nargs="+", metavar="DIR",
                    help="pool these comparison folders (one per training seed) instead of running one")
    ap.add_argument("--episodes", type=int_at_least(1, "--episodes"), default=20, help="seeds (episodes per policy)")
    ap.add_argument("--seed-base", type=int_at_least(0, "--seed-base"), default=BEHAVIOUR_SEED_BASE,
                    help="first env seed")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--force", action="store_true", help="write into a non-empty --out")
    ap.add_argument("--clone", type=Path, help=f"the clone's model file (None: RUN/{CLONE_CHECKPOINT})")
    ap.add_argument("--model", choices=("auto", "best", "final"), default="auto",
                    help="the run's model: best.zip, model.zip, or best.zip where the run has one")
    for name, help_ in THRESHOLD_HELP.items():  # --stop-speed, --creep-speed, --creep-s
        ap.add_argument(f"--{name.replace('_', '-')}", type=float, default=getattr(d, name), help=help_)
    return ap


def main(argv: list[str] | None = None) -> int:
    from agents.ppo.behaviour import ApproachThresholds, behaviour_seeds, compare_behaviour, write_behaviour
    from agents.ppo.run import read_run_config
    from simvis.outputs import OutputError

    ap = parser()
    a = ap.parse_args(argv)
    if (a.run is None) == (a.pool is None):
        ap.error("give --run (compare a run with its clone) or --pool (pool comparison folders), not both")
    if a.pool is not None:
        return pool(ap, a)
    # every check before the models load: a bad value is one line (the thresholds: ApproachThresholds's check)
    try:
        thresholds = ApproachThresholds(**{name: getattr(a, name) for name in THRESHOLD_HELP})
        read_run_config(a.run)
        if a.clone is not None and not a.clone.is_file():
            raise ValueError(f"--clone: {a.clone}: no such file")
        check_out(a)
    except (OutputError, ValueError) as e:
        ap.error(str(e))
    b = compare_behaviour(a.run, behaviour_seeds(a.episodes, a.seed_base), clone=a.clone, model=a.model,
                          thresholds=thresholds)
    paths = write_behaviour(b, a.out)
    print(paths["markdown"].read_text(), end="")
    print(f"wrote {', '.join(str(p) for p in paths.values())}", file=sys.stderr)
    return 0


def check_out(a: argparse.Namespace) -> None:
    """Both modes: --out must be empty (or --force) and writable; raises ``OutputError``."""
    from simvis.outputs import check_output_dir, refuse_non_empty

    refuse_non_empty(a.out, allowed=a.force, hint="pass --force to write into it, or another --out")
    check_output_dir(a.out)


def pool(ap: argparse.ArgumentParser, a: argparse.Namespace) -> int:
    """``--pool``: read every folder first (a bad one is one line), then write pooled.md and pooled.json."""
    from agents.ppo.behaviour_pool import pool_behaviour, pool_markdown
    from simvis.io import write_atomic, write_json_atomic
    from simvis.outputs import OutputError

    try:
        check_out(a)
        result = pool_behaviour(a.pool)
    except (OutputError, ValueError) as e:
        ap.error(str(e))
    text = pool_markdown(result)
    write_json_atomic(a.out / "pooled.json", result)
    write_atomic(a.out / "pooled.md", lambda f: f.write(text))
    print(text, end="")
    print(f"wrote {a.out / 'pooled.md'}, {a.out / 'pooled.json'}", file=sys.stderr)
    return 0
