"""Run one part of the study: build the grid, find or train the PPO runs, evaluate, merge, summarise, write.

:class:`StudyConfig` holds everything a part depends on; :func:`run_study` does the work and returns the summary,
the rows, the meta data (with the provenance of every merged part) and the paths written.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from agents.lane_change_guard import VETO_ACTIONS
from agents.ppo import EVAL_SEED_BASE
from simvis.outputs import (
    OutputError,
    append_chunk,
    check_output_dir,
    clean_stale_tmp,
    interrupted,
    read_chunks,
    refuse_non_empty,
)

from . import analysis, backends, grid, output, parts, ppo_runs
from .grid import Arm

#: The journal of finished episodes in the results folder: one line per finished job, appended atomically as it
#: finishes; what a ``resume`` skips; removed once episodes.csv holds them.
JOURNAL = "episodes.partial.jsonl"


def _kept(done: int, total: int, out: Path) -> str:
    return f"{done} of {total} episodes kept in {out / JOURNAL}; rerun with --resume --out {out}"


class StudyInterrupted(Exception):
    """Ctrl-C stopped a part; its finished episodes are kept in the journal. The message is one line."""

    def __init__(self, done: int, total: int, out: str | os.PathLike) -> None:
        self.done, self.total, self.out = done, total, Path(out)
        super().__init__(f"interrupted: {_kept(done, total, self.out)}")


@dataclass(frozen=True)
class StudyConfig:
    """One part of the study (see docs/study.md).

    ``scenarios``, ``perceptions``, ``planners``: the grid; ``episodes``: evaluation seeds per arm (and per PPO
    training seed); ``sweep``: Pareto sweep, ``{planner: {parameter: [values]}}`` (one extra arm per value, under
    every perception, visibility on for the visibility rule); PPO: ``ppo_scenarios`` get PPO arms ``ppo_specs``
    (visibility, perception) with ``ppo_seeds`` runs each from ``ppo_dir`` (comma-separated directories: the
    collision-penalty sweep, one directory per penalty), missing ones trained for ``ppo_steps``
    (0: none trained) with the ``PPOConfig`` fields ``ppo_overrides``; the planner ``ppo-guard`` gets the same arms
    from runs trained behind the lane-change guard with veto action ``ppo_guard``, the planner ``ppo-attn`` from
    ego-attention runs; ``ppo_warm_start``: the rule planner every PPO run of the part was warm-started from
    (their ``-bc-<planner>`` directories; None: runs from scratch); ``ppo_model``: ``"final"`` evaluates each
    run's final model, ``"best"`` its ``best.zip`` (its best evaluation on the learning curve's held-out seeds,
    which the study's seeds are not); ``seed_base``: first evaluation seed
    (default the study's; a tuning run uses seeds below it, e.g. 2_000_000); ``chunk``: episodes per job (None: spread over the workers); ``add_to``: earlier results
    directories merged in; ``quick``: a pipeline check, said so in the outputs; ``scenario_config``: per-scenario
    env config on top of :data:`agents.study.grid.SCENARIO_CONFIG`, key by key (:func:`agents.study.grid.scenario_config`;
    e.g. ``{"simvis/left-turn-v0": {"shadow": "2d"}}`` keeps the left turn's 30 s horizon).

    ``out``: the results folder. It must be empty unless ``add_to`` names it (this part is merged with what it
    holds), ``force`` (its outputs are overwritten) or ``resume`` (an interrupted run there is continued: the
    episodes its journal ``episodes.partial.jsonl`` holds are not run again).
    """

    scenarios: tuple[str, ...] = ("simvis/intersection-v0",)
    perceptions: tuple[str, ...] = ("oracle", "occluded")
    planners: tuple[str, ...] = ("idm-mobil", "visibility-rule")
    episodes: int = 50
    sweep: dict = field(default_factory=dict)
    ppo_scenarios: tuple[str, ...] = ()
    ppo_specs: tuple[tuple[str, str], ...] | None = None
    ppo_seeds: int = 0
    ppo_steps: int = 0
    ppo_dir: str = "runs/ppo"
    ppo_overrides: dict = field(default_factory=dict)
    ppo_guard: str = "SLOWER"
    ppo_warm_start: str | None = None
    ppo_model: str = "final"
    scenario_config: dict = field(default_factory=dict)
    column_controls: tuple[str, ...] = ("constant", "shuffled")
    seed_base: int = EVAL_SEED_BASE
    workers: int | None = None
    backend: str = "process"
    chunk: int | None = None
    out: str = "runs/study"
    add_to: tuple[str, ...] = ()
    force: bool = False
    resume: bool = False
    allow_dirty: bool = False  # write a part into results/ from a tree with uncommitted changes (parts.check_clean_tree)
    quick: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        for sc in self.scenarios:
            grid.check_scenario(sc)
        grid.check_perceptions(self.perceptions)
        bad_controls = set(self.column_controls) - {"constant", "shuffled"}
        if bad_controls:
            raise ValueError(f"column_controls: unknown control(s) {sorted(bad_controls)}; known: constant, shuffled")
        bad = set(self.planners) - set(grid.known_planners())
        if bad:
            raise ValueError(f"planners: unknown planner(s) {sorted(bad)}; known: {grid.known_planners()} (or "
                             "register one with agents.rule_based.register_planner)")
        grid.eval_seeds(self.episodes, self.seed_base)
        if self.seed_base != EVAL_SEED_BASE and self.seed_base + self.episodes > EVAL_SEED_BASE:
            raise ValueError(f"seed_base {self.seed_base}: tuning seeds must stay below the evaluation seeds "
                             f"({EVAL_SEED_BASE}..); with {self.episodes} episodes they would reach them")
        if self.chunk is not None and (int(self.chunk) != self.chunk or self.chunk < 1):
            raise ValueError(f"chunk (episodes per job) must be a positive integer, got {self.chunk!r}")
        if self.backend not in backends.BACKENDS:
            raise ValueError(f"backend must be one of {backends.BACKENDS}, got {self.backend!r}")
        if self.workers is not None and (int(self.workers) != self.workers or self.workers < 1):
            raise ValueError(f"workers must be a positive integer, got {self.workers!r}")
        for planner, params in self.sweep.items():
            if planner not in grid.PLANNER_NAMES or planner in grid.PPO_PLANNERS:
                raise ValueError(f"sweep: {planner!r} is not a rule planner of {grid.PLANNER_NAMES[:3]}")
            if not isinstance(params, dict) or not all(isinstance(v, (list, tuple)) and v for v in params.values()):
                raise ValueError(f"sweep[{planner!r}] must map parameter names to non-empty lists, got {params!r}")
        for sc, extra in self.scenario_config.items():
            grid.check_scenario(sc)
            if not isinstance(extra, dict):
                raise ValueError(f"scenario_config[{sc!r}] must be a dict of env config keys, got {extra!r}")
        if self.ppo_guard not in VETO_ACTIONS:
            raise ValueError(f"ppo_guard: the lane-change guard's veto must be one of {VETO_ACTIONS}, got {self.ppo_guard!r}")
        if self.ppo_warm_start is not None:
            from agents.rule_based import LAZY_PLANNERS, PLANNERS

            known = sorted(set(PLANNERS) | set(LAZY_PLANNERS))
            if self.ppo_warm_start not in known:
                raise ValueError(f"ppo_warm_start must be None or a rule planner name, one of {known}, "
                                 f"got {self.ppo_warm_start!r}")
        if self.ppo_model not in grid.PPO_MODELS:
            raise ValueError(f"ppo_model must be one of {grid.PPO_MODELS}, got {self.ppo_model!r}")
        if self.ppo_specs is not None:
            for spec in self.ppo_specs:
                if len(spec) != 2:
                    raise ValueError(f"ppo_specs: expected (visibility, perception) pairs, got {spec!r}")
                grid.check_perceptions([spec[1]])

    def to_dict(self) -> dict:
        return output.jsonable(asdict(self))


def prepare_out(cfg: StudyConfig) -> Path:
    """Check ``cfg.out`` before any work: writable, and empty unless ``add_to`` names it, ``force`` or a
    ``resume`` of the run whose journal it holds; stale temporary files removed. Raises :class:`OutputError`
    (one line saying which flag to pass)."""
    out = check_output_dir(cfg.out)
    clean_stale_tmp(out)
    journal = out / JOURNAL
    merged = any(Path(p).resolve() == out.resolve() for p in cfg.add_to)
    if cfg.force:
        if journal.exists():
            journal.unlink()
        return out
    if journal.exists() and not cfg.resume:
        raise OutputError(f"{out} holds an interrupted run ({len(read_chunks(journal))} episodes in {JOURNAL}): "
                          "pass --resume to continue it, or --force to start over")
    refuse_non_empty(out, allowed=merged or journal.exists(),
                     hint=f"pass --add-to {out} to merge this part with it, or --force to overwrite it")
    return out


def _episode_key(row: dict) -> tuple:
    return row["scenario"], row["arm"], int(row["train_index"]), int(row["eval_seed"])


def _job_keys(job: dict) -> list[tuple]:
    arm = Arm.from_dict(job["arm"])
    return [(arm.scenario, arm.name, int(job["train_index"]), int(s)) for s in job["seeds"]]


def resume_jobs(jobs: list[dict], journal_rows: list[dict], out: Path) -> tuple[list[dict], dict[tuple, dict]]:
    """The jobs (with only their seeds not yet run) left after the episodes in the journal, and those episodes by
    key. A journal episode of no job of this part raises :class:`OutputError`: it was written with other options.
    """
    done = {_episode_key(r): r for r in journal_rows}
    wanted = {k for j in jobs for k in _job_keys(j)}
    foreign = sorted(set(done) - wanted)
    if foreign:
        sc, arm, t, seed = foreign[0]
        raise OutputError(f"{out / JOURNAL}: {len(foreign)} episode(s) belong to no arm of this run (e.g. {sc} {arm}, "
                          f"seed {seed}): rerun with the options of the interrupted run, or --force to start over")
    left = []
    for j in jobs:
        seeds = [s for s, k in zip(j["seeds"], _job_keys(j)) if k not in done]
        if seeds:
            left.append({**j, "seeds": seeds})
    return left, done


def sweep_arms(scenario: str, perceptions, sweep: dict, env_extra: dict | None = None) -> list[Arm]:
    """The Pareto sweep's arms: one per (planner, parameter, value, perception); visibility on for the rule."""
    x = None if env_extra is None else json.dumps(env_extra, sort_keys=True)
    arms = []
    for planner, params in sweep.items():
        vis = "on" if planner in grid.VISIBILITY_PLANNERS else "off"
        for name, values in params.items():
            arms += [grid.Arm(scenario, planner, vis, p, params=((name, float(v)),), env_extra=x) for v in values
                     for p in perceptions]
    for arm in arms:  # a bad name or value fails here, in the calling process, not in a worker
        backends.planner_kwargs(arm)
    return arms



def build_arms(cfg: StudyConfig, train_log: list | None = None) -> list[Arm]:
    """Every arm of this part: rule arms, sweep arms, PPO arms (found or trained)."""
    extra = {sc: grid.scenario_config(sc, cfg.scenario_config.get(sc)) for sc in cfg.scenarios}
    arms = [arm for sc in cfg.scenarios
            for arm in grid.rule_arms(sc, cfg.perceptions, cfg.planners, extra[sc], cfg.column_controls)]
    for sc in cfg.scenarios:
        arms += sweep_arms(sc, cfg.perceptions, cfg.sweep, extra[sc])
    specs = list(cfg.ppo_specs) if cfg.ppo_specs is not None else grid.ppo_arm_specs(cfg.perceptions)
    scenarios = [s for s in cfg.ppo_scenarios if s in cfg.scenarios]
    for planner in grid.PPO_PLANNERS:
        if planner in cfg.planners and cfg.ppo_seeds > 0:
            arms += ppo_runs.ppo_arms(cfg.ppo_dir, scenarios, specs, cfg.ppo_seeds, cfg.ppo_steps,
                                      n_envs=int(cfg.workers or os.cpu_count() or 1), progress=cfg.progress,
                                      log=train_log, overrides=cfg.ppo_overrides, env_extra=extra,
                                      guard=cfg.ppo_guard if planner == "ppo-guard" else None, planner=planner,
                                      warm_start=cfg.ppo_warm_start, ppo_model=cfg.ppo_model)
    return arms


def run_study(cfg: StudyConfig, command: list[str] | None = None) -> dict:
    """Run one part of the study and write its outputs (merged with ``cfg.add_to``) into ``cfg.out``."""
    t_start = time.perf_counter()
    out = prepare_out(cfg)  # before any training or episode: a bad --out costs nothing
    parts.check_clean_tree(out, cfg.allow_dirty)  # a part of results/ runs from a commit
    workers = int(cfg.workers or os.cpu_count() or 1)
    train_log: list = []
    arms = build_arms(cfg, train_log)
    units = sum(max(1, len(arm.ppo_runs)) for arm in arms)  # (arm, training seed) pairs
    splits = max(1, -(-2 * workers // max(1, units)))  # at least ~2 jobs per worker
    chunk = cfg.chunk or max(1, -(-cfg.episodes // splits))
    jobs = grid.make_jobs(arms, cfg.episodes, chunk, cfg.seed_base) if arms else []
    n_eps = sum(len(j["seeds"]) for j in jobs)
    seeds = grid.eval_seeds(cfg.episodes, cfg.seed_base)
    size_note = (f"{'QUICK (pipeline check, far too small for conclusions): ' if cfg.quick else ''}"
                 f"{len(arms)} arms over {len(cfg.scenarios)} scenario(s), {cfg.episodes} evaluation episodes per "
                 f"arm and training seed, {n_eps} episodes in all, seeds {seeds[0]}..{seeds[-1]}, "
                 f"backend {cfg.backend} with {workers} workers")
    print(size_note, flush=True)
    journal = out / JOURNAL
    left, done = resume_jobs(jobs, read_chunks(journal), out)
    if cfg.resume:
        print(f"resuming: {len(done)} of {n_eps} episodes already in {out}", flush=True)
    kept = len(done)

    def keep(_index: int, new_rows: list[dict]) -> None:
        nonlocal kept
        append_chunk(journal, new_rows)
        kept += len(new_rows)

    t_eval = time.perf_counter()
    try:
        fresh = backends.run_jobs(left, backend=cfg.backend, workers=workers, progress=cfg.progress, on_rows=keep)
    except backends.JobError as e:
        raise backends.JobError(f"{e}; {_kept(kept, n_eps, out)}") from None
    except BaseException as e:  # Ctrl-C, also where numba or pickle wrapped it in another exception
        if interrupted(e) is None:
            raise
        raise StudyInterrupted(kept, n_eps, out) from None
    eval_wall = time.perf_counter() - t_eval
    done.update((_episode_key(r), r) for r in fresh)
    rows = [done[k] for j in jobs for k in _job_keys(j)]  # job order, however the episodes were split or resumed
    load = os.getloadavg()
    this_part = parts.part_record(cfg.to_dict(), arms, seeds if n_eps else [], n_eps, command,
                                  extra={"eval_wall_s": eval_wall, "load_average": list(load),
                                         "ppo_trained_now": train_log})
    rows, arms, earlier = parts.merge_parts(rows, arms, [Path(p) for p in cfg.add_to])
    if not rows:
        raise ValueError("nothing to summarise: no arm was run and --add-to merged none")
    if cfg.add_to:
        per_arm = sorted({sum(1 for r in rows if (r["scenario"], r["arm"]) == (a.scenario, a.name)) for a in arms})
        size_note = (f"{len(arms)} arms over {len({a.scenario for a in arms})} scenario(s), "
                     f"{'/'.join(map(str, per_arm))} evaluation episodes per arm, {len(rows)} episodes in all "
                     f"(this part ran {n_eps}; merged with {len(earlier)} earlier part(s))")
    summary = analysis.summarize(rows, arms)
    meta = {
        "size": size_note, "quick": cfg.quick, "eval_seed_base": cfg.seed_base,
        "tuning_seeds": cfg.seed_base != EVAL_SEED_BASE,
        "scenario_config": {f"{a.scenario} {a.name}": json.loads(a.env_extra) for a in arms if a.env_extra != "{}"},
        "parts": [*earlier, this_part], "timing": analysis.timing(rows), "eval_wall_s": eval_wall,
        "total_wall_s": time.perf_counter() - t_start, "workers": workers, "backend": cfg.backend,
        "host": {"cpus": os.cpu_count(), "python": platform.python_version(), "load_average": list(load)},
        "note": "highway-fast-v0 switches off collisions between non-ego vehicles (the ego's are all checked)",
    }
    header = output.summary_header(meta)  # from meta alone: a summary rebuilt from its episodes has the same
    paths = output.write_outputs(rows, summary, out, header, meta)
    if journal.exists():
        journal.unlink()  # episodes.csv holds every episode now
    return {"summary": summary, "rows": rows, "meta": meta, "paths": paths, "header": header}
