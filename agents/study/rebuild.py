"""Summaries from the committed episodes: rebuild every ``summary.json`` / ``summary.md`` of a results tree, or
check that the committed ones are what the code computes.

A summary is a function of its directory's ``episodes.csv`` (the data), the ``meta`` of its ``summary.json``
(what each part ran: command, commit, config, seeds; never recomputed) and the statistics code. After a change
to the statistics, :func:`rebuild` brings every summary up to date (``scripts/rebuild_summaries.py``);
:func:`check_summary` says where a committed summary differs from what the code computes now
(``tests/test_study_summaries.py``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from simvis.io import write_atomic, write_json_atomic
from simvis.outputs import HelpFormatter

from . import analysis, output

#: The results tree whose summaries are the study's: the merge, its parts and the side parts.
RESULTS = Path(__file__).resolve().parents[2] / "results" / "study"


def summary_dirs(root: Path | str = RESULTS) -> list[Path]:
    """Every directory under ``root`` (itself included) that holds both an ``episodes.csv`` and a
    ``summary.json``, sorted."""
    root = Path(root)
    return sorted(p.parent for p in root.rglob("episodes.csv") if (p.parent / "summary.json").exists())


def recompute(d: Path | str, intervals: bool = True) -> tuple[dict, dict]:
    """(summary, meta) of directory ``d`` from its episodes.csv and the meta of its summary.json;
    ``intervals=False``: :func:`agents.study.analysis.summarize`'s quick subset."""
    d = Path(d)
    committed = output.read_summary(d)
    if committed is None or "meta" not in committed:
        raise ValueError(f"{d / 'summary.json'}: missing, or without the 'meta' of its parts")
    rows, arms = output.read_episodes(d / "episodes.csv")
    return analysis.summarize(rows, arms, intervals=intervals), committed["meta"]


def rebuild(d: Path | str, plots: bool = False) -> dict:
    """Write ``d``'s summary.json and summary.md from its episodes and meta (``plots``: redraw the PNGs too);
    returns the paths written."""
    d = Path(d)
    summary, meta = recompute(d)
    paths = {"summary": write_json_atomic(d / "summary.json", output.jsonable({"meta": meta, **summary}), indent=1)}
    md = output.summary_markdown(summary, output.summary_header(meta))
    paths["markdown"] = write_atomic(d / "summary.md", lambda f: f.write(md))
    if plots:
        rows, _ = output.read_episodes(d / "episodes.csv")
        paths["plots"] = output.plot_summary(summary, rows, d)
    return output.jsonable(paths)


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def differences(fresh, committed, where: str = "", subset: bool = False, limit: int = 20) -> list[str]:
    """Where ``committed`` differs from ``fresh`` (both JSON-like), as ``path: fresh != committed`` lines; with
    ``subset`` only the keys ``fresh`` has are compared (a quick summary has no intervals)."""
    out: list[str] = []

    def walk(x, y, path):
        if len(out) >= limit:
            return
        if isinstance(x, dict) and isinstance(y, dict):
            keys = set(x) if subset else set(x) | set(y)
            for k in sorted(keys, key=str):
                if k not in y or k not in x:
                    out.append(f"{path}.{k}: {'missing in the committed summary' if k not in y else 'not computed'}")
                else:
                    walk(x[k], y[k], f"{path}.{k}")
        elif isinstance(x, list) and isinstance(y, list):
            if len(x) != len(y):
                out.append(f"{path}: {len(x)} entries computed, {len(y)} committed")
            for i, (u, v) in enumerate(zip(x, y)):
                walk(u, v, f"{path}[{i}]")
        elif not _same(x, y):
            out.append(f"{path}: computed {x!r}, committed {y!r}")

    walk(fresh, committed, where)
    return out


def check_summary(d: Path | str, intervals: bool = True) -> list[str]:
    """The differences between ``d``'s committed summary (summary.json without its meta; with ``intervals``
    summary.md too) and what the code computes from its episodes; empty when it is up to date."""
    d = Path(d)
    summary, meta = recompute(d, intervals=intervals)
    fresh = json.loads(json.dumps(output.jsonable(summary)))  # as summary.json stores it
    committed = {k: v for k, v in output.read_summary(d).items() if k != "meta"}
    out = differences(fresh, committed, str(d / "summary.json"), subset=not intervals)
    if intervals and not out:
        md = output.summary_markdown(summary, output.summary_header(meta))
        if (d / "summary.md").read_text() != md:
            out.append(f"{d / 'summary.md'}: differs from the tables of summary.json")
    return out


def main(argv=None) -> int:
    """``scripts/rebuild_summaries.py``: rebuild (or ``--check``) every summary under the results tree."""
    ap = argparse.ArgumentParser(prog="rebuild_summaries.py", description=__doc__,
                                 formatter_class=HelpFormatter)
    ap.add_argument("dirs", nargs="*", type=Path,
                    help=f"results directories (default: every summary under {RESULTS})")
    ap.add_argument("--check", action="store_true",
                    help="write nothing; list where the committed summaries differ, exit 1 if any does")
    ap.add_argument("--quick", action="store_true", help="with --check: the quick subset (no intervals)")
    ap.add_argument("--plots", action="store_true", help="redraw each directory's plots too")
    a = ap.parse_args(argv)
    dirs = a.dirs or summary_dirs()
    if not dirs:
        raise SystemExit(f"rebuild_summaries.py: no summary.json with an episodes.csv under {RESULTS}")
    stale = 0
    for d in dirs:
        try:
            if a.check:
                diff = check_summary(d, intervals=not a.quick)
                stale += bool(diff)
                print(f"{d}: {'up to date' if not diff else 'STALE'}", *diff, sep="\n  ", flush=True)
            else:
                rebuild(d, plots=a.plots)
                print(f"{d}: rebuilt", flush=True)
        except ValueError as e:
            raise SystemExit(f"rebuild_summaries.py: {e}") from None
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
