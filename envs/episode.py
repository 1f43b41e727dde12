"""What an episode of a simvis env means: its scenario facts, its outcome, and its time limit.

The envs own these facts; agents read them and never guess from an env's name.

* :class:`ScenarioFacts` -- per env class (``SimvisEnvMixin.SCENARIO``): whether episodes can end in an arrival,
  whether the ego approaches a junction, the meta-action target speeds every planner of the study drives with,
  the lanes hidden road users come from, and the names of the map's junction approaches.
* ``info["outcome"]`` (``"crash"``, ``"arrival"``, ``"timeout"`` or None while the episode goes on) and
  ``info["arrived"]``, set by every simvis env at every step (:func:`outcome`).
* **Time limits.** Every simvis env truncates at its own configured ``duration`` (seconds of simulated time:
  highway-env's ``time >= duration``). ``gym.make`` also wraps it in the ``TimeLimit`` registered from its
  *default* duration (:func:`episode_steps`), which ends an episode at the same step. The rule for another
  ``duration``: the env still truncates at its own configured duration, and the wrapper's limit must follow it,
  so pass ``max_episode_steps`` to ``gym.make`` -- :func:`make` does this for you (``envs.make(env_id, config)``,
  the one place agents build envs). A shorter duration needs nothing: the env truncates first. An env whose
  registered (default) limit would cut its configured duration short is refused at ``reset`` with a one-line
  error (:class:`DurationCheck`, the registered ids' outermost wrapper), never silently cut; a limit passed to
  ``gym.make`` is the caller's choice and is kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym

#: Meta-action target speeds [m/s] of the ego on every non-junction scenario (highway-env's [20, 25, 30] leaves an
#: ego no way to follow a vehicle slower than 20 m/s); every planner of the study drives with these.
HIGHWAY_TARGET_SPEEDS: tuple[float, ...] = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)
#: highway-env's intersection target speeds (``intersection-v0``'s action config), kept at the junctions.
JUNCTION_TARGET_SPEEDS: tuple[float, ...] = (0.0, 4.5, 9.0)

#: The values of ``info["outcome"]`` at the end of an episode (None before).
OUTCOMES = ("crash", "arrival", "timeout")


@dataclass(frozen=True)
class ScenarioFacts:
    """What a scenario is, as agents may read it (``type(env.unwrapped).SCENARIO`` or :func:`scenario_facts`).

    ``has_goal``: episodes can end in an arrival (``info["arrived"]``); without one an episode is judged by its
    speed. ``has_junction``: the ego approaches an intersection (it keeps the junction's own slow target speeds,
    and the creep rules act). ``target_speeds``: the ego's meta-action target speeds for the study's arms.
    ``conflict_lanes``: lane indices ``(from, to, id)`` of the map on which the road users the ego must yield to
    or merge with come (where a hidden one may be). ``approach_nodes``: at a junction, the prefixes of highway-env's
    node names of an incoming lane, ``("o", "ir")`` for ``o<k> -> ir<k>`` (None without a junction).

    >>> ScenarioFacts(has_goal=True, has_junction=False).target_speeds[-1]
    30.0
    """

    has_goal: bool
    has_junction: bool
    target_speeds: tuple[float, ...] = HIGHWAY_TARGET_SPEEDS
    conflict_lanes: tuple[tuple[str, str, int], ...] = ()
    approach_nodes: tuple[str, str] | None = None

    def is_approach(self, lane_index) -> bool:
        """Whether ``lane_index`` is an incoming lane of the junction (False without one).

        >>> f = ScenarioFacts(has_goal=True, has_junction=True, approach_nodes=("o", "ir"))
        >>> f.is_approach(("o1", "ir1", 0)), f.is_approach(("ir1", "il2", 0))
        (True, False)
        """
        if self.approach_nodes is None:
            return False
        a, b = self.approach_nodes
        return isinstance(lane_index[0], str) and lane_index[0].startswith(a) and str(lane_index[1]).startswith(b)


def episode_steps(duration: float, policy_frequency: float) -> int:
    """The policy step at which highway-env's ``time >= duration`` first holds (``time`` adds
    ``1 / policy_frequency`` per step in floating point, so 14 s at 5 Hz is 71 steps, not 70).

    >>> episode_steps(14, 5), episode_steps(40, 1), episode_steps(30, 5)
    (71, 40, 151)
    """
    if not (duration > 0 and policy_frequency > 0):
        raise ValueError(f"episode_steps: duration and policy_frequency must be > 0, got {duration!r}, "
                         f"{policy_frequency!r}")
    t, n, dt = 0.0, 0, 1.0 / float(policy_frequency)
    while not t >= duration:
        t += dt
        n += 1
    return n


def outcome(crashed: bool, arrived: bool, truncated: bool) -> str | None:
    """``info["outcome"]`` of a step: a crash first, then an arrival, then a timeout; None while it goes on.

    >>> outcome(True, True, True), outcome(False, True, True), outcome(False, False, True), outcome(False, False, False)
    ('crash', 'arrival', 'timeout', None)
    """
    if crashed:
        return "crash"
    if arrived:
        return "arrival"
    return "timeout" if truncated else None


def env_class(env_id: str) -> type:
    """The env class registered as ``env_id`` (``import envs`` registers the simvis ids), without making one."""
    from gymnasium.envs.registration import load_env_creator

    try:
        entry = gym.spec(env_id).entry_point
    except gym.error.Error as exc:
        raise ValueError(f"unknown env id {env_id!r} ({exc})") from None
    cls = load_env_creator(entry) if isinstance(entry, str) else entry
    if not isinstance(cls, type):
        raise ValueError(f"env id {env_id!r}: its entry point {entry!r} is not a class")
    return cls


def scenario_facts(env_or_id) -> ScenarioFacts:
    """The :class:`ScenarioFacts` of an env id, an env (wrapped or not) or an env class.

    >>> import envs
    >>> scenario_facts("simvis/left-turn-v0").has_junction, scenario_facts("simvis/cutout-v0").has_goal
    (True, False)
    """
    if isinstance(env_or_id, str):
        cls = env_class(env_or_id)
    elif isinstance(env_or_id, type):
        cls = env_or_id
    else:
        cls = type(env_or_id.unwrapped)
    facts = getattr(cls, "SCENARIO", None)
    if not isinstance(facts, ScenarioFacts):
        raise ValueError(f"{cls.__name__} has no scenario facts (a simvis env, ids 'simvis/...', has them)")
    return facts


def default_episode_steps(cls: type, config: dict | None = None) -> int | None:
    """The time limit [policy steps] of an env class under ``config`` (merged over its defaults); None for an
    env without a ``duration``."""
    cfg = {**cls.default_config(), **(config or {})}
    if cfg.get("duration") is None:
        return None
    return episode_steps(float(cfg["duration"]), float(cfg["policy_frequency"]))


class DurationCheck(gym.Wrapper):
    """Refuses, at each reset, a registered ``TimeLimit`` shorter than the env's configured ``duration``.

    Added by ``gym.make`` to every simvis id (``additional_wrappers``), outside its ``TimeLimit``. A limit given to
    ``gym.make`` (``max_episode_steps=``) differs from the registered one and is never refused.
    """

    def __init__(self, env) -> None:
        super().__init__(env)
        try:
            registered = gym.spec(env.spec.id).max_episode_steps if env.spec is not None else None
        except gym.error.Error:  # made from an EnvSpec that is not in the registry: nothing registered to check
            registered = None
        limit = env.spec.max_episode_steps if env.spec is not None else None
        self._registered_limit = limit if limit is not None and limit == registered else None

    def reset(self, **kwargs):
        out = self.env.reset(**kwargs)
        u = self.env.unwrapped
        if self._registered_limit is not None and u.config.get("duration") is not None:
            steps = episode_steps(float(u.config["duration"]), float(u.config["policy_frequency"]))
            if steps > self._registered_limit:
                raise ValueError(
                    f"{self.env.spec.id}: config duration {u.config['duration']!r} s is {steps} policy steps, but "
                    f"the registered TimeLimit cuts at {self._registered_limit}: make it with envs.make(env_id, "
                    f"config) or gym.make(..., max_episode_steps={steps})"
                )
        return out


def make(env_id: str, config: dict | None = None, **kwargs):
    """``gym.make(env_id, config=config)`` with the ``TimeLimit`` following the configured ``duration``.

    The one place agents build a simvis env (PPO training and the study alike).

    >>> import envs
    >>> envs.make("simvis/intersection-v0", {"duration": 40}).spec.max_episode_steps
    40
    """
    if "max_episode_steps" not in kwargs:
        kwargs["max_episode_steps"] = default_episode_steps(env_class(env_id), config)
    return gym.make(env_id, config=config, **kwargs)
