"""Train PPO planners on a simvis env: one run, or a grid of arms x seeds (serially, in processes, or on Ray).

    simvis train-ppo --env simvis/intersection-v0 --arms on:calibrated --seeds 0 --steps 50000
    simvis train-ppo --env simvis/cutout-v0 --arms off:calibrated,on:calibrated,constant:calibrated,\\
        off:oracle --seeds 0,1,2 --steps 100000 --root results/ppo/cutout --backend ray   # RAY_ADDRESS or local
    ... --resume                                   # continue every run from its newest checkpoint
    simvis train-ppo --copy-finished ../wt/results/ppo/cutout --root results/ppo/cutout  # to commit

Each run goes to ``<root>/<env>-<visibility>-<perception>-s<seed>`` (or ``--out`` for a single run): config.json,
model.zip, checkpoints/, curve.csv + curve.png (held-out evaluations every --eval-every steps), tb/.
Ctrl-C saves a checkpoint and prints "interrupted at step N; rerun with --resume". docs/ppo.md has the details.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
from pathlib import Path

from simvis.outputs import HelpFormatter, int_at_least


def parse_arms(text: str) -> list[tuple[str, str]]:
    arms = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        if item.count(":") != 1:
            raise SystemExit(f"--arms: {item!r} is not visibility:perception (e.g. on:calibrated)")
        arms.append(tuple(item.split(":")))
    if not arms:
        raise SystemExit(f"--arms: no arm in {text!r}")
    return arms


def parse_ints(flag: str, text: str) -> tuple[int, ...]:
    try:
        return tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise SystemExit(f"{flag}: not a comma-separated list of integers: {text!r}") from None


def _env_id(text: str) -> str:
    import envs

    if text not in envs.ENV_IDS:
        raise argparse.ArgumentTypeError(f"{text!r} is not a simvis env id; one of {', '.join(envs.ENV_IDS)}")
    return text


def parser() -> argparse.ArgumentParser:
    from agents.arm_env import ROAD_VISIBILITY_ARMS
    from agents.ppo import GRID_BACKENDS, POLICIES, VEC_BACKENDS, VISIBILITY_MODES, PPOConfig
    from agents.reward import RewardConfig

    d = PPOConfig()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    ap.add_argument("--env", type=_env_id, default=d.env_id, help="simvis env id")
    ap.add_argument("--arms", default=f"{d.visibility}:{d.perception}", help="visibility:perception,...")
    road = ", ".join(f"{name} (road visibility in the observation, the column {column}"
                     f"{'; its all-visible control' if constant else ''})"
                     for name, (column, constant) in ROAD_VISIBILITY_ARMS.items())
    ap.add_argument("--visibility", choices=[*sorted(VISIBILITY_MODES), *ROAD_VISIBILITY_ARMS],
                    help="one arm, with --perception (for --arms): the visibility column on / off / constant, or "
                         f"{road}")
    ap.add_argument("--perception", help="one arm: the perception mode (with --visibility)")
    ap.add_argument("--seeds", default="0", help="training seeds, comma-separated")
    ap.add_argument("--seed", type=int, help="one training seed (for --seeds)")
    ap.add_argument("--steps", type=int_at_least(1, "--steps"), default=d.steps, help="total environment steps per run")
    ap.add_argument("--root", type=Path, default=Path("runs/ppo"), help="parent folder of the runs")
    ap.add_argument("--out", type=Path, default=None, help="folder of a single run (instead of --root/<name>)")
    ap.add_argument("--resume", action="store_true", help="continue from the newest checkpoints")
    ap.add_argument("--backend", choices=GRID_BACKENDS, default="serial", help="how a grid's runs are spread")
    ap.add_argument("--workers", type=int, default=1, help="parallel runs (process / local ray)")
    ap.add_argument("--n-envs", type=int, default=d.n_envs, help="parallel envs of one run")
    ap.add_argument("--vec-backend", choices=VEC_BACKENDS, default=d.vec_backend,
                    help="how the parallel envs of one run step: subprocesses or in this process")
    ap.add_argument("--frame-stack", type=int, default=d.frame_stack,
                    help="observations stacked into the policy's input (1: the current one only)")
    ap.add_argument("--lane-change-guard", choices=["SLOWER", "IDLE"], default=d.lane_change_guard,
                    help="replace a lane change that fails MOBIL's safety test by this action (agents.lane_change_guard)")
    ap.add_argument("--warm-start", default=d.warm_start, metavar="PLANNER",
                    help="clone this rule planner (e.g. idm-mobil) into the fresh policy before PPO (agents.ppo.warm_start)")
    ap.add_argument("--warm-start-episodes", type=int, default=d.warm_start_episodes,
                    help="the planner's demonstration episodes")
    ap.add_argument("--warm-start-epochs", type=int, default=d.warm_start_epochs, help="passes of the cloning")
    ap.add_argument("--warm-start-rounds", type=int, default=d.warm_start_rounds,
                    help="DAgger rounds after the demonstrations (the clone drives, the planner labels)")
    ap.add_argument("--collision-penalty", type=float, default=RewardConfig().collision_penalty,
                    help="reward penalty of a crash (agents.reward.RewardConfig)")
    ap.add_argument("--gamma", type=float, default=d.gamma, help="discount factor")
    ap.add_argument("--learning-rate", type=float, default=d.learning_rate, help="Adam learning rate")
    ap.add_argument("--ent-coef", type=float, default=d.ent_coef, help="entropy bonus")
    ap.add_argument("--n-epochs", type=int, default=d.n_epochs, help="passes over each rollout")
    ap.add_argument("--n-steps", type=int, default=d.n_steps, help="rollout steps per env")
    ap.add_argument("--batch-size", type=int, default=d.batch_size, help="minibatch size of each update")
    ap.add_argument("--policy", choices=POLICIES, default=d.policy,
                    help="the policy's input layer: an MLP over the flattened rows, or ego-attention over them")
    ap.add_argument("--attention-dim", type=int, default=d.attention_dim, help="ego-attention embedding width")
    ap.add_argument("--attention-heads", type=int, default=d.attention_heads, help="ego-attention heads")
    ap.add_argument("--net-arch", default=",".join(map(str, d.net_arch)), help="hidden layer sizes, e.g. 64,64")
    ap.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every,
                    help="environment steps between atomic checkpoints (what --resume continues from)")
    ap.add_argument("--eval-every", type=int, default=d.eval_every,
                    help="environment steps between learning-curve evaluations on held-out seeds (0: none)")
    ap.add_argument("--eval-episodes", type=int, default=d.eval_episodes,
                    help="held-out episodes per learning-curve evaluation")
    ap.add_argument("--torch-threads", type=int, default=d.torch_threads, help="torch threads of this process")
    ap.add_argument("--env-extra", default=None,
                    help="env config as JSON, on top of the study's SCENARIO_CONFIG entry for --env "
                         "(agents.study.grid: its keys are kept unless given), so that the run serves the study's arm")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--summarize", action="store_true",
                    help="only write --root's learning-curve table (summary.md/json) and curves-<env>.png")
    ap.add_argument("--reference", default="", help="with --summarize: a rule planner evaluated on the same "
                    "held-out seeds, e.g. idm-mobil")
    ap.add_argument("--copy-finished", type=Path, metavar="SRC_ROOT",
                    help="only copy the runs under SRC_ROOT (a grid training elsewhere) into --root, each as it stood "
                         "at its last finished session (agents.ppo.publish)")
    return ap


def main(argv: list[str] | None = None) -> int:
    from agents.ppo import (
        PPOConfig,
        PPORun,
        TrainingInterrupted,
        copy_finished,
        grid_configs,
        summarize_runs,
        train_grid,
    )
    from agents.reward import RewardConfig
    from agents.study.grid import scenario_config

    logging.basicConfig(format="%(message)s")  # the library logs to the "simvis" tree; warnings go to stderr
    d = PPOConfig()
    ap = parser()
    a = ap.parse_args(argv)
    # Ctrl-C (even where a background shell set SIGINT to ignored) and SIGTERM both stop with a checkpoint.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    if a.summarize:
        s = summarize_runs(a.root, reference=a.reference or None)
        print((a.root / "summary.md").read_text())
        return 0 if s["runs"] else 1
    if a.copy_finished is not None:
        for r in copy_finished(a.copy_finished, a.root):
            before = "new" if r["before"] is None else f"from {r['before']}"
            at = "-" if r["step"] is None else r["step"]
            print(f"{r['action']:>24}  {r['run']}  at {at} ({before})")
        return 0
    if a.visibility or a.perception:
        a.arms = f"{a.visibility or d.visibility}:{a.perception or d.perception}"
    if a.seed is not None:
        a.seeds = str(a.seed)
    seeds = list(parse_ints("--seeds", a.seeds))
    if a.env_extra is None:
        env_extra = scenario_config(a.env)
    else:
        try:
            given = json.loads(a.env_extra)
        except json.JSONDecodeError as e:
            raise SystemExit(f"--env-extra: not JSON ({e.msg} at column {e.colno}): {a.env_extra!r}") from None
        # a non-object is PPOConfig's to refuse, in its own words
        env_extra = scenario_config(a.env, given) if isinstance(given, dict) else given
    try:
        base = PPOConfig(
            env_id=a.env, env_extra=env_extra, steps=a.steps, n_envs=a.n_envs, vec_backend=a.vec_backend,
            frame_stack=a.frame_stack, lane_change_guard=a.lane_change_guard, reward=RewardConfig(collision_penalty=a.collision_penalty), gamma=a.gamma,
            learning_rate=a.learning_rate, ent_coef=a.ent_coef, n_epochs=a.n_epochs,
            n_steps=a.n_steps, batch_size=a.batch_size, net_arch=parse_ints("--net-arch", a.net_arch),
            policy=a.policy, attention_dim=a.attention_dim, attention_heads=a.attention_heads,
            checkpoint_every=a.checkpoint_every, eval_every=a.eval_every, eval_episodes=a.eval_episodes,
            torch_threads=a.torch_threads, warm_start=a.warm_start or None,
            warm_start_episodes=a.warm_start_episodes, warm_start_epochs=a.warm_start_epochs,
            warm_start_rounds=a.warm_start_rounds,
        )
    except ValueError as e:  # PPOConfig / RewardConfig name the field and the value
        raise SystemExit(f"train_ppo.py: {e}") from None
    configs = grid_configs(base, parse_arms(a.arms), seeds)
    try:
        if a.out is not None:
            if len(configs) != 1:
                raise SystemExit(f"--out takes a single run; this grid has {len(configs)} (use --root)")
            run = PPORun.train(configs[0], a.out, resume=a.resume, progress=not a.no_progress)
            rows = [{"run": str(a.out), "trained_steps": run.trained_steps, **(run.last_session or {})}]
        else:
            rows = train_grid(configs, a.root, backend=a.backend, workers=a.workers, resume=a.resume,
                              progress=not a.no_progress)
    except TrainingInterrupted as e:
        print(str(e), file=sys.stderr)
        return 130
    for r in rows:
        print(json.dumps(r))
    return 0

