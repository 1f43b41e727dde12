"""Several runs' behaviour comparisons pooled (issue 30, item 4), with the training seed as the unit.

Each folder is one output of :func:`agents.ppo.behaviour.write_behaviour` (``ppo_behaviour.py --run``): one run's
policy against its clone on the same held-out seeds. Pooled here: per run, the share of episodes in which each
drives ``go`` / ``wait`` / ``creep`` / ``never`` (``none``: no conflict zone) and each one's crash rate; over the
runs, the mean of the per-run differences (policy minus clone) with a t interval over the runs
(:func:`agents.stats.seed_mean_interval`), and the cross-tab clone x policy of all episodes.

>>> rows = [{"clone": "go", "ppo": "wait", "clone_outcome": "crash", "ppo_outcome": "arrival"},
...         {"clone": "wait", "ppo": "wait", "clone_outcome": "arrival", "ppo_outcome": "arrival"}]
>>> r = run_shares(rows)
>>> r["clone"]["go"], r["ppo"]["wait"], r["clone_crash"], r["ppo_crash"], r["changed"]
(0.5, 1.0, 0.5, 0.0, 0.5)
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Sequence
from pathlib import Path

from ..stats import seed_mean_interval
from .behaviour import APPROACHES, crosstab

__all__ = ["pool_behaviour", "pool_markdown", "read_behaviour_folder", "run_shares"]

#: The columns of a folder's ``episodes.csv`` that the pooling reads.
POOL_COLUMNS = ("seed", "clone", "ppo", "clone_outcome", "ppo_outcome")
OUTCOMES = ("crash", "arrival", "timeout")


def read_behaviour_folder(folder: str | os.PathLike) -> tuple[str, list[dict]]:
    """The run (``behaviour.json``'s ``run``) and the per-seed rows (``episodes.csv``) of one comparison folder;
    a missing file or column, or a value outside the classes and outcomes, is a ``ValueError`` naming the file
    and line."""
    folder = Path(folder)
    meta, episodes = folder / "behaviour.json", folder / "episodes.csv"
    for p in (meta, episodes):
        if not p.is_file():
            raise ValueError(f"{p}: no such file (a folder written by ppo_behaviour.py --run)")
    run = json.loads(meta.read_text()).get("run")
    if not run:
        raise ValueError(f"{meta}: has no 'run'")
    with episodes.open(newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in POOL_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{episodes}: no column {missing[0]!r}")
        rows = []
        for line, r in enumerate(reader, start=2):
            for c in ("clone", "ppo"):
                if r[c] not in APPROACHES:
                    raise ValueError(f"{episodes}, line {line}: {c} = {r[c]!r}, not one of {list(APPROACHES)}")
            for c in ("clone_outcome", "ppo_outcome"):
                if r[c] not in OUTCOMES:
                    raise ValueError(f"{episodes}, line {line}: {c} = {r[c]!r}, not one of {list(OUTCOMES)}")
            rows.append({c: r[c] for c in POOL_COLUMNS})
    if not rows:
        raise ValueError(f"{episodes}: no episodes")
    return str(run), rows


def run_shares(rows: Sequence[dict]) -> dict:
    """One run's shares: per policy (``clone``, ``ppo``) the share of episodes of each approach class, each one's
    crash rate, and the share of episodes whose class the policy changed."""
    n = len(rows)
    if n == 0:
        raise ValueError("run_shares: no episodes")
    out: dict = {"episodes": n}
    for who in ("clone", "ppo"):
        out[who] = {k: sum(r[who] == k for r in rows) / n for k in APPROACHES}
        out[f"{who}_crash"] = sum(r[f"{who}_outcome"] == "crash" for r in rows) / n
    out["changed"] = sum(r["clone"] != r["ppo"] for r in rows) / n
    return out


def pool_behaviour(folders: Sequence[str | os.PathLike]) -> dict:
    """Pool comparison folders (one per run; at least two for the intervals): ``runs`` (per run
    :func:`run_shares` with its folder and run), ``differences`` (per quantity, the runs' policy-minus-clone
    values, their mean and t interval over runs) and ``crosstab`` (clone x policy, all episodes)."""
    if len(folders) < 2:
        raise ValueError(f"pool_behaviour: {len(folders)} folder(s); the training seed is the unit, give two or more")
    runs, all_rows = [], []
    for folder in folders:
        run, rows = read_behaviour_folder(folder)
        runs.append({"folder": str(folder), "run": run, **run_shares(rows)})
        all_rows += rows
    quantities = {"crash": lambda r: r["ppo_crash"] - r["clone_crash"],
                  **{k: (lambda r, k=k: r["ppo"][k] - r["clone"][k]) for k in APPROACHES}}
    differences = {}
    for name, f in quantities.items():
        values = [f(r) for r in runs]
        differences[name] = {"values": values, **seed_mean_interval(values)}
    return {"runs": runs, "differences": differences, "crosstab": crosstab(all_rows), "episodes": len(all_rows)}


def pool_markdown(result: dict) -> str:
    """:func:`pool_behaviour`'s result as markdown: per run, then the differences with their intervals, then the
    pooled cross-tab."""
    kinds = [k for k in APPROACHES if any(r["clone"][k] or r["ppo"][k] for r in result["runs"])]
    head = " | ".join(f"{k} % clone / PPO" for k in kinds)
    lines = [f"{len(result['runs'])} runs, {result['episodes']} episodes per policy in all; the training seed is "
             "the unit of the intervals (t over runs).", "",
             f"| run | episodes | crash % clone / PPO | {head} | class changed % |",
             "|---|---|---|" + "---|" * len(kinds) + "---|"]
    for r in result["runs"]:
        cells = " | ".join(f"{100 * r['clone'][k]:.0f} / {100 * r['ppo'][k]:.0f}" for k in kinds)
        lines.append(f"| {Path(r['run']).name} | {r['episodes']} | {100 * r['clone_crash']:.0f} / "
                     f"{100 * r['ppo_crash']:.0f} | {cells} | {100 * r['changed']:.0f} |")
    lines += ["", "| PPO minus its clone, points | per run | mean [95 %, runs as the unit] |", "|---|---|---|"]
    for name in ["crash", *kinds]:
        d = result["differences"][name]
        label = "crash rate" if name == "crash" else f"share of `{name}`"
        lines.append(f"| {label} | " + ", ".join(f"{100 * v:+.0f}" for v in d["values"])
                     + f" | {100 * d['mean']:+.1f} [{100 * d['lo']:+.1f}, {100 * d['hi']:+.1f}] |")
    tab = result["crosstab"]
    lines += ["", "| clone (rows) x PPO (columns), all episodes | " + " | ".join(kinds) + " | all |",
              "|---|" + "---|" * (len(kinds) + 1)]
    for a in kinds:
        lines.append(f"| {a} | " + " | ".join(str(tab[a][b]) for b in kinds) + f" | {sum(tab[a].values())} |")
    lines.append("| all | " + " | ".join(str(sum(tab[a][b] for a in tab)) for b in kinds)
                 + f" | {result['episodes']} |")
    return "\n".join(lines) + "\n"
