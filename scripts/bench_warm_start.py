#!/usr/bin/env python
"""How well a policy network clones a rule planner (agents.ppo.warm_start), before any PPO.

    python scripts/bench_warm_start.py [--env simvis/intersection-fast-v0] [--arm off:calibrated]
        [--rows 1:200:0,1:200:2,1:1000:0,2:1000:0] [--epochs 100] [--net-arch 64,64] [--eval-episodes 50]
        [--policy ego-attention] [--out results/ppo/warm-start/bench-attention.json]

Each row ``frame_stack:episodes:rounds`` warm-starts a fresh PPO model of that frame stack exactly as a ``-bc-``
run does (``PPORun.train`` with ``warm_start``): the planner's demonstrations, the cloning, ``rounds`` DAgger
rounds. It reports the clone's accuracy (the share of decisions on which its argmax action is the planner's) on
the decisions of its last fit and, after the first fit, on the held-out demonstration episodes; the agreement in
the last DAgger round (on the clone's own states, before its refit); and the
clone driving the learning curves' first ``--eval-episodes`` held-out seeds beside the planner itself on the same
seeds. Prints a table and writes results/ppo/warm-start/bench.json (with the load average).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.ppo import (  # noqa: E402
    POLICIES,
    PPOConfig,
    evaluate,
    make_train_env,
    make_vec_env,
    planner_reference,
    validation_seeds,
)
from agents.ppo.run import new_model  # noqa: E402
from agents.ppo.warm_start import warm_start  # noqa: E402
from agents.reward import RewardConfig  # noqa: E402
from simvis.benchmark import machine_info, markdown_table  # noqa: E402
from simvis.io import write_json_atomic  # noqa: E402
from simvis.outputs import HelpFormatter, check_outputs_or_exit, run_main  # noqa: E402

COLUMNS = [
    ("who", "policy", "{}"), ("frame_stack", "frames", "{}"), ("episodes", "demo episodes", "{}"),
    ("rounds", "DAgger rounds", "{}"), ("decisions", "labelled decisions", "{}"),
    ("train_accuracy", "train acc. (last fit)", "{}"), ("heldout_accuracy", "held-out acc. (first fit)", "{}"),
    ("last_agreement", "last round agreement", "{}"), ("collision_rate", "collision", "{:.2f}"),
    ("arrival_rate", "arrival", "{:.2f}"), ("mean_speed", "m/s", "{:.1f}"), ("wall_s", "wall s", "{:.0f}"),
]


def parse_rows(text: str) -> list[tuple[int, int, int]]:
    """``"1:200:0,2:1000:0"`` -> ``[(1, 200, 0), (2, 1000, 0)]`` (frame stack, episodes, DAgger rounds)."""
    rows = []
    for item in [t for t in text.split(",") if t]:
        try:
            fs, n, r = (int(x) for x in item.split(":"))
        except ValueError:
            raise SystemExit(f"--rows: {item!r} is not frame_stack:episodes:rounds (three integers)") from None
        rows.append((fs, n, r))
    return rows


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--env", default="simvis/intersection-fast-v0", help="simvis env id")
    ap.add_argument("--arm", default="off:calibrated", help="visibility:perception")
    ap.add_argument("--planner", default="idm-mobil", help="the rule planner cloned")
    ap.add_argument("--rows", default="1:200:0,1:200:2,1:1000:0,2:1000:0", help="frame_stack:episodes:rounds,...")
    ap.add_argument("--epochs", type=int, default=100, help="passes of the behaviour cloning")
    ap.add_argument("--net-arch", default="64,64", help="hidden layer sizes of the policy, e.g. 64,64")
    ap.add_argument("--policy", default="mlp", choices=POLICIES, help="the policy's input layer (PPOConfig.policy)")
    ap.add_argument("--collision-penalty", type=float, default=3.0, help="reward penalty of a crash")
    ap.add_argument("--env-extra", default='{"duration": 40}', help="env config as JSON (the intersection grid's)")
    ap.add_argument("--eval-episodes", type=int, default=50, help="held-out episodes of each evaluation")
    ap.add_argument("--out", type=Path, default=Path("results/ppo/warm-start/bench.json"), help="the JSON written")
    a = ap.parse_args(argv)
    check_outputs_or_exit(ap, files=[a.out])  # before any work: a bad output is one line
    import json

    import torch
    torch.set_num_threads(1)
    vis, per = a.arm.split(":")
    load0 = os.getloadavg()[0]
    results, references = [], {}
    for fs, n, rounds in parse_rows(a.rows):
        cfg = PPOConfig(env_id=a.env, visibility=vis, perception=per, env_extra=json.loads(a.env_extra),
                        reward=RewardConfig(collision_penalty=a.collision_penalty), frame_stack=fs,
                        net_arch=tuple(int(h) for h in a.net_arch.split(",")), policy=a.policy, eval_episodes=a.eval_episodes,
                        warm_start=a.planner, warm_start_episodes=n, warm_start_epochs=a.epochs,
                        warm_start_rounds=rounds)
        if fs not in references:
            ref = planner_reference(cfg, a.planner)
            references[fs] = {"who": a.planner, "frame_stack": fs, **{k: ref[k] for k in (
                "collision_rate", "arrival_rate", "mean_speed")}}
        t0 = time.perf_counter()
        vec = make_vec_env(cfg)
        try:
            model = new_model(cfg, vec)  # the model a -bc- run starts from
            record = warm_start(model, cfg)
        finally:
            vec.close()
        env = make_train_env(cfg, monitor=False)
        try:
            drive = evaluate(lambda obs, m=model: int(m.predict(obs, deterministic=True)[0]), env,
                             validation_seeds(a.eval_episodes))
        finally:
            env.close()
        last = record["dagger_rounds"][-1]["agreement"] if record["dagger_rounds"] else "-"
        results.append({"who": "clone", "frame_stack": fs, "episodes": n, "rounds": rounds,
                        "decisions": record["env_steps"],
                        "train_accuracy": (record["dagger_rounds"][-1]["fit"] if rounds else record["train"])["accuracy"],
                        "heldout_accuracy": record["heldout"]["accuracy"], "last_agreement": last,
                        "collision_rate": drive["collision_rate"], "arrival_rate": drive["arrival_rate"],
                        "mean_speed": drive["mean_speed"], "wall_s": time.perf_counter() - t0, "warm_start": record})
        print(markdown_table(results[-1:], COLUMNS, header=len(results) == 1), flush=True)
    table = [*({**r, "episodes": "-", "rounds": "-", "decisions": "-", "train_accuracy": "-",
                "heldout_accuracy": "-", "last_agreement": "-", "wall_s": 0.0} for r in references.values()), *results]
    print("\n" + markdown_table(table, COLUMNS))
    out = {"env": a.env, "arm": a.arm, "planner": a.planner, "epochs": a.epochs, "net_arch": a.net_arch,
           "policy": a.policy,
           "collision_penalty": a.collision_penalty, "env_extra": json.loads(a.env_extra),
           "eval_episodes": a.eval_episodes, "references": list(references.values()), "rows": results,
           "loadavg_1m_start": load0, "loadavg_1m_end": os.getloadavg()[0], "machine": machine_info()}
    write_json_atomic(a.out, out)
    print(f"load average (1 min): {load0:.2f} at start, {out['loadavg_1m_end']:.2f} at end, {os.cpu_count()} cores; "
          f"wrote {a.out}")
    return out


if __name__ == "__main__":
    run_main(main, "bench_warm_start.py")  # a bad value or Ctrl-C: one line, not a traceback
