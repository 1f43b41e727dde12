"""The planner study: a grid of arms, evaluated on shared seeds, aggregated with intervals and paired tests.

One module per job:

* :mod:`agents.study.grid` -- arms, comparisons, jobs, the checks on scenarios and perception modes;
* :mod:`agents.study.backends` -- running jobs (serial, processes, Ray) and building each arm's policy;
* :mod:`agents.study.analysis` -- the study's analysis: per-arm summaries, paired comparisons, Holm per family,
  the primary endpoints (the statistical methods themselves are :mod:`agents.stats`);
* :mod:`agents.study.output` -- episodes.csv, summary.json / .md and the plots;
* :mod:`agents.study.ppo_runs` -- finding (or training) the PPO runs that serve an arm;
* :mod:`agents.study.parts` -- provenance of each part of a results directory, and merging parts;
* :mod:`agents.study.runner` -- :class:`StudyConfig` and :func:`run_study`; :mod:`agents.study.cli` -- the CLI.

See docs/study.md.
"""

from .analysis import MEAN_METRICS, TESTED_METRICS, compare, summarize, timing
from .backends import JobError, make_env_for, planner_for, run_job, run_jobs, run_serves_arm
from .grid import (
    PLANNER_NAMES,
    SCENARIO_CONFIG,
    SCENARIOS,
    Arm,
    check_perceptions,
    check_scenario,
    comparisons,
    eval_seeds,
    make_jobs,
    ppo_arm_specs,
    rule_arms,
)
from .output import read_episodes, summary_markdown, write_csv, write_outputs
from .parts import merge_parts, part_record
from .ppo_runs import find_or_train, ppo_arms, ppo_run_dir
from .runner import StudyConfig, build_arms, run_study, sweep_arms

__all__ = [
    "MEAN_METRICS", "PLANNER_NAMES", "SCENARIOS", "SCENARIO_CONFIG", "TESTED_METRICS", "Arm", "JobError",
    "StudyConfig", "build_arms", "check_perceptions", "check_scenario", "compare", "comparisons", "eval_seeds",
    "find_or_train", "make_env_for", "make_jobs", "merge_parts", "part_record", "planner_for", "ppo_arm_specs",
    "ppo_arms", "ppo_run_dir", "read_episodes", "rule_arms", "run_job", "run_jobs", "run_serves_arm", "run_study",
    "summarize", "summary_markdown", "sweep_arms", "timing", "write_csv", "write_outputs",
]
