#!/usr/bin/env python
"""Benchmark of the detector's inference (issue 10, item 7: at most 25 ms per frame, one thread, quiet machine).

    nice -n 12 .venv/bin/python scripts/bench_detector.py                      # simvis/data/detector.pt, 200 frames
    .venv/bin/python scripts/bench_detector.py --model models/detector_mixed.pt --frames 50

Frames: ``--data`` shards (default ``data/calibration/val``, the held-out highway frames of
``scripts/evaluate_detector.py``; from seed ``--min-seed``, the first of its test part, so the frames of the
earlier timing in docs/detector.md), points cropped to the detector's grid. Per model, on the same frames,
alternated frame by frame: ``Detector.predict`` (the head's visibility) and the plain forward pass
``simvis.detect.reference.reference_predict`` it must reproduce; thread-CPU and wall milliseconds per frame
(median, p90; ``--passes`` passes over the frames, each pass's median listed), the model's stages (``simvis.detect.timing.stage_times``), and whether the two give the same
detections (``detections_difference``). One torch thread. Prints a table and writes ``--out`` (JSON, atomically)
with the load average before and after: CPU time on a loaded machine is stretched too, so the 25 ms target is
judged only where the 1-minute load is below 1.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simvis.benchmark import machine_info, markdown_table  # noqa: E402
from simvis.detect import Detector  # noqa: E402
from simvis.detect.data import crop_points  # noqa: E402
from simvis.detect.reference import reference_predict  # noqa: E402
from simvis.detect.timing import alternated_times, detections_difference, stage_times  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402
from simvis.lidar_dataset import load_shards  # noqa: E402
from simvis.outputs import HelpFormatter, check_outputs_or_exit, run_main  # noqa: E402

TARGET_MS = 25.0
QUIET_LOAD = 1.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--model", action="append", default=[], help="a checkpoint (repeatable; default simvis/data/detector.pt)")
    ap.add_argument("--data", default="data/calibration/val", help="a directory of shards")
    ap.add_argument("--min-seed", type=int, default=100006, help="skip frames of lower seeds (the validation part)")
    ap.add_argument("--frames", type=int, default=200, help="frames timed per model")
    ap.add_argument("--passes", type=int, default=3, help="timed passes over the frames")
    ap.add_argument("--out", default="results/detector/bench_detector.json", help="the JSON written")
    args = ap.parse_args(argv)
    check_outputs_or_exit(ap, files=[args.out])  # before any work: a bad output is one line
    torch.set_num_threads(1)
    models = args.model or ["simvis/data/detector.pt"]
    for m in models:
        if not Path(m).is_file():
            raise SystemExit(f"--model {m}: no such file")
    if not Path(args.data).is_dir():
        raise SystemExit(f"--data {args.data}: no such directory (make it with scripts/calibrate_perception.py)")
    if args.frames < 1 or args.passes < 1:
        raise SystemExit(f"--frames {args.frames}, --passes {args.passes}: each must be at least 1")
    load_before = [round(x, 2) for x in os.getloadavg()]
    rows, stages, results = [], [], {}
    for path in models:
        det = Detector.load(path)
        if not det.has_vis_head:
            raise SystemExit(f"--model {path}: has no visibility head (the benchmark times predict with the head)")
        clouds = []
        for f in load_shards(args.data):
            if f["seed"] is None and args.min_seed > 0:
                raise SystemExit(f"--data {args.data}: shard {f['shard']} records no seed; pass --min-seed 0")
            if args.min_seed <= 0 or int(f["seed"]) >= args.min_seed:
                clouds.append(crop_points(f["points"], det.config))
            if len(clouds) >= args.frames:
                break
        predictors = {"model": lambda p, d=det: d.predict(p, visibility="head"),
                      "reference": lambda p, d=det: reference_predict(d, p, "head")}
        # several passes over the frames: the load of this shared machine changes by the minute, and one pass's
        # median moved by a third between runs at the same load average
        t = {n: {"wall_ms": [], "cpu_ms": [], "outputs": []} for n in predictors}
        pass_medians = []
        for _ in range(args.passes):
            tp = alternated_times(predictors, clouds)
            pass_medians.append({n: float(np.median(tp[n]["cpu_ms"])) for n in tp} |
                                {"load_1min": round(os.getloadavg()[0], 2)})
            for n in t:
                for k in t[n]:
                    t[n][k] += tp[n][k]
        diffs = [detections_difference(a, b) for a, b in zip(t["model"]["outputs"], t["reference"]["outputs"])]
        # the stages frame by frame, the two passes alternated like the timings above
        per: dict[bool, list[dict]] = {False: [], True: []}
        for i, c in enumerate(clouds):
            for plain in ((False, True) if i % 2 == 0 else (True, False)):
                per[plain].append(stage_times(det, [c], plain=plain))
        st, st_plain = ({k: float(np.median([r[k] for r in per[p]])) for k in per[p][0]} for p in (False, True))
        res = {"frames": len(clouds), "passes": args.passes, "pass_cpu_ms_medians": pass_medians,
               "points_median": int(np.median([len(c) for c in clouds])),
               "stages_cpu_ms": st, "plain_stages_cpu_ms": st_plain,
               "same_detections_frames": int(sum(d["same"] for d in diffs)),
               "reordered_frames": int(sum(d["reordered"] for d in diffs)),
               "max_box_rel_diff": max(d["box_rel"] for d in diffs),
               "max_score_abs_diff": max(d["score_abs"] for d in diffs),
               "max_visibility_abs_diff": max(d["visibility_abs"] for d in diffs),
               "paired_cpu_ms_saved_median": float(np.median(np.subtract(t["reference"]["cpu_ms"],
                                                                          t["model"]["cpu_ms"])))}
        for name in ("model", "reference"):
            c, w = t[name]["cpu_ms"], t[name]["wall_ms"]
            res[name] = {"cpu_ms_median": float(np.median(c)), "cpu_ms_p90": float(np.percentile(c, 90)),
                         "wall_ms_median": float(np.median(w)), "wall_ms_p90": float(np.percentile(w, 90))}
            rows.append({"model": path, "path": "Detector.predict" if name == "model" else "plain (reference)",
                         "frames": f"{len(clouds)} x {args.passes}", **res[name],
                         "passes": ", ".join(f"{q[name]:.1f}" for q in pass_medians)})
        stages.append({"model": path, "path": "Detector.predict", **st})
        stages.append({"model": path, "path": "plain (reference)", **st_plain})
        results[path] = res
    load_after = [round(x, 2) for x in os.getloadavg()]
    quiet = max(load_before[0], load_after[0]) < QUIET_LOAD
    verdicts = {p: ("met" if r["model"]["cpu_ms_median"] <= TARGET_MS else "not met") if quiet else
                (f"not judged: load {load_before[0]} / {load_after[0]} (not quiet); "
                 f"{'under' if r['model']['cpu_ms_median'] <= TARGET_MS else 'above'} {TARGET_MS:g} ms even so")
                for p, r in results.items()}
    out = {"target_ms": TARGET_MS, "data": args.data, "min_seed": args.min_seed, "threads": 1,
           "load_before": load_before, "load_after": load_after, "quiet_load_below": QUIET_LOAD,
           "verdict": verdicts, "models": results, "machine": machine_info(torch=torch.__version__)}
    write_json_atomic(args.out, out)
    print(markdown_table(rows, [("model", "model", "{}"), ("path", "path", "{}"), ("frames", "frames", "{}"),
                                ("cpu_ms_median", "CPU ms median", "{:.1f}"), ("cpu_ms_p90", "CPU ms p90", "{:.1f}"),
                                ("wall_ms_median", "wall ms median", "{:.1f}"), ("wall_ms_p90", "wall ms p90", "{:.1f}"),
                                ("passes", "CPU ms median per pass", "{}")]))
    print()
    print(markdown_table(stages, [("model", "model", "{}"), ("path", "path", "{}")] +
                         [(k, f"{k} (CPU ms)", "{:.2f}") for k in st]))
    print()
    for p, r in results.items():
        print(f"{p}: same detections on {r['same_detections_frames']}/{r['frames'] * r['passes']} frame passes "
              f"({r['reordered_frames']} with near-equal scores swapped), max box difference "
              f"{r['max_box_rel_diff']:.1e} (relative), score {r['max_score_abs_diff']:.1e}, visibility "
              f"{r['max_visibility_abs_diff']:.1e}; paired CPU saving {r['paired_cpu_ms_saved_median']:.1f} ms; "
              f"target {TARGET_MS:g} ms: {verdicts[p]}")
    print(f"load average before {load_before}, after {load_after}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    run_main(main, "bench_detector.py")  # a bad value or Ctrl-C: one line, not a traceback
