"""The simvis occlusion benchmark: where a user's own planner stands against the study's baselines.

``python -m agents.study bench --planner mypkg.planners:MyPlanner --scenarios cutout,intersection`` (or
``--planner path/to/file.py:MyPlanner``) runs the planner on the benchmark's evaluation seeds under ``calibrated``
perception and compares it, paired on the seeds, with the committed baseline episodes of the merged study
(``results/study/episodes.csv``) without running them again. The planner follows the planner protocol: a factory
``f(env, **params)`` whose result is called ``planner(obs) -> action`` (and ``reset()`` where it has one).

A baseline is comparable only if everything that sets behaviour is the same: the benchmark version, the env
config keys of the scenario (all but the visibility column, which is the planner's choice), the sha256 of the
perception calibration and the highway-env version. Each baseline arm's digest of those is recorded in
``results/study/bench/digests.json`` (backfilled from the parts' recorded config and commits); the command refuses,
saying which item differs, when today's differs.

Output: per scenario the outcome shares (crash / arrival / timeout, Wilson), Kaplan-Meier time-to-arrival, the
crash-free progress, and the paired differences against every baseline (McNemar and Newcombe against a rule
planner; against a trained one the training seed is the unit: two-level bootstrap and sign-flip test), Holm over
the benchmark's tests; ``bench.json``, ``bench.md`` and ``pareto.png`` in ``--out``; ``--leaderboard`` adds the
planner's row to docs/benchmark.md.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import importlib.util
import json
import multiprocessing as mp
import sys
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from agents import stats
from agents.arm_env import env_config
from simvis.io import write_atomic, write_json_atomic
from simvis.outputs import HelpFormatter

from . import analysis, backends, grid, output, parts
from .plots import arm_label

NAME = "simvis occlusion benchmark"
VERSION = 1
PERCEPTION = "calibrated"
#: The benchmark's scenarios (short names for the command line) and its sizes: evaluation seeds per scenario,
#: the study's seeds 10,000,000.. (the committed baselines have 600 on every scenario, the PPO arms 100).
SCENARIOS = {"intersection": "simvis/intersection-v0", "cutout": "simvis/cutout-v0",
             "occluded-merge": "simvis/occluded-merge-v0", "left-turn": "simvis/left-turn-v0"}
SIZES = {"tiny": 2, "quick": 50, "standard": 300, "full": 600}
#: Baseline planners: their default-parameter arms under the benchmark's perception in the merged study (the
#: worst-case-hidden-road-user planner joins once the study has its episodes).
BASELINE_PLANNERS = ("idm-mobil", "idm-creep", "visibility-rule", "visibility-calibrated", "ppo", "ppo-guard",
                     "ppo-attn")
REPO = Path(__file__).resolve().parents[2]
BASELINES = REPO / "results" / "study"
DIGESTS = BASELINES / "bench" / "digests.json"
LEADERBOARD = REPO / "docs" / "benchmark.md"
BOARD_START, BOARD_END = "<!-- leaderboard start -->", "<!-- leaderboard end -->"


def load_planner(spec: str):
    """The factory named by ``module:attribute`` or ``path/to/file.py:attribute``; ``ValueError`` in one line."""
    if ":" not in spec:
        raise ValueError(f"--planner {spec!r}: expected module:attribute or path/to/file.py:attribute")
    where, attr = spec.rsplit(":", 1)
    try:
        if where.endswith(".py"):
            path = Path(where).resolve()
            if not path.exists():
                raise ValueError(f"--planner {spec!r}: no such file {path}")
            name = f"simvis_bench_user_{hashlib.sha1(str(path).encode()).hexdigest()[:8]}"
            module = sys.modules.get(name)
            if module is None:
                loader_spec = importlib.util.spec_from_file_location(name, path)
                module = importlib.util.module_from_spec(loader_spec)
                sys.modules[name] = module
                loader_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
    except ValueError:
        raise
    except Exception as e:  # the user's module failed to import: say so in one line
        raise ValueError(f"--planner {spec!r}: importing {where} failed: {type(e).__name__}: {e}") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise ValueError(f"--planner {spec!r}: {where} has no callable {attr!r}")
    return factory


def register(spec: str) -> str:
    """Register the planner of ``spec`` with :func:`agents.rule_based.register_planner`; returns its study name
    (the attribute's name)."""
    from agents.rule_based import register_planner

    name = spec.rsplit(":", 1)[-1]
    if name in grid.PLANNER_NAMES:
        raise ValueError(f"--planner {spec!r}: {name!r} is a baseline's name; give the factory another name")
    register_planner(name, load_planner(spec), overwrite=True)
    return name


def behaviour(scenario: str, env_extra: dict | None = None, calibration_sha256: str | None = None,
              highway_env: str | None = None) -> dict:
    """What sets the behaviour of an arm of ``scenario`` under the benchmark's perception, but the planner and its
    visibility column (:func:`agents.study.parts.behaviour`: the env config the env runs with, the calibration's
    sha256, the highway-env version), with the benchmark's version."""
    cfg = env_config(scenario, "off", PERCEPTION, grid.scenario_config(scenario) if env_extra is None else env_extra)
    return {"benchmark": f"{NAME} v{VERSION}",
            **parts.behaviour(scenario, PERCEPTION, cfg, calibration_sha256, highway_env)}


def digest(items: dict) -> str:
    """The sha256 of :func:`behaviour`'s items."""
    return parts.behaviour_digest(items)


def baseline_arms(arms: list, scenario: str) -> list:
    """The baseline arms of ``scenario`` among the merged study's arms: default parameters, final models, the
    column as the planner uses it (on or off; the constant and shuffled columns are controls, not baselines)."""
    return [a for a in arms if a.scenario == scenario and a.planner in BASELINE_PLANNERS
            and a.perception == PERCEPTION and not a.params and a.ppo_model == "final"
            and a.visibility in ("on", "off")]


def check_digests(scenario: str, arms: list, recorded: dict, where: Path = DIGESTS) -> None:
    """Refuse (``ValueError`` saying which item differs) where a baseline arm's recorded digest is missing or is
    not today's."""
    now = behaviour(scenario)
    for arm in arms:
        key = f"{arm.scenario} {arm.name}"
        rec = recorded.get(key)
        if rec is None:
            raise ValueError(f"baseline {key}: no recorded digest in {where}; backfill it "
                             "(python -m agents.study bench --backfill-digests)")
        if digest(rec["items"]) != rec["digest"]:
            raise ValueError(f"baseline {key}: its recorded digest in {where} is not the digest of its recorded "
                             "items (edited by hand?); backfill it (python -m agents.study bench --backfill-digests)")
        # the committed digests were backfilled with fast_traffic in the env config, which no longer counts
        items = parts.as_current_items(rec["items"])
        if digest(items) != digest(now):
            diff = [k for k in now if items.get(k) != now[k]]
            raise ValueError(f"baseline {key} is not comparable: {', '.join(diff)} differ from its episodes' "
                             f"(recorded {[items.get(k) for k in diff]}, now {[now[k] for k in diff]})")


def backfill_digests(out: Path = DIGESTS, baselines: Path = BASELINES) -> dict:
    """Record each baseline arm's digest from the merged study's part records: its env config from its episodes'
    ``env_extra``, the calibration's sha256 as git holds it at the part's commit; the parts did not record the
    highway-env version, so the installed one is taken (the venv's pin, ``highway-env>=1.10``, unchanged)."""
    import subprocess

    _, arms = output.read_episodes(Path(baselines) / "episodes.csv")
    meta = output.read_summary(baselines)["meta"]
    part_of = {}
    for part in meta["parts"]:
        for name in part.get("arms", []):
            part_of[name] = part  # a later part's arm replaces an earlier one's
    recorded = {}
    for sc in SCENARIOS.values():
        for arm in baseline_arms(arms, sc):
            key = f"{arm.scenario} {arm.name}"
            rec = (part_of.get(key) or {}).get("behaviour", {}).get(key)
            if rec is not None:  # recorded by its part (parts since study v3)
                items = {"benchmark": f"{NAME} v{VERSION}", **rec["items"]}
                recorded[key] = {"digest": digest(items), "items": items, "commit": part_of[key].get("commit")}
                continue
            commit = (part_of.get(key) or {}).get("commit", "unknown").split("+")[0]
            sha = None
            for path in ("simvis/data/perception_calibration.json", "models/perception_calibration.json"):
                got = subprocess.run(["git", "-C", str(REPO), "show", f"{commit}:{path}"], capture_output=True)
                if got.returncode == 0:
                    sha = hashlib.sha256(got.stdout).hexdigest()
                    break
            if sha is None:
                raise ValueError(f"baseline {key}: its part's commit {commit!r} has no calibration file in git")
            items = behaviour(sc, json.loads(arm.env_extra), calibration_sha256=sha)
            recorded[key] = {"digest": digest(items), "items": items, "commit": commit}
    write_json_atomic(out, {"benchmark": f"{NAME} v{VERSION}", "arms": recorded}, indent=1)
    return recorded


def _register_in_worker(spec: str) -> None:
    import torch

    torch.set_num_threads(1)
    register(spec)


def run_episodes(spec: str, jobs: list[dict], workers: int) -> list[dict]:
    """The user's planner's episodes: in this process (``workers == 1``) or in spawned processes that register
    the planner first."""
    if workers <= 1:
        return [r for j in jobs for r in backends.run_job(j)]
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_register_in_worker, initargs=(spec,)) as ex:
        return [r for rows in ex.map(backends.run_job, jobs) for r in rows]


def run_bench(spec: str, scenarios: list[str], n_seeds: int, workers: int = 1, params: dict | None = None,
              baselines: Path = BASELINES, digests: Path = DIGESTS) -> dict:
    """Run the planner of ``spec`` on ``n_seeds`` benchmark seeds per scenario and compare it with the baselines
    (the episodes in ``baselines``, their digests in ``digests``)."""
    name = register(spec)
    digests = Path(digests)
    recorded = json.loads(digests.read_text())["arms"] if digests.exists() else {}
    base_rows, base_arms = output.read_episodes(Path(baselines) / "episodes.csv")
    seeds = set(grid.eval_seeds(n_seeds))
    plan = []
    for sc in scenarios:
        arms = baseline_arms(base_arms, sc)
        if not arms:
            raise ValueError(f"{sc}: the merged study has no baseline episodes under {PERCEPTION}")
        check_digests(sc, arms, recorded, digests)
        vis = "on" if grid.reads_visibility(name) else "off"
        user = grid.Arm(sc, name, vis, PERCEPTION, params=tuple((params or {}).items()))
        plan.append((sc, user, arms))
    jobs = [j for _, user, _ in plan for j in grid.make_jobs([user], n_seeds, max(1, -(-n_seeds // max(1, workers))))]
    rows = run_episodes(spec, jobs, workers)
    horizon = defaultdict(float)
    for r in base_rows:
        horizon[r["scenario"]] = max(horizon[r["scenario"]], float(r["duration"]))
    result = {"benchmark": f"{NAME} v{VERSION}", "planner": spec, "name": name, "perception": PERCEPTION,
              "seeds": [min(seeds), max(seeds)], "scenarios": {}}
    every_test = []
    for sc, user, arms in plan:
        mine = [r for r in rows if r["scenario"] == sc]
        by = {a.name: sorted([r for r in base_rows if r["scenario"] == sc and r["arm"] == a.name
                              and r["eval_seed"] in seeds], key=lambda r: (r["train_index"], r["eval_seed"]))
              for a in arms}
        summaries = [analysis.arm_summary(user, mine, horizon[sc])]
        summaries += [analysis.arm_summary(a, by[a.name], horizon[sc]) for a in arms if by[a.name]]
        ra = {(r["train_index"], r["eval_seed"]): r for r in mine}
        comps = []
        for a in arms:
            rb = {(r["train_index"], r["eval_seed"]): r for r in by[a.name]}
            if not {s for _, s in rb} & {s for _, s in ra}:
                continue
            c = analysis.compare(ra, rb, (False, grid.is_learned(a.planner)))
            if not grid.has_goal(sc):
                c["tests"].pop("arrived", None)
            comps.append({"a": user.name, "b": a.name, **c})
            every_test += list(c["tests"].values())
        result["scenarios"][sc] = {"arms": summaries, "comparisons": comps}
    for t, p in zip(every_test, stats.holm([t["p"] for t in every_test])):
        t["p_holm"] = p
    result["family_size"] = len(every_test)
    return output.jsonable(result)


def _rate(a: dict, key: str) -> str:
    r = a.get(key)
    return "-" if r is None else f"{100 * r['rate']:.1f} [{100 * r['lo']:.1f}, {100 * r['hi']:.1f}]"


def bench_markdown(result: dict) -> str:
    """The benchmark's tables as Markdown."""
    lines = [f"# {result['benchmark']}: {result['name']} ({result['planner']})", "",
             f"Perception `{result['perception']}`, evaluation seeds {result['seeds'][0]}..{result['seeds'][1]}, "
             f"paired against the committed baseline episodes; Holm over the benchmark's {result['family_size']} "
             "tests."]
    for sc, part in result["scenarios"].items():
        lines += ["", f"## {sc}", "", "| arm | n | crash % [95% CI] | arrival % | timeout % | time-to-arrival s: KM "
                  "median; RMST | crash-free progress |", "|---|---|---|---|---|---|---|"]
        for a in part["arms"]:
            km = a.get("time_to_arrival")
            kms = "-" if km is None else f"{km['median']:.1f}; {km['restricted_mean']:.1f}"
            prog = a["progress"]["value"]
            lines.append(f"| {a['arm']} | {a['n']} | {_rate(a, 'collision')} | {_rate(a, 'arrival')} | "
                         f"{_rate(a, 'timeout')} | {kms} | {'-' if prog is None else f'{prog:.2f}'} |")
        lines += ["", "| A | B | pairs | crash rate A-B [95% CI] | test | p / Holm | arrival A-B | p / Holm |",
                  "|---|---|---|---|---|---|---|---|"]
        for c in part["comparisons"]:
            col, arr = c["tests"]["collided"], c["tests"].get("arrived")
            lines.append(f"| {c['a']} | {c['b']} | {c['n_pairs']} | {output.rate_difference_text(col)} | {col['test']} | "
                         f"{output.p_text(col)} | {output.rate_difference_text(arr) if arr else '-'} | "
                         f"{output.p_text(arr) if arr else '-'} |")
    return "\n".join(lines) + "\n"


def pareto_plot(result: dict, path: Path) -> Path:
    """Crash rate against crash-free progress per scenario, the user's planner marked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure  # a bare Figure: the library never switches the caller's backend

    scs = list(result["scenarios"])
    fig = Figure(figsize=(5 * len(scs), 4))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(scs), squeeze=False)
    for ax, sc in zip(axes[0], scs):
        for a in result["scenarios"][sc]["arms"]:
            x = a["progress"]["value"]
            if x is None:
                continue
            mine = a["planner"] == result["name"]
            ax.scatter([x], [100 * a["collision"]["rate"]], s=60 if mine else 25, marker="*" if mine else "o",
                       color="tab:red" if mine else "tab:blue")
            # the perception is the benchmark's for every point: the label says planner, column and parameters
            ax.annotate(arm_label(a, perception=False), (x, 100 * a["collision"]["rate"]), fontsize=6)
        ax.set_title(sc.split("/")[-1])
        ax.set_xlabel(result["scenarios"][sc]["arms"][0]["progress"]["measure"])
        ax.set_ylabel("crash rate %")
    fig.tight_layout()
    write_atomic(path, lambda f: fig.savefig(f, format="png", dpi=100), mode="wb")
    return path


def _board_row(name: str, sc: str, arm: dict, vs_idm: dict | None, version: str) -> str:
    prog = arm["progress"]["value"]
    return (f"| {name} | {sc} | {arm['n']} | {_rate(arm, 'collision')} | {'-' if prog is None else round(prog, 2)} | "
            f"{output.rate_difference_text(vs_idm) if vs_idm else '-'} | {version} |")


def write_leaderboard(rows: list[tuple[str, str]], path: Path = LEADERBOARD) -> None:
    """Put ``rows`` (``(planner name, table row)``) in the leaderboard table of ``path``, replacing the earlier
    rows of those planners."""
    text = path.read_text() if path.exists() else f"# {NAME}\n\n{BOARD_START}\n{BOARD_END}\n"
    if BOARD_START not in text or BOARD_END not in text:
        raise ValueError(f"{path}: no leaderboard markers {BOARD_START} / {BOARD_END}")
    head, rest = text.split(BOARD_START, 1)
    table, tail = rest.split(BOARD_END, 1)
    names = {n for n, _ in rows}
    keep = [line for line in table.strip().splitlines()[2:]
            if not any(line.startswith(f"| {n} |") for n in names)]
    header = ["| planner | scenario | episodes | crash % [95% CI] | crash-free progress | crash vs IDM+MOBIL | version |",
              "|---|---|---|---|---|---|---|"]
    new = head + BOARD_START + "\n" + "\n".join(header + sorted(keep + [r for _, r in rows])) + "\n" + BOARD_END + tail
    write_atomic(path, lambda f: f.write(new))


def update_leaderboard(result: dict, path: Path = LEADERBOARD) -> None:
    """Put the planner's row (one per scenario) in the leaderboard table of ``path`` (replacing its earlier row)."""
    rows = []
    for sc, part in result["scenarios"].items():
        vs = {c["b"].split("|")[0]: c["tests"]["collided"] for c in part["comparisons"]}
        rows.append((result["name"], _board_row(result["name"], sc, part["arms"][0], vs.get("idm-mobil"),
                                                result["benchmark"])))
    write_leaderboard(rows, path)


def baseline_board(scenarios: list[str], n_seeds: int, baselines: Path = BASELINES) -> list[tuple[str, str]]:
    """The leaderboard rows of the committed baselines on the first ``n_seeds`` benchmark seeds (from their
    episodes, nothing run): each baseline arm, its crash rate and progress, and its paired crash difference
    against IDM+MOBIL where the scenario has IDM+MOBIL's episodes."""
    base_rows, base_arms = output.read_episodes(Path(baselines) / "episodes.csv")
    seeds = set(grid.eval_seeds(n_seeds))
    horizon = defaultdict(float)
    for r in base_rows:
        horizon[r["scenario"]] = max(horizon[r["scenario"]], float(r["duration"]))
    out = []
    for sc in scenarios:
        arms = baseline_arms(base_arms, sc)
        by = {a.name: {(r["train_index"], r["eval_seed"]): r for r in base_rows
                       if r["scenario"] == sc and r["arm"] == a.name and r["eval_seed"] in seeds} for a in arms}
        idm = next((a for a in arms if a.planner == "idm-mobil"), None)
        for a in arms:
            rs = sorted(by[a.name].values(), key=lambda r: (r["train_index"], r["eval_seed"]))
            if not rs:
                continue
            vs = None
            if idm is not None and a is not idm:
                vs = analysis.compare(by[a.name], by[idm.name], (grid.is_learned(a.planner), False))["tests"]["collided"]
            out.append((a.family, _board_row(a.family, sc, analysis.arm_summary(a, rs, horizon[sc]), vs,
                                             f"{NAME} v{VERSION} (committed episodes)")))
    return out


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="simvis bench", description=__doc__,
                                 formatter_class=HelpFormatter)
    ap.add_argument("--planner", help="module:attribute or path/to/file.py:attribute: the planner's factory")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help=f"comma-separated, of {', '.join(SCENARIOS)}")
    ap.add_argument("--perception", default=PERCEPTION, help=f"the benchmark's perception (only {PERCEPTION})")
    ap.add_argument("--size", choices=tuple(SIZES), default="standard",
                    help=f"evaluation seeds per scenario: {SIZES}")
    ap.add_argument("--workers", type=int, default=1, help="processes for the planner's episodes")
    ap.add_argument("--out", type=Path, default=None, help="folder for bench.json, bench.md, pareto.png "
                    "(default runs/bench/<planner>); it must not hold an earlier bench.json unless --force")
    ap.add_argument("--force", action="store_true", help="overwrite an earlier result in --out")
    ap.add_argument("--leaderboard", action="store_true", help=f"add the planner's rows to {LEADERBOARD}")
    ap.add_argument("--baselines-to-leaderboard", action="store_true",
                    help=f"put the committed baselines' rows for --size and --scenarios in {LEADERBOARD} (runs nothing)")
    ap.add_argument("--backfill-digests", action="store_true",
                    help=f"record the committed baselines' digests in {DIGESTS} (from their parts' records)")
    return ap


def main(argv=None) -> int:
    """``simvis bench`` / ``python -m agents.study bench``: run, print the tables, write them; 0 on success."""
    a = parser().parse_args(argv)
    try:
        if a.backfill_digests:
            rec = backfill_digests()
            print(f"{len(rec)} baseline digests written to {DIGESTS}")
            return 0
        if a.baselines_to_leaderboard:
            names = [s.strip() for s in a.scenarios.split(",") if s.strip()]
            rows = baseline_board([SCENARIOS.get(s, s) for s in names], SIZES[a.size])
            write_leaderboard(rows)
            print(f"{len(rows)} baseline rows written to {LEADERBOARD}")
            return 0
        if not a.planner:
            raise ValueError("--planner module:attribute is required")
        if a.perception != PERCEPTION:
            raise ValueError(f"--perception {a.perception!r}: {NAME} v{VERSION} is defined under {PERCEPTION!r}")
        names = [s.strip() for s in a.scenarios.split(",") if s.strip()]
        bad = [s for s in names if s not in SCENARIOS and s not in SCENARIOS.values()]
        if bad:
            raise ValueError(f"--scenarios: unknown {bad}; the benchmark's: {', '.join(SCENARIOS)}")
        scenarios = [SCENARIOS.get(s, s) for s in names]
        out = a.out or REPO / "runs" / "bench" / a.planner.rsplit(":", 1)[-1]
        if (out / "bench.json").exists() and not a.force:
            raise ValueError(f"{out} holds an earlier result (bench.json): pass --force to overwrite it, or "
                             "another --out")
        result = run_bench(a.planner, scenarios, SIZES[a.size], workers=max(1, a.workers))
    except ValueError as e:
        raise SystemExit(f"simvis bench: {e}") from None
    md = bench_markdown(result)
    print(md)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "bench.json", result, indent=1)
    write_atomic(out / "bench.md", lambda f: f.write(md))
    pareto_plot(result, out / "pareto.png")
    if a.leaderboard:
        update_leaderboard(result)
    print(f"written: {out / 'bench.json'}, {out / 'bench.md'}, {out / 'pareto.png'}")
    return 0
