"""Pieces shared by the occlusion scenarios: validated ``[low, high]`` config ranges drawn from ``simvis_rng``,
the drawn parameters in ``info["scenario"]``, and an ego whose braking is limited.

Every scenario draws its randomized parameters once per reset from ``env.simvis_rng`` (seeded from the reset
seed, never highway-env's traffic RNG), so ``reset(seed=s)`` reproduces them, and reports them as plain floats in
``info["scenario"]`` (the same dict at every step of an episode, plus the ids of its key road users).
"""

from __future__ import annotations

import numpy as np
from highway_env.vehicle.controller import MDPVehicle

from ..checks import is_number, parse_range

#: How hard the scenario egos can brake, m/s^2 (highway-env's MDPVehicle has no limit: its speed controller can
#: command 25 m/s^2 and more, which no car does and which would make any hazard avoidable at the last moment).
EGO_MAX_BRAKING = 6.0




def draw(rng: np.random.Generator, rng_range: tuple[float, float]) -> float:
    """One uniform draw from a parsed ``(low, high)`` range (no draw is consumed differently for low == high)."""
    return float(rng.uniform(*rng_range))


def grid_speed(rng: np.random.Generator, rng_range: tuple[float, float], target_speeds) -> float:
    """A speed drawn uniformly among the ego's ``target_speeds`` inside ``rng_range`` (uniform in the range if none
    is), so that an ego driving IDLE holds it exactly: highway-env's MDP ego tracks only its target speeds.

    >>> grid_speed(np.random.default_rng(0), (20.0, 30.0), [0, 5, 10, 15, 20, 25, 30]) in (20.0, 25.0, 30.0)
    True
    """
    grid = np.asarray([] if target_speeds is None else target_speeds, float)
    grid = grid[(grid >= rng_range[0]) & (grid <= rng_range[1])]
    if grid.size == 0:
        return draw(rng, rng_range)
    return float(grid[int(rng.integers(grid.size))])


class ScenarioMixin:
    """Validated scenario keys and ``info["scenario"]``.

    ``SCENARIO_RANGES``: key -> (min, max) allowed for a ``[low, high]`` range (or a number); ``SCENARIO_NUMBERS``:
    key -> (min, max) for a plain number. Checked at make time and on ``reset(options={"config": ...})``.

    Put it in front of a simvis env class. A subclass fills ``self.scenario`` (str -> float) at reset.
    """

    SCENARIO_RANGES: dict[str, tuple[float, float]] = {}
    SCENARIO_NUMBERS: dict[str, tuple[float, float]] = {}

    def configure(self, config: dict | None) -> None:
        super().configure(config)
        self.scenario_ranges = {
            key: parse_range(self.config[key], f"config key {key!r}", lo=lo, hi=hi) for key, (lo, hi) in self.SCENARIO_RANGES.items()
        }
        for key, (lo, hi) in self.SCENARIO_NUMBERS.items():
            value = self.config[key]
            if not is_number(value) or not (np.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"config key {key!r}: expected a number in [{lo}, {hi}], got {value!r}")
        self.scenario: dict[str, float] = {}

    def _info(self, obs, action=None) -> dict:
        info = super()._info(obs, action)
        info["scenario"] = {k: float(v) for k, v in self.scenario.items()}
        return info


class LimitedBrakingMDPVehicle(MDPVehicle):
    """highway-env's MDP ego whose deceleration is capped at ``max_braking`` m/s^2 (crashed: as highway-env)."""

    max_braking = EGO_MAX_BRAKING

    def clip_actions(self) -> None:
        super().clip_actions()
        if not self.crashed:
            self.action["acceleration"] = max(self.action["acceleration"], -float(self.max_braking))


def make_ego(env, lane_index, longitudinal: float, speed: float, max_braking: float) -> LimitedBrakingMDPVehicle:
    """The scenario ego on ``lane_index`` at ``longitudinal`` m, ``speed`` m/s, with the action's target speeds."""
    lane = env.road.network.get_lane(lane_index)
    targets = env.config["action"].get("target_speeds")
    ego = LimitedBrakingMDPVehicle(
        env.road, lane.position(longitudinal, 0.0), lane.heading_at(longitudinal), speed,
        target_speeds=None if targets is None else np.asarray(targets, float),
    )
    ego.max_braking = float(max_braking)
    return ego
