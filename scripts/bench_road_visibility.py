"""Benchmark of road visibility's per-step overhead (issue 25: at most 3 ms per env step at the defaults).

For ``simvis/intersection-fast-v0`` and ``simvis/cutout-v0`` at their defaults (``occluded`` perception; probes of
the smallest spawnable class every 5 m; ``shadow="3d"``, and ``"2d"`` for comparison): episodes of an IDLE ego,
and at every step the first ``env.unwrapped.road_visibility()`` of that step, which is what the
``road_visibility`` key adds to a step (the scene, true visibility and perception are computed anyway), timed in
wall-clock and this thread's CPU time (its minimum too: on a loaded machine the least-disturbed step); then the observation option's rows on top
(``envs.observation.road_visibility_rows``). Medians over all steps, with the machine load (``os.getloadavg``).

Prints a table and writes ``results/bench_road_visibility.json`` (atomically; refuses to replace a non-empty file
without ``--overwrite``).

    nice -n 10 python scripts/bench_road_visibility.py [--episodes 3] [--steps 20] [--overwrite]

``--lidar-agreement``: instead, issue 25 item 5's comparison at the junction under ``perception="detector"``: at
every step of ``--episodes`` IDLE episodes (up to ``--steps`` steps each), the lidar map (``shadow="lidar"``) and
the box map (``shadow="3d"``, the detector's perceived boxes) of the same state, and the share of probes on which
they agree (hidden or not), over all probes and over the probes in range that neither marks occupied
(``envs.lidar_road_visibility.map_agreement``); writes ``results/road_visibility_lidar_agreement.json``.

``--lidar-cost``: instead, the per-step cost of the lidar map under ``perception="detector"`` on ``--ids``: at every
step of IDLE episodes, the step's first ``env_road_visibility(env, "lidar")`` (its noise-free scan and the probes'
ray counts) and, for scale, the box map's (``"3d"``) of the same state, wall clock and this thread's CPU time,
medians over all steps; writes ``results/road_visibility_lidar_cost.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402, F401  (registers the ids)
from envs.observation import road_visibility_rows  # noqa: E402
from simvis.benchmark import machine_info, markdown_table, timed  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, int_at_least  # noqa: E402

IDS = ("simvis/intersection-fast-v0", "simvis/cutout-v0")
TARGET_MS = 3.0
#: The IDLE meta-action of both ids' action spaces.
IDLE = 1


def _load() -> float | None:
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return None


def bench_id(env_id: str, shadow: str, episodes: int, steps: int, seed: int) -> dict:
    """Per-step road-visibility cost on one id: medians over every step of ``episodes`` IDLE episodes."""
    env = gym.make(env_id, config={"shadow": shadow})
    u = env.unwrapped
    load_before = _load()
    wall, cpu, obs_wall, probes, lanes, hidden = [], [], [], [], [], []
    u.road_visibility()  # warm-up (numba's cache, the lane probes)
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        for _ in range(steps):
            u.simvis_state()  # computed by every step anyway: not part of the overhead
            w, c, rv = timed(u.road_visibility, 1)  # the step's first call computes it
            wall.append(w)
            cpu.append(c)
            obs_wall.append(timed(lambda: road_visibility_rows(u, int(u.config["road_visibility_lanes"])), 1)[0])
            probes.append(sum(len(lv.s) for lv in rv.lanes))
            lanes.append(len(rv.lanes))
            hidden.append(sum(int(lv.hidden.sum()) for lv in rv.lanes) / max(probes[-1], 1))
            _, _, terminated, truncated, _ = env.step(IDLE)
            if terminated or truncated:
                break
    env.close()
    return {
        "id": env_id, "shadow": shadow, "steps": len(wall), "probes": int(np.median(probes)),
        "lanes": int(np.median(lanes)), "hidden_share": float(np.mean(hidden)),
        "ms": 1e3 * float(np.median(wall)), "cpu_ms": 1e3 * float(np.median(cpu)),
        "cpu_min_ms": 1e3 * float(np.min(cpu)),
        "p90_ms": 1e3 * float(np.percentile(wall, 90)), "obs_ms": 1e3 * float(np.median(obs_wall)),
        "load_before": load_before, "load_after": _load(),
    }


COLUMNS = [
    ("id", "env", "{}"), ("shadow", "shadow", "{}"), ("steps", "steps", "{:d}"), ("probes", "probes", "{:d}"),
    ("lanes", "lanes", "{:d}"), ("hidden_share", "hidden", "{:.2f}"), ("ms", "road_visibility ms", "{:.2f}"),
    ("cpu_ms", "(cpu)", "{:.2f}"), ("cpu_min_ms", "cpu min", "{:.2f}"), ("p90_ms", "p90 ms", "{:.2f}"), ("obs_ms", "+ observation ms", "{:.2f}"),
    ("load_before", "load", "{:.2f}"), ("load_after", "load after", "{:.2f}"),
]


def lidar_agreement(env_id: str, episodes: int, steps: int, seed: int) -> dict:
    """Issue 25 item 5: the lidar map against the box map at every step of IDLE episodes under the detector."""
    from envs.lidar_road_visibility import map_agreement
    from envs.road_visibility import env_road_visibility

    env = gym.make(env_id, config={"perception": "detector"})
    u = env.unwrapped
    load_before, per_step = _load(), []
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        for step in range(steps):
            row = map_agreement(env_road_visibility(u, "lidar"), env_road_visibility(u, "3d"))
            per_step.append({"episode_seed": seed + ep, "step": step, **row})
            _, _, terminated, truncated, _ = env.step(IDLE)
            if terminated or truncated:
                break
    env.close()
    tot = {k: sum(r[k] for r in per_step) for k in ("probes", "agree", "scored", "agree_scored", "hidden_a",
                                                     "hidden_b")}
    return {
        "id": env_id, "perception": "detector", "episodes": episodes, "steps": len(per_step),
        "probes": tot["probes"], "agreement": tot["agree"] / max(tot["probes"], 1),
        "scored_probes": tot["scored"], "agreement_scored": tot["agree_scored"] / max(tot["scored"], 1),
        "hidden_lidar": tot["hidden_a"] / max(tot["probes"], 1), "hidden_boxes": tot["hidden_b"] / max(tot["probes"], 1),
        "step_agreement_min": min(r["agree"] / max(r["probes"], 1) for r in per_step),
        "load_before": load_before, "load_after": _load(), "per_step": per_step,
    }


AGREEMENT_COLUMNS = [
    ("id", "env", "{}"), ("episodes", "episodes", "{:d}"), ("steps", "steps (N)", "{:d}"), ("probes", "probes", "{:d}"),
    ("agreement", "agree", "{:.3f}"), ("scored_probes", "in range, unoccupied", "{:d}"),
    ("agreement_scored", "agree there", "{:.3f}"), ("hidden_lidar", "hidden (lidar)", "{:.3f}"),
    ("hidden_boxes", "hidden (boxes)", "{:.3f}"), ("step_agreement_min", "worst step", "{:.3f}"),
    ("load_before", "load", "{:.2f}"),
]


def lidar_cost(env_id: str, episodes: int, steps: int, seed: int) -> dict:
    """Per-step cost of the lidar map (``shadow="lidar"``) and of the box map under the detector on one id."""
    from envs.road_visibility import env_road_visibility

    env = gym.make(env_id, config={"perception": "detector"})
    u = env.unwrapped
    env.reset(seed=seed)
    env_road_visibility(u, "lidar")  # warm-up (numba's cache, the lane probes)
    load_before = _load()
    times: dict[str, list] = {"lidar": [], "lidar_cpu": [], "boxes": [], "boxes_cpu": []}
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        for _ in range(steps):
            u.simvis_state()  # computed by every step anyway (the detector's scan among it): not part of the cost
            for shadow, key in (("lidar", "lidar"), ("3d", "boxes")):
                w, c, _ = timed(lambda shadow=shadow: env_road_visibility(u, shadow), 1)
                times[key].append(w)
                times[f"{key}_cpu"].append(c)
            _, _, terminated, truncated, _ = env.step(IDLE)
            if terminated or truncated:
                break
    env.close()
    row = {"id": env_id, "perception": "detector", "steps": len(times["lidar"])}
    row.update({f"{k}_ms": 1e3 * float(np.median(v)) for k, v in times.items()})
    row.update({"load_before": load_before, "load_after": _load()})
    return row


LIDAR_COST_COLUMNS = [
    ("id", "env", "{}"), ("steps", "steps", "{:d}"), ("lidar_ms", "lidar map ms", "{:.2f}"),
    ("lidar_cpu_ms", "(cpu)", "{:.2f}"), ("boxes_ms", "box map ms", "{:.2f}"), ("boxes_cpu_ms", "(cpu)", "{:.2f}"),
    ("load_before", "load", "{:.2f}"), ("load_after", "load after", "{:.2f}"),
]


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--ids", nargs="+", default=list(IDS), help="simvis env ids")
    ap.add_argument("--episodes", type=int_at_least(1, "--episodes"), default=3, help="episodes per id")
    ap.add_argument("--steps", type=int_at_least(1, "--steps"), default=20, help="max steps per episode")
    ap.add_argument("--seed", type=int, default=0, help="first episode seed")
    ap.add_argument("--out", type=Path, default=Path("results/bench_road_visibility.json"), help="the JSON written")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing non-empty --out")
    ap.add_argument("--lidar-agreement", action="store_true",
                    help="the lidar map against the box map under the detector (--ids' first id; default --out "
                         "results/road_visibility_lidar_agreement.json)")
    ap.add_argument("--lidar-cost", action="store_true",
                    help="the lidar map's per-step cost under the detector (default --out "
                         "results/road_visibility_lidar_cost.json)")
    args = ap.parse_args(argv)
    if args.lidar_agreement and args.lidar_cost:
        ap.error("--lidar-agreement and --lidar-cost: pick one")
    if args.lidar_agreement and args.out == Path("results/bench_road_visibility.json"):
        args.out = Path("results/road_visibility_lidar_agreement.json")
    if args.lidar_cost and args.out == Path("results/bench_road_visibility.json"):
        args.out = Path("results/road_visibility_lidar_cost.json")
    if args.out.exists() and args.out.stat().st_size > 0 and not args.overwrite:
        sys.exit(f"{args.out}: exists and is not empty (pass --overwrite to replace it)")
    if args.lidar_agreement:
        row = lidar_agreement(args.ids[0], args.episodes, args.steps, args.seed)
        print(markdown_table([row], AGREEMENT_COLUMNS), flush=True)
        result = {"benchmark": "road_visibility_lidar_agreement",
                  "what": "share of probes on which the lidar map (shadow='lidar') and the box map (shadow='3d', "
                          "the detector's perceived boxes) agree on hidden, at every step (N = steps) of IDLE "
                          "episodes under perception='detector'",
                  "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
                  "machine": machine_info(), "rows": [row]}
        write_json_atomic(args.out, result)
        print(f"wrote {args.out}")
        return result
    if args.lidar_cost:
        rows = []
        for env_id in args.ids:
            rows.append(lidar_cost(env_id, args.episodes, args.steps, args.seed))
            print(markdown_table(rows[-1:], LIDAR_COST_COLUMNS, header=len(rows) == 1), flush=True)
        result = {"benchmark": "road_visibility_lidar_cost",
                  "timing": "median over every step of the step's first env_road_visibility(env, shadow) "
                            "(uncached; the state, the detector's own scan among it, computed before), wall clock "
                            "and this thread's CPU time",
                  "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
                  "machine": machine_info(), "rows": rows}
        write_json_atomic(args.out, result)
        print(f"wrote {args.out}")
        return result

    rows = []
    for env_id in args.ids:
        for shadow in ("3d", "2d"):
            rows.append(bench_id(env_id, shadow, args.episodes, args.steps, args.seed))
            print(markdown_table(rows[-1:], COLUMNS, header=len(rows) == 1), flush=True)
    defaults = [r for r in rows if r["shadow"] == "3d"]
    met = all(r["ms"] <= TARGET_MS for r in defaults)
    met_cpu = all(r["cpu_ms"] <= TARGET_MS for r in defaults)
    measured = ", ".join(f"{r['id']} {r['ms']:.2f} ms wall, {r['cpu_ms']:.2f} ms cpu" for r in defaults)
    print(f"target: <= {TARGET_MS} ms per step at the defaults (shadow 3d): wall {'met' if met else 'NOT met'}, "
          f"cpu {'met' if met_cpu else 'NOT met'} ({measured}; load {_load():.1f})")
    result = {
        "benchmark": "road_visibility",
        "timing": "median over every step of the step's first env.unwrapped.road_visibility() (uncached), wall "
                  "clock and this thread's CPU time; obs_ms: envs.observation.road_visibility_rows on top",
        "target_ms": TARGET_MS,
        "target_met": met,
        "target_met_cpu": met_cpu,
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "machine": machine_info(),
        "rows": rows,
    }
    write_json_atomic(args.out, result)
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
