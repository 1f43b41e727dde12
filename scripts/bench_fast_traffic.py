#!/usr/bin/env python
"""Issue 26, items 3-4: what ``fast_traffic`` changes in the study (its cost) and what it must not (its results).

Two subcommands:

``study-cost PART [PART ...]``: the study's episodes of committed parts (their arms, their first ``--episodes``
evaluation seeds) run with the env key ``fast_traffic`` off and on, alternating episode by episode in this one
process (so the machine's load hits both alike), through the study's own code (``agents.study.backends``:
``make_env_for``'s config, ``planner_for``, ``record_episode``, ``episode_row``). Per part: median wall and CPU
seconds per episode off and on, their ratio, and how many of the on/off episode rows are identical (every column
but ``wall_s``). Writes ``--out`` (JSON, atomically, with the load average at start and end).

``compare RERUN COMMITTED``: a re-run study part (key on; its episodes.csv, or the complete chunks of its journal
``episodes.partial.jsonl`` where the run was interrupted) against a committed part (made before the key
existed, i.e. highway-env's own traffic code), episode by episode over the keys (arm, training index, seed):
identical rows (every column but ``wall_s``; floats within ``--atol``, exactly equal otherwise), each divergent
one with its first differing columns, and an exact McNemar test on the collision indicator of the paired
episodes (statsmodels). Writes ``RERUN/comparison.json``.

    nice -n 5 python scripts/bench_fast_traffic.py study-cost results/study/parts/cutout-d --episodes 20 --out X.json
    python scripts/bench_fast_traffic.py compare results/study/side/fast-traffic-check/cutout-d results/study/parts/cutout-d
    python scripts/bench_fast_traffic.py trace results/study/side/fast-traffic-check/cutout-d

``trace RERUN``: each diverged episode of ``RERUN/comparison.json`` run again with the key off and on, its
diverged columns off / on / committed added to the file (``traced``): off == on means the key did not make the
difference (the code changed since the committed part was run).
"""

from __future__ import annotations

import argparse
import io
import math
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pandas as pd  # noqa: E402

from simvis.io import write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, int_at_least, read_chunks  # noqa: E402

JOURNAL = "episodes.partial.jsonl"

KEY = ["arm", "train_index", "eval_seed"]
IGNORED = {"wall_s"}


def _arms(part: Path) -> list:
    """The rule-planner arms of a committed part, rebuilt from its episodes.csv by the study's own reader
    (``agents.study.output.read_episodes``, which checks each rebuilt name against the recorded one)."""
    from agents.study.output import read_episodes

    try:
        _, arms = read_episodes(part / "episodes.csv")
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    for arm in arms:
        if arm.ppo_runs:
            raise SystemExit(f"{part}: arm {arm.name} is a learned planner (run {arm.ppo_runs[0]}); only rule arms here")
    return arms


def _same_row(a: dict, b: dict, atol: float) -> list[str]:
    """The columns (but ``wall_s``) where two episode rows differ: floats beyond ``atol``, else not equal."""
    bad = []
    for k in sorted(set(a) | set(b)):
        if k in IGNORED:
            continue
        x, y = a.get(k), b.get(k)
        if isinstance(x, float) and isinstance(y, float):
            if (math.isnan(x) != math.isnan(y)) or (not math.isnan(x) and abs(x - y) > atol):
                bad.append(k)
        elif x != y:
            bad.append(k)
    return bad


def study_cost(a) -> dict:
    from agents.arm_env import make_env
    from agents.rollout import record_episode
    from agents.study.backends import episode_row, planner_for
    from agents.study.grid import eval_seeds

    load0 = os.getloadavg()
    parts = []
    for part in a.parts:
        seeds = eval_seeds(a.episodes)
        times = {False: {"wall": [], "cpu": []}, True: {"wall": [], "cpu": []}}
        identical = total = 0
        diverged = []
        for arm in _arms(part):
            envs_ = {fast: make_env(arm.scenario, {**arm.env_config(), "fast_traffic": fast}) for fast in (False, True)}
            policies = {fast: planner_for(arm, env) for fast, env in envs_.items()}
            for k, seed in enumerate(seeds):
                rows = {}
                order = (False, True) if k % 2 == 0 else (True, False)  # alternate who goes first
                for fast in order:
                    c0, w0 = time.process_time(), time.perf_counter()
                    log = record_episode(envs_[fast], policies[fast], seed)
                    times[fast]["cpu"].append(time.process_time() - c0)
                    times[fast]["wall"].append(time.perf_counter() - w0)
                    rows[fast] = episode_row(arm, 0, None, log, policies[fast])
                bad = _same_row(rows[True], rows[False], 0.0)
                total += 1
                identical += not bad
                if bad:
                    diverged.append({"arm": arm.name, "eval_seed": seed, "columns": bad})
            for env in envs_.values():
                env.close()
        med = {f"{k}_{'on' if fast else 'off'}": statistics.median(v[k]) for fast, v in times.items() for k in v}
        parts.append({"part": str(part), "episodes": total, **med,
                      "wall_ratio": med["wall_on"] / med["wall_off"], "cpu_ratio": med["cpu_on"] / med["cpu_off"],
                      "identical_rows": identical, "diverged": diverged})
        r = parts[-1]
        print(f"{part.name:22s} {total:4d} episodes  s/episode wall off {r['wall_off']:.3f} on {r['wall_on']:.3f} "
              f"({r['wall_ratio']:.3f})  cpu off {r['cpu_off']:.3f} on {r['cpu_on']:.3f} ({r['cpu_ratio']:.3f})  "
              f"identical {identical}/{total}", flush=True)
    out = {"what": "study s/episode, fast_traffic off vs on, same arms and seeds, alternating in one process",
           "command": " ".join(["python", "scripts/bench_fast_traffic.py", *sys.argv[1:]]),
           "episodes_per_arm": a.episodes, "parts": parts, "loadavg_start": list(load0),
           "loadavg_end": list(os.getloadavg()), "cpu_count": os.cpu_count(), "nice": os.nice(0)}
    print(f"load average: {load0[0]:.2f} at start, {out['loadavg_end'][0]:.2f} at end (1 min), "
          f"{os.cpu_count()} cores, nice {out['nice']}")
    write_json_atomic(a.out, out)
    return out


def _episodes(part: Path) -> pd.DataFrame:
    """A part's episodes as the strings of its episodes.csv: the CSV of a finished part, else the complete chunks
    of its journal (``episodes.partial.jsonl``, an interrupted run) written to CSV the same way and read back."""
    if (part / "episodes.csv").is_file():
        return pd.read_csv(part / "episodes.csv", keep_default_na=False)
    rows = read_chunks(part / JOURNAL)
    if not rows:
        raise SystemExit(f"{part}: neither episodes.csv nor complete chunks in {JOURNAL}")
    return pd.read_csv(io.StringIO(pd.DataFrame(rows).to_csv(index=False)), keep_default_na=False)


def compare(a) -> dict:
    from statsmodels.stats.contingency_tables import mcnemar

    rerun = _episodes(a.rerun)
    base = _episodes(a.committed)
    # the same dtypes from both files (read as strings, then each value the way it was written)
    rerun_rows = {tuple(str(r[k]) for k in KEY): r for r in rerun.to_dict("records")}
    base_rows = {tuple(str(r[k]) for k in KEY): r for r in base.to_dict("records")}
    common = sorted(set(rerun_rows) & set(base_rows))
    if not common:
        raise SystemExit(f"{a.rerun} and {a.committed}: no episode in common (keys {KEY})")
    missing = sorted(set(base_rows) - set(rerun_rows))
    extra = [c for c in rerun.columns if c not in base.columns]
    gone = [c for c in base.columns if c not in rerun.columns]

    def num(v):
        try:
            return float(v)
        except (TypeError, ValueError):
            return v

    diverged = []
    for key in common:
        x = {c: num(v) for c, v in rerun_rows[key].items() if c in base.columns}
        y = {c: num(v) for c, v in base_rows[key].items() if c in rerun.columns}
        bad = _same_row(x, y, a.atol)
        if bad:
            diverged.append({"key": dict(zip(KEY, key)), "columns": bad,
                             "values": {c: [x[c], y[c]] for c in bad[:6]}})

    def crashed(r) -> bool:
        return str(r["collided"]) == "True"

    table = [[0, 0], [0, 0]]
    for key in common:
        table[int(crashed(base_rows[key]))][int(crashed(rerun_rows[key]))] += 1
    test = mcnemar(table, exact=True)
    out = {"rerun": str(a.rerun), "committed": str(a.committed), "atol": a.atol, "ignored": sorted(IGNORED),
           "episodes_compared": len(common), "committed_not_rerun": len(missing),
           "identical": len(common) - len(diverged), "diverged": diverged,
           "columns_only_in_rerun": extra, "columns_only_in_committed": gone,
           "collisions": {"committed": sum(crashed(base_rows[k]) for k in common),
                          "rerun": sum(crashed(rerun_rows[k]) for k in common),
                          "table_committed_x_rerun": table, "mcnemar_exact_p": float(test.pvalue)}}
    print(f"{a.rerun}: {out['identical']} of {len(common)} episodes identical to {a.committed} (all columns but "
          f"wall_s, floats within {a.atol:g}); {len(diverged)} diverged; {len(missing)} committed episodes not re-run")
    for d in diverged[:10]:
        print(f"  diverged {d['key']}: {d['values']}")
    print(f"collisions committed {out['collisions']['committed']}, re-run {out['collisions']['rerun']}, "
          f"McNemar exact p = {test.pvalue:.3g} (table {table})")
    write_json_atomic(a.rerun / "comparison.json", out)
    return out


def trace(a) -> dict:
    """Each diverged episode of ``RERUN/comparison.json`` run again with the key off and on (the study's code):
    the diverged columns off / on / committed, so a difference from the key (off != on) is told apart from one
    the key does not make (off == on != committed: the code changed since the committed part)."""
    import json

    from agents.arm_env import make_env
    from agents.rollout import record_episode
    from agents.study.backends import episode_row, planner_for

    comp = json.loads((a.rerun / "comparison.json").read_text())
    arms = {arm.name: arm for arm in _arms(Path(comp["committed"]))}
    traced = []
    for d in comp["diverged"]:
        arm, seed = arms[d["key"]["arm"]], int(d["key"]["eval_seed"])
        got = {}
        for fast in (False, True):
            env = make_env(arm.scenario, {**arm.env_config(), "fast_traffic": fast})
            policy = planner_for(arm, env)
            got[fast] = episode_row(arm, 0, None, record_episode(env, policy, seed), policy)
            env.close()
        cols = {c: {"off": got[False].get(c), "on": got[True].get(c), "committed": d["values"].get(c, [None, None])[1]}
                for c in d["columns"]}
        key_made = bool(_same_row(got[True], got[False], 0.0))
        traced.append({**d["key"], "columns": cols, "off_equals_on": not key_made})
        print(f"{arm.name} seed {seed}: key off == on: {not key_made}; {cols}", flush=True)
    comp["traced"] = traced
    write_json_atomic(a.rerun / "comparison.json", comp)
    return comp


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    c = sub.add_parser("study-cost", help="study s/episode with fast_traffic off and on", formatter_class=HelpFormatter)
    c.add_argument("parts", nargs="+", type=Path, help="committed study parts (folders with episodes.csv)")
    c.add_argument("--episodes", type=int_at_least(1, "--episodes"), default=20, help="first seeds per arm")
    c.add_argument("--out", type=Path, required=True, help="the JSON written")
    c.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    m = sub.add_parser("compare", help="a re-run part against a committed one", formatter_class=HelpFormatter)
    m.add_argument("rerun", type=Path, help="the re-run part (episodes.csv)")
    m.add_argument("committed", type=Path, help="the committed part (episodes.csv)")
    m.add_argument("--atol", type=float, default=1e-9, help="float tolerance per column")
    t = sub.add_parser("trace", help="re-run the diverged episodes of a comparison with the key off and on",
                       formatter_class=HelpFormatter)
    t.add_argument("rerun", type=Path, help="the re-run part holding comparison.json")
    a = ap.parse_args(argv)
    if a.command == "trace":
        if not (a.rerun / "comparison.json").is_file():
            ap.error(f"{a.rerun}: no comparison.json (run compare first)")
        return trace(a)
    for p in [*getattr(a, "parts", []), *(getattr(a, k) for k in ("rerun", "committed") if hasattr(a, k))]:
        if not (p / "episodes.csv").is_file() and not (p is getattr(a, "rerun", None) and (p / JOURNAL).is_file()):
            ap.error(f"{p}: no episodes.csv there" + (f" (nor {JOURNAL})" if p is getattr(a, "rerun", None) else ""))
    if a.command == "study-cost":
        if a.out.exists() and a.out.stat().st_size > 0 and not a.overwrite:
            ap.error(f"{a.out}: exists and is not empty (pass --overwrite to replace it)")
        return study_cost(a)
    if (a.rerun / "comparison.json").exists():
        ap.error(f"{a.rerun / 'comparison.json'}: exists (remove it to compare again)")
    return compare(a)


if __name__ == "__main__":
    main()
