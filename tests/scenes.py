"""Hand-built scenes for the planner and env tests: the ego alone on an env's road, a vehicle put on a lane, and
the actions a planner takes on one episode."""

from __future__ import annotations

from highway_env.vehicle.kinematics import Vehicle

from envs.vehicles import set_size


def ego_alone(env, seed: int = 0):
    """Reset ``env`` on ``seed`` and remove every vehicle but the ego: the scene is then what the test puts on the
    road. Returns the unwrapped env, the ego's lane and the ego's arc position on it [m]."""
    env.reset(seed=seed)
    u = env.unwrapped
    u.road.vehicles[:] = [u.vehicle]
    lane = u.road.network.get_lane(u.vehicle.lane_index)
    return u, lane, float(lane.local_coordinates(u.vehicle.position)[0])


def put_vehicle(u, lane, s: float, size: tuple[float, float, float], label: str, speed: float = 0.0,
                vehicle_class=Vehicle):
    """A ``vehicle_class`` of ``size`` (length, width, height) and simvis class ``label`` at arc ``s`` [m] of
    ``lane``, along it at ``speed`` [m/s], added to the road of the unwrapped env ``u`` (call
    ``u.simvis_refresh()`` once the scene is complete)."""
    v = vehicle_class(u.road, lane.position(s, 0.0), lane.heading_at(s), speed)
    set_size(v, *size, label)
    u.road.vehicles.append(v)
    return v


def episode_actions(env, planner, seed: int, steps: int = 40) -> list[int]:
    """The actions ``planner`` takes driving ``env`` from ``reset(seed=seed)`` for at most ``steps`` steps (it is
    reset first where it can be)."""
    obs, _ = env.reset(seed=seed)
    if hasattr(planner, "reset"):
        planner.reset()
    out = []
    for _ in range(steps):
        a = int(planner(obs))
        out.append(a)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    return out
