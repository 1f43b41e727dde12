#!/usr/bin/env python
"""PPO throughput on this machine: env-worker start-up (spawn vs forkserver) and training env steps/s.

    python scripts/bench_ppo.py [--steps 1024] [--envs simvis/intersection-fast-v0,simvis/highway-fast-v0]

Start-up: building 2 env workers and their first reset; "again" = a second start in the same process (the
forkserver is then already up). Training steps/s are wall clock over rollouts + PPO updates (no evaluation), one torch thread, the PPOConfig
defaults otherwise. Prints a table and writes results/ppo/bench_ppo.json (medians of --repeats, with the load).

``--fast-traffic-compare`` (issue 26): only training steps/s with one in-process env, env key ``fast_traffic`` off
then on, alternating over --repeats; written to results/bench_ppo_fast_traffic.json by default. A non-empty
output is refused without ``--overwrite``.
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
from simvis.outputs import HelpFormatter, int_at_least  # noqa: E402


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
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--envs", default="simvis/intersection-fast-v0,simvis/highway-fast-v0",
                    help="simvis env ids, comma-separated")
    ap.add_argument("--steps", type=int_at_least(1, "--steps"), default=1024, help="training steps per timed run")
    ap.add_argument("--repeats", type=int_at_least(1, "--repeats"), default=1, help="timed runs per row (median taken)")
    ap.add_argument("--startup-only", action="store_true", help="only the worker start-up rows")
    ap.add_argument("--fast-traffic-compare", action="store_true",
                    help="training steps/s with fast_traffic off and on (one in-process env)")
    ap.add_argument("--out", type=Path, default=None,
                    help="default results/ppo/bench_ppo.json (results/bench_ppo_fast_traffic.json with "
                         "--fast-traffic-compare)")
    ap.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    a = ap.parse_args(argv)
    if a.out is None:
        a.out = Path("results/bench_ppo_fast_traffic.json" if a.fast_traffic_compare else "results/ppo/bench_ppo.json")
    if a.fast_traffic_compare:
        if a.out.exists() and a.out.stat().st_size > 0 and not a.overwrite:
            sys.exit(f"{a.out}: exists and is not empty (pass --overwrite to replace it)")
        return fast_traffic_compare(a)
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


def fast_traffic_compare(a) -> dict:
    """PPO training steps/s with the env's ``fast_traffic`` off and on, alternating (same load for both)."""
    rows = []
    load0 = os.getloadavg()[0]
    for env_id in [e for e in a.envs.split(",") if e]:
        rates: dict[bool, list] = {False: [], True: []}
        for _ in range(a.repeats):
            for fast in (False, True):
                cfg = PPOConfig(env_id=env_id, perception="calibrated", n_envs=1, vec_backend="dummy", steps=a.steps,
                                eval_every=0, env_extra={"fast_traffic": fast})
                rates[fast].append(train_rate(cfg))
        row = {"env": env_id}
        for fast in (False, True):
            for key in ("steps_per_s", "rollout_steps_per_s"):
                row[f"{key}_{'on' if fast else 'off'}"] = statistics.median(r[key] for r in rates[fast])
        row["speedup"] = row["steps_per_s_on"] / row["steps_per_s_off"]
        rows.append(row)
    out = {"rows": rows, "steps": a.steps, "repeats": a.repeats, "cpu_count": os.cpu_count(),
           "loadavg_1m_start": load0, "loadavg_1m_end": os.getloadavg()[0]}
    print(f"{'env':28s} {'train steps/s off':>18s} {'on':>8s} {'speed-up':>9s} {'rollout off':>12s} {'on':>8s}")
    for r in rows:
        print(f"{r['env']:28s} {r['steps_per_s_off']:18.1f} {r['steps_per_s_on']:8.1f} {r['speedup']:9.2f} "
              f"{r['rollout_steps_per_s_off']:12.1f} {r['rollout_steps_per_s_on']:8.1f}")
    print(f"load average (1 min): {load0:.2f} at start, {out['loadavg_1m_end']:.2f} at end, {os.cpu_count()} cores")
    write_json_atomic(a.out, out)
    return out


if __name__ == "__main__":  # the guard matters: spawn / forkserver workers re-import this module
    main()
