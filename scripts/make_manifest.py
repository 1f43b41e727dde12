#!/usr/bin/env python
"""Write ``results/MANIFEST.json``: every committed file under results/ with its sha256, size, producing command
and the commit that last changed it; for each model, the published tables that use it.

    python scripts/make_manifest.py            # rewrite results/MANIFEST.json from the tracked files
    python scripts/make_manifest.py --check    # say what differs (exit 1), write nothing
    git add -f $(python scripts/make_manifest.py --models-to-commit)   # the models the study tables use
    python scripts/make_manifest.py --added-since <commit>   # MB of binaries the commits since then add

``tests/test_manifest.py`` checks that the manifest matches the tree, so after ``git add``-ing results run this
and commit the manifest with them (a file's ``commit`` is the last one that changed it, "with this manifest" for a new one).

The model policy (issue 29): a model file (``.zip``, ``.pt``) under results/ is committed only where a published
table uses it, i.e. a committed study ``summary.json`` lists it, with the same sha256, among the PPO runs a part
evaluated; one file per run (``best.zip`` without an identical ``model.zip``); checkpoints and per-rung models stay
out of git (.gitignore). Models already committed at ``POLICY_BASE`` are kept (history is not rewritten) and are
marked ``"legacy": true`` while they are unchanged.

The producing command comes from the files' own provenance where they record it (a study's
``summary.json["meta"]["parts"]``, a PPO run's ``config.json``, a benchmark JSON's ``args``), else from the
script known to write that kind of file; ``"unrecorded"`` where neither says.
"""

from __future__ import annotations

import argparse
import fnmatch
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path, PurePosixPath

ROOT = Path(__file__).resolve().parents[1]
MANIFEST = "results/MANIFEST.json"
#: The commit before which model files were committed without the policy (they stay, as "legacy").
POLICY_BASE = "ed4375c5677bc513df0dc4f104f22cd8308585c3"
MODEL_SUFFIXES = (".zip", ".pt")

#: (glob on the path, command) for files whose own provenance does not name a command; first match wins.
KNOWN_PRODUCERS: tuple[tuple[str, str], ...] = (
    ("results/bench_*.json", "python scripts/{stem}.py"),
    ("results/scenarios.json", "python scripts/bench_scenarios.py"),
    ("results/study/side/fast-traffic-check/README.md", "written by hand: the check's commands and results, "
                                                        "from scripts/bench_fast_traffic.py compare/trace"),
    ("results/road_visibility_lidar_agreement.json", "python scripts/bench_road_visibility.py --lidar-agreement"),
    ("results/road_visibility_lidar_cost.json", "python scripts/bench_road_visibility.py --lidar-cost"),
    ("results/ppo/bench_ppo*.json", "python scripts/bench_ppo.py"),
    ("results/ppo/*/hazard_*.json", "python scripts/evaluate_ppo.py"),
    ("results/ppo/*/discounted_*.json", "python scripts/evaluate_ppo.py --reference idm-mobil"),
    ("results/ppo/warm-start/bench*.json", "python scripts/bench_warm_start.py"),
    ("results/study-v1/*", "python scripts/compare_planners.py, four parts merged with --add-to (docs/study.md, "
                           "'Results of the first study')"),
    ("results/ppo/*/guard_posthoc.json", "python scripts/evaluate_ppo.py"),
    ("results/ppo/*-behaviour/*", "python scripts/ppo_behaviour.py --run <the run behaviour.md names> --episodes 100 "
                                  "--out {parent}"),
    ("results/ppo/*/summary.*", "python scripts/train_ppo.py --summarize --root {parent}"),
    ("results/ppo/*/reference.json", "python scripts/train_ppo.py --summarize --root {parent}"),
    ("results/ppo/*/curves-*.png", "python scripts/train_ppo.py --summarize --root {parent}"),
    ("results/detector/*bench_detector*.json", "python scripts/bench_detector.py"),
    ("results/detector/*train_log*.json", "python scripts/train_detector.py"),
    ("results/detector/*calibration*", "python scripts/calibrate_perception.py"),
    ("results/*.sh", "bash {path}"),
    ("results/detector/*", "python scripts/evaluate_detector.py"),
    ("results/study/bench/digests.json", "python -m agents.study bench --backfill-digests"),
    ("results/study/bench/*", "python -m agents.study bench --baselines-to-leaderboard"),
    ("results/planner_tuning/worst-case-hidden/*", "python -m agents.phantom_tuning"),
    ("results/planner_tuning/*", "python -m agents.planner_tuning"),
    ("results/demo/*", "python scripts/demo.py"),
)


def git(*args: str, root: Path = ROOT) -> str:
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=True).stdout


class Index:
    """The files under results/ as git's index holds them (the committed tree plus what is staged): the manifest
    describes these, not the work tree, so another's uncommitted edit in a shared tree is not taken for a result."""

    def __init__(self, root: Path = ROOT) -> None:
        self.root = root
        self.blobs = index_blobs(root)
        self._content: dict[str, bytes] | None = None

    def paths(self) -> list[str]:
        """Every indexed file under results/ but the manifest."""
        return sorted(p for p in self.blobs if p != MANIFEST)

    def read(self, path: str) -> bytes | None:
        """The indexed content of ``path`` (None where the index has no such file)."""
        if self._content is None:  # one git cat-file for every blob
            ids = sorted(set(self.blobs.values()))
            raw = subprocess.run(["git", "-C", str(self.root), "cat-file", "--batch"], input="\n".join(ids).encode(),
                                 capture_output=True, check=True).stdout
            by_id, at = {}, 0
            while at < len(raw):
                end = raw.index(b"\n", at)
                blob, _, size = raw[at:end].decode().split()
                by_id[blob] = raw[end + 1:end + 1 + int(size)]
                at = end + 2 + int(size)
            self._content = {p: by_id[b] for p, b in self.blobs.items()}
        return self._content.get(path)

    def json(self, path: str) -> dict:
        data = self.read(path)
        try:
            obj = json.loads(data) if data is not None else {}
        except (UnicodeDecodeError, json.JSONDecodeError):
            return {}
        return obj if isinstance(obj, dict) else {}


def tracked(root: Path = ROOT) -> list[str]:
    """The files under results/ in git's index (the committed tree plus what is staged), the manifest excepted."""
    return Index(root).paths()


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def last_commits(paths: list[str], root: Path = ROOT) -> dict[str, str]:
    """The commit that last changed each path (one ``git log`` over results/); "with this manifest" for a new file."""
    out: dict[str, str] = {}
    commit = None
    for line in git("log", "--format=%x00%H", "--name-only", "--no-renames", "--", "results", root=root).splitlines():
        if line.startswith("\0"):
            commit = line[1:]
        elif line and line not in out:
            out[line] = commit
    return {p: out.get(p, "with this manifest") for p in paths}


def is_model(path: str) -> bool:
    return path.endswith(MODEL_SUFFIXES)


def legacy_blobs(root: Path = ROOT) -> dict[str, str] | None:
    """Git blob ids of the model files committed at ``POLICY_BASE`` (None where this clone lacks the commit)."""
    try:
        listing = git("ls-tree", "-r", POLICY_BASE, "--", "results", root=root)
    except subprocess.CalledProcessError:
        return None
    out = {}
    for line in listing.splitlines():
        meta, path = line.split("\t", 1)
        if is_model(path):
            out[path] = meta.split()[2]
    return out


def index_blobs(root: Path = ROOT) -> dict[str, str]:
    """Git blob ids of the files under results/ as staged (``git ls-files -s``)."""
    out = {}
    for line in git("ls-files", "-s", "results", root=root).splitlines():
        meta, path = line.split("\t", 1)
        out[path] = meta.split()[1]
    return out


def _results_relative(run: str) -> str | None:
    parts = PurePosixPath(str(run).replace(os.sep, "/")).parts
    return str(PurePosixPath(*parts[parts.index("results"):])) if "results" in parts else None


def table_uses(index: Index) -> dict[str, set[tuple[str, str]]]:
    """Model path -> {(summary.json path, sha256 it evaluated)} from every indexed study summary's parts."""
    uses: dict[str, set[tuple[str, str]]] = {}
    for p in index.paths():
        if not p.endswith("summary.json"):
            continue
        meta = index.json(p).get("meta")
        for part in (meta or {}).get("parts", []) if isinstance(meta, dict) else []:
            for r in part.get("ppo_runs") or []:
                run = _results_relative(r.get("run", ""))
                if run is not None and r.get("model_sha256"):
                    uses.setdefault(f"{run}/{r.get('model', 'model.zip')}", set()).add((p, r["model_sha256"]))
    return uses


def producing_command(path: str, index: Index) -> str:
    """The command that wrote ``path`` (module docstring)."""
    p = PurePosixPath(path)
    summary = index.json(f"{p.parent}/summary.json")
    parts = (summary.get("meta") or {}).get("parts") if isinstance(summary.get("meta"), dict) else None
    if parts and p.name != "MANIFEST.json":
        cmd = parts[-1].get("command") or ""
        return cmd if len(parts) == 1 else f"{cmd}  (the last of {len(parts)} parts: summary.json meta.parts)"
    config = index.json(f"{p.parent}/config.json")
    if "ppo_config" in config:
        c = config["ppo_config"]
        return (f"python scripts/train_ppo.py --out {p.parent} --env {c.get('env_id')} --visibility {c.get('visibility')} "
                f"--perception {c.get('perception')} --seed {c.get('seed')} --steps {config.get('trained_steps')} "
                "(the other fields: config.json ppo_config), then agents.ppo.copy_finished")
    if p.suffix == ".json":
        own = index.json(path)
        if isinstance(own.get("command"), str):
            return own["command"]
    for pattern, command in KNOWN_PRODUCERS:  # fnmatch's * crosses folders
        if fnmatch.fnmatch(path, pattern):
            return command.format(stem=p.stem, parent=p.parent, path=path)
    for name in (p.stem, *(part for part in reversed(p.parent.parts))):  # a script named like the file or a folder
        if (ROOT / "scripts" / f"{name}.py").is_file():
            return f"python scripts/{name}.py"
    return "unrecorded"


def build(root: Path = ROOT, *, provenance: bool = True, index: Index | None = None) -> dict:
    """The manifest of the tracked files under results/ (module docstring); without ``provenance``, the
    commands and commits are left out (what :func:`problems` needs)."""
    index = index or Index(root)
    paths = index.paths()
    commits = last_commits(paths, root) if provenance else {}
    uses = table_uses(index)
    legacy = legacy_blobs(root) or {}
    files = []
    for path in paths:
        content = index.read(path)
        digest = hashlib.sha256(content).hexdigest()
        entry = {"path": path, "sha256": digest, "bytes": len(content)}
        if provenance:
            entry.update(command=producing_command(path, index), commit=commits[path])
        if is_model(path):
            entry["used_by"] = sorted({s for s, sha in uses.get(path, ()) if sha == digest})
            entry["legacy"] = legacy.get(path) == index.blobs.get(path)
        files.append(entry)
    return {
        "about": "Every committed file under results/: sha256, size, producing command, the commit that last "
                 "changed it; models: the study summaries whose tables use this exact file (used_by), and legacy "
                 "(committed before the model policy, unchanged). Regenerate with python scripts/make_manifest.py.",
        "policy_base": POLICY_BASE,
        "files": files,
    }


def problems(manifest: dict, root: Path = ROOT) -> list[str]:
    """Where ``manifest`` and the tree disagree, and models that break the policy: one line each."""
    out = []
    listed = {f["path"]: f for f in manifest.get("files", [])}
    index = Index(root)
    fresh = build(root, provenance=False, index=index)["files"]
    if legacy_blobs(root) is None:  # a shallow clone without POLICY_BASE: the manifest's word, for unchanged files
        for f in fresh:
            if "legacy" in f:
                was = listed.get(f["path"], {})
                f["legacy"] = bool(was.get("legacy")) and was.get("sha256") == f["sha256"]
    paths = [f["path"] for f in fresh]
    for p in sorted(set(paths) - set(listed)):
        out.append(f"{p}: committed but not in {MANIFEST}")
    for p in sorted(set(listed) - set(paths)):
        out.append(f"{p}: in {MANIFEST} but not a committed file")
    for f in fresh:
        if f["path"] in listed and f["sha256"] != listed[f["path"]]["sha256"]:
            out.append(f"{f['path']}: sha256 differs from {MANIFEST}'s")
    by_sha: dict[str, list[str]] = {}
    for f in fresh:
        if not is_model(f["path"]):
            continue
        if not f["used_by"] and not f["legacy"]:
            out.append(f"{f['path']}: a model no published table uses (no committed summary.json lists this sha256): "
                       "keep it out of git")
        if not f["legacy"]:
            by_sha.setdefault(f["sha256"], []).append(f["path"])
    for same in by_sha.values():
        if len(same) > 1:
            out.append(f"{', '.join(same)}: identical models; commit one file per run")
    tracked_set = set(paths)
    for model, users in table_uses(index).items():
        if model not in tracked_set:
            out.append(f"{model}: used by {sorted(s for s, _ in users)[0]} but not committed")
    return out


def models_to_commit(root: Path = ROOT) -> list[str]:
    """Model files that a committed (or staged) study summary uses, with that sha256, which git does not hold as
    they are in the work tree: what to ``git add -f`` (the .gitignore keeps every other model out)."""
    index = Index(root)
    out = []
    for model, users in sorted(table_uses(index).items()):
        f = root / model
        if not f.is_file() or sha256(f) not in {sha for _, sha in users}:
            continue
        blob = git("hash-object", str(f), root=root).strip()
        if index.blobs.get(model) != blob:
            out.append(model)
    return out


#: Suffixes counted as binaries by :func:`added_since` (issue 29: at most 10 MB of them per submission beyond the
#: models its published tables need).
BINARY_SUFFIXES = (".zip", ".pt", ".png", ".gif", ".mp4", ".npz", ".npy", ".bin", ".parquet", ".pkl")


def added_since(base: str, root: Path = ROOT) -> dict:
    """Bytes of the file versions that the commits after ``base`` (up to HEAD) add, anywhere in the repository:
    ``{"binaries": ..., "models_tables_use": ..., "other": ..., "files": [[bytes, path], ...]}``, the models a
    committed study summary uses (that exact content) counted apart. A version already in ``base``'s history (a
    rename, a revert) adds nothing."""
    old = set(git("rev-list", "--objects", base, root=root).split())  # every object reachable from base
    listing = git("rev-list", "--objects", f"{base}..HEAD", root=root)
    wanted = []
    for line in listing.splitlines():
        sha, _, path = line.partition(" ")
        if path and sha not in old and path.endswith(BINARY_SUFFIXES + MODEL_SUFFIXES):
            wanted.append((sha, path))
    sizes = {}
    if wanted:
        out = subprocess.run(["git", "-C", str(root), "cat-file", "--batch-check=%(objectname) %(objecttype) %(objectsize)"],
                             input="\n".join(s for s, _ in wanted), capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            sha, kind, size = line.split()
            if kind == "blob":
                sizes[sha] = int(size)
    index = Index(root)
    used = {(m, sha) for m, users in table_uses(index).items() for _, sha in users}
    total = tables = 0
    files = []
    for sha, path in wanted:
        if sha not in sizes:
            continue
        content_sha = hashlib.sha256(subprocess.run(["git", "-C", str(root), "cat-file", "blob", sha],
                                                    capture_output=True, check=True).stdout).hexdigest() \
            if is_model(path) else None
        if content_sha and (path, content_sha) in used:
            tables += sizes[sha]
        else:
            total += sizes[sha]
        files.append([sizes[sha], path])
    return {"binaries": total + tables, "models_tables_use": tables, "other": total, "files": sorted(files, reverse=True)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--check", action="store_true", help="only say where the manifest and the tree differ (exit 1)")
    ap.add_argument("--out", type=Path, default=ROOT / MANIFEST, help="the manifest file")
    ap.add_argument("--models-to-commit", action="store_true",
                    help="only list the models a committed study summary uses that git does not hold yet "
                         "(git add -f them), one per line")
    ap.add_argument("--added-since", metavar="REV", default=None,
                    help="only say how many bytes of binaries the commits after REV add (models that published "
                         "tables use apart)")
    args = ap.parse_args(argv)
    if args.added_since:
        try:
            added = added_since(args.added_since)
        except subprocess.CalledProcessError as e:
            print(f"make_manifest: --added-since {args.added_since}: {e.stderr.strip() or e}", file=sys.stderr)
            return 2
        print(f"binaries added since {args.added_since}: {added['binaries'] / 1e6:.2f} MB "
              f"({added['models_tables_use'] / 1e6:.2f} MB models that published tables use, "
              f"{added['other'] / 1e6:.2f} MB other)")
        for size, path in added["files"][:10]:
            print(f"  {size / 1e6:8.2f} MB  {path}")
        return 0
    if args.models_to_commit:
        print("\n".join(models_to_commit()))
        return 0
    if args.check:
        try:
            manifest = json.loads(args.out.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as e:
            print(f"make_manifest: {args.out}: {e}", file=sys.stderr)
            return 1
        found = problems(manifest)
        for line in found:
            print(line)
        return 1 if found else 0
    sys.path.insert(0, str(ROOT))
    from simvis.io import write_json_atomic

    manifest = build()
    write_json_atomic(args.out, manifest)
    n_models = sum(is_model(f["path"]) for f in manifest["files"])
    total = sum(f["bytes"] for f in manifest["files"])
    print(f"{args.out}: {len(manifest['files'])} files ({total / 1e6:.1f} MB), {n_models} models")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
