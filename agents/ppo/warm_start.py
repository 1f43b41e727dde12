"""Warm start: behaviour cloning of a rule planner before PPO (``PPOConfig.warm_start``, the ``-bc-`` runs).

At the intersection PPO from scratch settles on waiting at the stop line, a local optimum below IDM+MOBIL in its
own discounted objective (docs/ppo.md). A warm start puts the policy next to the planner instead:

1. :func:`collect_demonstrations` drives the run's own training env (arm, reward, frame stack, guard) with the
   planner for ``warm_start_episodes`` episodes on seeds of their own (:func:`demo_seeds`), recording the policy's
   input (the stacked, normalised observation), the planner's action and the discounted return-to-go of the
   safety-first reward under the run's ``gamma``. The planner decodes the newest frame of the stack, as in the
   reference rows of the learning curves (``agents.ppo.planner_reference``).
2. :func:`behaviour_clone` fits the policy to the actions (cross-entropy) and the value head to the returns
   (squared error), the last ``holdout`` share of the episodes held out to measure how well the clone generalises.
3. ``warm_start_rounds`` rounds of DAgger: the clone drives, the planner labels the states the clone reaches
   (a clone fitted to the planner's states alone meets states the planner never visits), the clone is refitted.

PPO then trains from there as usual. The demonstrations' env steps are not PPO steps (the curve's x axis and
``num_timesteps`` start at 0), so the run records them, the clone's accuracy and the wall time as a session of
kind ``"warm-start"`` in ``config.json`` (its wall time counts in ``compute_s``), and the curve's point 0 is the
cloned policy.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..frame_stack import newest_frame
from .config import DEMO_EPISODE_LIMIT, DEMO_SEED_BASE, PPOConfig
from .road_features import as_tensor, concat_observations, stack_observations, take
from .train_env import make_train_env

__all__ = ["Demonstrations", "behaviour_clone", "collect_demonstrations", "concatenate", "demo_seeds",
           "discounted_returns", "warm_start"]


def demo_seeds(seed: int, episodes: int) -> list[int]:
    """The env seeds of the demonstrations of training seed ``seed``: a block of its own from ``DEMO_SEED_BASE``
    (above every training reset, ``seed * 1000 + rank`` < 1,000,000, and below the held-out and test seeds).

    >>> demo_seeds(3, 2)
    [2003000, 2003001]
    """
    if not 1 <= episodes <= DEMO_EPISODE_LIMIT:
        raise ValueError(f"demonstration episodes must be in [1, {DEMO_EPISODE_LIMIT}], got {episodes!r}")
    return [DEMO_SEED_BASE + int(seed) * DEMO_EPISODE_LIMIT + i for i in range(int(episodes))]


@dataclass
class Demonstrations:
    """Recorded decisions labelled by a planner: ``obs`` (N, *policy input) float32 (a road-visibility arm: a Dict
    of such arrays, one per observation key), ``actions (N,) int64 the
    planner's action, ``driven`` (N,) int64 the action taken (the planner's own in its demonstrations, the clone's
    in DAgger's rounds), ``returns`` (N,) float32 discounted return-to-go, ``episode`` (N,) int64 the episode index
    of each decision; and per episode ``crashed`` / ``arrived`` (E,) bool."""

    obs: np.ndarray
    actions: np.ndarray
    driven: np.ndarray
    returns: np.ndarray
    episode: np.ndarray
    crashed: np.ndarray
    arrived: np.ndarray

    def __len__(self) -> int:
        return int(self.actions.shape[0])


def discounted_returns(rewards, gamma: float) -> np.ndarray:
    """The return-to-go of every step of one episode, ``G_t = r_t + gamma G_{t+1}``.

    >>> discounted_returns([1.0, 0.0, 2.0], 0.5).tolist()
    [1.5, 1.0, 2.0]
    """
    out = np.zeros(len(rewards))
    g = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        g = float(rewards[t]) + gamma * g
        out[t] = g
    return out


def collect_demonstrations(config: PPOConfig, planner: str, seeds, act=None) -> Demonstrations:
    """``planner`` (a name of :func:`agents.rule_based.make_planner`) labelling every decision of one episode per
    seed of ``config``'s training env; returns what :func:`behaviour_clone` learns from.

    ``act(obs) -> action``: who drives. None: the planner itself (its demonstrations); a policy: DAgger's rounds,
    where the clone drives into the states its own mistakes lead to and the planner says what it would have done
    there.
    """
    from ..rule_based import make_planner

    env = make_train_env(config, monitor=False)
    try:
        pol = make_planner(planner, env)
        obs_l, act_l, drv_l, ret_l, ep_l, crashed, arrived = [], [], [], [], [], [], []
        for e, s in enumerate(seeds):
            obs, info = env.reset(seed=int(s))
            pol.reset()
            rewards, done, crash, arr = [], False, False, False
            while not done:
                label = int(pol(newest_frame(obs)))  # the planner decodes the newest Kinematics frame of the stack
                obs_l.append({k: np.asarray(v, np.float32) for k, v in obs.items()} if isinstance(obs, dict)
                             else np.asarray(obs, np.float32))
                act_l.append(label)
                drv_l.append(label if act is None else int(act(obs_l[-1])))
                obs, r, terminated, truncated, info = env.step(drv_l[-1])
                rewards.append(float(r))
                crash = crash or bool(info["crashed"])
                arr = arr or bool(info["arrived"])
                done = bool(terminated or truncated)
            ret_l.append(discounted_returns(rewards, config.gamma))
            ep_l.append(np.full(len(rewards), e))
            crashed.append(crash)
            arrived.append(arr and not crash)
    finally:
        env.close()
    return Demonstrations(obs=stack_observations(obs_l), actions=np.asarray(act_l, np.int64),
                          driven=np.asarray(drv_l, np.int64), returns=np.concatenate(ret_l).astype(np.float32), episode=np.concatenate(ep_l),
                          crashed=np.asarray(crashed), arrived=np.asarray(arrived))


def concatenate(parts: list[Demonstrations]) -> Demonstrations:
    """The demonstrations of several collections, episodes renumbered in order."""
    offsets = np.cumsum([0] + [len(p.crashed) for p in parts[:-1]])
    return Demonstrations(
        obs=concat_observations([p.obs for p in parts]), actions=np.concatenate([p.actions for p in parts]),
        driven=np.concatenate([p.driven for p in parts]),
        returns=np.concatenate([p.returns for p in parts]),
        episode=np.concatenate([p.episode + o for p, o in zip(parts, offsets)]),
        crashed=np.concatenate([p.crashed for p in parts]), arrived=np.concatenate([p.arrived for p in parts]))


def behaviour_clone(model, demos: Demonstrations, epochs: int, *, batch_size: int = 256, learning_rate: float = 1e-3,
                    value_coef: float = 0.5, holdout: float = 0.1, seed: int = 0) -> dict:
    """Fit ``model.policy`` (an SB3 actor-critic) to ``demos``: cross-entropy on the actions plus ``value_coef``
    times the squared error of the value head on the returns, Adam, ``epochs`` passes in shuffled batches.

    The last ``holdout`` share of the episodes (at least one, if there are two or more) is not trained on.
    Returns, on the trained and on the held-out decisions, the accuracy (argmax action = planner's), the mean losses
    and the confusion matrix (``confusion[planner's action][clone's argmax action]``, counts).
    """
    import torch

    policy = model.policy
    n_ep = int(demos.crashed.shape[0])
    n_hold = min(max(int(round(holdout * n_ep)), 1 if n_ep > 1 and holdout > 0 else 0), n_ep - 1)
    train = demos.episode < n_ep - n_hold
    obs = as_tensor(demos.obs, policy.device)
    act = torch.as_tensor(demos.actions, device=policy.device)
    ret = torch.as_tensor(demos.returns, device=policy.device)
    idx_train = torch.as_tensor(np.flatnonzero(train), device=policy.device)
    opt = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    gen = torch.Generator().manual_seed(int(seed))
    policy.set_training_mode(True)
    for _ in range(int(epochs)):
        perm = idx_train[torch.randperm(len(idx_train), generator=gen)]
        for start in range(0, len(perm), batch_size):
            b = perm[start:start + batch_size]
            values, log_prob, _ = policy.evaluate_actions(take(obs, b), act[b])
            loss = -log_prob.mean() + value_coef * torch.nn.functional.mse_loss(values.flatten(), ret[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
    policy.set_training_mode(False)

    def scores(mask: np.ndarray) -> dict:
        if not mask.any():
            return {"decisions": 0, "accuracy": None, "policy_loss": None, "value_loss": None, "confusion": None}
        m = torch.as_tensor(np.flatnonzero(mask), device=policy.device)
        with torch.no_grad():
            values, log_prob, _ = policy.evaluate_actions(take(obs, m), act[m])
            probs = policy.get_distribution(take(obs, m)).distribution.probs
        pred = probs.argmax(1).cpu().numpy()
        n_act = probs.shape[1]
        confusion = np.zeros((n_act, n_act), int)  # [planner's action][clone's argmax action]
        np.add.at(confusion, (demos.actions[mask], pred), 1)
        return {"decisions": int(mask.sum()), "accuracy": round(float(np.mean(pred == demos.actions[mask])), 4),
                "policy_loss": round(float(-log_prob.mean()), 4),
                "value_loss": round(float(torch.nn.functional.mse_loss(values.flatten(), ret[m])), 4),
                "confusion": confusion.tolist()}

    return {"train": scores(train), "heldout": scores(~train), "heldout_episodes": n_hold}


def warm_start(model, config: PPOConfig) -> dict:
    """Clone ``config.warm_start`` into the fresh ``model``; the ``"warm-start"`` session record of config.json.

    First the planner's own ``warm_start_episodes`` demonstrations (10 % of the episodes held out to measure the
    clone); then ``warm_start_rounds`` rounds of DAgger (Ross, Gordon and Bagnell 2011): the clone drives as many
    episodes, the planner labels every decision, the clone is refitted on all labels so far. A round's
    ``agreement`` is the share of the clone's own decisions, taken before that refit, on which it did what the
    planner would have done; its crash and arrival rates are the clone's.
    """
    t0 = time.perf_counter()
    n = config.warm_start_episodes
    seeds = demo_seeds(config.seed, n * (1 + config.warm_start_rounds))
    parts = [collect_demonstrations(config, config.warm_start, seeds[:n])]
    fit = behaviour_clone(model, parts[0], config.warm_start_epochs, seed=config.seed)

    def clone(obs) -> int:
        action, _ = model.predict(obs, deterministic=True)
        return int(action)

    rounds = []
    for r in range(config.warm_start_rounds):
        part = collect_demonstrations(config, config.warm_start, seeds[n * (r + 1): n * (r + 2)], act=clone)
        parts.append(part)
        rounds.append({"episodes": n, "decisions": len(part),
                       "agreement": round(float(np.mean(part.actions == part.driven)), 4),
                       "collision_rate": round(float(part.crashed.mean()), 4),
                       "arrival_rate": round(float(part.arrived.mean()), 4)})
        rounds[-1]["fit"] = behaviour_clone(model, concatenate(parts), config.warm_start_epochs, holdout=0.0,
                                            seed=config.seed + r + 1)["train"]
    return {
        "kind": "warm-start", "from_step": 0, "to_step": 0, "wall_s": round(time.perf_counter() - t0, 1),
        "planner": config.warm_start, "episodes": n, "epochs": config.warm_start_epochs,
        "env_steps": int(sum(len(p) for p in parts)),
        "demo_collision_rate": round(float(parts[0].crashed.mean()), 4),
        "demo_arrival_rate": round(float(parts[0].arrived.mean()), 4), **fit, "dagger_rounds": rounds,
    }
