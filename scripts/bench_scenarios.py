"""Benchmark of the occlusion scenarios: IDM+MOBIL under oracle and occluded perception, seeded episodes.

Reports per scenario and perception the collision rate (Wilson 95 % interval), the share of episodes whose
collision partner was hidden at the last policy step from which braking at 6 m/s^2 would still have avoided it
(``agents.metrics.last_avoidable_decision``), and the CPU seconds per episode; checks the bar of issue 9 (occluded:
hidden-hazard share >= 25 %, collision rate >= 2 x oracle's, <= 1.5 s CPU per episode). Prints a table and writes
``results/scenarios.json`` atomically. Finished arms are cached under ``runs/bench_scenarios`` (resumable).

    python scripts/bench_scenarios.py [--episodes 200] [--scenarios simvis/cutout-v0 ...] [--out results/scenarios.json]

Runs at ``nice 10`` (the machine is shared); the logic lives in ``agents.scenario_bench``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from agents import scenario_bench as sb  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, check_outputs_or_exit, run_main  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    ap.add_argument("--episodes", type=int, default=200, help="seeded episodes per arm (default 200)")
    ap.add_argument("--scenarios", nargs="+", default=list(sb.SCENARIOS), help="simvis ids to measure")
    ap.add_argument("--seed-base", type=int, default=sb.SEED_BASE, help="episode seeds are seed-base + i")
    ap.add_argument("--out", default="results/scenarios.json", help="JSON written atomically")
    ap.add_argument("--cache", default="runs/bench_scenarios", help="per-arm cache dir ('' = none)")
    ap.add_argument("--no-nice", action="store_true", help="do not lower the process priority to nice 10")
    args = ap.parse_args(argv)
    check_outputs_or_exit(ap, files=[args.out], dirs=[args.cache])  # before any work: a bad output is one line
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    unknown = [s for s in args.scenarios if s not in sb.SCENARIOS]
    if unknown:
        ap.error(f"unknown scenario id(s) {unknown}; known: {list(sb.SCENARIOS)}")
    if not args.no_nice:
        os.nice(10)
    t0 = time.perf_counter()
    load_before = os.getloadavg()
    res = sb.run(args.scenarios, sb.PERCEPTIONS, args.episodes, args.seed_base, args.cache or None)
    res["meta"] = {
        "planner": "idm-mobil", "perceptions": list(sb.PERCEPTIONS), "episodes_per_arm": args.episodes,
        "seed_base": args.seed_base, "avoidance_deceleration": 6.0,
        "bar": {"hidden_share": sb.BAR_HIDDEN_SHARE, "rate_ratio": sb.BAR_RATE_RATIO, "cpu_s": sb.BAR_CPU_S},
        "wall_s": time.perf_counter() - t0, "loadavg_start": list(load_before), **sb.machine(),
        "python": platform.python_version(), "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    write_json_atomic(args.out, res)
    print(sb.table(res))
    print(f"\nwrote {args.out}; load average {res['meta']['loadavg']} (start {list(load_before)})")
    return res


if __name__ == "__main__":
    run_main(main, "bench_scenarios.py")  # a bad value or Ctrl-C: one line, not a traceback
