#!/usr/bin/env python
"""Train the pillar detector with and without the visibility head (same seed, same schedule).

Examples::

    nice -n 10 .venv/bin/python scripts/train_detector.py                      # data/lidar/train, both variants
    .venv/bin/python scripts/train_detector.py --synthetic 200 --iters 50      # quick run on simulated scenes
    .venv/bin/python scripts/train_detector.py --resume                        # continue from the checkpoints

Writes per variant ``<out>/<variant>/checkpoint.pt`` (full training state, every ``--ckpt-every`` steps, atomic),
``<out>/<variant>/detector.pt`` (the final model, loadable with ``simvis.detect.Detector.load``) and
``<out>/<variant>/train_log.json``. ``--export`` copies the final model with the head to ``simvis/data/detector.pt``,
``--export-without`` the one without it (e.g. the mixed-scenario models of docs/detector.md:
``--data data/mixed --out runs/detector_mixed --export models/detector_mixed.pt``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from simvis.detect import DetectorConfig  # noqa: E402
from simvis.detect.training import prepare_frames, train  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, check_outputs_or_exit, run_main  # noqa: E402

VARIANTS = {"with": True, "without": False}


def load_frames(args: argparse.Namespace, split: str, seed_offset: int = 0):
    """Frames of a split (an iterator): the lidar dataset's shards, or ``--synthetic`` simulated scenes."""
    if args.synthetic:
        from simvis.detect.synthetic import synthetic_frame

        rng = np.random.default_rng(args.seed + 1000 * (1 + seed_offset))
        n = args.synthetic if split == "train" else max(1, args.synthetic // 4)
        for _ in tqdm(range(n), desc=f"simulating {split} frames", leave=False):
            yield synthetic_frame(rng, int(rng.integers(5, 41)), scanner="lidar", extent=80.0)
        return
    from simvis.lidar_dataset import load_shards

    root = Path(args.data) / split
    if not root.is_dir():
        raise SystemExit(f"no dataset at {root}: run scripts/make_lidar_dataset.py first, or pass --synthetic N")
    for i, frame in enumerate(tqdm(load_shards(root), desc=f"loading {root}", leave=False)):
        if i % args.frame_stride == 0:
            yield frame


def visibility_means(frames, config: DetectorConfig) -> dict[str, float]:
    """Mean ground-truth visibility of the training objects (not ignored), overall and per class: the
    constant-mean baseline of the evaluation."""
    vis = np.concatenate([f.gt["visibility"][~f.gt["ignore"]] for f in frames])
    lab = np.concatenate([f.gt["labels"][~f.gt["ignore"]] for f in frames])
    out = {"all": float(vis.mean()) if len(vis) else 0.5}
    for i, c in enumerate(config.classes):
        if (lab == i).any():
            out[c] = float(vis[lab == i].mean())
    return out


def train_variant(name: str, args: argparse.Namespace, frames, base: DetectorConfig) -> dict:
    config = base.replace(vis_head=VARIANTS[name])
    out = Path(args.out) / name
    ckpt = out / "checkpoint.pt"
    if args.resume and ckpt.is_file():
        print(f"[{name}] resuming from {ckpt}")
    res = train(config, frames, iters=args.iters, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                checkpoint=ckpt, resume=args.resume, ckpt_every=args.ckpt_every, max_minutes=args.max_minutes,
                progress=f"train [{name} head]")
    trainer, elapsed, truncated = res.trainer, res.elapsed_s, res.truncated
    if truncated:
        print(f"[{name}] stopped by --max-minutes {args.max_minutes} at step {trainer.step_count}")
    det = trainer.detector
    det.meta.update(
        {
            "train_visibility_mean": visibility_means(frames, config),
            "variant": name,
            "steps": trainer.step_count,
            "iters": trainer.iters,
            "batch_size": args.batch_size,
            "lr": args.lr,
            "seed": args.seed,
            "train_frames": len(frames),
            "train_seconds": round(elapsed, 1),
            "threads": torch.get_num_threads(),
            "truncated": truncated,
            "data": f"synthetic:{args.synthetic}" if args.synthetic else str(args.data),
        }
    )
    det.save(out / "detector.pt")
    log = {**det.meta, "history": trainer.history[:: max(1, len(trainer.history) // 500)]}
    write_json_atomic(out / "train_log.json", log)
    last = trainer.history[-min(50, len(trainer.history)) :]
    print(f"[{name}] {trainer.step_count} steps in {elapsed / 60:.1f} min, loss (last 50) "
          f"{np.mean([h['loss'] for h in last]):.3f}" + (" (truncated)" if truncated else ""))
    return det.meta


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--data", default="data/lidar", help="dataset root with train/ and val/ shards")
    ap.add_argument("--synthetic", type=int, default=0, help="train on N simulated frames instead of --data")
    ap.add_argument("--frame-stride", type=int, default=1, help="keep every k-th dataset frame")
    ap.add_argument("--variants", default="with,without", help="comma list of: with, without (the vis head)")
    ap.add_argument("--iters", type=int, default=1000, help="optimisation steps (the schedule), per variant")
    ap.add_argument("--batch-size", type=int, default=4, help="frames per training batch")
    ap.add_argument("--lr", type=float, default=3e-3, help="peak one-cycle learning rate (AdamW)")
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    ap.add_argument("--out", default="runs/detector", help="output folder of the runs")
    ap.add_argument("--ckpt-every", type=int, default=100, help="steps between checkpoints")
    ap.add_argument("--resume", action="store_true", help="continue from <out>/<variant>/checkpoint.pt")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="torch threads (default: cores)")
    ap.add_argument("--max-minutes", type=float, default=0.0, help="stop a variant after this many minutes")
    ap.add_argument("--config", default="", help="JSON object of DetectorConfig fields to change, or a .json file")
    ap.add_argument("--export", default="", help="copy the final with-head model here (e.g. simvis/data/detector.pt)")
    ap.add_argument("--export-without", default="",
                    help="copy the final no-head model here (e.g. models/detector_mixed_no_head.pt)")
    args = ap.parse_args(argv)
    check_outputs_or_exit(ap, dirs=[args.out], files=[args.export, args.export_without])  # before any work: a bad output is one line
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in VARIANTS]
    if bad or not variants:
        ap.error(f"--variants: {bad or variants} not among {list(VARIANTS)}")
    torch.set_num_threads(max(1, args.threads))
    base = DetectorConfig()
    if args.config:
        text = Path(args.config).read_text() if args.config.endswith(".json") else args.config
        try:
            changes = json.loads(text)
        except json.JSONDecodeError as exc:
            ap.error(f"--config: not valid JSON ({exc})")
        if not isinstance(changes, dict):
            ap.error("--config: expected a JSON object of DetectorConfig fields")
        base = DetectorConfig.from_dict({**base.to_dict(), **changes})
    t0 = time.perf_counter()
    frames = prepare_frames(load_frames(args, "train"), base)
    print(f"{len(frames)} training frames ({time.perf_counter() - t0:.1f} s to load), grid {base.grid_size}, "
          f"{torch.get_num_threads()} threads")
    metas = {v: train_variant(v, args, frames, base) for v in variants}
    for variant, target in (("with", args.export), ("without", args.export_without)):
        if target and variant in metas:
            dst = Path(target)
            dst.parent.mkdir(parents=True, exist_ok=True)
            tmp = dst.with_name(dst.name + ".tmp")
            shutil.copyfile(Path(args.out) / variant / "detector.pt", tmp)
            os.replace(tmp, dst)
            print(f"exported {dst} ({dst.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    run_main(main, "train_detector.py")  # a bad value or Ctrl-C: one line, not a traceback
