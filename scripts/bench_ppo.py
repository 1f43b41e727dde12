#!/usr/bin/env python
"""PPO throughput on this machine: env-worker start-up (spawn vs forkserver) and training env steps/s.

    python scripts/bench_ppo.py [--steps 1024] [--envs simvis/intersection-fast-v0,simvis/highway-fast-v0]

Start-up: building 2 env workers and their first reset; "again" = a second start in the same process (the
forkserver is then already up). Training steps/s are wall clock over rollouts + PPO updates (no evaluation), one torch thread, the PPOConfig
defaults otherwise. Prints a table and writes results/ppo/bench_ppo.json (medians of --repeats, with the load).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.ppo import PPOConfig, PPORun, make_vec_env  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402


def startup_s(cfg: PPOConfig, start_method: str) -> float:
    t = time.perf_counter()
    vec = make_vec_env(cfg, start_method=start_method)
    vec.reset()
    dt = time.perf_counter() - t
    vec.close()
    return dt


def train_rate(cfg: PPOConfig) -> dict:
    with tempfile.TemporaryDirectory() as d:
        run = PPORun.train(cfg, d, progress=False)
        s = run.last_session
    return {"steps_per_s": s["steps_per_s"], "rollout_steps_per_s": s["rollout_steps_per_s"],
            "startup_s": s["startup_s"]}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", default="simvis/intersection-fast-v0,simvis/highway-fast-v0")
    ap.add_argument("--steps", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--startup-only", action="store_true", help="only the worker start-up rows")
    ap.add_argument("--out", type=Path, default=Path("results/ppo/bench_ppo.json"))
    a = ap.parse_args(argv)
    rows = []
    load0 = os.getloadavg()[0]
    for env_id in [e for e in a.envs.split(",") if e]:
        two = PPOConfig(env_id=env_id, perception="calibrated", n_envs=2, vec_backend="subproc", steps=a.steps,
                        eval_every=0)
        for method in ("spawn", "forkserver", "fork"):
            # first start in this process, then a second one (what the next run of a grid in one process pays)
            times = [(startup_s(two, method), startup_s(two, method)) for _ in range(a.repeats)]
            for k, label in enumerate(("first", "again")):
                rows.append({"env": env_id, "what": f"start 2 workers ({method}, {label})",
                             "value": statistics.median(t[k] for t in times), "unit": "s"})
        for n_envs, backend in () if a.startup_only else ((1, "dummy"), (2, "dummy"), (2, "subproc")):
            cfg = two.replace(n_envs=n_envs, vec_backend=backend)
            rates = [train_rate(cfg) for _ in range(a.repeats)]
            for key in ("steps_per_s", "rollout_steps_per_s"):
                rows.append({"env": env_id, "what": f"train {key} n_envs={n_envs} {backend}",
                             "value": statistics.median(r[key] for r in rates), "unit": "steps/s"})
    out = {"rows": rows, "steps": None if a.startup_only else a.steps, "repeats": a.repeats, "cpu_count": os.cpu_count(),
           "loadavg_1m_start": load0, "loadavg_1m_end": os.getloadavg()[0]}
    print(f"{'env':28s} {'measure':48s} {'median':>9s}")
    for r in rows:
        print(f"{r['env']:28s} {r['what']:48s} {r['value']:9.2f} {r['unit']}")
    print(f"load average (1 min): {load0:.2f} at start, {out['loadavg_1m_end']:.2f} at end, {os.cpu_count()} cores")
    write_json_atomic(a.out, out)
    return out


if __name__ == "__main__":  # the guard matters: spawn / forkserver workers re-import this module
    main()
