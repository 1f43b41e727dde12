"""Benchmark of simvis.lidar.scan on random highway scenes, beside the brute-force slab test.

Scenes: ``simvis.scenes.random_highway_scene`` (4 lanes of 4 m, cars 4.2-5 x 1.8-2 x 1.4-1.7 m, 15 % trucks
12 x 2.5 x 3.8 m, 10 % motorcycles 2.2 x 0.8 x 1.5 m, within +-80 m), sensor at (0, 0, 1.8). For each pattern
and scene size: median milliseconds per scan (wall clock and thread CPU time, single thread) of ``scan``
exact (no noise, no drop) and with the pattern's noise and drop, and of ``scan_reference`` (every ray against
every box); whether the two agree on every scene (same rays, same box indices, points within 0.1 mm). Prints
a table and writes ``results/bench_lidar.json`` atomically.

``--closed-loop`` adds the median ``env.step`` time of ``simvis/highway-fast-v0`` with ``perception="occluded"``
beside ``perception="detector"`` (lidar scan + detector each step; ``--checkpoint``, or an untrained detector of
the default config, which costs the same), stepped in lockstep on the same seeds.

    nice -n 10 python scripts/bench_lidar.py [--scenes 20] [--sizes 10 50 100] [--brute-scenes 3] [--closed-loop]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from simvis.benchmark import machine_info, markdown_table, timed  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402
from simvis.lidar import PATTERNS, scan, scan_reference  # noqa: E402
from simvis.outputs import HelpFormatter, check_outputs_or_exit, run_main  # noqa: E402
from simvis.scenes import DEFAULT_SENSOR, random_highway_scene  # noqa: E402


def _agree(a, b) -> bool:
    return (
        len(a) == len(b)
        and np.array_equal(a.ring, b.ring)
        and np.array_equal(a.column, b.column)
        and np.array_equal(a.box_index, b.box_index)
        and np.array_equal(a.surface, b.surface)
        and bool(np.allclose(a.points, b.points, atol=1e-4, rtol=0))
    )


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 50, 100], help="boxes per scene")
    ap.add_argument("--patterns", nargs="+", default=["hdl64e", "vlp16"], choices=sorted(PATTERNS),
                    help="scan patterns (simvis.lidar.PATTERNS)")
    ap.add_argument("--scenes", type=int, default=20, help="scenes per size for scan")
    ap.add_argument("--brute-scenes", type=int, default=3, help="scenes per size for the brute force")
    ap.add_argument("--repeat", type=int, default=5, help="timed calls per scene (median taken)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random scenes")
    ap.add_argument(
        "--closed-loop", action="store_true", help="also time env.step with perception='detector'"
    )
    ap.add_argument(
        "--checkpoint", type=Path, default=None, help="detector for --closed-loop (default: untrained)"
    )
    ap.add_argument("--steps", type=int, default=30, help="env steps per perception mode for --closed-loop")
    ap.add_argument("--out", type=Path, default=Path("results/bench_lidar.json"), help="the JSON written")
    args = ap.parse_args(argv)
    check_outputs_or_exit(ap, files=[args.out])  # before any work: a bad output is one line

    rows = []
    for pname in args.patterns:
        pattern = PATTERNS[pname]
        for n in args.sizes:
            rng = np.random.default_rng(args.seed + n)
            scenes = [random_highway_scene(rng, n) for _ in range(args.scenes)]
            scan(scenes[0], DEFAULT_SENSOR, pattern=pattern, noise_std=0, drop_prob=0)  # warm-up (caches)
            exact = [
                timed(
                    lambda s=s, p=pattern: scan(s, DEFAULT_SENSOR, pattern=p, noise_std=0, drop_prob=0),
                    args.repeat,
                )
                for s in scenes
            ]
            noisy = [
                timed(lambda s=s, i=i, p=pattern: scan(s, DEFAULT_SENSOR, pattern=p, rng=i), args.repeat)
                for i, s in enumerate(scenes)
            ]
            brute = [
                timed(lambda s=s, p=pattern: scan_reference(s, DEFAULT_SENSOR, pattern=p), 1)
                for s in scenes[: args.brute_scenes]
            ]
            agree = all(_agree(e[2], b[2]) for e, b in zip(exact, brute))
            row = {
                "pattern": pattern.name,
                "rays": pattern.num_rays,
                "boxes": n,
                "scenes": len(scenes),
                "scan_ms": 1e3 * float(np.median([e[0] for e in exact])),
                "scan_cpu_ms": 1e3 * float(np.median([e[1] for e in exact])),
                "scan_noisy_ms": 1e3 * float(np.median([e[0] for e in noisy])),
                "scan_noisy_cpu_ms": 1e3 * float(np.median([e[1] for e in noisy])),
                "brute_ms": 1e3 * float(np.median([b[0] for b in brute])),
                "brute_scenes": len(brute),
                "speedup": float(np.median([b[0] for b in brute]) / np.median([e[0] for e in exact])),
                "agree": bool(agree),
                "points": int(np.median([len(e[2]) for e in exact])),
                "box_points": int(np.median([int((e[2].box_index >= 0).sum()) for e in exact])),
            }
            rows.append(row)
            print(_format([row], header=len(rows) == 1), flush=True)

    closed_loop = _closed_loop(args) if args.closed_loop else None
    result = {
        "benchmark": "lidar",
        "sensor": list(DEFAULT_SENSOR),
        "threads": 1,
        "note": "medians; wall clock on a shared 2-core machine, CPU = thread time",
        "machine": machine_info(),
        "rows": rows,
        "closed_loop": closed_loop,
    }
    write_json_atomic(args.out, result)
    print(f"wrote {args.out}")
    return result


def _closed_loop(args) -> dict:
    """Median env.step ms with perception 'occluded' and 'detector', stepped in lockstep (same seeds/actions)."""
    import tempfile

    import gymnasium as gym
    import torch

    import envs  # noqa: F401
    import envs.detector_perception  # noqa: F401  (registers 'detector')
    from simvis.detect import Detector

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = args.checkpoint
        if ckpt is None:
            ckpt = Path(tmp) / "untrained.pt"
            Detector().save(ckpt)
        modes = {
            "occluded": {"perception": "occluded"},
            "detector": {"perception": "detector", "perception_config": {"checkpoint": str(ckpt)}},
        }
        made = {k: gym.make("simvis/highway-fast-v0", config=v) for k, v in modes.items()}
        times: dict[str, list[float]] = {k: [] for k in modes}
        seed, step = 0, 0
        for env in made.values():
            env.reset(seed=seed)
        while step < args.steps:
            ends = []
            for k, env in made.items():
                t0 = time.perf_counter()
                _, _, term, trunc, _ = env.step(1)
                times[k].append(time.perf_counter() - t0)
                ends.append(term or trunc)
            step += 1
            if any(ends):
                seed += 1
                for env in made.values():
                    env.reset(seed=seed)
        for env in made.values():
            env.close()
    out = {f"{k}_step_ms": 1e3 * float(np.median(v)) for k, v in times.items()}
    out.update(
        steps=args.steps, checkpoint=str(args.checkpoint) if args.checkpoint else "untrained default config"
    )
    out["detector_extra_ms"] = out["detector_step_ms"] - out["occluded_step_ms"]
    print(
        f"closed loop (simvis/highway-fast-v0, {args.steps} steps): occluded {out['occluded_step_ms']:.1f} ms/step, "
        f"detector {out['detector_step_ms']:.1f} ms/step (+{out['detector_extra_ms']:.1f} ms)"
    )
    return out


COLUMNS = [
    ("pattern", "pattern", "{}"),
    ("rays", "rays", "{:d}"),
    ("boxes", "boxes", "{:d}"),
    ("scan_ms", "scan ms", "{:.2f}"),
    ("scan_cpu_ms", "scan CPU ms", "{:.2f}"),
    ("scan_noisy_ms", "noisy ms", "{:.2f}"),
    ("scan_noisy_cpu_ms", "noisy CPU ms", "{:.2f}"),
    ("brute_ms", "brute force ms", "{:.0f}"),
    ("speedup", "speed-up", "{:.0f}x"),
    ("agree", "agree", "{}"),
    ("points", "points", "{:d}"),
    ("box_points", "box points", "{:d}"),
]


def _format(rows: list[dict], header: bool = True) -> str:
    return markdown_table(rows, COLUMNS, header=header)


if __name__ == "__main__":
    run_main(main, "bench_lidar.py")  # a bad value or Ctrl-C: one line, not a traceback
