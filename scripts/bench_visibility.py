"""Benchmark of simvis.visibility on random highway scenes.

For N = 5, 20, 50, 100, 200 boxes: median milliseconds per scene (single thread, wall clock and this thread's
CPU time) of the exact method on its convex-piece kernel (``method="exact"``, depth and centre ordering), of
the shapely route (``method="exact-shapely"``), and of the raster method at 0.1 and 0.05 degrees, with the
routes' largest disagreement and raster's mean and max absolute error against exact. Then frames per second of
``simvis.visibility_many`` against a loop over ``simvis.visibility``, and the kernel's compile time at the
first call in a fresh process (numba, empty cache) and with the cache. Then ``simvis.probe_visibility``: 256
probes (4 lanes x 64, 5 m apart: road visibility's layout) against 10 and 50 occluders of random highway scenes,
in one call and as a loop over ``visibility`` of one probe each (the issue-25 target: 1 ms at 50 occluders).
Prints tables and writes ``results/bench_visibility.json``; the machine load (``os.getloadavg``) is recorded
before and after each row. An existing output is refused without ``--overwrite`` (with ``--probes-only``: an
output that already has a probe section).

    python scripts/bench_visibility.py [--scenes 20] [--sizes 5 20 50 100 200] [--raster-scenes 3] [--overwrite]
    python scripts/bench_visibility.py --probes-only --overwrite  # only the probe rows, merged into the JSON
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numba  # noqa: E402
import numpy as np  # noqa: E402
import shapely  # noqa: E402

import simvis  # noqa: E402
from simvis.benchmark import machine_info, markdown_table, timed  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, int_at_least  # noqa: E402
from simvis.scenes import DEFAULT_SENSOR, random_highway_scene  # noqa: E402

_FIRST_CALL = (
    "import time; t0 = time.perf_counter(); import simvis; "
    "simvis.visibility([[10, 0, 0, 1, 1, 1, 0], [20, 0.3, 0, 2, 2, 2, 0.2]]); print(time.perf_counter() - t0)"
)


def _load() -> float | None:
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return None


def _existing(path: Path) -> dict | None:
    """The JSON already at ``path`` (None: no file, or an empty one); a clear error for one that is not JSON."""
    if not path.exists() or path.stat().st_size == 0:
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        sys.exit(f"{path}: not JSON ({exc}); move it away or pass another --out")


def first_call_seconds(cache_dir: str | None) -> float:
    """Seconds from ``import simvis`` to the end of the first ``visibility`` call in a fresh process, with numba's
    cache in ``cache_dir`` (a fresh empty folder: compile from scratch) or the default one (cached)."""
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    out = subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env, capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--sizes", type=int_at_least(1, "--sizes"), nargs="+", default=[5, 20, 50, 100, 200],
                    help="boxes per scene")
    ap.add_argument("--scenes", type=int, default=20, help="scenes per size for the exact methods")
    ap.add_argument("--raster-scenes", type=int, default=3, help="scenes per size for the raster methods")
    ap.add_argument("--repeat", type=int, default=5, help="timed repetitions per scene (median taken)")
    ap.add_argument("--many-frames", type=int, default=200, help="frames for visibility_many against the loop")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random scenes")
    ap.add_argument("--no-raster", action="store_true", help="skip the raster methods")
    ap.add_argument("--probe-scenes", type=int, default=10, help="scenes per occluder count for probe_visibility")
    ap.add_argument("--probes-only", action="store_true",
                    help="run only the probe_visibility rows and replace that section of an existing --out")
    ap.add_argument("--out", type=Path, default=Path("results/bench_visibility.json"), help="the JSON written")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out (or its probe section)")
    args = ap.parse_args(argv)
    old = _existing(args.out)
    if old is not None and not args.overwrite and (not args.probes_only or "probe_visibility" in old):
        ap.error(f"--out {args.out}: exists{' with a probe section' if args.probes_only else ''} (a committed "
                 "result?); pass --overwrite to replace it")

    if args.probes_only:
        probes = bench_probes(np.random.default_rng(args.seed), args.probe_scenes, args.repeat)
        old = old if old is not None else {"benchmark": "visibility"}
        old["probe_visibility"] = probes
        write_json_atomic(args.out, old)
        print(f"wrote the probe_visibility section of {args.out}")
        return old

    with tempfile.TemporaryDirectory() as empty:
        compile_cold = first_call_seconds(empty)
    first_call_cached = first_call_seconds(None)
    print(f"first call in a fresh process: {compile_cold:.2f} s compiling (empty numba cache, load "
          f"{_load():.2f}), {first_call_cached:.2f} s cached")

    rng = np.random.default_rng(args.seed)
    rows = []
    for n in args.sizes:
        scenes = [random_highway_scene(rng, n) for _ in range(args.scenes)]
        row = {"N": n, "scenes": len(scenes), "load_before": _load()}
        results = {}
        for name, kw in (("exact_depth", {}), ("exact_center", {"ordering": "center"}),
                         ("shapely_depth", {"method": "exact-shapely"})):
            simvis.visibility(scenes[0], DEFAULT_SENSOR, **kw)  # warm-up
            runs = [timed(lambda s=s, kw=kw: simvis.visibility(s, DEFAULT_SENSOR, **kw), args.repeat) for s in scenes]
            row[f"{name}_ms"] = 1e3 * float(np.median([t[0] for t in runs]))
            row[f"{name}_cpu_ms"] = 1e3 * float(np.median([t[1] for t in runs]))
            results[name] = np.concatenate([t[2] for t in runs])
        row["kernel_vs_shapely_max"] = float(np.abs(results["exact_depth"] - results["shapely_depth"]).max())
        row["speedup_vs_shapely"] = row["shapely_depth_ms"] / row["exact_depth_ms"]
        gap = np.abs(results["exact_center"] - results["exact_depth"])
        row["center_vs_depth_max"] = float(gap.max())
        if not args.no_raster:
            for res in (0.1, 0.05):
                times, errs = [], []
                for s in scenes[: args.raster_scenes]:
                    exact = simvis.visibility(s, DEFAULT_SENSOR)
                    t, _, r = timed(
                        lambda s=s, res=res: simvis.visibility(s, DEFAULT_SENSOR, method="raster", resolution_deg=res), 1
                    )
                    times.append(t)
                    errs.append(np.abs(r - exact))
                e = np.concatenate(errs)
                row[f"raster_{res}_ms"] = 1e3 * float(np.median(times))
                row[f"raster_{res}_mean_err"] = float(e.mean())
                row[f"raster_{res}_max_err"] = float(e.max())
        row["load_after"] = _load()
        rows.append(row)
        print(markdown_table([row], COLUMNS, header=len(rows) == 1), flush=True)

    many = []
    for n in (20, 50, 200):
        frames = [random_highway_scene(rng, n) for _ in range(args.many_frames)]
        simvis.visibility_many(frames[:2], DEFAULT_SENSOR)
        loop_s, loop_cpu, loop = timed(lambda f=frames: [simvis.visibility(s, DEFAULT_SENSOR) for s in f], 3)
        many_s, many_cpu, batch = timed(lambda f=frames: simvis.visibility_many(f, DEFAULT_SENSOR), 3)
        same = max(float(np.abs(a - b).max(initial=0.0)) for a, b in zip(loop, batch))
        many.append({"N": n, "frames": len(frames), "loop_fps": len(frames) / loop_s,
                     "loop_cpu_fps": len(frames) / loop_cpu, "many_fps": len(frames) / many_s,
                     "many_cpu_fps": len(frames) / many_cpu, "speedup": loop_s / many_s, "max_diff": same,
                     "load": _load()})
    print()
    print(markdown_table(many, MANY_COLUMNS))
    probes = bench_probes(rng, args.probe_scenes, args.repeat)

    result = {
        "benchmark": "visibility",
        "sensor": list(DEFAULT_SENSOR),
        "threads": 1,
        "timing": "median over scenes of the median of --repeat calls; wall clock and this thread's CPU time",
        "targets_ms": {"N=50": 1.0, "N=200": 4.0},
        "first_call_s": {"compile_empty_cache": compile_cold, "cached": first_call_cached},
        "machine": machine_info(shapely=shapely.__version__, numba=numba.__version__),
        "rows": rows,
        "visibility_many": many,
        "probe_visibility": probes,
    }
    write_json_atomic(args.out, result)
    print(f"wrote {args.out}")
    return result


#: Probes of ``bench_probes``: 4 lanes x 64 motorcycle-sized boxes, 5 m apart (road visibility's layout).
PROBE_LANES_Y = (-5.25, -1.75, 1.75, 5.25)
PROBE_TARGET_MS = 1.0


def probe_grid() -> np.ndarray:
    """256 probe boxes (2.2 x 0.8 x 1.5 m) on 4 lanes, from 100 m behind to 215 m ahead of the sensor, 5 m apart."""
    xs = -100.0 + 5.0 * np.arange(64) + 2.5
    return np.array([[x, y, 0.75, 2.2, 0.8, 1.5, 0.0] for y in PROBE_LANES_Y for x in xs])


def bench_probes(rng: np.random.Generator, scenes: int, repeat: int) -> dict:
    """``probe_visibility`` of the 256 probes of :func:`probe_grid` against 10 and 50 occluders (random highway
    scenes), against a loop over ``visibility`` of one probe each: median ms (wall, this thread's CPU) and the
    largest difference between the two."""
    probes = probe_grid()
    rows = []
    for m in (10, 50):
        row = {"probes": len(probes), "occluders": m, "scenes": scenes, "load_before": _load()}
        calls, loops, diff = [], [], 0.0
        for _ in range(scenes):
            occ = random_highway_scene(rng, m)
            kw = {"occluders": occ, "contains_sensor": "one"}
            simvis.probe_visibility(probes, DEFAULT_SENSOR, **kw)  # warm-up
            calls.append(timed(lambda kw=kw: simvis.probe_visibility(probes, DEFAULT_SENSOR, **kw), repeat))
            loops.append(timed(lambda occ=occ: np.array([simvis.visibility([p], DEFAULT_SENSOR, occluders=occ,
                                                                            contains_sensor="one")[0]
                                                         for p in probes]), 1))
            diff = max(diff, float(np.abs(calls[-1][2] - loops[-1][2]).max()))
        row["probe_ms"] = 1e3 * float(np.median([c[0] for c in calls]))
        row["probe_cpu_ms"] = 1e3 * float(np.median([c[1] for c in calls]))
        row["loop_ms"] = 1e3 * float(np.median([c[0] for c in loops]))
        row["loop_cpu_ms"] = 1e3 * float(np.median([c[1] for c in loops]))
        row["speedup"] = row["loop_ms"] / row["probe_ms"]
        row["max_diff"] = diff
        row["load_after"] = _load()
        rows.append(row)
    print()
    print(markdown_table(rows, PROBE_COLUMNS))
    met = rows[-1]["probe_cpu_ms"] <= PROBE_TARGET_MS
    print(f"target: 256 probes x 50 occluders <= {PROBE_TARGET_MS} ms (quiet machine): "
          f"{'met' if met else 'NOT met'} ({rows[-1]['probe_ms']:.2f} ms wall, {rows[-1]['probe_cpu_ms']:.2f} ms cpu)")
    return {"target_ms": PROBE_TARGET_MS, "timing": "median over scenes of the median of --repeat calls",
            "target_met": met, "machine": machine_info(numba=numba.__version__), "rows": rows}


PROBE_COLUMNS = [
    ("probes", "probes", "{:d}"), ("occluders", "occluders", "{:d}"), ("probe_ms", "probe_visibility ms", "{:.2f}"),
    ("probe_cpu_ms", "(cpu)", "{:.2f}"), ("loop_ms", "loop of visibility ms", "{:.1f}"),
    ("loop_cpu_ms", "(cpu)", "{:.1f}"), ("speedup", "x", "{:.0f}"), ("max_diff", "max diff", "{:.1e}"),
    ("load_before", "load", "{:.2f}"), ("load_after", "load after", "{:.2f}"),
]

COLUMNS = [
    ("N", "N", "{:d}"), ("exact_depth_ms", "exact ms", "{:.2f}"), ("exact_depth_cpu_ms", "(cpu)", "{:.2f}"),
    ("exact_center_ms", "exact centre ms", "{:.2f}"), ("exact_center_cpu_ms", "(cpu)", "{:.2f}"),
    ("shapely_depth_ms", "exact-shapely ms", "{:.2f}"), ("shapely_depth_cpu_ms", "(cpu)", "{:.2f}"),
    ("speedup_vs_shapely", "x", "{:.1f}"), ("kernel_vs_shapely_max", "routes max diff", "{:.1e}"),
    ("center_vs_depth_max", "centre-depth max", "{:.3f}"),
    ("raster_0.1_ms", "raster 0.1 ms", "{:.0f}"), ("raster_0.1_max_err", "err max", "{:.3f}"),
    ("raster_0.05_ms", "raster 0.05 ms", "{:.0f}"), ("raster_0.05_max_err", "err max", "{:.3f}"),
    ("load_before", "load", "{:.2f}"), ("load_after", "load after", "{:.2f}"),
]

MANY_COLUMNS = [
    ("N", "N", "{:d}"), ("frames", "frames", "{:d}"), ("loop_fps", "loop frames/s", "{:.0f}"),
    ("loop_cpu_fps", "(cpu)", "{:.0f}"), ("many_fps", "visibility_many frames/s", "{:.0f}"),
    ("many_cpu_fps", "(cpu)", "{:.0f}"), ("speedup", "x", "{:.2f}"), ("max_diff", "max diff", "{:.1e}"),
    ("load", "load", "{:.2f}"),
]


if __name__ == "__main__":
    main()
