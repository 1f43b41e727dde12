"""``simvis demo`` (``make demo``): the main job on its quick default.

Part 1 (core): the visibility of a sample highway scene with a truck, as a table and as the paper's Figure 2
(panorama of the unit sphere beside a bird's-eye view) in ``OUT/scene.png``.

Part 1b (road visibility): one frame of the junction (``simvis/intersection-fast-v0``, ``occluded`` perception,
``road_visibility`` on) after a few IDLE steps, the road's hidden stretches drawn in magenta along the lanes
(where a road user of the reference class could stand unseen, from the exact 3D probes), in
``OUT/road_visibility.png``.

Part 2 (the study, quick size): does knowing what is occluded make a planner safer? Rule-based planners (and a
tiny PPO, for the pipeline only) on the cut-out and the intersection under oracle, occluded and calibrated
perception, every arm on the same evaluation seeds;
table with intervals and paired tests, plots and episodes.csv in ``OUT`` (a few minutes on 2 cores;
``scripts/compare_planners.py --full`` is the real study, see docs/study.md).

``OUT`` is ``--out``, by default a new ``runs/demo/<UTC time>``; a non-empty ``--out`` (such as the committed
``results/demo``) is refused without ``--force``. Options after the demo's own go to the study
(``compare_planners.py --help``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import simvis
from simvis.outputs import HelpFormatter, check_output_dir, refuse_non_empty, timestamped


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


#: The road-visibility frame: env id, seed, IDLE steps before the frame (the ego has entered the junction's
#: approach and the buildings hide stretches of the crossing lanes).
ROAD_DEMO = ("simvis/intersection-fast-v0", 0, 5)


def road_demo(out: Path, env_id: str = ROAD_DEMO[0], seed: int = ROAD_DEMO[1], steps: int = ROAD_DEMO[2]) -> Path:
    """One frame of ``env_id`` with road visibility on, its hidden stretches drawn (``envs.render``), as
    ``out/road_visibility.png`` (written atomically); prints the share of probes hidden per lane kind."""
    import gymnasium as gym
    import imageio.v2 as imageio

    import envs  # noqa: F401  (registers the ids)
    from envs.render import SimvisViewer
    from envs.video import IDLE, compose_frame
    from simvis.io import write_atomic

    env = gym.make(env_id, render_mode="rgb_array", config={"road_visibility": True})
    env.reset(seed=seed)
    viewer = SimvisViewer(env.unwrapped)
    viewer.show_legend = False  # drawn below the scene by compose_frame
    env.unwrapped.viewer = viewer
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(IDLE)
        if terminated or truncated:
            break
    rv = env.unwrapped.road_visibility()
    frame = compose_frame(env.render(), f"{env_id}  seed {seed}  step {steps}: hidden road in magenta")
    env.close()
    probes = sum(len(lv.s) for lv in rv.lanes)
    hidden = sum(int(lv.hidden.sum()) for lv in rv.lanes)
    stretches = sum(len(lv.stretches) for lv in rv.lanes)
    print(f"road visibility ({env_id}, seed {seed}, step {steps}): {len(rv.lanes)} lanes, {probes} probes of a "
          f"{rv.probe_class} every {rv.spacing:g} m, {hidden} hidden in {stretches} stretches")
    path = write_atomic(out / "road_visibility.png", lambda f: imageio.imwrite(f, frame, format="PNG"), mode="wb")
    print(f"wrote {path}")
    return path


def study_demo(out: Path, extra: list[str]) -> None:
    from agents.study.cli import main as study_main

    study_main(["--quick", "--out", str(out), "--force", "--ppo-dir", str(Path("runs") / "ppo-quick"), *extra])


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--out", type=Path, default=None,
                    help="output folder (None: a new runs/demo/<UTC time>)")
    ap.add_argument("--force", action="store_true", help="overwrite the outputs of a non-empty --out")
    ap.add_argument("--skip-study", action="store_true", help="only part 1 (the scene and the road-visibility frame)")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = parser()
    args, extra = ap.parse_known_args(argv)
    if not args.skip_study:
        from agents.study.cli import config_from_args

        # the study's options are checked before anything runs: a bad one is argparse's one line
        config_from_args(["--quick", "--out", "unused", "--force", *extra])
    elif extra:
        ap.error(f"unrecognized arguments: {' '.join(extra)}")
    out = args.out or timestamped(Path("runs") / "demo")
    try:
        check_output_dir(out)  # before any work: a bad --out is one line, not a traceback after the scene
        refuse_non_empty(out, allowed=args.force, hint="pass --force to overwrite it, or another --out")
    except ValueError as e:
        ap.error(str(e))
    np.set_printoptions(precision=3)
    t0 = time.perf_counter()
    scene_demo(out)
    road_demo(out)
    if not args.skip_study:
        print("\n== Part 2: planner study, quick size ==", flush=True)
        study_demo(out, extra)  # --force: the folder was checked above and holds the scene just drawn
    print(f"demo finished in {time.perf_counter() - t0:.0f} s; outputs in {out}")
    return 0
