"""``simvis``: the one command line (the console script of ``[project.scripts]``).

    simvis demo                          # the main job at its quick size (scene + planner study)
    simvis study --episodes 50 --out runs/study/mine
    simvis label --format kitti --root /data/kitti --out kitti.csv
    simvis train-ppo --env simvis/cutout-v0 --arms on:calibrated --steps 50000
    simvis ppo-behaviour --run results/ppo/intersection-road/<run> --out runs/behaviour   # PPO against its clone
    simvis record-video --env simvis/intersection-v0 --out ep.gif
    simvis calibrate                     # the calibrated perception's table from the shipped detector
    simvis bench --planner mypkg.planners:MyPlanner   # the planner benchmark (study v3)
    simvis perf env                      # micro-benchmarks: visibility, env, lidar, detector

``simvis <command> --help`` lists a command's options, each with its default. Every command is the same main
as its ``scripts/*.py`` front-end. A bad value is one line (exit 2), Ctrl-C is one line (exit 130).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path

__all__ = ["COMMANDS", "PERF", "main"]

#: The repository root of a source checkout (scripts/ is not installed with the package).
REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Command:
    """A subcommand: where its main is (``module:function`` in the package, or a script of a source checkout),
    what it does, and what it says when Ctrl-C lands before its own handling does."""

    target: str
    summary: str
    interrupted: str = "interrupted"

    @property
    def is_script(self) -> bool:
        return self.target.startswith("scripts/")


COMMANDS: dict[str, Command] = {
    "demo": Command("agents.commands.demo:main", "the main job at its quick size: a scene's visibility, then the "
                    "planner study (make demo)"),
    "study": Command("agents.study.cli:main", "one part of the planner study (scripts/compare_planners.py)",
                     "interrupted; rerun with --resume --out OUT to continue"),
    "label": Command("agents.commands.label:main", "visibility labels for KITTI / nuScenes, resumable "
                     "(scripts/label_dataset.py)", "interrupted before the first frame; rerun to resume"),
    "train-ppo": Command("agents.commands.train_ppo:main", "train PPO planners: one run or a grid, resumable "
                         "(scripts/train_ppo.py)", "interrupted before training started; rerun with --resume"),
    "ppo-behaviour": Command("agents.commands.ppo_behaviour:main", "a PPO run against its clone: approaches, "
                             "attention, saliency (scripts/ppo_behaviour.py)"),
    "record-video": Command("agents.commands.record_video:main", "one episode as a GIF or MP4 "
                            "(scripts/record_video.py)"),
    "calibrate": Command("scripts/calibrate_perception.py", "the calibrated perception's table from the shipped "
                         "detector (source checkout)"),
    "bench": Command("agents.study.bench:main", "the planner benchmark: your planner against the study's "
                     "baselines (study v3)"),
    "perf": Command("perf", "micro-benchmarks: simvis perf {visibility,env,lidar,detector} [options] "
                    "(source checkout)"),
}
#: ``simvis perf <name>``: the benchmark scripts (they print a table and write JSON under results/).
PERF = {"visibility": "scripts/bench_visibility.py", "env": "scripts/bench_env.py",
        "lidar": "scripts/bench_lidar.py", "detector": "scripts/bench_detector.py"}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: simvis <command> [options]   (simvis <command> --help: its options and defaults)", "",
             "commands:"]
    lines += [f"  {name:<{width}}  {c.summary}" for name, c in COMMANDS.items()]
    lines += ["", "  --version  the installed simvis version"]
    return "\n".join(lines)


def _fail(message: str) -> None:
    """A bad command line: one line on stderr, exit 2 (as argparse does)."""
    print(message, file=sys.stderr)
    raise SystemExit(2)


def _script_main(path: str, prog: str):
    """The ``main`` of a script of the source checkout, or SystemExit (one line) where it is not there."""
    file = REPO / path
    if not file.is_file():
        _fail(f"{prog}: needs a source checkout of simvis ({path} is not installed with the package)")
    spec = importlib.util.spec_from_file_location(f"simvis_script_{file.stem}", file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def _resolve(name: str, args: list[str]):
    """(the main to call, its argv) for ``simvis <name> <args>``; SystemExit with one line where there is none."""
    cmd = COMMANDS[name]
    prog = f"simvis {name}"
    if name == "perf":
        if not args or args[0] in ("-h", "--help"):
            print(f"usage: {prog} {{{','.join(PERF)}}} [options]   ({prog} <name> --help: its options)")
            raise SystemExit(0 if args else 2)
        if args[0] not in PERF:
            _fail(f"{prog}: unknown benchmark {args[0]!r}; one of {', '.join(PERF)}")
        sys.argv[0] = f"{prog} {args[0]}"
        return _script_main(PERF[args[0]], prog), args[1:]
    if cmd.is_script:
        return _script_main(cmd.target, prog), args
    module, _, func = cmd.target.partition(":")
    try:
        found = importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        found = False
    if not found:
        _fail(f"{prog}: not yet available in this version of simvis ({module} is missing)")
    return getattr(importlib.import_module(module), func), args


def main(argv: list[str] | None = None) -> int:
    """``simvis <command> [options]``: run the command's main; its return value is the exit code."""
    from simvis.outputs import run_main

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0 if argv else 2
    if argv[0] == "--version":
        import simvis

        print(f"simvis {simvis.__version__}")
        return 0
    name, args = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"simvis: unknown command {name!r}; one of {', '.join(COMMANDS)} (simvis --help)", file=sys.stderr)
        return 2
    sys.argv[0] = f"simvis {name}"  # each command's argparse names itself so

    def run():
        fn, rest = _resolve(name, args)
        return fn(rest)

    try:
        run_main(run, f"simvis {name}", interrupt_message=COMMANDS[name].interrupted)
    except SystemExit as e:
        code = e.code
        if code is None or isinstance(code, int):
            return 0 if code is None else code
        print(code, file=sys.stderr)  # a main's SystemExit("message"): one line, exit 1 as Python does
        return 1
    return 0


if __name__ == "__main__":  # python -m agents.cli, where the console script is not installed
    sys.exit(main())
