"""Benchmark of simvis.visibility on random highway scenes.

For N = 5, 20, 50, 100, 200 boxes: median milliseconds per scene (single thread) of the exact method with
depth and centre ordering and of the raster method at 0.1 and 0.05 degrees, with raster's mean and max absolute
error against exact. Prints a table and writes ``results/bench_visibility.json``.

    python scripts/bench_visibility.py [--scenes 20] [--sizes 5 20 50 100 200] [--raster-scenes 3]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import shapely  # noqa: E402

import simvis  # noqa: E402
from simvis.benchmark import machine_info, markdown_table, timed  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402
from simvis.scenes import DEFAULT_SENSOR, random_highway_scene  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 20, 50, 100, 200])
    ap.add_argument("--scenes", type=int, default=20, help="scenes per size for the exact methods")
    ap.add_argument("--raster-scenes", type=int, default=3, help="scenes per size for the raster methods")
    ap.add_argument("--repeat", type=int, default=3, help="timed repetitions per scene (median taken)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-raster", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("results/bench_visibility.json"))
    args = ap.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    rows = []
    for n in args.sizes:
        scenes = [random_highway_scene(rng, n) for _ in range(args.scenes)]
        row = {"N": n, "scenes": len(scenes)}
        results = {}
        for name, kw in (("exact_depth", {"ordering": "depth"}), ("exact_center", {"ordering": "center"})):
            simvis.visibility(scenes[0], DEFAULT_SENSOR, **kw)  # warm-up
            runs = [timed(lambda s=s, kw=kw: simvis.visibility(s, DEFAULT_SENSOR, **kw), args.repeat) for s in scenes]
            row[f"{name}_ms"] = 1e3 * float(np.median([t[0] for t in runs]))
            row[f"{name}_cpu_ms"] = 1e3 * float(np.median([t[1] for t in runs]))
            results[name] = np.concatenate([t[2] for t in runs])
        gap = np.abs(results["exact_center"] - results["exact_depth"])
        row["center_vs_depth_max"] = float(gap.max())
        row["center_vs_depth_share_over_0.01"] = float((gap > 0.01).mean())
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
        rows.append(row)
        print(_format([row], header=len(rows) == 1), flush=True)

    result = {
        "benchmark": "visibility",
        "sensor": list(DEFAULT_SENSOR),
        "threads": 1,
        "timing": "median over scenes of the median of --repeat calls; wall clock and this thread's CPU time",
        "machine": machine_info(shapely=shapely.__version__),
        "rows": rows,
    }
    write_json_atomic(args.out, result)
    print(f"wrote {args.out}")
    return result


COLUMNS = [
    ("N", "N", "{:d}"), ("exact_depth_ms", "exact depth ms", "{:.2f}"), ("exact_depth_cpu_ms", "(cpu)", "{:.2f}"),
    ("exact_center_ms", "exact centre ms", "{:.2f}"), ("exact_center_cpu_ms", "(cpu)", "{:.2f}"),
    ("center_vs_depth_max", "centre-depth max", "{:.3f}"), ("center_vs_depth_share_over_0.01", "share > 0.01", "{:.3f}"),
    ("raster_0.1_ms", "raster 0.1 ms", "{:.0f}"), ("raster_0.1_mean_err", "err mean", "{:.4f}"),
    ("raster_0.1_max_err", "err max", "{:.3f}"), ("raster_0.05_ms", "raster 0.05 ms", "{:.0f}"),
    ("raster_0.05_mean_err", "err mean", "{:.4f}"), ("raster_0.05_max_err", "err max", "{:.3f}"),
]


def _format(rows: list[dict], header: bool = True) -> str:
    return markdown_table(rows, COLUMNS, header=header)


if __name__ == "__main__":
    main()
