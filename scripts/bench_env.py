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
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402

import envs  # noqa: E402
from envs.core import INTERSECTION_IDM  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402

TARGETS = {"simvis/highway-fast-v0": 0.10, "simvis/highway-v0": 0.05}
IDLE = 1


def bench_step(env_id: str, episodes: int, steps: int, seed: int) -> dict:
    """Step the three envs in lockstep (same action, one after the other at every step), so that the load of a
    shared machine hits them alike; per-step ratios pair a simvis step with the bare step taken right after it."""
    bare_id = envs.BARE_IDS[env_id]
    saved = {k: IDMVehicle.__dict__[k] for k in INTERSECTION_IDM}
    try:
        runs = {
            "same": gym.make(env_id, config={"vehicle_mix": None}),
            "mix": gym.make(env_id),
            "bare": gym.make(bare_id),  # bare highway-env: its own defaults = the same highway-env config
        }
        rng = np.random.default_rng(seed)
        times: dict[str, list] = {k: [] for k in runs}
        pairs: dict[str, list] = {"same": [], "mix": []}
        t_vis: list = []
        for ep in range(episodes):
            alive = dict.fromkeys(runs, True)
            for env in runs.values():
                env.reset(seed=seed + ep)
            for a in rng.integers(0, 5, size=steps):
                now = {}
                for k, env in runs.items():
                    if not alive[k]:
                        continue
                    t0 = time.perf_counter()
                    _, _, term, trunc, _ = env.step(int(a) % env.action_space.n)
                    now[k] = time.perf_counter() - t0
                    times[k].append(now[k])
                    alive[k] = not (term or trunc)
                    if k == "mix":  # drop the cached state and time one recomputation, outside the timed step
                        u = env.unwrapped
                        u.simvis_refresh()
                        t0 = time.perf_counter()
                        u.simvis_state()
                        t_vis.append(time.perf_counter() - t0)
                for k in pairs:
                    if k in now and "bare" in now:
                        pairs[k].append(now[k] / now["bare"])
                if not any(alive.values()):
                    break
    finally:
        for k, v in saved.items():  # bare intersection-v0 rewrites IDMVehicle's class attributes
            setattr(IDMVehicle, k, v)
    med = {k: float(np.median(v)) for k, v in times.items()}
    return {
        "id": env_id,
        "bare_id": bare_id,
        "steps": {k: len(v) for k, v in times.items()},
        "same_traffic_ms": 1e3 * med["same"],
        "mix_ms": 1e3 * med["mix"],
        "bare_ms": 1e3 * med["bare"],
        "vis_ms": 1e3 * float(np.median(t_vis)),
        "ratio_same_traffic": med["same"] / med["bare"],
        "ratio_mix": med["mix"] / med["bare"],
        "paired_ratio_same_traffic": float(np.median(pairs["same"])),
        "paired_ratio_mix": float(np.median(pairs["mix"])),
        "vis_share_of_bare_step": float(np.median(t_vis)) / med["bare"],
        "target_overhead": TARGETS.get(env_id),
    }


def occlusion_share(steps: int, radius: float = 100.0, threshold: float = 0.1) -> dict:
    env = gym.make("simvis/highway-v0")
    vis, cls = [], []
    seed, done = 0, 0
    while done < steps:
        env.reset(seed=seed)
        for _ in range(steps - done):
            _, _, term, trunc, info = env.step(IDLE)
            done += 1
            v = info["vehicles"]
            near = v["distance"] <= radius
            vis += v["visibility"][near].tolist()
            cls += list(v["class"][near])
            if term or trunc:
                break
        seed += 1
    vis_a, cls_a = np.array(vis), np.array(cls)
    per_class = {
        c: {"n": int((cls_a == c).sum()), "share_below": float((vis_a[cls_a == c] < threshold).mean())}
        for c in sorted(set(cls))
    }
    return {
        "env": "simvis/highway-v0 (defaults)",
        "policy": "IDLE",
        "steps": done,
        "episodes": seed,
        "radius_m": radius,
        "threshold": threshold,
        "vehicles_seen": len(vis),
        "share_below_threshold": float((vis_a < threshold).mean()),
        "share_below_0.5": float((vis_a < 0.5).mean()),
        "share_fully_visible": float((vis_a >= 1.0 - 1e-12).mean()),
        "mean_visibility": float(vis_a.mean()),
        "per_class": per_class,
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ids", nargs="+", default=list(envs.ENV_IDS), choices=list(envs.ENV_IDS))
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
