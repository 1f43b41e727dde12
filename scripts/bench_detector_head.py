#!/usr/bin/env python
"""The visibility head's added inference time on both backbones (issue 31, item 2: the paper's cost column).

    nice -n 5 .venv/bin/python scripts/bench_detector_head.py \\
        --model "pillar=models/detector_mixed.pt,models/detector_mixed_no_head.pt" \\
        --model "voxel=models/detector_voxel.pt,models/detector_voxel_no_head.pt"

Per ``--model NAME=WITH[,WITHOUT]`` (a model with the head and, optionally, its twin trained without it): on the
same ``--frames`` frames of ``--data`` (default the mixed test frames, points cropped to the grid), one torch
thread, ``simvis.detect.timing.head_cost_times``: ``predict`` with the head, with the head skipped (the same
network), with the exact algorithm instead of the head, and the no-head model, alternated frame by frame,
``--passes`` passes; the head's cost is the median of the paired per-frame CPU differences (with head - head
skipped), and the model's stages (``stage_times``). Where the load hides that difference in the noise,
``head_stage_times`` measures the head alone: the heads stage with and without it on the same features, the
fastest of ``--repeats`` runs each. Prints a table and writes ``--out`` (JSON, atomically; an
existing file only with ``--force``) with the load average before and after: on this shared 2-core machine CPU
time is stretched by the load too, so quote the medians with it.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simvis.benchmark import machine_info, markdown_table  # noqa: E402
from simvis.detect import Detector  # noqa: E402
from simvis.detect.data import crop_points  # noqa: E402
from simvis.detect.timing import head_cost_times, head_stage_times, stage_times  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402
from simvis.lidar_dataset import load_shards  # noqa: E402
from simvis.outputs import HelpFormatter, check_outputs_or_exit, int_at_least, run_main  # noqa: E402


def parse_model(spec: str) -> tuple[str, str, str | None]:
    """``NAME=WITH[,WITHOUT]`` -> (name, with-head path, without-head path or None)."""
    name, sep, paths = spec.partition("=")
    parts = paths.split(",")
    if not sep or not name or not parts[0] or len(parts) > 2 or (len(parts) == 2 and not parts[1]):
        raise SystemExit(f"--model {spec!r}: expected NAME=WITH_HEAD.pt[,WITHOUT_HEAD.pt]")
    for p in parts:
        if not Path(p).is_file():
            raise SystemExit(f"--model {spec!r}: no such file {p}")
    return name, parts[0], parts[1] if len(parts) == 2 else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--model", action="append", default=[], required=True,
                    help="NAME=WITH_HEAD.pt[,WITHOUT_HEAD.pt] (repeatable)")
    ap.add_argument("--data", default="data/mixed/test", help="a directory of shards")
    ap.add_argument("--frames", type=int_at_least(1, "--frames"), default=60, help="frames timed per model")
    ap.add_argument("--passes", type=int_at_least(1, "--passes"), default=3, help="timed passes over the frames")
    ap.add_argument("--repeats", type=int_at_least(1, "--repeats"), default=5,
                    help="repeats of the heads stage per frame (head_stage_times: the fastest is kept)")
    ap.add_argument("--out", default="results/detector/voxel/bench_head.json", help="the JSON written")
    ap.add_argument("--force", action="store_true", help="overwrite an existing --out")
    args = ap.parse_args(argv)
    check_outputs_or_exit(ap, files=[args.out])  # before any work: a bad output is one line
    if Path(args.out).exists() and not args.force:
        ap.error(f"--out {args.out}: exists (a committed result?); pass --force to overwrite it")
    specs = [parse_model(s) for s in args.model]
    if len({s[0] for s in specs}) != len(specs):
        raise SystemExit("--model: a NAME is given twice")
    if not Path(args.data).is_dir():
        raise SystemExit(f"--data {args.data}: no such directory (bash results/detector/mixed/make_dataset.sh)")
    torch.set_num_threads(1)
    load_before = [round(x, 2) for x in os.getloadavg()]
    rows, stage_rows, results = [], [], {}
    for name, with_path, without_path in specs:
        det = Detector.load(with_path)
        if not det.has_vis_head:
            raise SystemExit(f"--model {name}: {with_path} has no visibility head")
        without = Detector.load(without_path) if without_path else None
        if without is not None and without.has_vis_head:
            raise SystemExit(f"--model {name}: {without_path} has a visibility head (expected the no-head twin)")
        clouds = []
        for f in load_shards(args.data):
            clouds.append(crop_points(f["points"], det.config))
            if len(clouds) >= args.frames:
                break
        r = head_cost_times(det, clouds, without, passes=args.passes)
        r["stages_cpu_ms"] = stage_times(det, clouds)
        r["head_stage"] = head_stage_times(det, clouds, repeats=args.repeats)
        r.update(encoder=det.config.encoder, model=with_path, model_without=without_path,
                 points_median=int(np.median([len(c) for c in clouds])), load_1min_after=round(os.getloadavg()[0], 2))
        results[name] = r
        rows.append({"name": name, "encoder": det.config.encoder, "frames": f"{r['frames']} x {r['passes']}",
                     **{w: v["cpu_ms_median"] for w, v in r["ways"].items()},
                     "head": r["head_cpu_ms"], "head_iqr": "{:.2f} to {:.2f}".format(*r["head_cpu_ms_iqr"]),
                     "passes_head": ", ".join(f"{x:.2f}" for x in r["pass_head_cpu_ms"]),
                     "algorithm_cost": r["algorithm_cpu_ms"], "load": r["load_1min_after"],
                     "head_stage": r["head_stage"]["head_cpu_ms"],
                     "head_stage_iqr": "{:.3f} to {:.3f}".format(*r["head_stage"]["head_cpu_ms_iqr"]),
                     "stage": r["head_stage"]["stage_cpu_ms"]})
        stage_rows.append({"name": name, **r["stages_cpu_ms"]})
    load_after = [round(x, 2) for x in os.getloadavg()]
    command = shlex.join(["python", "scripts/bench_detector_head.py", *(sys.argv[1:] if argv is None else argv)])
    write_json_atomic(args.out, {"command": command, "data": args.data, "threads": 1, "load_before": load_before, "load_after": load_after,
                                 "models": results, "machine": machine_info(torch=torch.__version__)})
    print(markdown_table(rows, [("name", "backbone", "{}"), ("frames", "frames", "{}"),
                                ("with head", "with head, CPU ms", "{:.1f}"),
                                ("head skipped", "head skipped", "{:.1f}"),
                                ("no-head model", "no-head model", "{:.1f}"),
                                ("head", "head's cost (paired median)", "{:.2f}"), ("head_iqr", "IQR", "{}"),
                                ("passes_head", "per pass", "{}"),
                                ("algorithm_cost", "algorithm instead (paired)", "{:.2f}"),
                                ("head_stage", "head alone, fastest of repeats", "{:.3f}"),
                                ("head_stage_iqr", "IQR", "{}"), ("stage", "heads stage", "{:.2f}"),
                                ("load", "load after", "{}")]))
    print()
    print(markdown_table(stage_rows, [("name", "backbone", "{}")] +
                         [(k, f"{k} (CPU ms)", "{:.2f}") for k in next(iter(results.values()))["stages_cpu_ms"]]))
    print(f"\nmedian CPU ms per frame, one thread; load average before {load_before}, after {load_after}; "
          f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    run_main(main, "bench_detector_head.py")  # a bad value or Ctrl-C: one line, not a traceback
