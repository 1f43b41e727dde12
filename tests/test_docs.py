"""Every code block of README.md and docs/*.md runs, taken from the markdown itself.

* ```python blocks run in order, one fresh interpreter per file (a page reads as one session), from the
  repository root. A block marked ```python no-run, or whose first line is the comment ``# no-run`` (it needs
  data a fresh clone lacks, or long compute), is skipped, and says so in the page.
* A ```text block right after a python block is that block's output: the block must print exactly it. Every
  python block of README.md prints what it computes (a snippet run as a script shows its result).
* ```bash blocks: every ``make X`` names a Makefile target, and every ``python scripts/X.py --flag ...`` names a
  script that exists and whose ``--help`` lists each flag used.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```", re.S | re.M)


def blocks(page: Path) -> list[tuple[str, str]]:
    """(info string, code) of every fenced block of a page."""
    return [(m.group(1).strip(), m.group(2)) for m in FENCE.finditer(page.read_text(encoding="utf-8"))]


def _runs(info: str, code: str) -> bool:
    return info.split()[:1] == ["python"] and "no-run" not in info.split() and not code.startswith("# no-run")


def python_blocks(page: Path) -> list[str]:
    return [code for info, code in blocks(page) if _runs(info, code)]


def python_blocks_with_output(page: Path) -> list[tuple[str, str | None]]:
    """(code, expected output or None) of each python block that runs; the output is a ```text block that
    follows the code block with nothing but blank lines between."""
    text = page.read_text(encoding="utf-8")
    found = list(FENCE.finditer(text))
    out = []
    for m, nxt in zip(found, [*found[1:], None]):
        info, code = m.group(1).strip(), m.group(2)
        if not _runs(info, code):
            continue
        follows = nxt is not None and nxt.group(1).strip() == "text" and not text[m.end():nxt.start()].strip()
        out.append((code, nxt.group(2) if follows else None))
    return out


#: Printed after each block when a page's blocks run, to split the output per block.
SENTINEL = "@@simvis-docs-block-end@@"


def bash_commands(page: Path) -> list[str]:
    out = []
    for info, code in blocks(page):
        if info.split()[:1] not in (["bash"], ["sh"], ["console"]):
            continue
        for line in code.replace("\\\n", " ").splitlines():
            line = line.split(" #")[0].strip().removeprefix("$ ")
            if line and not line.startswith("#"):
                out.append(line)
    return out


def test_pages_have_blocks():
    assert sum(len(python_blocks(p)) for p in PAGES) >= 5


@pytest.mark.parametrize("page", [p for p in PAGES if python_blocks(p)], ids=lambda p: p.name)
def test_python_blocks_run(page, tmp_path):
    pairs = python_blocks_with_output(page)
    code = "".join(f"{block}\nprint({SENTINEL!r}, flush=True)\n\n" for block, _ in pairs)
    script = tmp_path / f"{page.stem}_blocks.py"
    script.write_text(code)
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, str(script)], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, f"{page.name}: a python block failed:\n{proc.stderr[-3000:]}"
    printed = proc.stdout.split(SENTINEL + "\n")[: len(pairs)]
    for k, ((block, expected), out) in enumerate(zip(pairs, printed)):
        first = block.strip().splitlines()[0]
        if expected is not None:
            assert out.strip() == expected.strip(), (f"{page.name}, python block {k + 1} ({first!r}) printed\n"
                                                     f"{out}\ninstead of its ```text block\n{expected}")
        if page.name == "README.md":
            assert out.strip(), f"README.md, python block {k + 1} ({first!r}) prints nothing"


def test_output_blocks_are_found():
    page = ROOT / "README.md"
    pairs = python_blocks_with_output(page)
    assert pairs and all(expected is not None for _, expected in pairs), "each README snippet shows its output"


def makefile_targets() -> set[str]:
    text = (ROOT / "Makefile").read_text()
    return set(re.findall(r"^([A-Za-z0-9_.-]+):", text, re.M))


def command_words():
    """The words (shell-split) of each command of the pages' bash blocks, one list per command of a ``&&`` /
    ``;`` / ``|`` chain."""
    for page in PAGES:
        for cmd in bash_commands(page):
            for part in re.split(r"&&|;|\|", cmd):
                yield shlex.split(part, comments=True)


def script_flags() -> dict[str, list[str]]:
    """script path -> flags used anywhere in the pages."""
    used: dict[str, set[str]] = {}
    for words in command_words():
        words = [w for w in words if w not in ("nice", "-n", "10", "5")]
        for i, w in enumerate(words):
            if w.startswith("scripts/") and w.endswith(".py"):
                flags = {a.split("=")[0] for a in words[i + 1 :] if a.startswith("--")}
                used.setdefault(w, set()).update(flags)
    return {k: sorted(v) for k, v in used.items()}


def test_make_targets_in_pages_exist():
    targets = makefile_targets()
    for page in PAGES:
        for cmd in bash_commands(page):
            for m in re.finditer(r"\bmake\s+([A-Za-z0-9_.-]+)", cmd):
                assert m.group(1) in targets, f"{page.name}: `{cmd}` names no Makefile target"


@pytest.mark.parametrize("script", sorted(script_flags()), ids=lambda s: Path(s).stem)
def test_script_commands_in_pages_parse(script, run_script):
    # in-process (conftest.run_script): an interpreter start with torch costs 2-4 CPU-s per script; a real
    # process start is tested once, test_a_script_runs_the_same_in_its_own_process below
    path = ROOT / script
    assert path.is_file() and path.parent == ROOT / "scripts", f"the docs run {script}, which does not exist"
    code, out, err = run_script(path.name, "--help")
    assert code == 0, err[-2000:]
    missing = [f for f in script_flags()[script] if f not in out and f != "--help"]
    assert not missing, f"the docs pass {missing} to {script}, whose --help does not list them"


def test_a_script_runs_the_same_in_its_own_process(run_script, monkeypatch):
    """The --help checks above run the scripts in-process: one script in a real interpreter prints the same
    help, so the in-process run is faithful."""
    monkeypatch.setenv("COLUMNS", "80")  # argparse's width: the same whether stdout is a terminal (-s) or a pipe
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "record_video.py"), "--help"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout == run_script("record_video.py", "--help")[1] and "--steps" in proc.stdout


def test_the_console_script_runs_in_its_own_process():
    """The installed ``simvis`` command (``[project.scripts]``) starts and dispatches; test_cli.py calls its
    ``main`` in-process."""
    exe = Path(sys.executable).with_name("simvis")
    if not exe.is_file():
        pytest.skip(f"no console script {exe}: this venv predates [project.scripts] (pip install -e . again)")
    proc = subprocess.run([str(exe), "record-video", "--help"], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.startswith("usage: simvis record-video") and "--steps" in proc.stdout


def test_readme_is_a_front_page():
    """README.md stays a product page (issue 29): about 1,500 words, the two commands on its first screen, the
    study's findings in docs/results.md rather than here."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.split()) <= 1600, f"README.md has {len(text.split())} words"
    first_screen = "\n".join(text.splitlines()[:25])
    assert "make demo" in first_screen and "make test" in first_screen
    assert "docs/results.md" in text and (ROOT / "docs" / "results.md").is_file()


def simvis_flags() -> dict[str, list[str]]:
    """``simvis`` subcommand -> flags used with it anywhere in the pages' bash blocks."""
    used: dict[str, set[str]] = {}
    for words in command_words():
        if len(words) >= 2 and words[0] == "simvis":
            used.setdefault(words[1], set()).update(a.split("=")[0] for a in words[2:] if a.startswith("--"))
    return {k: sorted(v) for k, v in used.items()}


@pytest.mark.parametrize("command", sorted(simvis_flags()))
def test_simvis_commands_in_pages_parse(command, capsys):
    from agents import cli  # in-process, as tests/test_cli.py: no interpreter start per command

    assert cli.main([command, "--help"]) == 0, f"the docs run `simvis {command}`: {capsys.readouterr().err}"
    out = capsys.readouterr().out
    missing = [f for f in simvis_flags()[command] if f not in out and f != "--help"]
    assert not missing, f"the docs pass {missing} to `simvis {command}`, whose --help does not list them"
