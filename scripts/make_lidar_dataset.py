"""Make the lidar dataset: roll out simvis envs and store lidar frames with boxes, classes and visibility.

Each shard is one episode (one scenario, one traffic density, one seed) written to
``<out>/<split>/<scenario>_d<density>_s<seed>.npz`` (format: docs/lidar.md, reader: ``simvis.lidar_dataset``). The
splits differ by seed (train: ``--train-seeds`` from 0, validation: ``--val-seeds`` from 100000, test:
``--test-seeds`` from 200000), so no episode is in two. The scenario is the env id's short name
(``highway-fast-v0``), with ``+parked<S>`` when ``--parked-truck-spacing S`` put parked trucks on the shoulders
of a plain highway / merge env; it is in each shard's ``meta`` and, one row per frame, in ``<out>/frames.csv``
(split, scenario, env, density, seed, step, shard). Only the highway envs have a traffic density: the other envs
run one episode per seed (named with the first ``--densities`` value). Per frame: an HDL-64E-like scan (2 cm noise, 5 % drop) from the sensor at
``sensor_height``, every vehicle within ``--keep-range`` metres with its class (car, truck, motorcycle), and
its exact visibility (``simvis.visibility``, depth ordering, occluders and road obstacles included). The env's
static occluders (``env.unwrapped.static_occluders``: corner buildings, the merge's barrier, parked trucks, the
left turn's queued turners and parked vans) block the lidar rays and enter the visibility labels, but are never
labelled: they are background, stored per frame under ``occluders``.

Mixed data (issue 10, item 3)::

    nice -n 12 python scripts/make_lidar_dataset.py --out data/mixed --envs simvis/highway-fast-v0 \
        simvis/merge-v0 simvis/intersection-fast-v0 simvis/cutout-v0 simvis/occluded-merge-v0 \
        simvis/left-turn-v0 --densities 2 3 --frame-interval 1.0 --test-seeds 4

The ego drives a seeded random policy that mostly keeps its lane (70 % IDLE, 10 % each lane change, 5 % each
of faster and slower), follows the vehicle ahead like a crude cruise control and changes lane only into a free
gap; an episode ends at ``--frames`` frames, a crash or the env's time limit. Resumable: finished shards
are skipped; shards are written atomically. Default size: 3 densities x (32 train + 6 val) seeds of
``simvis/highway-fast-v0``, up to 30 frames each (see docs/lidar.md for the measured size and time).

    nice -n 10 python scripts/make_lidar_dataset.py [--out data/lidar] [--workers 2] [--train-seeds 32]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from simvis.outputs import HelpFormatter, check_outputs_or_exit, run_main  # noqa: E402

VAL_SEED_START = 100_000
TEST_SEED_START = 200_000
#: simvis's scenario envs (envs v2): they keep their own action, duration and layout.
SCENARIO_ENVS = ("simvis/cutout-v0", "simvis/occluded-merge-v0", "simvis/left-turn-v0")
#: The plain envs that can carry parked trucks on the shoulder (``--parked-truck-spacing``).
PARKED_ENVS = ("simvis/highway-fast-v0", "simvis/highway-v0", "simvis/merge-v0")
META_ACTIONS = ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")
#: Action probabilities of the ego's random policy, in ``META_ACTIONS`` order.
POLICY = (0.1, 0.7, 0.1, 0.05, 0.05)


def cautious_action(boxes: np.ndarray, speed: float, rng: np.random.Generator) -> int:
    """The ego's policy (``boxes`` in the ego frame): follow the lane ahead like a crude cruise control (SLOWER
    when the gap is short, FASTER when it is long; highway-env's ego does not brake by itself), otherwise a
    random meta-action from ``POLICY``, with no lane change into a vehicle beside."""
    x, y = boxes[:, 0], boxes[:, 1]
    ahead = (x > 0) & (np.abs(y) < 3.0)
    gap = float((x[ahead] - boxes[ahead, 3] / 2).min()) - 2.5 if ahead.any() else np.inf
    if gap < 1.0 * speed + 8.0:
        return 4
    if gap > 2.0 * speed + 15.0 and speed < 29.0 and rng.random() < 0.5:
        return 3
    action = int(rng.choice(5, p=POLICY))
    if action in (0, 2):  # LANE_LEFT is +y in the ego frame, LANE_RIGHT -y
        side = 4.0 if action == 0 else -4.0
        beside = (np.abs(x) < 12.0 + boxes[:, 3] / 2) & (np.abs(y - side) < 2.0)
        if beside.any():
            action = 1
    return action


def scenario_name(env_id: str, parked_truck_spacing: float = 0.0) -> str:
    """The scenario tag of an env's episodes: the id's short name, ``+parked<S>`` with parked trucks.

    >>> scenario_name("simvis/merge-v0"), scenario_name("simvis/merge-v0", 40), scenario_name("simvis/cutout-v0", 40)
    ('merge-v0', 'merge-v0+parked40', 'cutout-v0')
    """
    short = env_id.split("/")[-1]
    return f"{short}+parked{parked_truck_spacing:g}" if parked_truck_spacing > 0 and env_id in PARKED_ENVS else short


def has_density(env_id: str) -> bool:
    """Whether the env has a traffic-density knob (the highway envs); the others run one episode per seed."""
    return "highway" in env_id


def shard_name(env_id: str, density: float, seed: int, parked_truck_spacing: float = 0.0) -> str:
    return f"{scenario_name(env_id, parked_truck_spacing)}_d{density:g}_s{seed}.npz"


def episode_config(env_id: str, density: float, seed: int, args) -> dict:
    """The env config of one episode: traffic density and lane count vary with the job."""
    cfg: dict = {
        # the labels are computed here: the env's own visibility (perception range) is switched off for speed
        "perception": "oracle",
        "visibility_feature": "off",
        "perception_range": 1.0,
        "sensor_height": args.sensor_height,
    }
    if env_id in PARKED_ENVS and args.parked_truck_spacing > 0:
        cfg["occluders"] = {"parked_truck_spacing": float(args.parked_truck_spacing)}
    if env_id in SCENARIO_ENVS:  # the scenarios keep their own actions, duration and layout
        return cfg
    if "intersection" not in env_id:  # (the intersection keeps its own longitudinal-only actions)
        # SLOWER must be able to brake below highway-env's default minimum of 20 m/s behind slow trucks
        cfg["action"] = {
            "type": "DiscreteMetaAction",
            "target_speeds": [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0],
        }
    if "highway" in env_id:
        cfg.update(
            vehicles_density=float(density),
            vehicles_count=int(args.vehicles_count),
            lanes_count=int(3 + seed % 2),
            duration=int(args.frames * (args.frame_interval if args.frame_interval > 0 else args.every) + 1),
        )
    return cfg


def make_episode(job: tuple) -> dict:
    """Roll out one episode and write its shard; returns a summary. Runs in a fresh worker process."""
    split, env_id, density, seed, args = job
    import envs
    import simvis
    from simvis.classes import CLASS_NAMES
    from simvis.lidar import PATTERNS
    from simvis.lidar_dataset import make_frame, write_shard

    t0 = time.perf_counter()
    pattern = dataclasses.replace(
        PATTERNS[args.pattern], grazing_drop=float(args.grazing_drop), range_drop=float(args.range_drop)
    )
    path = Path(args.out) / split / shard_name(env_id, density, seed, args.parked_truck_spacing)
    cfg = episode_config(env_id, density, seed, args)
    env = envs.make(env_id, cfg)  # the TimeLimit follows the configured duration (envs v3)
    policy_rng = np.random.default_rng([seed, 1])
    env.reset(seed=int(seed))
    every = frame_every(args, float(env.unwrapped.config["policy_frequency"]))
    index = dict(env.unwrapped.action_type.actions_indexes)
    scenes, steps = [], []
    step = 0
    while True:
        if step % every == 0:
            scene = envs.scene_boxes(env)
            known = np.isin(scene.classes, CLASS_NAMES)
            # road obstacles and other non-vehicle objects block sight like occluders
            occluders = np.concatenate([scene.occluders.reshape(-1, 7), scene.boxes[~known]])
            origin = envs.sensor_origin(env)
            # the sensor policy "drop": a vehicle touching the sensor (a crash) cannot be seen from inside, so
            # it is neither labelled nor an occluder (the same test as visibility's contains_sensor)
            if len(scene.boxes):
                known &= ~simvis.contains_origin(scene.boxes, origin)
            boxes = scene.boxes[known]
            labels = np.array([CLASS_NAMES.index(c) for c in scene.classes[known]], dtype=np.int64)
            scenes.append((boxes, labels, scene.ids[known], occluders, origin))
            steps.append(step)
            if len(scenes) >= args.frames:
                break
        action = cautious_action(envs.scene_boxes(env).boxes, float(env.unwrapped.vehicle.speed), policy_rng)
        action = index.get(META_ACTIONS[action], index["IDLE"])  # e.g. no lane changes in the intersection
        _, _, terminated, truncated, _ = env.step(action)
        step += 1
        if terminated or truncated:
            break
    # the episode's labels in one call (equal to a visibility call per frame, the per-call cost paid once)
    vis_all = simvis.visibility_many(
        [s[0] for s in scenes], [s[4] for s in scenes], occluders=[s[3] for s in scenes], ordering="depth",
        contains_sensor="drop",
    )
    frames = []
    for (boxes, labels, ids, occluders, origin), vis, step in zip(scenes, vis_all, steps):
        near = np.hypot(boxes[:, 0], boxes[:, 1]) <= args.keep_range
        frames.append(
            make_frame(
                boxes[near],
                labels[near],
                sensor_height=float(origin[2]),
                occluders=occluders,
                ids=ids[near],
                pattern=pattern,
                rng=np.random.default_rng([seed, step, int(round(density * 1000)), 7]),
                visibility=vis[near],
            )
        )
    env.close()
    meta = {
        "env": env_id,
        "scenario": scenario_name(env_id, args.parked_truck_spacing),
        "every": every,
        "config": cfg,
        "seed": int(seed),
        "density": float(density),
        "split": split,
        "sensor_height": float(args.sensor_height),
        "pattern": {
            "name": pattern.name,
            "elevations_deg": list(pattern.elevations_deg),
            "azimuth_steps": pattern.azimuth_steps,
            "max_range": pattern.max_range,
            "noise_std": pattern.noise_std,
            "drop_prob": pattern.drop_prob,
            "grazing_drop": pattern.grazing_drop,
            "range_drop": pattern.range_drop,
            "range_reflectivity": pattern.range_reflectivity,
        },
        "keep_range": float(args.keep_range),
    }
    write_shard(path, frames, meta, steps=steps, compresslevel=args.compresslevel)
    return {
        "shard": str(path),
        "split": split,
        "scenario": meta["scenario"],
        "env": env_id,
        "density": float(density),
        "seed": int(seed),
        "steps": [int(x) for x in steps],
        "frames": len(frames),
        "boxes": int(sum(len(f["labels"]) for f in frames)),
        "points": int(sum(len(f["points"]) for f in frames)),
        "seconds": time.perf_counter() - t0,
        "bytes": path.stat().st_size,
    }


def frame_every(args, policy_frequency: float) -> int:
    """Env steps between kept frames: ``--every``, or ``--frame-interval`` seconds at the env's policy rate.

    >>> import argparse
    >>> frame_every(argparse.Namespace(every=1, frame_interval=1.0), 5.0), frame_every(argparse.Namespace(
    ...     every=2, frame_interval=0.0), 5.0)
    (5, 2)
    """
    if args.frame_interval > 0:
        return max(1, int(round(args.frame_interval * policy_frequency)))
    return int(args.every)


SPLITS = (("train", 0, "train_seeds"), ("val", VAL_SEED_START, "val_seeds"), ("test", TEST_SEED_START, "test_seeds"))


def jobs(args) -> list[tuple]:
    """(split, env, density, seed, args) per episode; seeds 0.. (train), 100000.. (val), 200000.. (test)."""
    out = []
    for split, start, key in SPLITS:
        count = getattr(args, key)
        for env_id in args.envs:
            for density in (args.densities if has_density(env_id) else args.densities[:1]):
                for seed in range(start, start + count):
                    out.append((split, env_id, float(density), int(seed), args))
    return out


def write_frame_index(out: Path) -> int:
    """``<out>/frames.csv``: one row per stored frame (split, scenario, env, density, seed, step, shard), from the
    shards' metadata; returns the row count."""
    import csv
    import io

    from simvis.io import write_atomic

    rows = []
    for split, _, _ in SPLITS:
        for f in sorted((out / split).glob("*.npz")) if (out / split).is_dir() else []:
            with np.load(f) as z:
                meta = json.loads(str(z["meta"]))
                steps = z["steps"].tolist()
            scen = meta.get("scenario", meta["env"].split("/")[-1])
            rows += [(split, scen, meta["env"], meta["density"], meta["seed"], s, f.name) for s in steps]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(("split", "scenario", "env", "density", "seed", "step", "shard"))
    w.writerows(rows)
    write_atomic(out / "frames.csv", lambda fh: fh.write(buf.getvalue()))
    return len(rows)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("data/lidar"), help="output folder of the shards")
    ap.add_argument("--envs", nargs="+", default=["simvis/highway-fast-v0"], help="simvis env ids driven")
    ap.add_argument("--densities", type=float, nargs="+", default=[2.0, 3.0, 4.0],
                    help="vehicle densities (one set of episodes each)")
    ap.add_argument("--train-seeds", type=int, default=32, help="episodes per env and density, seeds 0..")
    ap.add_argument("--val-seeds", type=int, default=6, help="episodes per env and density, seeds 100000..")
    ap.add_argument("--test-seeds", type=int, default=0, help="episodes per env and density, seeds 200000..")
    ap.add_argument("--frames", type=int, default=30, help="at most this many frames per episode")
    ap.add_argument("--every", type=int, default=1, help="keep one frame every this many env steps")
    ap.add_argument("--frame-interval", type=float, default=0.0,
                    help="keep one frame every this many seconds of the env's policy clock (overrides --every)")
    ap.add_argument("--parked-truck-spacing", type=float, default=0.0,
                    help="parked trucks (unlabelled static occluders) every ~S m on the shoulder of the plain "
                         "highway / merge envs (scenario name +parked<S>); 0: the env's default (none)")
    ap.add_argument("--vehicles-count", type=int, default=25, help="vehicles per episode")
    ap.add_argument("--sensor-height", type=float, default=1.8, help="lidar height above the road, m")
    ap.add_argument("--keep-range", type=float, default=120.0, help="store boxes within this distance, m")
    ap.add_argument("--pattern", default="hdl64e", help="simvis.lidar.PATTERNS key")
    ap.add_argument("--grazing-drop", type=float, default=0.0, help="extra drop x (1 - |cos incidence|)")
    ap.add_argument("--range-drop", type=float, default=0.0, help="extra drop x (range / max range)^2")
    ap.add_argument("--compresslevel", type=int, default=1, choices=range(0, 10), help="zlib level of the shards (0-9)")
    ap.add_argument("--workers", type=int, default=2, help="processes")
    args = ap.parse_args(argv)
    check_outputs_or_exit(ap, dirs=[args.out])  # before any work: a bad output is one line
    for key in ("frames", "every", "workers"):
        if getattr(args, key) < 1:
            raise SystemExit(f"--{key} must be >= 1, got {getattr(args, key)}")
    if not (args.grazing_drop >= 0 and args.range_drop >= 0):
        raise SystemExit("--grazing-drop and --range-drop must be >= 0")
    if args.train_seeds < 0 or args.val_seeds < 0 or args.test_seeds < 0:
        raise SystemExit("--train-seeds, --val-seeds and --test-seeds must be >= 0")
    if not (args.frame_interval >= 0 and np.isfinite(args.frame_interval)):
        raise SystemExit(f"--frame-interval must be >= 0, got {args.frame_interval}")
    if not (args.parked_truck_spacing >= 0 and np.isfinite(args.parked_truck_spacing)):
        raise SystemExit(f"--parked-truck-spacing must be >= 0, got {args.parked_truck_spacing}")
    from simvis.lidar import PATTERNS

    if args.pattern not in PATTERNS:
        raise SystemExit(f"--pattern {args.pattern!r}: not one of {sorted(PATTERNS)}")
    import gymnasium as gym

    import envs  # validates --envs early; the forked workers inherit the import
    import envs.core  # noqa: F401  (imported once here, so every worker runs the same envs code)

    for env_id in args.envs:
        if env_id not in gym.registry:
            raise SystemExit(f"--envs: {env_id!r} is not registered; simvis ids: {sorted(envs.ENV_IDS)}")

    from tqdm import tqdm

    from simvis.io import write_json_atomic

    todo = jobs(args)
    pending = [j for j in todo
               if not (args.out / j[0] / shard_name(j[1], j[2], j[3], args.parked_truck_spacing)).exists()]
    print(
        f"{len(todo)} shards, {len(todo) - len(pending)} already done, {len(pending)} to make -> {args.out}"
    )
    t0 = time.perf_counter()
    done = []
    # a fresh forked process per episode: highway-env's intersection env rewrites IDM class attributes for the
    # whole process, so isolating episodes keeps every shard reproducible whatever ran before it
    ctx = mp.get_context("fork")
    with ctx.Pool(args.workers, maxtasksperchild=1) as pool, tqdm(total=len(pending), unit="shard") as bar:
        for summary in pool.imap_unordered(make_episode, pending):
            done.append(summary)
            bar.update(1)
            bar.set_postfix(frames=sum(d["frames"] for d in done))
    wall = time.perf_counter() - t0
    totals = {}
    for split, _, _ in SPLITS:
        files = sorted((args.out / split).glob("*.npz")) if (args.out / split).is_dir() else []
        frames = 0
        for f in files:
            with np.load(f) as z:
                frames += len(z["steps"])
        totals[split] = {
            "shards": len(files),
            "frames": frames,
            "bytes": int(sum(f.stat().st_size for f in files)),
        }
    made_frames = sum(d["frames"] for d in done)
    info = {
        "made_now": {
            "shards": len(done),
            "frames": made_frames,
            "wall_seconds": wall,
            "workers": args.workers,
        },
        "totals": totals,
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
    }
    info["frame_index_rows"] = write_frame_index(args.out)
    write_json_atomic(args.out / "info.json", info)
    print(json.dumps(info["made_now"]), json.dumps(totals))
    return info


if __name__ == "__main__":
    run_main(main, "make_lidar_dataset.py")  # a bad value or Ctrl-C: one line, not a traceback
