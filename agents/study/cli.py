"""The command line of the study (``scripts/compare_planners.py`` is this module's :func:`main`).

Sizes: ``--quick`` (the demo's pipeline check), the default, and ``--full`` (docs/study.md, "Cost"). Everything
is checked here, in the calling process, before a worker starts.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from agents.ppo import TrainingInterrupted
from simvis.outputs import HelpFormatter, json_object, timestamped

from . import grid, output
from .runner import StudyConfig, StudyInterrupted, run_study

QUICK = {
    "episodes": 3,
    "planners": "idm-mobil,idm-creep,visibility-rule,visibility-calibrated,ppo",
    "perceptions": "oracle,occluded,calibrated",
    "column_controls": "constant",
    "scenarios": "simvis/cutout-v0,simvis/intersection-fast-v0",
    "ppo_scenarios": "simvis/cutout-v0",
    "ppo_seeds": 1,
    "ppo_steps": 512,
    "ppo_specs": "off:calibrated,on:calibrated",
}
#: PPO runs trained at the quick size: in-process (no env subprocesses to start), a learning-curve point on 1
#: episode at the end only.
QUICK_PPO = {"eval_every": 0, "eval_episodes": 1, "n_envs": 1, "vec_backend": "dummy"}
FULL = {
    "episodes": 600,
    "planners": "idm-mobil,idm-creep,visibility-rule,visibility-shadow-only,visibility-column-only,"
                "visibility-calibrated,ppo",
    "perceptions": "oracle,occluded,calibrated",
    "column_controls": "constant,shuffled",
    "scenarios": ",".join(grid.SCENARIOS),
    "ppo_scenarios": "simvis/cutout-v0,simvis/intersection-fast-v0",
    "ppo_seeds": 5,
    "ppo_steps": 100_000,
    "ppo_specs": "",
}
DEFAULT = {**QUICK, "episodes": 50, "ppo_seeds": 2, "ppo_steps": 8_000, "ppo_specs": "",
           "column_controls": "constant,shuffled"}


def _positive(name: str):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a positive integer, got {text!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be a positive integer, got {v}")
        return v

    return parse


def _sweep(text: str) -> dict:
    """``planner:param=v1/v2/...`` items separated by commas, e.g. ``idm-mobil:time_gap=1/1.5/2``."""
    out: dict = {}
    for item in [s for s in text.split(",") if s]:
        try:
            planner, rest = item.split(":", 1)
            name, values = rest.split("=", 1)
            out.setdefault(planner, {})[name] = [float(v) for v in values.split("/") if v]
        except ValueError:
            raise argparse.ArgumentTypeError(f"--sweep item {item!r}: expected planner:param=v1/v2/...") from None
    return out


def parser() -> argparse.ArgumentParser:
    # its name as called: compare_planners.py, simvis study, or python -m agents.study
    prog = "python -m agents.study" if sys.argv[0].endswith("__main__.py") else None
    ap = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=HelpFormatter)
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help=f"tiny sizes for the demo: {QUICK}")
    size.add_argument("--full", action="store_true", help=f"the powered study: {FULL}; see docs/study.md, Cost")
    ap.add_argument("--episodes", type=_positive("--episodes"), help="evaluation episodes per arm (and PPO seed)")
    ap.add_argument("--scenarios", help="comma-separated simvis env ids")
    ap.add_argument("--perceptions", help="comma-separated perception modes (default: oracle,occluded,calibrated)")
    ap.add_argument("--planners", help=f"comma-separated, of {', '.join(grid.PLANNER_NAMES)}")
    ap.add_argument("--column-controls", help="visibility-column controls of the visibility planners: "
                    "constant, shuffled (comma-separated; '' for none)")
    ap.add_argument("--sweep", type=_sweep, default={},
                    help="Pareto sweep: planner:param=v1/v2,... (IDMParams / VisibilityParams fields)")
    ap.add_argument("--scenario-config", type=json_object("--scenario-config", "scenario id -> env config"),
                    default={},
                    help='per-scenario env config as JSON, on top of the study\'s (agents.study.grid.SCENARIO_CONFIG: '
                         'its keys are kept unless given), e.g. \'{"simvis/left-turn-v0": {"shadow": "2d"}}\'')
    ap.add_argument("--ppo-scenarios", help="scenarios that get PPO arms")
    ap.add_argument("--ppo-seeds", type=int, help="PPO training seeds per arm")
    ap.add_argument("--ppo-steps", type=int, help="training steps for missing PPO runs (0: do not train)")
    ap.add_argument("--ppo-specs", help="PPO arms as visibility:perception pairs (default: all that make sense)")
    ap.add_argument("--ppo-guard", default="SLOWER",
                    help="veto action of the ppo-guard arms' lane-change guard (their runs' -guard-<veto> names)")
    ap.add_argument("--ppo-warm-start", default=None, metavar="PLANNER",
                    help="the PPO runs were warm-started from this rule planner (their -bc-<planner> names), e.g. idm-mobil")
    ap.add_argument("--ppo-model", choices=("final", "best"), default="final",
                    help="which model of each PPO run to evaluate: its final model.zip, or best.zip (its best "
                         "learning-curve evaluation on the held-out seeds; the arms' names end |model=best)")
    ap.add_argument("--ppo-dir", default="runs/ppo",
                    help="PPO runs; comma-separated directories for the collision-penalty sweep (one per penalty)")
    ap.add_argument("--workers", type=_positive("--workers"), default=None, help="processes (default: all cores)")
    ap.add_argument("--backend", choices=("process", "serial", "ray"), default="process",
                    help="how jobs run: spawned processes, serially in this process, or Ray tasks (RAY_ADDRESS or a local Ray)")
    ap.add_argument("--chunk", type=_positive("--chunk"), default=None,
                    help="episodes per job (default: spread over workers)")
    ap.add_argument("--out", type=Path, default=None,
                    help="results folder; it must be empty unless --add-to names it, --force or --resume "
                         "(default: a new runs/study/<UTC time>, never a committed results folder)")
    ap.add_argument("--add-to", type=Path, nargs="+", default=None,
                    help="merge with earlier results directories (their arms not re-run here are kept); "
                    "with --planners '' only merges; naming --out merges this part into it")
    ap.add_argument("--allow-dirty", action="store_true",
                    help="run or merge a part into results/ from a tree with uncommitted changes (refused without: "
                         "its recorded commit would not be the code that ran)")
    ap.add_argument("--force", action="store_true",
                    help="overwrite the outputs of a non-empty --out (and drop an interrupted run's journal there)")
    ap.add_argument("--resume", action="store_true",
                    help="continue the interrupted run in --out: its finished episodes (episodes.partial.jsonl) "
                         "are kept and not run again")
    ap.add_argument("--seed-base", type=int, default=None,
                    help="first seed (default: the evaluation seeds 10,000,000..; tune on seeds below them)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def config_from_args(argv=None) -> StudyConfig:
    """The :class:`StudyConfig` of a command line (``argparse`` errors for malformed values)."""
    ap = parser()
    a = ap.parse_args(argv)
    base = QUICK if a.quick else FULL if a.full else DEFAULT
    for k, v in base.items():
        if getattr(a, k) is None:
            setattr(a, k, v)

    def split(text: str) -> tuple[str, ...]:
        return tuple(s.strip() for s in text.split(",") if s.strip())

    if a.resume and a.out is None:
        ap.error("--resume continues the run in --out: pass the --out of the interrupted run")
    if a.resume and a.force:
        ap.error("--resume keeps an interrupted run's episodes, --force drops them: pass one")
    specs = None
    if a.ppo_specs:
        specs = tuple(tuple(s.split(":")) for s in split(a.ppo_specs))
    try:
        return StudyConfig(
            scenarios=split(a.scenarios), perceptions=split(a.perceptions), planners=split(a.planners),
            episodes=a.episodes, sweep=a.sweep, ppo_scenarios=split(a.ppo_scenarios), ppo_specs=specs,
            ppo_seeds=a.ppo_seeds, ppo_steps=a.ppo_steps, ppo_dir=str(a.ppo_dir), ppo_guard=a.ppo_guard,
            ppo_warm_start=a.ppo_warm_start or None, ppo_model=a.ppo_model,
            workers=a.workers,
            backend=a.backend, chunk=a.chunk,
            out=str(a.out or timestamped("runs/study")),
            add_to=tuple(str(p) for p in a.add_to or ()), force=a.force, resume=a.resume, allow_dirty=a.allow_dirty, quick=a.quick, progress=not a.no_progress,
            ppo_overrides=QUICK_PPO if a.quick else {}, scenario_config=a.scenario_config,
            column_controls=split(a.column_controls),
            **({"seed_base": a.seed_base} if a.seed_base is not None else {}),
        )
    except ValueError as e:
        ap.error(str(e))


def main(argv=None) -> dict:
    """Parse, run one part, print the tables and the timing / paths as JSON; returns :func:`run_study`'s dict."""
    argv = list(sys.argv[1:] if argv is None else argv)
    cfg = config_from_args(argv)
    try:
        res = run_study(cfg, command=["scripts/compare_planners.py", *argv])
    except ValueError as e:  # a bad --out, sweep value, a PPO run that cannot serve, a failed job: one line
        raise SystemExit(f"compare_planners.py: {e}") from None
    except (StudyInterrupted, TrainingInterrupted) as e:  # Ctrl-C: what is finished is kept; one line says how
        print(e, file=sys.stderr, flush=True)  # to go on (a PPO run the part trains: its checkpoint, --resume)
        raise SystemExit(130) from None
    print(output.summary_markdown(res["summary"], res["header"]))
    print(json.dumps(output.jsonable({"timing": res["meta"]["timing"],
                                      "total_wall_s": round(res["meta"]["total_wall_s"], 1),
                                      "out": res["paths"]}), indent=1))
    return res
