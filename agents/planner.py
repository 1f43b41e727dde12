"""The planner protocol: what the study, the rollouts and PPO's warm start drive an env with.

A *planner* is an object with ``reset()`` (a new episode begins; called after each ``env.reset``) and
``__call__(obs) -> action`` (the action for the observation the env returned). It is built by a *factory*
``f(env, **params) -> Planner``, registered by name with :func:`agents.rule_based.register_planner`;
:func:`agents.rule_based.make_planner` builds one by name. The rule planners (:mod:`agents.rule_based`,
:mod:`agents.calibrated_planner`), :class:`agents.ppo.PPOPolicy` and any user class with these two methods
satisfy it.

What a planner may read from ``env.unwrapped`` besides the observation (the observation is the only source of
*other* road users: reading ``env.unwrapped.road.vehicles`` would see through occlusion):

* **the map**: ``road.network`` (lanes, their geometry and connections; the junction's approaches by
  ``type(env.unwrapped).SCENARIO.approach_nodes``, the conflict lanes by ``SCENARIO.conflict_lanes``) and
  ``static_occluders`` (buildings, parked trucks: (M, 7) world-frame boxes);
* **the ego**: ``vehicle`` -- its position, heading, speed, lane index, target lane, route and target speeds
  (proprioception);
* **the action table**: ``action_type.actions_indexes`` (meta-action name -> index) and ``config`` (frequencies,
  the observation's settings, for decoding it: :func:`agents.observation.kinematics_settings`);
* **the scenario facts**: :func:`envs.scenario_facts` (goal, junction, target speeds).

>>> class Idle:
...     def reset(self) -> None:
...         pass
...     def __call__(self, obs) -> int:
...         return 1
>>> isinstance(Idle(), Planner)
True
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

__all__ = ["Planner", "PlannerFactory"]


@runtime_checkable
class Planner(Protocol):
    """A policy for one env: ``reset()`` at each episode start, ``planner(obs)`` -> the env's action."""

    def reset(self) -> None:
        """Forget the last episode (called after each ``env.reset``)."""

    def __call__(self, obs: Any) -> Any:
        """The action for one observation (the array the env returned)."""


#: A registered planner's factory: ``factory(env, **params) -> Planner`` (a class or a function).
PlannerFactory = Callable[..., Planner]
