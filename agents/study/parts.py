"""Parts of a results directory: what each run of the study did (provenance), and merging parts into one.

A study is run in parts (``--add-to``): each part evaluates some arms. ``summary.json["meta"]["parts"]`` lists
every part merged into the directory, each with its own command, commit, config and seeds.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

from .grid import Arm
from .output import read_episodes, read_summary


def git_commit(root: Path | None = None) -> str:
    """The commit the code ran at (``+dirty`` with uncommitted changes), or ``"unknown"`` outside git."""
    root = Path(root or Path(__file__).resolve().parents[2])
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


#: Where committed results live: a part written under it is refused from a dirty tree (:func:`check_clean_tree`).
REPO = Path(__file__).resolve().parents[2]
RESULTS_ROOT = REPO / "results"


def dirty_files(root: Path | None = None) -> list[str] | None:
    """Tracked files with uncommitted changes in the git tree at ``root`` (default: this repository), or None
    outside git."""
    root = Path(root or REPO)
    try:
        out = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                             capture_output=True, text=True, timeout=10, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return [line[3:] for line in out.splitlines() if line.strip()]


def check_clean_tree(out: Path | str, allow_dirty: bool = False, root: Path | None = None,
                     results_root: Path | None = None) -> None:
    """Refuse to write a part (a run or a merge) into the committed results tree (``results/``) from a tree with
    uncommitted changes: its recorded commit would not be the code that ran. ``allow_dirty`` (``--allow-dirty``)
    lets it through (its commit is then recorded with ``+dirty``). Outputs elsewhere (``runs/``, a temporary
    folder) are not parts and are never refused. Raises ``ValueError`` naming the changed files."""
    if allow_dirty:
        return
    results_root = Path(results_root or RESULTS_ROOT).resolve()
    target = Path(out).resolve()
    if target != results_root and results_root not in target.parents:
        return
    dirty = dirty_files(root)
    if dirty:
        shown = ", ".join(dirty[:5]) + (f" and {len(dirty) - 5} more" if len(dirty) > 5 else "")
        raise ValueError(f"{out}: a part of the committed results must run from a clean tree, but {shown} "
                         "have uncommitted changes: commit them (or run from a git worktree at a commit), "
                         "or pass --allow-dirty")


def ppo_run_records(arms: list[Arm]) -> list[dict]:
    """What each PPO run serving an arm was when it was evaluated: its directory, trained steps and the sha256 of
    the model it evaluated (``model.zip``, or ``best.zip`` for an arm of ``ppo_model="best"``, with its step) (a
    grid trained on in rungs changes the model under the same directory)."""
    from agents.ppo import BEST_MODEL, read_run_config
    from agents.ppo.run import saved_steps

    out = []
    for arm in arms:
        for run in arm.ppo_runs:
            model = Path(run) / (BEST_MODEL if arm.ppo_model == "best" else "model.zip")
            out.append({"arm": f"{arm.scenario} {arm.name}", "run": str(run),
                        "trained_steps": read_run_config(run).get("trained_steps"), "model": model.name,
                        "model_steps": saved_steps(model) if model.exists() else None,
                        "model_sha256": hashlib.sha256(model.read_bytes()).hexdigest() if model.exists() else None})
    return out


def _canonical(value):
    """``value`` with every number a float (a recorded ``16`` and a default ``16.0`` are one setting)."""
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    return value


def _sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


#: Env config keys left out of a behaviour digest: the visibility column (the planner's choice, not the env's
#: behaviour) and ``fast_traffic`` (the same traffic computed faster: proved episode-equal to 1e-9, issue 26), so
#: a part run with it off has the digest of one run with it on.
NOT_BEHAVIOUR = ("visibility_feature", "fast_traffic")


def as_current_items(items: dict) -> dict:
    """Behaviour items recorded before ``fast_traffic`` left the digest (results/study/bench/digests.json was
    backfilled with it in the env config), with it taken out: the items :func:`behaviour` gives today for the
    same behaviour. Items without it are returned unchanged.

    >>> old = {"scenario": "s", "env_config": '{"duration": 40.0, "fast_traffic": true}'}
    >>> as_current_items(old)["env_config"]
    '{"duration": 40.0}'
    """
    cfg = json.loads(items["env_config"])
    if not any(k in cfg for k in NOT_BEHAVIOUR):
        return items
    for key in NOT_BEHAVIOUR:
        cfg.pop(key, None)
    return {**items, "env_config": json.dumps(cfg, sort_keys=True, default=repr)}


def behaviour(scenario: str, perception: str, env_cfg: dict, calibration_sha256: str | None = None,
              highway_env: str | None = None) -> dict:
    """Everything that sets the behaviour of an arm's env but the planner and its visibility column: the scenario,
    the config the env runs with (its class's defaults updated with ``env_cfg``, numbers as floats, without
    the keys of :data:`NOT_BEHAVIOUR`), the sha256 of the perception's data files (the calibration under ``calibrated``, the
    detector's checkpoint under ``detector``; the shipped ones unless ``perception_config`` names others;
    ``calibration_sha256`` overrides, for records backfilled from git) and the highway-env version."""
    import importlib.metadata

    from envs.episode import env_class
    from simvis.data import detector_path

    cfg = _canonical({**env_class(scenario).default_config(), **env_cfg})
    for key in NOT_BEHAVIOUR:
        cfg.pop(key, None)
    items = {"scenario": scenario, "env_config": json.dumps(cfg, sort_keys=True, default=repr)}
    pc = cfg.get("perception_config") or {}
    if perception == "calibrated":
        from envs.calibrated import calibration_file  # a named calibration ("mixed-v3") hashes its file

        items["calibration_sha256"] = calibration_sha256 or _sha256(calibration_file(pc.get("calibration")))
    if perception == "detector":
        items["detector_sha256"] = _sha256(pc.get("checkpoint") or detector_path())
    items["highway_env"] = highway_env or importlib.metadata.version("highway-env")
    return items


def behaviour_digest(items: dict) -> str:
    """The sha256 of :func:`behaviour`'s items."""
    return hashlib.sha256(json.dumps(items, sort_keys=True).encode()).hexdigest()


def arm_behaviour(arm: Arm) -> dict:
    """``{"items", "digest"}`` of one arm (:func:`behaviour` of its env config)."""
    items = behaviour(arm.scenario, arm.perception, arm.env_config())
    return {"items": items, "digest": behaviour_digest(items)}


def part_record(config: dict, arms: list[Arm], seeds: list[int], n_episodes: int, command: list[str] | None = None,
                extra: dict | None = None) -> dict:
    """The provenance of one part: command, commit, config, arms, seeds, episodes, the PPO runs (steps, model
    digest), each arm's behaviour digest (:func:`arm_behaviour`: env config, data files, highway-env) and when it
    finished."""
    return {
        "command": " ".join(command if command is not None else [os.path.basename(sys.argv[0]), *sys.argv[1:]]),
        "commit": git_commit(),
        "config": config,
        "arms": [f"{a.scenario} {a.name}" for a in arms],
        "seeds": [int(seeds[0]), int(seeds[-1])] if seeds else [],
        "episodes": int(n_episodes),
        "ppo_runs": ppo_run_records(arms),
        "behaviour": {f"{a.scenario} {a.name}": arm_behaviour(a) for a in arms},
        "finished": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        **(extra or {}),
    }


def merge_parts(rows: list[dict], arms: list[Arm], earlier: list[Path]) -> tuple[list[dict], list[Arm], list[dict]]:
    """Merge this run's ``rows`` and ``arms`` with the results directories ``earlier`` (oldest first).

    An arm run now replaces the same arm of an earlier part; an earlier part's other arms are kept. Returns the
    merged rows, arms, and the provenance records of the earlier parts (from their summary.json; a directory
    without one gets a record saying so).
    """
    fresh = {(a.scenario, a.name) for a in arms}
    kept_rows: list[dict] = []
    kept_arms: list[Arm] = []
    parts: list[dict] = []
    seen: set = set()
    for d in reversed([Path(p) for p in earlier]):  # newer parts win over older ones
        old_rows, old_arms = read_episodes(d / "episodes.csv")
        take = {(a.scenario, a.name) for a in old_arms} - fresh - seen
        kept_rows = [r for r in old_rows if (r["scenario"], r["arm"]) in take] + kept_rows
        kept_arms = [a for a in old_arms if (a.scenario, a.name) in take] + kept_arms
        seen |= take
        summ = read_summary(d)
        old_parts = (summ or {}).get("meta", {}).get("parts")
        if old_parts:
            parts = list(old_parts) + parts
        else:
            parts = [{"command": "unknown (written before parts were recorded)", "directory": str(d),
                      "arms": sorted(f"{sc} {name}" for sc, name in take)}] + parts
    return kept_rows + rows, kept_arms + arms, parts
