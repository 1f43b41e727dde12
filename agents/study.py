"""The planner study: a grid of arms, evaluated on shared seeds, aggregated with intervals and paired tests.

An *arm* is (scenario, planner, visibility, perception); a PPO arm holds one trained model per training seed.
Every arm of a scenario is evaluated on the same evaluation seeds ``EVAL_SEED_BASE + i`` (disjoint from all
training seeds, :mod:`agents.ppo`), which makes the comparisons paired: McNemar on collisions, Wilcoxon on the
continuous metrics, Holm across the metrics of one comparison.

Jobs are (arm, training seed, chunk of evaluation seeds); they run serially, in a ``ProcessPoolExecutor``
(default) or as Ray tasks (one task per (arm, seed) episode, ``backend="ray"``).
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from simvis.io import write_atomic

from . import stats
from .ppo import EVAL_SEED_BASE, atomic_write_text, env_config

PLANNER_NAMES = ("idm-mobil", "visibility-rule", "ppo")
SCENARIOS = ("simvis/highway-fast-v0", "simvis/merge-v0", "simvis/intersection-v0", "simvis/highway-v0")
ARRIVAL_SCENARIOS = ("merge", "intersection")

#: Continuous metrics summarised with bootstrap intervals and compared with Wilcoxon.
MEAN_METRICS = (
    "min_ttc_long", "min_ttc_2d", "share_ttc_below_1.5", "share_ttc2d_below_1.5", "share_headway_below_1",
    "hard_brake_events", "mean_speed", "return", "wall_s",
)
TESTED_METRICS = ("min_ttc_long", "min_ttc_2d", "share_headway_below_1", "hard_brake_events", "mean_speed", "return")


@dataclass(frozen=True)
class Arm:
    """One arm of the study. ``ppo_runs``: PPO run directories (one per training seed), empty for rule planners."""

    scenario: str
    planner: str
    visibility: str
    perception: str
    ppo_runs: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        if self.planner not in PLANNER_NAMES:
            raise ValueError(f"arm planner must be one of {PLANNER_NAMES}, got {self.planner!r}")
        if self.planner == "ppo" and not self.ppo_runs:
            raise ValueError(f"PPO arm {self.name} on {self.scenario} needs at least one trained run")

    @property
    def name(self) -> str:
        return f"{self.planner}|vis={self.visibility}|{self.perception}"


def rule_arms(scenario: str, perceptions=("oracle", "occluded")) -> list[Arm]:
    """The rule-based arms of a scenario that make sense.

    ``idm-mobil`` ignores the visibility column: one arm per perception with it off. ``visibility-rule`` uses it:
    on, under every perception, plus the "constant" control under every non-oracle perception (under oracle
    perception nothing is hidden, so the control adds nothing).
    """
    arms = [Arm(scenario, "idm-mobil", "off", p) for p in perceptions]
    arms += [Arm(scenario, "visibility-rule", "on", p) for p in perceptions]
    arms += [Arm(scenario, "visibility-rule", "constant", p) for p in perceptions if p != "oracle"]
    return arms


def ppo_arm_specs(perceptions=("oracle", "occluded")) -> list[tuple[str, str]]:
    """(visibility, perception) of the PPO arms: all three visibility modes under non-oracle perception, off under
    oracle (the upper bound)."""
    out = [("off", "oracle")] if "oracle" in perceptions else []
    for p in perceptions:
        if p != "oracle":
            out += [("off", p), ("on", p), ("constant", p)]
    return out


def comparisons(arms: list[Arm]) -> list[tuple[str, str, str, str]]:
    """The paired comparisons (scenario, arm A, arm B, question) available among ``arms``."""
    names = {(a.scenario, a.name) for a in arms}
    out = []
    for sc in sorted({a.scenario for a in arms}):
        perceptions = sorted({a.perception for a in arms if a.scenario == sc and a.perception != "oracle"})
        for p in perceptions:
            cands = [
                (f"idm-mobil|vis=off|{p}", "idm-mobil|vis=off|oracle", f"cost of {p} perception for IDM+MOBIL"),
                (f"visibility-rule|vis=on|{p}", f"idm-mobil|vis=off|{p}", "visibility rules vs IDM+MOBIL"),
                (f"visibility-rule|vis=on|{p}", f"visibility-rule|vis=constant|{p}",
                 "visibility column vs constant column (rules)"),
                (f"ppo|vis=on|{p}", f"ppo|vis=off|{p}", "PPO with vs without visibility"),
                (f"ppo|vis=on|{p}", f"ppo|vis=constant|{p}", "PPO visibility vs constant column"),
                (f"ppo|vis=off|{p}", "ppo|vis=off|oracle", f"cost of {p} perception for PPO"),
            ]
            out += [(sc, a, b, q) for a, b, q in cands if (sc, a) in names and (sc, b) in names]
    return out


# ------------------------------------------------------------------------------------------------ jobs


def make_jobs(arms: list[Arm], n_episodes: int, chunk: int, seed_base: int = EVAL_SEED_BASE) -> list[dict]:
    """One job per (arm, training seed, chunk of evaluation seeds)."""
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    seeds = [seed_base + i for i in range(n_episodes)]
    jobs = []
    for arm in arms:
        runs = list(arm.ppo_runs) or [None]
        for k, run in enumerate(runs):
            for i in range(0, n_episodes, max(1, chunk)):
                jobs.append({"arm": asdict(arm), "train_index": k, "run": run, "seeds": seeds[i: i + chunk]})
    return jobs


def make_env_for(scenario: str, visibility: str, perception: str):
    """The evaluation env of an arm (the same config its PPO runs were trained with)."""
    from .ppo import make_env

    return make_env(scenario, env_config(scenario, visibility, perception))


def _policy(arm: Arm, run: str | None, env):
    if arm.planner == "ppo":
        from .ppo import PPOPolicy

        pol = PPOPolicy(run)
        want = env_config(arm.scenario, arm.visibility, arm.perception)
        got = pol.config["env_config"]
        if got.get("visibility_feature") != want["visibility_feature"]:
            raise ValueError(f"PPO run {run}: trained with visibility {got.get('visibility_feature')!r}, arm wants "
                             f"{want['visibility_feature']!r}")
        return pol
    from .rule_based import make_planner

    return make_planner(arm.planner, env)


def run_job(job: dict) -> list[dict]:
    """Run the episodes of one job; returns one row (metadata + :func:`agents.metrics.episode_metrics`) each."""
    import torch

    from .metrics import episode_metrics
    from .rollout import record_episode

    torch.set_num_threads(1)
    arm = Arm(**{**job["arm"], "ppo_runs": tuple(job["arm"]["ppo_runs"])})
    env = make_env_for(arm.scenario, arm.visibility, arm.perception)
    policy = _policy(arm, job["run"], env)
    rows = []
    try:
        for seed in job["seeds"]:
            log = record_episode(env, policy, seed)
            rows.append({
                "scenario": arm.scenario, "arm": arm.name, "planner": arm.planner, "visibility": arm.visibility,
                "perception": arm.perception, "train_index": job["train_index"], "run": job["run"] or "",
                "eval_seed": int(seed), "steps": log.meta["steps"], "wall_s": log.meta["wall_s"],
                **episode_metrics(log),
            })
    finally:
        env.close()
    return rows


def run_jobs(jobs: list[dict], backend: str = "process", workers: int | None = None, progress: bool = True) -> list[dict]:
    """Run jobs serially, in a process pool (``workers`` processes, default all cores) or on Ray."""
    workers = int(workers or os.cpu_count() or 1)
    rows: list[dict] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=sum(len(j["seeds"]) for j in jobs), unit="episode", dynamic_ncols=True, mininterval=2.0)
    try:
        if backend == "serial":
            for j in jobs:
                rows += run_job(j)
                if bar:
                    bar.update(len(j["seeds"]))
        elif backend == "process":
            import multiprocessing as mp

            with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
                for out in ex.map(run_job, jobs):
                    rows += out
                    if bar:
                        bar.update(len(out))
        elif backend == "ray":
            rows = _run_ray(jobs, workers, bar)
        else:
            raise ValueError(f"backend must be 'serial', 'process' or 'ray', got {backend!r}")
    finally:
        if bar:
            bar.close()
    return rows


def _run_ray(jobs: list[dict], workers: int, bar) -> list[dict]:
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs ray: pip install 'simvis[ray]'") from None
    if not ray.is_initialized():
        if os.environ.get("RAY_ADDRESS"):  # a running cluster
            ray.init(log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(run_job)
    # One Ray task per (arm, training seed, evaluation seed): the unit a cluster schedules.
    futures = [remote.remote({**j, "seeds": [s]}) for j in jobs for s in j["seeds"]]
    rows: list[dict] = []
    pending = list(futures)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for out in ray.get(done):
            rows += out
            if bar:
                bar.update(len(out))
    return rows


# ------------------------------------------------------------------------------------------------ aggregation


def _key(r: dict) -> tuple:
    return (r["scenario"], r["arm"])


def summarize(rows: list[dict], arms: list[Arm]) -> dict:
    """Per-arm summaries (rates with Wilson intervals, means with bootstrap intervals) and the paired tests."""
    by_arm: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        by_arm[_key(r)].append(r)
    summary = {"arms": [], "comparisons": []}
    for arm in arms:
        rs = sorted(by_arm.get((arm.scenario, arm.name), []), key=lambda r: (r["train_index"], r["eval_seed"]))
        if not rs:
            continue
        ent = {"scenario": arm.scenario, "arm": arm.name, "planner": arm.planner, "visibility": arm.visibility,
               "perception": arm.perception, "n": len(rs), "n_train_seeds": len({r["train_index"] for r in rs})}
        ent["collision"] = stats.rate([bool(r["collided"]) for r in rs])
        ent["collision_low_visibility_partner"] = stats.rate([bool(r["partner_low_visibility"]) for r in rs])
        ent["collision_hidden_partner"] = stats.rate([bool(r["partner_hidden"]) for r in rs])
        if any(s in arm.scenario for s in ARRIVAL_SCENARIOS):
            ent["arrival"] = stats.rate([bool(r["arrived"]) for r in rs])
        groups = defaultdict(list)
        for r in rs:
            groups[r["train_index"]].append(r)
        for m in MEAN_METRICS:
            if len(groups) > 1:
                ent[m] = stats.hierarchical_bootstrap_mean([[float(r[m]) for r in g] for g in groups.values()])
            else:
                ent[m] = stats.bootstrap_mean([float(r[m]) for r in rs])
        ent["partner_visibility"] = [float(r["partner_min_visibility"]) for r in rs
                                     if r["collided"] and r["partner_min_visibility"] is not None]
        summary["arms"].append(ent)
    for sc, a, b, question in comparisons(arms):
        ra = {(r["train_index"], r["eval_seed"]): r for r in by_arm.get((sc, a), [])}
        rb = {(r["train_index"], r["eval_seed"]): r for r in by_arm.get((sc, b), [])}
        keys = sorted(set(ra) & set(rb))
        if not keys:
            continue
        tests = {"collided": stats.mcnemar([bool(ra[k]["collided"]) for k in keys],
                                           [bool(rb[k]["collided"]) for k in keys])}
        for m in TESTED_METRICS:
            tests[m] = stats.wilcoxon([float(ra[k][m]) for k in keys], [float(rb[k][m]) for k in keys])
        adj = stats.holm([t["p"] for t in tests.values()])
        for t, p in zip(tests.values(), adj):
            t["p_holm"] = p
        summary["comparisons"].append({"scenario": sc, "a": a, "b": b, "question": question, "n_pairs": len(keys),
                                       "tests": tests})
    return summary


# ------------------------------------------------------------------------------------------------ outputs


def _pct(r: dict) -> str:
    return f"{100 * r['rate']:.1f} [{100 * r['lo']:.1f}, {100 * r['hi']:.1f}]"


def _mean(r: dict, digits: int = 2) -> str:
    return f"{r['mean']:.{digits}f} [{r['lo']:.{digits}f}, {r['hi']:.{digits}f}]"


def summary_markdown(summary: dict, header: str = "") -> str:
    """The study table (intervals in brackets) and the paired tests, as Markdown."""
    lines = [header] if header else []
    for sc in sorted({a["scenario"] for a in summary["arms"]}):
        arms = [a for a in summary["arms"] if a["scenario"] == sc]
        has_arr = any("arrival" in a for a in arms)
        lines += ["", f"### {sc}", ""]
        cols = ["arm", "n", "collision % [95% CI]", "coll. w/ hidden or vis<0.4 partner %"]
        cols += ["arrival % [95% CI]"] if has_arr else []
        cols += ["min TTC 2D s", "min TTC long s", "time TTC<1.5 s %", "time headway<1 s %", "hard brakes/ep",
                 "mean speed m/s", "return"]
        lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        for a in arms:
            cells = [a["arm"], str(a["n"]), _pct(a["collision"]),
                     f"{100 * a['collision_low_visibility_partner']['rate']:.1f}"]
            cells += [_pct(a["arrival"])] if has_arr else []
            cells += [_mean(a["min_ttc_2d"]), _mean(a["min_ttc_long"]),
                      f"{100 * a['share_ttc2d_below_1.5']['mean']:.1f}",
                      f"{100 * a['share_headway_below_1']['mean']:.1f}", _mean(a["hard_brake_events"]),
                      _mean(a["mean_speed"]), _mean(a["return"])]
            lines.append("| " + " | ".join(cells) + " |")
    if summary["comparisons"]:
        lines += ["", "### Paired tests (same evaluation seeds; McNemar for collisions, Wilcoxon otherwise; "
                  "p after Holm over the metrics of a row)", "",
                  "| scenario | A | B | question | pairs | collisions A-only/B-only, p | "
                  + " | ".join(f"{m}: median A-B, p" for m in TESTED_METRICS) + " |",
                  "|" + "---|" * (6 + len(TESTED_METRICS))]
        for c in summary["comparisons"]:
            t = c["tests"]
            cells = [c["scenario"], c["a"], c["b"], c["question"], str(c["n_pairs"]),
                     f"{t['collided']['a_only']}/{t['collided']['b_only']}, {t['collided']['p_holm']:.3g}"]
            cells += [f"{t[m]['median_diff']:+.3g}, {t[m]['p_holm']:.3g}" for m in TESTED_METRICS]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_csv(rows: list[dict], path: Path) -> None:
    if not rows:
        raise ValueError("no episodes to write")
    cols = list(rows[0].keys())
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols)
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    atomic_write_text(path, buf.getvalue())


_STR_COLUMNS = {"scenario", "arm", "planner", "visibility", "perception", "run", "outcome", "lad_status"}


def _parse_cell(key: str, value: str):
    if key in _STR_COLUMNS:
        return value
    if value == "":
        return None
    if value in ("True", "False"):
        return value == "True"
    try:
        return int(value)
    except ValueError:
        pass
    try:
        return float(value)
    except ValueError:
        raise ValueError(f"episodes.csv: column {key!r} has the non-numeric value {value!r}") from None


def read_episodes(path: Path) -> tuple[list[dict], list[Arm]]:
    """Rows of an ``episodes.csv`` written by :func:`write_csv`, and the arms they belong to."""
    with open(path, newline="") as f:
        rows = [{k: _parse_cell(k, v) for k, v in r.items()} for r in csv.DictReader(f)]
    runs: dict[tuple, dict[int, str]] = defaultdict(dict)
    for r in rows:
        runs[(r["scenario"], r["planner"], r["visibility"], r["perception"])][r["train_index"]] = r["run"]
    arms = [Arm(sc, pl, vis, per, tuple(v for _, v in sorted(rr.items()) if v))
            for (sc, pl, vis, per), rr in runs.items()]
    return rows, arms


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _panel_width(summary: dict) -> float:
    counts = defaultdict(int)
    for a in summary["arms"]:
        counts[a["scenario"]] += 1
    return max(5.0, 1.05 * max(counts.values(), default=1))


def _grid(plt, n: int, width: float):
    """A figure with ``n`` panels, two per row; unused panels hidden. Returns (fig, flat list of n axes)."""
    ncols = min(2, n)
    nrows = -(-n // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, 4.5 * nrows), squeeze=False)
    flat = list(axes.ravel())
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


def plot_summary(summary: dict, rows: list[dict], out: Path) -> list[Path]:
    """Collision rates with Wilson bars, min-TTC distributions, visibility of collision partners (PNG files)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = sorted({a["scenario"] for a in summary["arms"]})
    paths = []
    # 1. collision rate per arm with Wilson intervals
    fig, axes = _grid(plt, len(scenarios), _panel_width(summary))
    for ax, sc in zip(axes, scenarios):
        arms = [a for a in summary["arms"] if a["scenario"] == sc]
        y = np.array([100 * a["collision"]["rate"] for a in arms])
        lo = y - np.array([100 * a["collision"]["lo"] for a in arms])
        hi = np.array([100 * a["collision"]["hi"] for a in arms]) - y
        x = np.arange(len(arms))
        colors = ["tab:blue" if a["perception"] == "oracle" else "tab:orange" for a in arms]
        ax.bar(x, y, yerr=[np.clip(lo, 0, None), np.clip(hi, 0, None)], capsize=4, color=colors)
        ax.set_xticks(x, [a["arm"].replace("|", "\n") for a in arms], fontsize=7)
        ax.set_title(f"{sc.split('/')[-1]} (n={arms[0]['n']} per arm)")
        ax.set_ylabel("collision rate % (Wilson 95 %)")
    fig.tight_layout()
    paths.append(out / "collision_rate.png")
    write_atomic(paths[-1], lambda f, fig=fig: fig.savefig(f, format="png", dpi=110), mode="wb")
    plt.close(fig)
    # 2. min-TTC (2D) distributions
    fig, axes = _grid(plt, len(scenarios), _panel_width(summary))
    for ax, sc in zip(axes, scenarios):
        arms = [a["arm"] for a in summary["arms"] if a["scenario"] == sc]
        data = [[r["min_ttc_2d"] for r in rows if r["scenario"] == sc and r["arm"] == a] for a in arms]
        ax.boxplot(data, showmeans=True)
        ax.set_xticks(np.arange(1, len(arms) + 1), [a.replace("|", "\n") for a in arms], fontsize=7)
        ax.set_ylabel("per-episode minimum TTC, 2D constant velocity (s, capped at 10)")
        ax.set_title(sc.split("/")[-1])
    fig.tight_layout()
    paths.append(out / "min_ttc.png")
    write_atomic(paths[-1], lambda f, fig=fig: fig.savefig(f, format="png", dpi=110), mode="wb")
    plt.close(fig)
    # 3. visibility of collision partners (minimum true visibility in the 2 s before the collision)
    fig, axes = _grid(plt, len(scenarios), _panel_width(summary))
    for ax, sc in zip(axes, scenarios):
        arms = [a for a in summary["arms"] if a["scenario"] == sc]
        for k, a in enumerate(arms):
            v = a["partner_visibility"]
            ax.scatter(np.full(len(v), k) + np.linspace(-0.2, 0.2, len(v)) if v else [], v, s=18)
        ax.axhline(0.4, color="grey", ls="--", lw=1)
        ax.set_ylim(-0.05, 1.05)
        ax.set_xticks(np.arange(len(arms)), [a["arm"].replace("|", "\n") for a in arms], fontsize=7)
        ax.set_ylabel("collision partner: min. true visibility in the 2 s before")
        n_coll = sum(len(a["partner_visibility"]) for a in arms)
        ax.set_title(f"{sc.split('/')[-1]} ({n_coll} collisions)")
    fig.tight_layout()
    paths.append(out / "partner_visibility.png")
    write_atomic(paths[-1], lambda f, fig=fig: fig.savefig(f, format="png", dpi=110), mode="wb")
    plt.close(fig)
    return paths


def write_outputs(rows: list[dict], summary: dict, out: Path, header: str, meta: dict) -> dict:
    """episodes.csv, summary.json, summary.md and the plots into ``out`` (all written atomically)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, out / "episodes.csv")
    payload = {"meta": meta, **summary}
    atomic_write_text(out / "summary.json", json.dumps(payload, indent=1, default=_json_default))
    md = summary_markdown(summary, header)
    atomic_write_text(out / "summary.md", md)
    tmp = out / ".plots_tmp"
    tmp.mkdir(exist_ok=True)
    written = []
    for p in plot_summary(summary, rows, tmp):
        os.replace(p, out / p.name)
        written.append(out / p.name)
    tmp.rmdir()
    return {"episodes": out / "episodes.csv", "summary": out / "summary.json", "markdown": out / "summary.md",
            "plots": written}


def timing(rows: list[dict]) -> dict:
    """Median seconds per evaluation episode and per policy step, per scenario."""
    out = {}
    for sc in sorted({r["scenario"] for r in rows}):
        w = np.array([r["wall_s"] for r in rows if r["scenario"] == sc])
        st = np.array([r["steps"] for r in rows if r["scenario"] == sc])
        out[sc] = {"median_s_per_episode": float(np.median(w)),
                   "median_s_per_step": float(np.median(w / np.maximum(st, 1))), "episodes": int(w.size)}
    return out


__all__ = [
    "Arm", "comparisons", "make_jobs", "ppo_arm_specs", "rule_arms", "run_job", "run_jobs", "summarize",
    "summary_markdown", "timing", "write_outputs",
]
