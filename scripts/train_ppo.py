#!/usr/bin/env python
"""Train a PPO planner on a simvis env (stable-baselines3, vectorised over all cores).

    python scripts/train_ppo.py --env simvis/highway-fast-v0 --visibility on --perception occluded \\
        --seed 0 --steps 20000 [--out runs/ppo/NAME] [--resume] [--n-envs 2] [--checkpoint-every 2048]

Writes into ``--out`` (default ``runs/ppo/<env>-<visibility>-<perception>-s<seed>``): ``config.json`` (the exact
config), ``model.zip``, ``checkpoints/ppo_<steps>.zip`` (atomic saves; ``--resume`` continues from the newest)
and TensorBoard logs under ``tb/``. Prints the environment steps per second at the end.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.ppo import VISIBILITY_MODES, train  # noqa: E402


def default_out(env: str, visibility: str, perception: str, seed: int) -> Path:
    return Path("runs/ppo") / f"{env.split('/')[-1]}-{visibility}-{perception}-s{seed}"


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="simvis/highway-fast-v0", help="simvis env id")
    ap.add_argument("--visibility", choices=sorted(VISIBILITY_MODES), default="on")
    ap.add_argument("--perception", default="occluded", help="oracle, occluded (or a registered mode)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=20_000, help="total environment steps")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --out")
    ap.add_argument("--n-envs", type=int, default=None, help="parallel envs (default: all cores)")
    ap.add_argument("--checkpoint-every", type=int, default=2048)
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--in-process", action="store_true", help="DummyVecEnv instead of SubprocVecEnv")
    a = ap.parse_args(argv)
    out = a.out or default_out(a.env, a.visibility, a.perception, a.seed)
    cfg = train(
        a.env, a.visibility, a.perception, a.seed, a.steps, out, n_envs=a.n_envs, resume=a.resume,
        checkpoint_every=a.checkpoint_every, progress=not a.no_progress, subprocess=not a.in_process,
    )
    last = cfg["last_session"]
    rate = last["steps_per_s"]
    print(json.dumps({"out": str(out), "trained_steps": cfg["trained_steps"], "n_envs": cfg["n_envs"],
                      "session_steps": last["steps"], "wall_s": round(last["wall_s"], 1),
                      "steps_per_s": None if rate is None else round(rate, 1)}))
    return cfg


if __name__ == "__main__":
    main()
