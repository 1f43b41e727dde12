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

3. Fast traffic (issue 26). For every simvis id: the median ``env.step`` with ``fast_traffic`` on against off
   (highway-env's own traffic code, same scenario), and bare highway-env for the ids that wrap one, stepped in
   lockstep (same seeds and actions). Targets: on / off <= 0.3 at the junctions (intersection, intersection-fast,
   left turn), <= 0.4 for cut-out, occluded merge, highway-fast and merge.

Prints tables and writes ``results/bench_env.json`` (atomically, with the 1-minute load average at start and
end). A non-empty output is refused without ``--overwrite``; with it, the sections not run this time
(``--sections``) are kept from the existing file.

    nice -n 10 python scripts/bench_env.py [--episodes 2] [--steps 15] [--occlusion-steps 200] [--ids ...]
        [--sections step occlusion fast_traffic] [--fast-episodes 3] [--fast-steps 20] [--overwrite]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import envs  # noqa: E402
from envs.bench import bench_fast_traffic, bench_step, occlusion_share  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, check_outputs_or_exit, int_at_least  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--ids", nargs="+", default=list(envs.BARE_IDS), choices=list(envs.BARE_IDS),
                    help="simvis ids that wrap a bare highway-env id")
    ap.add_argument("--episodes", type=int_at_least(1, "--episodes"), default=2, help="episodes per id (step section)")
    ap.add_argument("--steps", type=int_at_least(1, "--steps"), default=15, help="max steps per episode")
    ap.add_argument("--occlusion-steps", type=int_at_least(0, "--occlusion-steps"), default=200,
                    help="0 skips the occlusion share")
    ap.add_argument("--seed", type=int, default=0, help="first episode seed")
    ap.add_argument("--sections", nargs="+", default=list(SECTIONS), choices=list(SECTIONS), help="sections to run")
    ap.add_argument("--fast-ids", nargs="+", default=list(envs.ENV_IDS), choices=list(envs.ENV_IDS),
                    help="ids of the fast-traffic section")
    ap.add_argument("--fast-episodes", type=int_at_least(1, "--fast-episodes"), default=3,
                    help="episodes per id (fast-traffic section)")
    ap.add_argument("--fast-steps", type=int_at_least(1, "--fast-steps"), default=20, help="max steps per episode (fast-traffic section)")
    ap.add_argument("--out", type=Path, default=Path("results/bench_env.json"), help="the JSON written")
    ap.add_argument("--overwrite", action="store_true", help="replace a non-empty --out (sections not run are kept)")
    args = ap.parse_args(argv)
    check_outputs_or_exit(ap, files=[args.out])  # before any work: a bad output is one line
    previous = {}
    if args.out.exists() and args.out.stat().st_size > 0:
        if not args.overwrite:
            sys.exit(f"{args.out}: exists and is not empty (pass --overwrite to replace it)")
        previous = json.loads(args.out.read_text())
    load_start = os.getloadavg()[0]
    result = {
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count()},
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
    }
    for section, key in SECTIONS.items():
        if section not in args.sections and key in previous:
            result[key] = previous[key]
    if "step" in args.sections:
        result["step"] = step_section(args)
    if "occlusion" in args.sections and args.occlusion_steps > 0:
        result["occlusion"] = occlusion_section(args.occlusion_steps)
    if "fast_traffic" in args.sections:
        result["fast_traffic"] = fast_traffic_section(args)
    result["loadavg_1m"] = {"start": load_start, "end": os.getloadavg()[0]}
    print(f"\nload average (1 min): {load_start:.2f} at start, {result['loadavg_1m']['end']:.2f} at end, "
          f"{os.cpu_count()} cores")
    write_json_atomic(args.out, result)
    print(f"wrote {args.out}")
    return result


#: --sections name -> key of the JSON output.
SECTIONS = {"step": "step", "occlusion": "occlusion", "fast_traffic": "fast_traffic"}


def fast_traffic_section(args) -> list[dict]:
    # the bare intersection rewrites IDMVehicle class attributes (restored after each row); last anyway
    ids = sorted(args.fast_ids, key=lambda i: i == "simvis/intersection-v0")
    rows = []
    print("\nfast traffic: median env.step in ms, key on vs off (highway-env's own code) in lockstep; "
          "paired = median of per-step on/off")
    print(f"{'env':<28} {'steps':>5} {'off':>8} {'on':>8} {'bare':>8} {'on/off':>7} {'paired':>7} {'on/bare':>7} "
          f"{'target':>7} {'met':>4}")
    for i in ids:
        r = bench_fast_traffic(i, args.fast_episodes, args.fast_steps, args.seed)
        rows.append(r)
        bare = f"{r['bare_ms']:>8.2f}" if r["bare_ms"] is not None else f"{'-':>8}"
        ob = f"{r['on_over_bare']:>7.3f}" if r["on_over_bare"] is not None else f"{'-':>7}"
        tgt = f"<={r['target']:.1f}" if r["target"] is not None else "-"
        met = "-" if r["met"] is None else ("yes" if r["met"] else "NO")
        print(f"{r['id']:<28} {r['steps']['on']:>5} {r['off_ms']:>8.2f} {r['on_ms']:>8.2f} {bare} "
              f"{r['ratio']:>7.3f} {r['paired_ratio']:>7.3f} {ob} {tgt:>7} {met:>4}", flush=True)
    return rows


def step_section(args) -> list[dict]:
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
    return rows


def occlusion_section(steps: int) -> dict:
    occ = occlusion_share(steps)
    print(
        f"\nocclusion, {occ['env']}, {occ['steps']} steps ({occ['episodes']} episodes, IDLE ego): "
        f"{occ['vehicles_seen']} vehicle observations within {occ['radius_m']:.0f} m"
    )
    print(f"  visibility < {occ['threshold']}: {100 * occ['share_below_threshold']:.1f} %   "
          f"< 0.5: {100 * occ['share_below_0.5']:.1f} %   fully visible: {100 * occ['share_fully_visible']:.1f} %")
    for c, d in occ["per_class"].items():
        print(f"  {c:<11} n={d['n']:>5}  visibility < {occ['threshold']}: {100 * d['share_below']:.1f} %")
    return occ


if __name__ == "__main__":
    main()
