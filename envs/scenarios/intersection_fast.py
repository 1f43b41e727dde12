"""``simvis/intersection-fast-v0``: the simvis intersection (corner buildings included) at 5 Hz, for training.

What makes it cheaper than ``simvis/intersection-v0``, as highway-env's ``highway-fast-v0`` does for the highway:

* ``simulation_frequency`` 5 Hz instead of 15 (a third of the simulation frames per policy step);
* only the ego checks collisions (``check_collisions = False`` on every other vehicle, as ``highway-fast-v0``).

Everything else is :class:`envs.core.SimvisIntersectionEnv`: the same road, spawning, IDM parameters kept per
instance (the class attributes highway-env rewrites are restored), actions, observation and corner buildings.
"""

from __future__ import annotations

from envs.core import SimvisIntersectionEnv

#: The keys changed from ``simvis/intersection-v0`` (everything else is its default).
FAST_INTERSECTION = {"simulation_frequency": 5, "policy_frequency": 1}


class SimvisIntersectionFastEnv(SimvisIntersectionEnv):
    """``simvis/intersection-v0`` at 5 Hz simulation with collisions checked for the ego only."""

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update(FAST_INTERSECTION)
        return cfg

    def _spawn_vehicle(self, *args, **kwargs):
        vehicle = super()._spawn_vehicle(*args, **kwargs)
        if vehicle is not None and vehicle not in self.controlled_vehicles:
            vehicle.check_collisions = False
        return vehicle
