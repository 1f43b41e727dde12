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


class LaneChangeGuard(gym.Wrapper):
    """Replace a lane change that fails MOBIL's safety test (``b_safe``, gaps over 1 m) by ``veto``.

    ``env``: a simvis env with highway-env's discrete meta-actions, unwrapped to the observation the planner
    decodes (wrap it before frame stacking or reward shaping). ``veto``: one of :data:`VETO_ACTIONS`.
    """

    def __init__(self, env, veto: str = "SLOWER") -> None:
        super().__init__(env)
        actions = dict(env.unwrapped.action_type.actions_indexes)
        if veto not in VETO_ACTIONS:
            raise ValueError(f"LaneChangeGuard veto must be one of {VETO_ACTIONS}, got {veto!r}")
        if not set(LANE_CHANGES) <= set(actions) or veto not in actions:
            raise ValueError(f"LaneChangeGuard needs the actions {LANE_CHANGES} and {veto!r}; this env has "
                             f"{sorted(actions)}")
        self.veto = veto
        self._planner = IDMMobilPlanner(env)
        self._names = {index: name for name, index in actions.items()}
        self._veto_index = actions[veto]
        self._obs = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        self._planner.reset()
        return obs, info

    def guarded(self, action) -> int:
        """The action the env gets for the policy's ``action`` on the last observation."""
        name = self._names.get(int(action))
        if name not in LANE_CHANGES:
            return int(action)
        u = self.env.unwrapped
        per = self._planner.perceive(self._obs)
        return int(action) if self._planner.lane_change_safe(u, u.vehicle, per, name) else self._veto_index

    def step(self, action):
        if self._obs is None:
            raise RuntimeError("LaneChangeGuard.step before reset")
        taken = self.guarded(action)
        obs, reward, terminated, truncated, info = self.env.step(taken)
        self._obs = obs
        info["lane_change_vetoed"] = taken != int(action)
        return obs, reward, terminated, truncated, info
