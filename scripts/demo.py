"""`make demo`: the main job on its quick default.

Part 1 (core): the visibility of a sample highway scene with a truck, as a table and as the paper's Figure 2
(panorama of the unit sphere beside a bird's-eye view) in ``results/demo/scene.png``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import simvis
from simvis.plot import CLASS_NAMES, plot_scene, sample_highway_scene
from simvis.scenes import DEFAULT_SENSOR


def scene_demo(out: Path) -> None:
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


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("results/demo"))
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    scene_demo(args.out)
    np.set_printoptions(precision=3)


if __name__ == "__main__":
    main()
