"""A lane-change guard for learned policies: MOBIL's safety test on what the ego perceives.

In the cut-out PPO learns to leave the view-blocking lead's lane at once, and most of its collisions are that lane
change, into adjacent traffic it does not wait for (docs/ppo.md, "Why PPO is not safer than IDM+MOBIL in the
cut-out"). :class:`LaneChangeGuard` wraps an env: a ``LANE_LEFT`` / ``LANE_RIGHT`` that fails the safety test of
IDM+MOBIL (:meth:`agents.rule_based.IDMMobilPlanner.lane_change_safe`, on the objects the observation lists, so
under the arm's own perception) is replaced by the ``veto`` action. ``info["lane_change_vetoed"]`` says when.

The guard is part of the env, so a run trained with it learns with it (``PPOConfig.lane_change_guard``); applied
to a policy trained without it, it changes the states that policy sees.
"""

from __future__ import annotations

import gymnasium as gym

from .rule_based import IDMMobilPlanner

#: Actions a vetoed lane change may become: SLOWER opens the gap behind a slower car in the target lane, IDLE
#: keeps the speed.
VETO_ACTIONS = ("SLOWER", "IDLE")
LANE_CHANGES = ("LANE_LEFT", "LANE_RIGHT")


class LaneChangeCheck:
    """The guard's decision: ``guarded(obs, action)`` is ``action``, or ``veto`` for a lane change that fails
    MOBIL's safety test (``b_safe``, gaps over 1 m) on the objects ``obs`` lists.

    ``env``: a simvis env with highway-env's discrete meta-actions; ``obs`` its own observation (not a frame
    stack). ``veto``: one of :data:`VETO_ACTIONS`. ``reset()`` at every episode start.
    """

    def __init__(self, env, veto: str = "SLOWER") -> None:
        actions = dict(env.unwrapped.action_type.actions_indexes)
        if veto not in VETO_ACTIONS:
            raise ValueError(f"LaneChangeGuard veto must be one of {VETO_ACTIONS}, got {veto!r}")
        if not set(LANE_CHANGES) <= set(actions) or veto not in actions:
            raise ValueError(f"LaneChangeGuard needs the actions {LANE_CHANGES} and {veto!r}; this env has "
                             f"{sorted(actions)}")
        self.env = env
        self.veto = veto
        self._planner = IDMMobilPlanner(env)
        self._names = {index: name for name, index in actions.items()}
        self._veto_index = actions[veto]

    def reset(self) -> None:
        self._planner.reset()

    def guarded(self, obs, action) -> int:
        """The action the env gets for the policy's ``action`` on observation ``obs``."""
        name = self._names.get(int(action))
        if name not in LANE_CHANGES:
            return int(action)
        u = self.env.unwrapped
        per = self._planner.perceive(obs)
        return int(action) if self._planner.lane_change_safe(u, u.vehicle, per, name) else self._veto_index


class LaneChangeGuard(gym.Wrapper):
    """Replace a lane change that fails MOBIL's safety test (``b_safe``, gaps over 1 m) by ``veto``.

    ``env``: a simvis env with highway-env's discrete meta-actions, unwrapped to the observation the planner
    decodes (wrap it before frame stacking or reward shaping). ``veto``: one of :data:`VETO_ACTIONS`.
    """

    def __init__(self, env, veto: str = "SLOWER") -> None:
        super().__init__(env)
        self.check = LaneChangeCheck(env, veto)
        self._obs = None

    @property
    def veto(self) -> str:
        return self.check.veto

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        self.check.reset()
        return obs, info

    def guarded(self, action) -> int:
        """The action the env gets for the policy's ``action`` on the last observation."""
        return self.check.guarded(self._obs, action)

    def step(self, action):
        if self._obs is None:
            raise RuntimeError("LaneChangeGuard.step before reset")
        taken = self.guarded(action)
        obs, reward, terminated, truncated, info = self.env.step(taken)
        self._obs = obs
        info["lane_change_vetoed"] = taken != int(action)
        return obs, reward, terminated, truncated, info


class GuardedPolicy:
    """A policy ``obs -> action`` behind the lane-change guard, for loops that step the bare env (the study).

    The same decision as :class:`LaneChangeGuard` on the same observations, so a run trained behind the guard
    is evaluated as it learned: the env sees exactly the actions it would see through the wrapper (tested).
    ``policy``: called on the env's own observation (a :class:`agents.ppo.PPOPolicy` stacks frames itself);
    ``reset()`` resets both.
    """

    def __init__(self, policy, env, veto: str = "SLOWER") -> None:
        self.policy = policy
        self.check = LaneChangeCheck(env, veto)
        self.name = f"{getattr(policy, 'name', 'policy')}+guard-{veto.lower()}"

    def reset(self) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset()
        self.check.reset()

    def __call__(self, obs) -> int:
        return self.check.guarded(obs, self.policy(obs))
