#!/usr/bin/env python
"""Training cost of the SECOND-style voxel detector beside the pillar detector (issue 31, item 2).

    nice -n 10 .venv/bin/python scripts/bench_voxel.py                 # data/mixed/train, 12 frames, 6 steps each
    .venv/bin/python scripts/bench_voxel.py --synthetic --steps 2      # no dataset needed

Both models are built from the default ``DetectorConfig`` (the voxel one with ``encoder="voxel"``: the same BEV
backbone and heads, the visibility head included) and trained by ``simvis.detect.training.Trainer`` on the same
frames (batch 4, the shipped recipe's augmentation), one step of each in turn, after one warm-up step each.
Per model: wall and process-CPU seconds per step (median), parameters, and the projection to one seed at the
pillar model's data size (the 3000-step mixed recipe, ``--project-steps``): CPU-hours = CPU s/step x steps.
Prints a table and writes ``--out`` (JSON, atomically) with the machine's load average before and after.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simvis.detect import DetectorConfig  # noqa: E402
from simvis.detect.training import Trainer, prepare_frames  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, int_at_least  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--data", default="data/mixed/train", help="folder of training shards")
    ap.add_argument("--synthetic", action="store_true", help="simulated lidar frames instead of --data")
    ap.add_argument("--frames", type=int_at_least(1, "--frames"), default=12, help="frames trained on")
    ap.add_argument("--steps", type=int, default=6, help="timed steps per model")
    ap.add_argument("--batch-size", type=int_at_least(1, "--batch-size"), default=4, help="frames per batch")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--project-steps", type=int, default=3000, help="steps of one seed at the pillar data size")
    ap.add_argument("--out", default="results/detector/voxel/bench_train.json", help="the JSON written")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.frames < 1:
        raise SystemExit("--steps and --frames must be >= 1")
    torch.set_num_threads(max(1, args.threads))
    if args.synthetic:
        from simvis.detect.synthetic import synthetic_frame

        rng = np.random.default_rng(0)
        raw = [synthetic_frame(rng, 20, scanner="lidar", extent=60.0) for _ in range(args.frames)]
        source = f"synthetic:{args.frames}"
    else:
        from simvis.lidar_dataset import load_shards

        if not Path(args.data).is_dir():
            raise SystemExit(f"--data {args.data}: no such folder (results/detector/mixed/make_dataset.sh makes it)"
                             " or pass --synthetic")
        raw = []
        for f in load_shards(args.data):
            raw.append(f)
            if len(raw) >= args.frames:
                break
        source = f"{args.data} (first {len(raw)} frames)"
    configs = {"pillar": DetectorConfig(), "voxel": DetectorConfig(encoder="voxel")}
    trainers = {}
    for name, cfg in configs.items():
        trainers[name] = Trainer(cfg, prepare_frames(raw, cfg), iters=args.steps + 1, batch_size=args.batch_size,
                                 seed=0)
    load_before = [round(x, 2) for x in os.getloadavg()]
    times: dict[str, dict[str, list[float]]] = {n: {"wall": [], "cpu": []} for n in configs}
    for tr in trainers.values():  # warm-up
        tr.step()
    for i in range(args.steps):
        for name in (list(configs) if i % 2 == 0 else list(configs)[::-1]):
            w, c = time.perf_counter(), time.process_time()
            trainers[name].step()
            times[name]["wall"].append(time.perf_counter() - w)
            times[name]["cpu"].append(time.process_time() - c)
    load_after = [round(x, 2) for x in os.getloadavg()]
    rows = {}
    for name, tr in trainers.items():
        wall, cpu = statistics.median(times[name]["wall"]), statistics.median(times[name]["cpu"])
        rows[name] = {"params": int(sum(p.numel() for p in tr.detector.model.parameters())),
                      "wall_s_per_step": round(wall, 3), "cpu_s_per_step": round(cpu, 3),
                      "wall_s": [round(x, 3) for x in times[name]["wall"]],
                      "cpu_s": [round(x, 3) for x in times[name]["cpu"]],
                      "projected_cpu_hours": round(cpu * args.project_steps / 3600, 2),
                      "projected_wall_hours_at_this_load": round(wall * args.project_steps / 3600, 2)}
    ratio = rows["voxel"]["cpu_s_per_step"] / max(rows["pillar"]["cpu_s_per_step"], 1e-9)
    result = {"source": source, "batch_size": args.batch_size, "threads": args.threads, "steps": args.steps,
              "project_steps": args.project_steps, "load_before": load_before, "load_after": load_after,
              "voxel_config": configs["voxel"].to_dict(), "models": rows, "cpu_ratio_voxel_to_pillar": round(ratio, 2)}
    write_json_atomic(args.out, result)
    print(f"training cost, batch {args.batch_size}, {args.threads} thread(s), {source}; load {load_before} -> "
          f"{load_after}")
    print("| model | parameters | wall s/step (median) | CPU s/step (median) | CPU-hours for "
          f"{args.project_steps} steps |")
    print("|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['params']:,} | {r['wall_s_per_step']:.2f} | {r['cpu_s_per_step']:.2f} | "
              f"{r['projected_cpu_hours']:.2f} |")
    print(f"voxel / pillar CPU per step: {ratio:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
