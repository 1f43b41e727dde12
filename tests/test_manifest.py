"""results/MANIFEST.json matches the tree, and the model policy holds (scripts/make_manifest.py).

The real manifest is checked against this checkout; the checker itself is checked on a small git repository the
test writes, where each kind of mismatch and each breach of the model policy is planted once.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("make_manifest", ROOT / "scripts" / "make_manifest.py")
mm = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mm)

needs_git = pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(),
                               reason="not a git checkout")


@needs_git
def test_the_committed_manifest_matches_the_tree():
    manifest = json.loads((ROOT / mm.MANIFEST).read_text(encoding="utf-8"))
    found = mm.problems(manifest)
    assert not found, "\n".join(found[:20]) + "\n(regenerate with: python scripts/make_manifest.py)"


@needs_git
def test_every_entry_has_its_provenance():
    manifest = json.loads((ROOT / mm.MANIFEST).read_text(encoding="utf-8"))
    for f in manifest["files"]:
        assert set(f) >= {"path", "sha256", "bytes", "command", "commit"}, f["path"]
        assert f["command"] != "unrecorded", f"{f['path']}: no producing command (add it to KNOWN_PRODUCERS)"
    assert any(f["path"] == "results/study/summary.json" for f in manifest["files"])


def git(root: Path, *args: str) -> None:
    subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True)


def write(root: Path, rel: str, data: bytes) -> str:
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(data)
    return hashlib.sha256(data).hexdigest()


@pytest.fixture
def repo(tmp_path):
    """A repository with a study part that evaluated run r0's best.zip, and r0's identical model.zip."""
    root = tmp_path / "repo"
    root.mkdir()
    git(root, "init", "-q")
    git(root, "config", "user.email", "t@example.org")
    git(root, "config", "user.name", "t")
    best = write(root, "results/ppo/g/r0/best.zip", b"the best model")
    write(root, "results/ppo/g/r0/model.zip", b"the best model")
    write(root, "results/ppo/g/r0/config.json", json.dumps({"ppo_config": {"env_id": "e", "seed": 0}}).encode())
    summary = {"meta": {"parts": [{"command": "scripts/compare_planners.py --planners ppo --out results/study",
                                   "ppo_runs": [{"run": "results/ppo/g/r0", "model": "best.zip",
                                                 "model_sha256": best}]}]}}
    write(root, "results/study/summary.json", json.dumps(summary).encode())
    write(root, "results/study/episodes.csv", b"a,b\n1,2\n")
    git(root, "add", "results")
    git(root, "commit", "-q", "-m", "results")
    return root


@needs_git
def test_the_checker_finds_each_planted_fault(repo):
    manifest = mm.build(repo)
    entries = {f["path"]: f for f in manifest["files"]}
    assert entries["results/ppo/g/r0/best.zip"]["used_by"] == ["results/study/summary.json"]
    assert entries["results/study/episodes.csv"]["command"].startswith("scripts/compare_planners.py --planners ppo")
    assert entries["results/ppo/g/r0/config.json"]["command"].startswith("python scripts/train_ppo.py --out results/ppo/g/r0")
    assert entries["results/study/episodes.csv"]["commit"] != "with this manifest"
    assert not entries["results/ppo/g/r0/best.zip"]["legacy"]  # this repository lacks POLICY_BASE
    found = mm.problems(manifest, repo)
    # the model.zip no table evaluated, identical to the best.zip: kept out of git, one file per run
    assert any(p.startswith("results/ppo/g/r0/model.zip: a model no published table uses") for p in found), found
    assert any("identical models; commit one file per run" in p for p in found), found
    assert len(found) == 2, found

    git(repo, "rm", "-q", "results/ppo/g/r0/model.zip")
    manifest = mm.build(repo)
    assert mm.problems(manifest, repo) == []  # one model per run, used by the table: clean

    (repo / "results/study/episodes.csv").write_bytes(b"a,b\n1,3\n")  # a result changed after the manifest:
    assert mm.problems(manifest, repo) == []  # not yet staged, it is someone's work in progress, not a result
    git(repo, "add", "results/study/episodes.csv")
    write(repo, "results/new.json", b"{}")
    git(repo, "add", "results/new.json")
    git(repo, "rm", "-q", "results/ppo/g/r0/config.json")
    found = mm.problems(manifest, repo)
    assert found == ["results/new.json: committed but not in results/MANIFEST.json",
                     "results/ppo/g/r0/config.json: in results/MANIFEST.json but not a committed file",
                     "results/study/episodes.csv: sha256 differs from results/MANIFEST.json's"], found


@needs_git
def test_a_model_a_table_uses_must_be_committed(repo):
    assert mm.models_to_commit(repo) == []
    git(repo, "rm", "-q", "--cached", "results/ppo/g/r0/best.zip")  # e.g. left out by .gitignore, not force-added
    found = mm.problems(mm.build(repo), repo)
    assert "results/ppo/g/r0/best.zip: used by results/study/summary.json but not committed" in found, found
    assert mm.models_to_commit(repo) == ["results/ppo/g/r0/best.zip"]  # what to git add -f
    (repo / "results/ppo/g/r0/best.zip").write_bytes(b"retrained since the part")  # no table uses this one
    assert mm.models_to_commit(repo) == []


def test_the_checker_is_a_command_line(tmp_path):
    bad = tmp_path / "m.json"
    bad.write_text("{not json")
    assert mm.main(["--check", "--out", str(bad)]) == 1


@needs_git
def test_the_binaries_a_submission_adds_are_counted(repo):
    base = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True,
                          check=True).stdout.strip()
    assert mm.added_since(base, repo)["binaries"] == 0
    write(repo, "results/ppo/g/r1/model.zip", b"x" * 1000)  # no table uses it
    best = write(repo, "results/ppo/g/r1/best.zip", b"y" * 500)  # the new part's table uses it
    summary = json.loads((repo / "results/study/summary.json").read_text())
    summary["meta"]["parts"].append({"command": "c", "ppo_runs": [{"run": "results/ppo/g/r1", "model": "best.zip",
                                                                   "model_sha256": best}]})
    write(repo, "results/study/summary.json", json.dumps(summary).encode())
    write(repo, "results/study/pareto.png", b"p" * 300)
    git(repo, "mv", "results/ppo/g/r0/model.zip", "results/ppo/g/r0/final.zip")  # a rename adds nothing
    git(repo, "add", "-A", "results")
    git(repo, "commit", "-q", "-m", "more")
    added = mm.added_since(base, repo)
    assert added == {"binaries": 1800, "models_tables_use": 500, "other": 1300,
                     "files": [[1000, "results/ppo/g/r1/model.zip"], [500, "results/ppo/g/r1/best.zip"],
                               [300, "results/study/pareto.png"]]}
