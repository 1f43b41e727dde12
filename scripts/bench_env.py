"""Benchmark of the simvis envs against bare highway-env, and how much occlusion the default highway has.

1. Step time. For each simvis id and the bare highway-env id it wraps, with the same highway-env config, the same
   episode seeds and the same action sequence, stepped in lockstep in one process: the median ``env.step`` wall
   time, the ratio of medians to bare, and the median of the per-step paired ratios (robust to a loaded machine). Two simvis variants, both with the visibility feature on and ``occluded``
   perception: ``same traffic`` (``vehicle_mix=None``: 5 x 2 m cars, so the traffic is bare highway-env's
   exactly and the ratio is simvis's own overhead) and ``mix`` (the default vehicle mix: trucks and motorcycles
   change the traffic itself, so that ratio also contains a different simulation). ``vis_ms`` is the median time
   of the visibility + perception part alone (recomputed once per step outside the timed call, default mix).
   Targets (issue 3): overhead <= 10 % on highway-fast, <= 5 % on highway.
2. Occlusion share. Default ``simvis/highway-v0``, ``--occlusion-steps`` steps (IDLE ego, seeds 0, 1, ...): the
   share of vehicles within 100 m whose visibility is under 0.1.

Prints tables and writes ``results/bench_env.json`` (atomically).

    nice -n 10 python scripts/bench_env.py [--episodes 2] [--steps 15] [--occlusion-steps 200] [--ids ...]
"""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import envs  # noqa: E402
from envs.bench import bench_step, occlusion_share  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ids", nargs="+", default=list(envs.BARE_IDS), choices=list(envs.BARE_IDS),
                    help="simvis ids that wrap a bare highway-env id")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--steps", type=int, default=15, help="max steps per episode")
    ap.add_argument("--occlusion-steps", type=int, default=200, help="0 skips the occlusion share")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("results/bench_env.json"))
    args = ap.parse_args(argv)

    # the bare intersection rewrites IDMVehicle class attributes; run it last regardless of the order given
    ids = sorted(args.ids, key=lambda i: i == "simvis/intersection-v0")
    rows = [bench_step(i, args.episodes, args.steps, args.seed) for i in ids]
    print("median env.step in ms; ratio = median / bare median; paired = median of per-step ratios (lockstep)")
    print("same = simvis with vehicle_mix None (traffic identical to bare); mix = simvis defaults")
    print(
        f"{'env':<24} {'steps':>5} {'bare':>8} {'same':>8} {'ratio':>6} {'paired':>6} {'mix':>8} {'ratio':>6} "
        f"{'paired':>6} {'vis':>6} {'target':>7}"
    )
    for r in rows:
        tgt = f"<={1 + r['target_overhead']:.2f}" if r["target_overhead"] is not None else "-"
        print(
            f"{r['id']:<24} {r['steps']['bare']:>5} {r['bare_ms']:>8.2f} {r['same_traffic_ms']:>8.2f} "
            f"{r['ratio_same_traffic']:>6.3f} {r['paired_ratio_same_traffic']:>6.3f} {r['mix_ms']:>8.2f} "
            f"{r['ratio_mix']:>6.3f} {r['paired_ratio_mix']:>6.3f} {r['vis_ms']:>6.2f} {tgt:>7}"
        )
    result = {
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count()},
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "step": rows,
    }
    if args.occlusion_steps > 0:
        occ = occlusion_share(args.occlusion_steps)
        result["occlusion"] = occ
        print(
            f"\nocclusion, {occ['env']}, {occ['steps']} steps ({occ['episodes']} episodes, IDLE ego): "
            f"{occ['vehicles_seen']} vehicle observations within {occ['radius_m']:.0f} m"
        )
        print(f"  visibility < {occ['threshold']}: {100 * occ['share_below_threshold']:.1f} %   "
              f"< 0.5: {100 * occ['share_below_0.5']:.1f} %   fully visible: {100 * occ['share_fully_visible']:.1f} %")
        for c, d in occ["per_class"].items():
            print(f"  {c:<11} n={d['n']:>5}  visibility < {occ['threshold']}: {100 * d['share_below']:.1f} %")
    write_json_atomic(args.out, result)
    print(f"\nwrote {args.out}")
    return result


if __name__ == "__main__":
    main()
