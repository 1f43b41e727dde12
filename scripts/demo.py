"""`make demo`: the main job on its quick default.

Part 1 (core): the visibility of a sample highway scene with a truck, as a table and as the paper's Figure 2
(panorama of the unit sphere beside a bird's-eye view) in ``results/demo/scene.png``.

Part 2 (the study, quick size): does knowing what is occluded make a planner safer? Rule-based planners (and a
tiny PPO, for the pipeline only) on the cut-out and the intersection under oracle, occluded and calibrated
perception, every arm on the same evaluation seeds;
table with intervals and paired tests, plots and episodes.csv in ``results/demo/`` (a few minutes on 2 cores;
``scripts/compare_planners.py --full`` is the real study, see docs/study.md).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import simvis  # noqa: E402


def scene_demo(out: Path) -> None:
    from simvis.classes import CLASS_NAMES
    from simvis.plot import plot_scene
    from simvis.scenes import DEFAULT_SENSOR, sample_highway_scene

    boxes, classes = sample_highway_scene()
    depth = simvis.visibility(boxes, DEFAULT_SENSOR)
    centre = simvis.visibility(boxes, DEFAULT_SENSOR, ordering="center")
    level = simvis.visibility_level(depth)
    print(f"Sample highway scene, sensor at {DEFAULT_SENSOR} m (ego frame)")
    print("| # | class | x m | y m | visibility (depth) | paper's centre rule | nuScenes level |")
    print("|---|---|---|---|---|---|---|")
    for i, b in enumerate(boxes):
        print(f"| {i} | {CLASS_NAMES[classes[i]]} | {b[0]:.1f} | {b[1]:.1f} | {depth[i]:.3f} | {centre[i]:.3f} | {level[i]} |")
    path = out / "scene.png"
    plot_scene(boxes, DEFAULT_SENSOR, classes=classes, title="simvis: spherical visibility of a highway scene",
               path=path)
    print(f"wrote {path}")


def study_demo(out: Path, extra: list[str]) -> None:
    from agents.study.cli import main as study_main

    study_main(["--quick", "--out", str(out), "--ppo-dir", str(ROOT / "runs" / "ppo-quick"), *extra])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("results/demo"))
    ap.add_argument("--skip-study", action="store_true", help="only part 1")
    args, extra = ap.parse_known_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    np.set_printoptions(precision=3)
    t0 = time.perf_counter()
    scene_demo(args.out)
    if not args.skip_study:
        print("\n== Part 2: planner study, quick size ==", flush=True)
        study_demo(args.out, extra)
    print(f"demo finished in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
