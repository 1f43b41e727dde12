#!/usr/bin/env python
"""The paper's two-backbone table from evaluated models (issue 31, item 2; ``simvis.detect.backbone_report``).

    .venv/bin/python scripts/evaluate_detector_backbones.py \\
        --entry pillar 0 results/detector/mixed/metrics.json "Pillars + Visibility" "Pillars" \\
        --entry voxel 0 results/detector/voxel/metrics.json "Voxel + Visibility" "Voxel" \\
        --bench results/detector/voxel/bench_head.json --out results/detector/voxel/backbones

Each ``--entry BACKBONE SEED METRICS WITH WITHOUT`` names a backbone, a seed, a ``metrics.json`` of
``scripts/evaluate_detector_scenarios.py`` and the names of the models with and without the head in it. Reads
only; writes ``<out>/table.md`` and ``<out>/table.json`` (atomically; an existing output only with ``--force``).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simvis.detect.backbone_report import backbone_table, load_model, table_markdown  # noqa: E402
from simvis.io import write_atomic, write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, check_outputs_or_exit, is_empty_dir, run_main  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--entry", nargs=5, action="append", required=True,
                    metavar=("BACKBONE", "SEED", "METRICS", "WITH", "WITHOUT"),
                    help="a backbone, a seed, a metrics.json and its models with and without the head (repeatable)")
    ap.add_argument("--bench", default=None, help="the JSON of scripts/bench_detector_head.py (optional)")
    ap.add_argument("--out", default="results/detector/voxel/backbones", help="output folder")
    ap.add_argument("--force", action="store_true", help="overwrite a non-empty --out")
    args = ap.parse_args(argv)
    check_outputs_or_exit(ap, dirs=[args.out])
    if not is_empty_dir(args.out) and not args.force:
        ap.error(f"--out {args.out}: not empty (a committed result?); pass --force to overwrite it")
    cache: dict = {}
    entries, classes = [], None
    for backbone, seed, metrics, with_name, without_name in args.entry:
        try:
            w, wo = load_model(metrics, with_name, cache), load_model(metrics, without_name, cache)
        except ValueError as e:
            raise SystemExit(f"--entry {backbone} {seed}: {e}") from None
        if not w.get("has_vis_head") or wo.get("has_vis_head"):
            raise SystemExit(f"--entry {backbone} {seed}: {with_name!r} must have the head and {without_name!r} not")
        classes = classes or cache[metrics]["classes"]
        entries.append({"backbone": backbone, "seed": seed, "with": w, "without": wo})
    bench = None
    if args.bench:
        try:
            bench = json.loads(Path(args.bench).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise SystemExit(f"--bench {args.bench}: cannot read it ({e})") from None
    table = backbone_table(entries, classes, bench)
    table["command"] = shlex.join(["python", "scripts/evaluate_detector_backbones.py",
                                   *(sys.argv[1:] if argv is None else argv)])
    table["sources"] = {"entries": [list(e) for e in args.entry], "bench": args.bench}
    text = table_markdown(table)
    out = Path(args.out)
    write_json_atomic(out / "table.json", table)
    write_atomic(out / "table.md", lambda f: f.write(text))
    print(text)
    return 0


if __name__ == "__main__":
    run_main(main, "evaluate_detector_backbones.py")  # a bad value: one line, not a traceback
