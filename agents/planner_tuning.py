"""Tune :class:`agents.calibrated_planner.CalibratedVisibilityPlanner` on training seeds: a small grid over
``margin_k`` and ``phantom_s``, against IDM + MOBIL under the same perception.

Seeds: training seeds only, ``TUNING_SEED_BASE + i`` with ``TUNING_SEED_BASE = 0`` (inside the training range
``[0, agents.ppo.TRAIN_SEED_LIMIT)``), disjoint from the learning-curve seeds (``VALIDATION_SEED_BASE`` =
5 000 000 +), the scenario bench (9 000 000 +) and the study's evaluation seeds (``EVAL_SEED_BASE`` =
10 000 000 +). Every point of a scenario runs the same seeds, so the comparisons with IDM + MOBIL are paired.

Per episode (:func:`agents.rollout.record_episode`): outcome (crash / arrival / timeout), time to arrival, mean
pre-crash speed. Per point: collision rate with its Wilson 95 % interval, arrival and timeout counts, median
time to arrival over arrivals, mean speed, and the paired discordant counts against IDM + MOBIL (episodes only the
baseline crashed / only the point crashed) with the exact McNemar p (``scipy.stats.binomtest`` on them).

Resumable: episode rows go to ``<out>/episodes.csv`` (rewritten atomically after each point); a rerun skips the
(scenario, point, seed) rows already there. ``python -m agents.planner_tuning --help``.
"""

from __future__ import annotations

import argparse
import csv
import io
import os
import subprocess
import time
from pathlib import Path

import numpy as np
from scipy.stats import binomtest
from statsmodels.stats.proportion import proportion_confint

import envs
from simvis.io import write_atomic
from simvis.outputs import HelpFormatter

from . import metrics
from .calibrated_planner import make_calibrated_planner
from .ppo import EVAL_SEED_BASE, TRAIN_SEED_LIMIT
from .rollout import record_episode
from .rule_based import make_planner
from .study.grid import SCENARIO_CONFIG as STUDY_SCENARIO_CONFIG

TUNING_SEED_BASE = 0
"""First tuning seed; tuning seeds are ``TUNING_SEED_BASE + i``, all below ``TRAIN_SEED_LIMIT``."""

#: The tuning scenarios; each runs with the study's env config (:data:`agents.study.grid.SCENARIO_CONFIG`, the
#: horizons), merged under ``perception``. The committed tuning (results/planner_tuning/) ran the intersection
#: at 30 s, the study's horizon then.
TUNING_SCENARIOS = ("simvis/intersection-fast-v0", "simvis/cutout-v0")
SCENARIO_CONFIG = {sc: dict(STUDY_SCENARIO_CONFIG.get(sc, {})) for sc in TUNING_SCENARIOS}

DEFAULT_K = (0.0, 1.0, 2.0, 4.0)
DEFAULT_PHANTOM_S = (0.0, 1.0, 3.0)

EPISODE_FIELDS = ("scenario", "perception", "point", "margin_k", "phantom_s", "seed", "outcome", "collided",
                  "duration_s", "time_to_arrival_s", "mean_speed", "cpu_s")


def tuning_seeds(n: int, base: int = TUNING_SEED_BASE) -> list[int]:
    """The tuning seeds ``base + i``, ``i < n``; ``ValueError`` if any is not a training seed.

    >>> tuning_seeds(3)
    [0, 1, 2]
    """
    seeds = [int(base) + i for i in range(int(n))]
    if seeds and (seeds[0] < 0 or seeds[-1] >= TRAIN_SEED_LIMIT or seeds[-1] >= EVAL_SEED_BASE):
        raise ValueError(f"tuning seeds {seeds[0]}..{seeds[-1]} leave the training range [0, {TRAIN_SEED_LIMIT})")
    return seeds


def point_name(margin_k: float | None, phantom_s: float | None, cautious: bool = False) -> str:
    """``"idm-mobil"`` for the baseline (None, None), else ``"k=<k>|phantom=<s>"`` (``"|cautious"`` appended with
    ``cautious_only``).

    >>> point_name(2.0, 1.0), point_name(None, None), point_name(1.0, 2.0, True)
    ('k=2|phantom=1', 'idm-mobil', 'k=1|phantom=2|cautious')
    """
    if margin_k is None:
        return "idm-mobil"
    return f"k={margin_k:g}|phantom={phantom_s:g}" + ("|cautious" if cautious else "")


def episode_row(scenario: str, perception: str, point: str, seed: int, log, cpu_s: float, margin_k="",
                phantom_s="") -> dict:
    """The row of :data:`EPISODE_FIELDS` for one recorded episode ``log`` (:func:`agents.rollout.record_episode`)
    of grid point ``point``, which took ``cpu_s`` CPU seconds (``margin_k`` / ``phantom_s``: the calibrated
    planner's point fields, ``""`` for other planners)."""
    tta = metrics.time_to_arrival(log)
    out = metrics.outcome(log)
    return {
        "scenario": scenario, "perception": perception, "point": point, "margin_k": margin_k,
        "phantom_s": phantom_s, "seed": int(seed), "outcome": out, "collided": int(out == "crash"),
        "duration_s": round(metrics.duration(log), 3), "time_to_arrival_s": "" if tta is None else round(tta, 3),
        "mean_speed": round(metrics.mean_speed(log), 4), "cpu_s": round(cpu_s, 4),
    }


def episode_rows(env, planner, seeds: list[int], scenario: str, perception: str, point: str, **point_fields
                 ) -> list[dict]:
    """:func:`episode_row` of ``planner`` driving ``env`` on each of ``seeds``; closes ``env``."""
    rows = []
    for seed in seeds:
        t0 = time.process_time()
        log = record_episode(env, planner, seed)
        rows.append(episode_row(scenario, perception, point, seed, log, time.process_time() - t0, **point_fields))
    env.close()
    return rows


def run_point(scenario: str, perception: str, margin_k: float | None, phantom_s: float | None,
              seeds: list[int], cautious: bool = False) -> list[dict]:
    """Episodes of one grid point (``margin_k=None``: the IDM + MOBIL baseline) on ``seeds``."""
    cfg = dict(SCENARIO_CONFIG.get(scenario, {}), perception=perception)
    env = envs.make(scenario, cfg)  # its TimeLimit follows the study's horizon
    if margin_k is None:
        planner = make_planner("idm-mobil", env)
    else:
        planner = make_calibrated_planner(env, margin_k=margin_k, phantom_s=phantom_s, cautious_only=cautious)
    return episode_rows(env, planner, seeds, scenario, perception, point_name(margin_k, phantom_s, cautious),
                        margin_k="" if margin_k is None else margin_k, phantom_s="" if phantom_s is None else phantom_s)


def summarize(rows: list[dict]) -> list[dict]:
    """One summary row per (scenario, perception, point), with paired discordances against ``idm-mobil``."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["perception"], r["point"]), []).append(r)
    out = []
    for (scen, perc, point), rs in sorted(groups.items()):
        base = {int(b["seed"]): int(b["collided"]) for b in groups.get((scen, perc, "idm-mobil"), [])}
        n = len(rs)
        k = sum(int(r["collided"]) for r in rs)
        lo, hi = proportion_confint(k, n, alpha=0.05, method="wilson")
        tta = [float(r["time_to_arrival_s"]) for r in rs if r["time_to_arrival_s"] not in ("", None)]
        paired = [(base[int(r["seed"])], int(r["collided"])) for r in rs if int(r["seed"]) in base]
        b_only = sum(b == 1 and c == 0 for b, c in paired)
        p_only = sum(b == 0 and c == 1 for b, c in paired)
        # exact McNemar: the discordant pairs split 50/50 if the point and the baseline crash alike
        p_mcnemar = binomtest(b_only, b_only + p_only, 0.5).pvalue if b_only + p_only else 1.0
        out.append({
            "scenario": scen, "perception": perc, "point": point,
            "margin_k": rs[0]["margin_k"], "phantom_s": rs[0]["phantom_s"], "episodes": n, "crashes": k,
            "collision_rate": round(k / n, 4), "ci95_lo": round(float(lo), 4), "ci95_hi": round(float(hi), 4),
            "arrivals": sum(r["outcome"] == "arrival" for r in rs),
            "timeouts": sum(r["outcome"] == "timeout" for r in rs),
            "median_tta_s": round(float(np.median(tta)), 2) if tta else "",
            "mean_speed": round(float(np.mean([float(r["mean_speed"]) for r in rs])), 3),
            "only_idm_crashed": b_only,
            "only_point_crashed": p_only,
            "mcnemar_p": round(float(p_mcnemar), 4),
            "cpu_s_per_episode": round(float(np.mean([float(r["cpu_s"]) for r in rs])), 3),
        })
    return out


def _csv_text(rows: list[dict], fieldnames) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fieldnames), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def markdown_table(summary: list[dict]) -> str:
    """The summary as a Markdown table."""
    head = ("scenario", "point", "episodes", "crashes", "collision rate [95 % CI]", "arrivals", "timeouts",
            "median TTA s", "mean speed", "only IDM crashed", "only point crashed", "exact McNemar p")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in summary:
        lines.append("| " + " | ".join(str(x) for x in (
            s["scenario"], s["point"], s["episodes"], s["crashes"],
            f"{s['collision_rate']:.3f} [{s['ci95_lo']:.3f}, {s['ci95_hi']:.3f}]", s["arrivals"], s["timeouts"],
            s["median_tta_s"], s["mean_speed"], s["only_idm_crashed"], s["only_point_crashed"], s["mcnemar_p"])) + " |")
    return "\n".join(lines) + "\n"


def read_episodes(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def write_outputs(out: Path, rows: list[dict], meta: str, seeds: list[int] | None = None) -> list[dict]:
    """Write ``episodes.csv`` (every row), ``tuning.csv`` and ``tuning.md`` (summaries over ``seeds``, default all)
    under ``out`` atomically; returns the summary."""
    write_atomic(out / "episodes.csv", lambda f: f.write(_csv_text(rows, EPISODE_FIELDS)))
    keep = None if seeds is None else set(seeds)
    summary = summarize([r for r in rows if keep is None or int(r["seed"]) in keep])
    if summary:
        write_atomic(out / "tuning.csv", lambda f: f.write(_csv_text(summary, summary[0].keys())))
        write_atomic(out / "tuning.md", lambda f: f.write(meta + "\n" + markdown_table(summary)))
    return summary


def run_grid(out: str | os.PathLike, scenarios, perception: str, ks, phantoms, n_episodes: int,
             seed_base: int = TUNING_SEED_BASE, progress=print, cautious=(False,)) -> list[dict]:
    """The baseline and every (k, phantom_s) point on every scenario; resumable (module docstring)."""
    out = Path(out)
    seeds = tuning_seeds(n_episodes, seed_base)
    points = [(None, None, False)] + [(float(k), float(s), bool(c)) for c in cautious for k in ks for s in phantoms]
    meta = (f"Tuning of visibility-calibrated vs idm-mobil, perception={perception!r}, training seeds "
            f"{seeds[0]}..{seeds[-1]} ({len(seeds)} per point, the same for every point). "
            f"Scenario config: {SCENARIO_CONFIG}. Commit {commit()}; command: "
            f"`python -m agents.planner_tuning --out {out} --episodes {n_episodes} --seed-base {seed_base} --k {' '.join(f'{k:g}' for k in ks)} "
            f"--phantom-s {' '.join(f'{s:g}' for s in phantoms)} --cautious {' '.join(str(int(c)) for c in cautious)} "
            f"--perception {perception} "
            f"--scenarios {' '.join(scenarios)}`.\n")
    return tune(out, scenarios, perception, points, seeds, meta, lambda p: point_name(*p),
                lambda scen, p, todo: run_point(scen, perception, p[0], p[1], todo, p[2]), progress)


def tune(out: Path, scenarios, perception: str, points: list, seeds: list[int], meta: str, name, run,
         progress=print) -> list[dict]:
    """The resumable tuning loop: for every scenario and point, ``run(scenario, point, todo)`` gives the episode
    rows of the ``seeds`` that ``out/episodes.csv`` lacks for ``(scenario, perception, name(point))``; the outputs
    (:func:`write_outputs`, with ``meta``) are rewritten after each. Returns the summary."""
    rows = read_episodes(out / "episodes.csv")
    done = {(r["scenario"], r["perception"], r["point"], int(r["seed"])) for r in rows}
    summary = []
    for scen in scenarios:
        for point in points:
            todo = [x for x in seeds if (scen, perception, name(point), x) not in done]
            if not todo:
                continue
            t0 = time.time()
            rows += run(scen, point, todo)
            summary = write_outputs(out, rows, meta, seeds)
            progress(f"{scen} {name(point)}: {len(todo)} episodes in {time.time() - t0:.0f} s "
                     f"(load {os.getloadavg()[0]:.1f})")
    return summary or write_outputs(out, rows, meta, seeds)


def commit() -> str:
    """The short commit of the working tree (``unknown`` outside git)."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def tuning_parser(prog: str, description: str, out: str, scenarios, episodes: int) -> argparse.ArgumentParser:
    """The command line both tunings share: ``--out``, ``--scenarios``, ``--perception``, ``--episodes`` (checked
    > 0 by :func:`parse_tuning_args`) and ``--seed-base``, with these defaults."""
    ap = argparse.ArgumentParser(description=description, prog=prog, formatter_class=HelpFormatter)
    ap.add_argument("--out", default=out, help="output folder")
    ap.add_argument("--scenarios", nargs="+", default=list(scenarios), help="scenarios tuned on")
    ap.add_argument("--perception", default="calibrated", help="perception mode of the tuning episodes")
    ap.add_argument("--episodes", type=int, default=episodes, help="episodes per grid point and scenario")
    ap.add_argument("--seed-base", type=int, default=TUNING_SEED_BASE,
                    help="first tuning seed (below the evaluation seeds)")
    return ap


def parse_tuning_args(ap: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """``ap.parse_args(argv)``, with ``--episodes`` > 0 (else the parser's one-line error)."""
    a = ap.parse_args(argv)
    if a.episodes <= 0:
        ap.error(f"--episodes must be > 0, got {a.episodes}")
    return a


def main(argv: list[str] | None = None) -> None:
    ap = tuning_parser("python -m agents.planner_tuning", __doc__.split("\n\n")[0], "results/planner_tuning",
                       SCENARIO_CONFIG, 40)
    ap.add_argument("--k", nargs="+", type=float, default=list(DEFAULT_K), help="values of k to grid over")
    ap.add_argument("--phantom-s", nargs="+", type=float, default=list(DEFAULT_PHANTOM_S),
                    help="values of phantom_s to grid over")
    ap.add_argument("--cautious", nargs="+", type=int, choices=(0, 1), default=[0],
                    help="cautious_only values to grid over (0, 1)")
    a = parse_tuning_args(ap, argv)
    run_grid(a.out, a.scenarios, a.perception, a.k, a.phantom_s, a.episodes, a.seed_base,
             cautious=[bool(c) for c in a.cautious])


if __name__ == "__main__":
    main()
