"""Benchmarks of the simvis envs: step time against bare highway-env, ``fast_traffic`` on against off, and how much
occlusion a scene has.

``scripts/bench_env.py`` is the front-end (it prints the tables and writes ``results/bench_env.json``).
"""

from __future__ import annotations

import time
from contextlib import contextmanager

import gymnasium as gym
import numpy as np
from highway_env.vehicle.behavior import IDMVehicle

from . import BARE_IDS
from .core import INTERSECTION_IDM

TARGETS = {"simvis/highway-fast-v0": 0.10, "simvis/highway-v0": 0.05}

#: Issue 26's targets: median step time with ``fast_traffic`` on over off (same run), at most.
FAST_TRAFFIC_TARGETS = {
    "simvis/intersection-v0": 0.3,
    "simvis/intersection-fast-v0": 0.3,
    "simvis/left-turn-v0": 0.3,
    "simvis/cutout-v0": 0.4,
    "simvis/occluded-merge-v0": 0.4,
    "simvis/highway-fast-v0": 0.4,
    "simvis/merge-v0": 0.4,
}
IDLE = 1


@contextmanager
def restored_idm_class_attributes():
    """Bare ``intersection-v0`` rewrites ``IDMVehicle``'s class attributes for the process: put them back after."""
    saved = {k: IDMVehicle.__dict__[k] for k in INTERSECTION_IDM}
    try:
        yield
    finally:
        for k, v in saved.items():
            setattr(IDMVehicle, k, v)


def lockstep_step_times(runs: dict, episodes: int, steps: int, seed: int, after_step=None):
    """Step the envs of ``runs`` in lockstep: the same reset seeds and random actions, one env after the other at
    every step, so that the load of a shared machine hits them alike. Yields, per step, ``{name: seconds}`` of the
    envs still running; ``after_step(name, env)`` runs outside the timed call."""
    rng = np.random.default_rng(seed)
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
                alive[k] = not (term or trunc)
                if after_step is not None:
                    after_step(k, env)
            yield now
            if not any(alive.values()):
                break


def bench_step(env_id: str, episodes: int, steps: int, seed: int) -> dict:
    """Step the three envs in lockstep (:func:`lockstep_step_times`); per-step ratios pair a simvis step with the
    bare step taken right after it."""
    bare_id = BARE_IDS[env_id]
    t_vis: list = []

    def time_state(k: str, env) -> None:
        if k == "mix":  # drop the cached state and time one recomputation, outside the timed step
            u = env.unwrapped
            u.simvis_refresh()
            t0 = time.perf_counter()
            u.simvis_state()
            t_vis.append(time.perf_counter() - t0)

    with restored_idm_class_attributes():
        runs = {
            "same": gym.make(env_id, config={"vehicle_mix": None}),
            "mix": gym.make(env_id),
            "bare": gym.make(bare_id),  # bare highway-env: its own defaults = the same highway-env config
        }
        times: dict[str, list] = {k: [] for k in runs}
        pairs: dict[str, list] = {"same": [], "mix": []}
        for now in lockstep_step_times(runs, episodes, steps, seed, time_state):
            for k, t in now.items():
                times[k].append(t)
            for k in pairs:
                if k in now and "bare" in now:
                    pairs[k].append(now[k] / now["bare"])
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




def bench_fast_traffic(env_id: str, episodes: int, steps: int, seed: int) -> dict:
    """Median ``env.step`` wall time with ``fast_traffic`` off (highway-env's own traffic code), on, and of bare
    highway-env where ``env_id`` wraps one: stepped in lockstep (same seeds, same actions, one after the other at
    every step), so a loaded machine hits them alike. Road visibility is left at its default (off).

    ``paired_ratio`` is the median over steps of on / off for the same step (both still running).
    """
    bare_id = BARE_IDS.get(env_id)
    with restored_idm_class_attributes():
        runs = {"off": gym.make(env_id, config={"fast_traffic": False}), "on": gym.make(env_id)}
        if bare_id is not None:
            runs["bare"] = gym.make(bare_id)
        times: dict[str, list] = {k: [] for k in runs}
        pairs: list = []
        for now in lockstep_step_times(runs, episodes, steps, seed):
            for k, t in now.items():
                times[k].append(t)
            if "on" in now and "off" in now:
                pairs.append(now["on"] / now["off"])
    med = {k: 1e3 * float(np.median(v)) for k, v in times.items()}
    target = FAST_TRAFFIC_TARGETS.get(env_id)
    ratio = med["on"] / med["off"]
    return {
        "id": env_id,
        "bare_id": bare_id,
        "steps": {k: len(v) for k, v in times.items()},
        "off_ms": med["off"],
        "on_ms": med["on"],
        "bare_ms": med.get("bare"),
        "ratio": ratio,
        "paired_ratio": float(np.median(pairs)),
        "on_over_bare": med["on"] / med["bare"] if "bare" in med else None,
        "target": target,
        "met": None if target is None else bool(ratio <= target),
    }
